"""What the dashboard decides to draw, without a bus or a viewer: geometry, decimation, the potential slice."""

from __future__ import annotations

import math

import numpy as np
import pytest
from dashboard_samples import reach, state

from marble.core import arm, fields
from marble.messages import types as T
from marble.messages.boundary import Boundary
from marble.messages.codec import encode
from marble.robot.arm import RRPArm, arm_model
from marble.robot.links import link_radius_m
from marble.runtime.bus import Sample
from marble.services.dashboard import frames
from marble.services.dashboard.logic import ARM_PERIOD_S, FIELD_PERIOD_S, SCALAR_EVERY, DashboardLogic


def test_arm_points_end_at_the_forward_kinematics_and_start_at_the_shoulder():
    q = np.array([0.4, 0.2, 0.7])
    pts = RRPArm().points(q)  # what the dashboard draws (DashboardLogic: its model's points)
    assert pts[1] == pytest.approx([0.0, 0.0, arm.ArmParams().shoulder_height_m])
    assert pts[2] == pytest.approx(arm.forward_kinematics(q))
    assert np.linalg.norm(pts[2] - pts[1]) == pytest.approx(0.7), "the boom is as long as the slide's radius"


def rotate(quaternion_xyzw: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``v`` turned by a unit quaternion (x y z w): ``v + 2 w (u x v) + 2 u x (u x v)``."""
    u, w = np.asarray(quaternion_xyzw[:3]), float(quaternion_xyzw[3])
    return np.asarray(v + 2.0 * w * np.cross(u, v) + 2.0 * np.cross(u, np.cross(u, v)))


def capsule_ends(c: frames.Capsules) -> np.ndarray:
    """(l, 2, 3) where Rerun draws each capsule's axis: from its translation along its turned +z."""
    z = np.array([0.0, 0.0, 1.0])
    ends = [c.starts[k] + c.lengths[k] * rotate(c.rotations[k], z) for k in range(len(c.lengths))]
    return np.stack((c.starts, np.array(ends).reshape(-1, 3)), axis=1)


def arm_frame(model: str, q: np.ndarray) -> tuple[DashboardLogic, list]:
    kin = arm_model(model)
    x = kin.fk(q)
    logic = DashboardLogic(Boundary("test"), model=model)
    zero = (0.0,) * kin.n
    st = T.PlantState(seq=0, t_s=0.0, stamp_s=0.0, q=tuple(float(v) for v in q), qd=zero,
                      x=(float(x[0]), float(x[1]), float(x[2])), v=(0.0, 0.0, 0.0), tau=zero)
    scene, _ = logic.ingest({"state": [Sample("marble/a/observe", encode(st))]})
    return logic, scene.arm_frames


@pytest.mark.parametrize("model", ["rrp", "panda"])
def test_each_link_is_drawn_as_the_capsule_the_whole_arm_avoidance_assumes(model):
    kin = arm_model(model)
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = rng.uniform(kin.q_min, kin.q_max)
        logic, (frame,) = arm_frame(model, q)
        segments = kin.link_segments(q)
        caps = frame.links
        assert len(caps.lengths) == len(segments) == len(kin.link_radii()), "one capsule per link"
        np.testing.assert_allclose(capsule_ends(caps), segments, atol=1e-12,
                                   err_msg="a capsule's axis runs from its link's start to its end")
        np.testing.assert_allclose(caps.lengths, np.linalg.norm(segments[:, 1] - segments[:, 0], axis=1), atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(caps.rotations, axis=1), 1.0, atol=1e-12,
                                   err_msg="unit quaternions")
        np.testing.assert_allclose(frame.joints, kin.points(q), atol=1e-12,
                                   err_msg="the capsules join at the model's points, base first, end-point last")
    assert logic.link_radii_m == pytest.approx(kin.link_radii()), "the radii the avoidance uses"
    assert logic.link_radii_m == pytest.approx([link_radius_m(model)] * len(kin.link_radii()))


def test_rrp_is_drawn_as_its_column_and_its_boom():
    q = np.array([0.4, 0.2, 0.7])
    _, (frame,) = arm_frame("rrp", q)
    h = arm.ArmParams().shoulder_height_m
    assert frame.links.lengths == pytest.approx([h, 0.7]), "the column is the shoulder's height, the boom the slide's"
    assert frame.links.starts == pytest.approx(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, h]]))
    assert capsule_ends(frame.links)[1, 1] == pytest.approx(arm.forward_kinematics(q)), "the boom ends at the end-point"


