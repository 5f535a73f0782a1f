"""The Rerun side of the dashboard, in-process: samples in, an .rrd out, read back with rerun's own reader."""

from __future__ import annotations

import numpy as np
import pytest
from dashboard_samples import reach, state  # (tests/dashboard is on sys.path)

from marble.messages import types as T
from marble.messages.boundary import Boundary
from marble.messages.codec import encode
from marble.robot.arm import arm_model
from marble.runtime.bus import Sample
from marble.services.dashboard import recorder
from marble.services.dashboard.logic import DashboardLogic, subscriptions


@pytest.fixture
def recorded(tmp_path):
    rrd = tmp_path / "unit.rrd"
    rec = recorder.open_recording(rrd, None, None)
    r = recorder.Recorder(rec, DashboardLogic(Boundary("test")))
    callbacks = r.callbacks(subscriptions("a"))
    assert set(callbacks) == {"marble/a/observe", "marble/a/effort/*", "marble/a/command/impedance",
                              "marble/a/invaders", "marble/a/deadline", "marble/a/health/*", "marble/a/error"}
    on_state, on_cmd = callbacks["marble/a/observe"], callbacks["marble/a/command/impedance"]
    on_deadline = callbacks["marble/a/deadline"]
    on_cmd(reach())
    for k in range(300):
        on_state(state(k))
        if k % 100 == 99:
            lat = T.Latency(p50=100.0 + k, p99=200.0 + k, max=300.0 + k)
            on_deadline(Sample("marble/a/deadline", encode(T.DeadlineReport(
                stamp_s=0.0, t_s=k / 1000, rate_hz=1000.0, clock="lockstep", cycles=k + 1, on_time=(k + 1, k, k - 1),
                late=(0, 0, 0), missing=(0, 1, 2), brake=(0, 0, 0), overruns=0, latency_us=lat))))
        if k % 20 == 19:
            r.step(now_s=k / 1000)  # the scalars go out when SCALAR_FLUSH_S has passed
    r.flush()
    rec.disconnect()
    return rrd


def test_callbacks_only_buffer_and_the_recording_holds_what_was_drawn(recorded):
    t, _ = recorder.read_rows(recorded, recorder.E["end_point"], "Points3D:positions")
    assert t == pytest.approx(np.arange(0.0, 0.3, 0.02))
    t, speed = recorder.read_rows(recorded, "plots/speed/end_point", "Scalars:scalars")
    assert len(t) == 300 and all(v == [0.0] for v in speed), "every observed state, the arm at rest"
    _, targets = recorder.read_rows(recorded, recorder.E["target"], "Points3D:positions")
    assert np.allclose(targets[0], [[0.55, 0.3, 0.7]]), "the valley's centre is the target"


def test_several_series_per_entity_keep_one_row_per_report(recorded):
    t, lat = recorder.read_rows(recorded, "plots/latency", "Scalars:scalars")
    assert t == pytest.approx([0.099, 0.199, 0.299])
    assert lat[0] == pytest.approx([199.0, 299.0, 399.0]), "p50, p99, max of the first report"
    _, misses = recorder.read_rows(recorded, "plots/misses", "Scalars:scalars")
    assert misses[-1] == [0.0, 1.0, 2.0], "cycles - on_time, per axis"


def test_blueprint_and_styles_are_static(recorded):
    paths = set(recorder.entity_paths(recorded))
    assert {"/plots/effort/axis0", "/world/invaders", f"/{recorder.E['arm']}"} <= paths, "styles up front"


@pytest.mark.parametrize("model", ["rrp", "panda"])
def test_the_recording_draws_each_link_as_its_avoidance_capsule(tmp_path, model):
    """Read back as the viewer gets it: per frame each capsule's start, rotation and length (float32), the radii
    once (static). Its far end is where the link ends (ArmModel.link_segments)."""
    kin = arm_model(model)
    rrd = tmp_path / f"{model}.rrd"
    rec = recorder.open_recording(rrd, None, None)
    r = recorder.Recorder(rec, DashboardLogic(Boundary("test"), model=model))
    on_state = r.callbacks([("state", "marble/a/observe")])["marble/a/observe"]
    rng = np.random.default_rng(3)
    qs = [tuple(float(v) for v in rng.uniform(kin.q_min, kin.q_max)) for _ in range(5)]
    zero = (0.0,) * kin.n
    for k, q in enumerate(qs):  # 20 periods apart at 1 kHz: one 3D frame each
        x = kin.fk(q)
        on_state(Sample("marble/a/observe", encode(T.PlantState(
            seq=20 * k, t_s=0.02 * k, stamp_s=0.0, q=q, qd=zero, x=(float(x[0]), float(x[1]), float(x[2])),
            v=(0.0, 0.0, 0.0), tau=zero))))
    r.step(now_s=0.0)
    r.flush()
    rec.disconnect()
    t, starts = recorder.read_rows(rrd, recorder.E["arm"], "Capsules3D:translations")
    _, rotations = recorder.read_rows(rrd, recorder.E["arm"], "Capsules3D:quaternions")
    _, lengths = recorder.read_rows(rrd, recorder.E["arm"], "Capsules3D:lengths")
    assert t == pytest.approx([0.02 * k for k in range(len(qs))]), "one frame per state"
    radii = recorder.read_static(rrd, recorder.E["arm"], "Capsules3D:radii")
    np.testing.assert_allclose(radii, kin.link_radii(), atol=1e-7, err_msg="the radii the whole-arm avoidance uses")
    (marker,) = recorder.read_static(rrd, recorder.E["end_point"], "Points3D:radii")
    assert marker > radii[-1], "the end-point's marker must show outside the last link's capsule"
    for q, a, quat, length in zip(qs, starts, rotations, lengths, strict=True):
        segments = kin.link_segments(q)
        a, quat, length = np.asarray(a), np.asarray(quat), np.asarray(length)
        u, w = quat[:, :3], quat[:, 3:]
        z = np.array([0.0, 0.0, 1.0])
        axis = z + 2.0 * w * np.cross(u, z) + 2.0 * np.cross(u, np.cross(u, z))  # e_z turned by each quaternion
        np.testing.assert_allclose(a, segments[:, 0], atol=1e-6, err_msg=f"{model}: capsules start where links do")
        np.testing.assert_allclose(a + length[:, None] * axis, segments[:, 1], atol=1e-5,
                                   err_msg=f"{model}: and end where they end")