def test_panda_capsules_at_rest_are_its_shipped_link_lengths():
    _, (frame,) = arm_frame("panda", np.zeros(7))
    # Franka's modified DH at q = 0: d1 = 0.333, d3 = 0.316, a4 = 0.0825, |(a5, d5)|, a7 = 0.088, flange 0.107
    assert frame.links.lengths == pytest.approx([0.333, 0.316, 0.0825, math.hypot(0.0825, 0.384), 0.088, 0.107])
    assert frame.links.starts[0] == pytest.approx([0.0, 0.0, 0.0]) and frame.links.starts[1] == pytest.approx(
        [0.0, 0.0, 0.333]), "base, then the shoulder on the column"


def test_capsule_rotation_points_local_z_along_the_link_even_straight_down_or_for_no_length():
    segments = np.array([[[0, 0, 0], [0, 0, 2]], [[1, 1, 1], [1, 1, 0]], [[0, 0, 0], [3, 0, 0]], [[1, 2, 3], [1, 2, 3]],
                         [[0, 0, 0], [1e-12, 0, -1]]], dtype=float)
    c = frames.capsules(segments)
    assert c.lengths == pytest.approx([2.0, 1.0, 3.0, 0.0, 1.0])
    np.testing.assert_allclose(capsule_ends(c), segments, atol=1e-9)
    assert c.rotations[3] == pytest.approx([0.0, 0.0, 0.0, 1.0]), "a link of no length is a ball: no rotation"


def test_slice_plane_faces_the_arm_and_passes_through_the_end_point():
    x = arm.forward_kinematics(np.array([0.0, 0.2, 0.6]))
    plane = frames.plane_through(x, 0.0)
    s, z, off = plane.coords(x)
    assert off == pytest.approx(0.0) and z == pytest.approx(x[2]) and s == pytest.approx(x[1])
    assert plane.world(np.array(0.3), np.array(0.9)) == pytest.approx([x[0], 0.3, 0.9]), "azimuth 0: plane x = x_ee"


def test_potential_slice_is_the_field_at_the_pixel_centres():
    f = fields.valley(np.array([0.55, 0.3, 0.7]), 300.0, 15.0) + fields.hill(np.array([0.55, 0.0, 0.7]), 8.0, 0.2)
    plane = frames.plane_through(np.array([0.55, 0.0, 0.7]), 0.0)
    grid = frames.Grid()
    phi = frames.potential_slice(f, plane, grid)
    s, z = grid.axes()
    for row, col in ((0, 0), (31, 40), (63, 10)):
        expected = fields.potential(f, plane.world(np.array(s[col]), np.array(z[row])))
        assert phi[row, col] == pytest.approx(float(expected), rel=1e-12)
    bump = phi - frames.potential_slice(fields.valley(np.array([0.55, 0.3, 0.7]), 300.0, 15.0), plane, grid)
    row, col = np.unravel_index(np.argmax(bump), bump.shape)
    assert (s[col], z[row]) == pytest.approx((0.0, 0.7), abs=0.02), "the hill's bump is centred on the invader"
    assert bump.max() == pytest.approx(8.0, rel=0.02), "its height is the hill's"


def test_sphere_section_radius_is_the_chord_of_the_range_in_the_plane():
    plane = frames.plane_through(np.array([0.55, 0.0, 0.7]), 0.0)
    grid = frames.Grid()
    (circle,) = frames.sphere_sections(np.array([[0.55 + 0.12, 0.0, 0.7]]), np.array([0.2]), plane, grid)
    centre_px = grid.pixels(np.array(0.0), np.array(0.7))
    radius_px = np.linalg.norm(circle - centre_px, axis=1)
    assert radius_px == pytest.approx(math.sqrt(0.2**2 - 0.12**2) * grid.pixels_per_m)
    assert frames.sphere_sections(np.array([[0.9, 0.0, 0.7]]), np.array([0.2]), plane, grid) == []


def test_wall_quad_lies_in_the_wall_plane():
    quad = frames.wall_quad(np.array([0.0, 0.0, 1.0]), 0.3, np.array([0.5, 0.1, 0.9]))
    assert quad[:, 2] == pytest.approx([0.3] * 4) and quad.mean(axis=0) == pytest.approx([0.5, 0.1, 0.3])


def test_decimator_fires_once_per_period_of_simulated_time_and_restarts_with_a_new_run():
    d = frames.SimDecimator(0.02)
    fired = [t for t in np.arange(0.0, 0.1, 0.001) if d.due(float(t))]
    assert fired == pytest.approx([0.0, 0.02, 0.04, 0.06, 0.08])
    assert d.due(0.0), "the clock went back (the plant restarted): draw at once"


def test_logic_draws_at_50_hz_slices_at_10_hz_and_keeps_every_scalar_it_plots():
    logic = DashboardLogic(Boundary("test"))
    drained = {"command": [reach()], "state": [state(k) for k in range(0, 400)],
               "effort": [Sample("marble/a/effort/1", encode(T.AxisEffort(axis=1, seq=k, tau=float(k))))
                          for k in range(0, 400)]}
    scene, batch = logic.ingest(drained)
    assert [f.t_s for f in scene.arm_frames] == pytest.approx(np.arange(0.0, 0.4, ARM_PERIOD_S))
    assert len(scene.field_frames) == 1, f"one slice per ingest at most (it is due every {FIELD_PERIOD_S} s)"
    t, tau = batch.series["plots/effort/axis1"]
    assert t == pytest.approx([k / 1000 for k in range(0, 400, SCALAR_EVERY)]), "effort seq -> simulated time"
    assert tau == [float(k) for k in range(0, 400, SCALAR_EVERY)]
    _, bound = batch.series["plots/speed/energy_bound"]
    assert len(bound) == 1 and bound[0] > 0.0, "one energy bound per command"


def test_energy_bound_logged_is_the_cores_bound_for_the_command_and_state_with_the_hill_on_the_boom():
    from marble import robot
    from marble.core import energy
    from marble.messages.convert import to_field
    from marble.robot import links

    logic = DashboardLogic(Boundary("test"))
    q, qd = (0.1, 0.3, 0.6), (0.2, 0.0, 0.1)
    _, batch = logic.ingest({"state": [state(5, q, qd)], "command": [reach()]})
    cmd = logic.command
    assert cmd is not None
    end_point = energy.command_speed_bound(to_field(cmd), np.asarray(q), np.asarray(qd))
    # the hill (0.55, 0, 0.7), 0.2 m, also holds a potential on the boom: the bound counts it (numpy reference)
    _, phi = links.link_hill_efforts_np(robot.load("rrp"), q, [(0.55, 0.0, 0.7, 8.0, 0.2**2)],
                                        radius_m=link_radius_m("rrp"))
    assert phi > 0.01, "the hill reaches the boom (else this checks nothing the end-point's bound does not)"
    expected = math.sqrt(end_point**2 + 2.0 * phi / arm.min_end_point_mass())
    assert batch.series["plots/speed/energy_bound"][1] == [pytest.approx(expected)]


def test_an_undecodable_sample_is_reported_and_dropped_not_drawn():
    reports: list[bytes] = []
    logic = DashboardLogic(Boundary("dashboard", reports.append))
    scene, _ = logic.ingest({"state": [Sample("marble/a/state", b"\x93garbage")]})
    assert scene.arm_frames == [] and logic.boundary.rejected == 1 and len(reports) == 1


def test_mode_log_records_status_changes_and_the_supervisors_mode_only():
    logic = DashboardLogic(Boundary("test"))

    def health(service: str, status: str, detail: str) -> Sample:
        return Sample(f"marble/a/health/{service}", encode(T.Health(service=service, stamp_s=0.0, status=status,
                                                                     detail=detail)))

    scene, _ = logic.ingest({"health": [health("axis0", "ok", "command 1 in force"),
                                        health("axis0", "ok", "command 2 in force"),
                                        health("supervisor", "ok", "reach, target 1/5"),
                                        health("supervisor", "ok", "reach, target 2/5"),
                                        health("supervisor", "safe_stop", "safe_stop, target 2/5")]})
    texts = [(text, level) for _, text, level, _ in scene.texts]
    assert texts == [("axis0: ok (command 1 in force)", "INFO"), ("supervisor: ok (reach, target 1/5)", "INFO"),
                     ("supervisor: ok (reach, target 2/5)", "INFO"),
                     ("supervisor: safe_stop (safe_stop, target 2/5)", "ERROR")]


def test_every_axis_of_a_seven_axis_arm_is_plotted():
    kin = arm_model("panda")
    logic = DashboardLogic(Boundary("test"), model="panda")
    tau = tuple(float(i) for i in range(7))
    x = kin.fk(np.zeros(7))
    st = T.PlantState(seq=0, t_s=0.0, stamp_s=0.0, q=(0.0,) * 7, qd=(0.0,) * 7,
                      x=(float(x[0]), float(x[1]), float(x[2])), v=(0.0, 0.0, 0.0), tau=tau)
    dl = T.DeadlineReport(stamp_s=0.0, t_s=0.1, rate_hz=1000.0, clock="lockstep", cycles=100,
                          on_time=(100,) * 6 + (90,), late=(0,) * 7, missing=(0,) * 7, brake=(0,) * 7, overruns=0,
                          latency_us=T.Latency(p50=1.0, p99=2.0, max=3.0))
    _, batch = logic.ingest({"state": [Sample("marble/a/observe", encode(st))],
                             "deadline": [Sample("marble/a/deadline", encode(dl))]})
    assert [batch.series[f"plots/effort/axis{i}"][1] for i in range(7)] == [[float(i)] for i in range(7)], \
        "one effort plot per axis, with the plant's applied effort"
    assert batch.series["plots/misses"][1] == [(0.0,) * 6 + (10.0,)], "missed periods of all seven axes"


def test_the_clearance_plot_shows_the_end_points_and_the_nearest_links_distance_to_the_invader():
    h = arm.ArmParams().shoulder_height_m
    q = (0.0, 0.0, 0.6)  # the boom level along x, from (0, 0, h) to the hand at (0.6, 0, h)
    inv = T.Invaders(seq=1, stamp_s=0.0, t_s=0.0, invaders=[
        T.Invader(id=1, position=(0.3, 0.0, h + 0.2), velocity=(0.0, 0.0, 0.0), radius=0.05)])  # over the boom
    logic = DashboardLogic(Boundary("test"))
    _, batch = logic.ingest({"invaders": [Sample("marble/a/invaders", encode(inv))], "state": [state(0, q)]})
    (t_s,), ((hand, links),) = batch.series["plots/clearance"]
    assert t_s == 0.0
    assert hand == pytest.approx(math.hypot(0.3, 0.2) - 0.05), "the hand: a point"
    assert links == pytest.approx(0.2 - 0.05 - link_radius_m("rrp")), "the boom's capsule, 20 cm under the centre"
    _, none_yet = DashboardLogic(Boundary("test")).ingest({"state": [state(0, q)]})
    assert "plots/clearance" not in none_yet.series, "no invader yet: no clearance to draw"
