"""A recorded session holds what was published: read the dashboard's .rrd back and compare it with the bus."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from marble.core.arm import forward_kinematics
from marble.services.dashboard.recorder import E, entity_paths, read_rows

pytestmark = pytest.mark.integration

FLOAT32 = 2e-6  # positions go into the recording as float32 (metres near 1: ~1e-7 relative)


def seq_of(t_s: float) -> int:
    return round(t_s * 1000.0)  # the run is at 1 kHz


def test_recording_has_the_blueprinted_entities(invader_recording):
    paths = set(entity_paths(invader_recording.rrd))
    expected = {f"/{p}" for p in E.values() if p not in ("world/walls", "log/errors")}  # no wall, no rejection
    expected |= {"/plots/effort/axis0", "/plots/effort/axis1", "/plots/effort/axis2", "/plots/speed/end_point",
                 "/plots/speed/energy_bound", "/plots/latency", "/plots/misses", "/plots/clearance"}
    assert expected <= paths, f"missing from the recording: {sorted(expected - paths)}"


def test_logged_end_point_is_the_forward_kinematics_of_the_published_joints(invader_recording):
    captured = invader_recording.captured
    t, positions = read_rows(invader_recording.rrd, E["end_point"], "Points3D:positions")
    _, qs = read_rows(invader_recording.rrd, E["arm"], "q")
    assert len(t) > 100, f"only {len(t)} arm frames in {invader_recording.rrd}"
    # once the states flow, the 3D scene is on the 50 Hz grid of simulated time; the first few frames may not be:
    # the dashboard joined a loop already running, and while its direct link to the plant opens an observer state
    # can be lost (a loaded machine put the first frames at 3.83 and 3.85 s)
    grid = t[10:] / 0.02
    assert np.allclose(grid, np.round(grid), atol=1e-6), f"3D frames off the 20 ms grid: {t[10:][:20]}"
    assert np.diff(t[1:]).min() >= 0.02 - 1e-6, "3D frames closer than 20 ms of simulated time"
    assert np.median(np.diff(t)) == pytest.approx(0.02, abs=1e-6), "the 3D scene is logged at 50 Hz sim time"
    assert invader_recording.dashboard_figures.get("states_missed", -1) == 0, "the dashboard missed states"
    compared = 0
    for ti, pos, q in zip(t, positions, qs, strict=True):
        st = captured.states.get(seq_of(ti))
        if st is None:
            continue
        compared += 1
        assert st.t_s == pytest.approx(ti, abs=1e-6)
        np.testing.assert_allclose(q, st.q, atol=1e-12, err_msg=f"logged joints at t={ti:.3f} s differ from the bus")
        np.testing.assert_allclose(pos[0], forward_kinematics(np.asarray(st.q)), atol=FLOAT32,
                                   err_msg=f"end-point at t={ti:.3f} s is not FK(q) of the published state")
        np.testing.assert_allclose(pos[0], st.x, atol=1e-5, err_msg="FK(q) should agree with the plant's own x")
    assert compared >= 50, f"only {compared} of {len(t)} logged frames were seen by the test's subscriber"


def test_logged_speed_and_efforts_are_the_published_values(invader_recording):
    captured = invader_recording.captured
    t, speed = read_rows(invader_recording.rrd, "plots/speed/end_point", "Scalars:scalars")
    assert len(t) > 500, f"only {len(t)} speed samples"
    checked = 0
    for ti, (s,) in zip(t, speed, strict=True):
        st = captured.states.get(seq_of(ti))
        if st is not None:
            assert s == pytest.approx(float(np.linalg.norm(st.v)), rel=1e-12), f"speed at t={ti:.3f} s"
            checked += 1
    assert checked >= 200, f"only {checked} of {len(t)} speeds were seen by the test's subscriber"
    for axis in range(3):
        t, tau = read_rows(invader_recording.rrd, f"plots/effort/axis{axis}", "Scalars:scalars")
        # state 0 is the warm-up's, published until every axis has answered it: several efforts share its seq
        pairs = [(v[0], captured.efforts[(axis, seq_of(ti))].tau) for ti, v in zip(t, tau, strict=True)
                 if (axis, seq_of(ti)) in captured.efforts and seq_of(ti) > 0]
        assert len(t) > 1000 and len(pairs) >= 200, f"axis {axis}: {len(pairs)} of {len(t)} efforts matched"
        logged, published = np.array(pairs).T
        np.testing.assert_allclose(logged, published, rtol=1e-12, err_msg=f"axis {axis} efforts differ")


def test_logged_invaders_match_the_published_ones(invader_recording):
    published = {round(m.t_s, 6): m for m in invader_recording.captured.invaders}
    t, centres = read_rows(invader_recording.rrd, E["invaders"], "Ellipsoids3D:centers")
    _, halves = read_rows(invader_recording.rrd, E["invaders"], "Ellipsoids3D:half_sizes")
    assert len(t) > 50, f"only {len(t)} invader frames"
    matched = 0
    for ti, c, h in zip(t, centres, halves, strict=True):
        msg = published.get(round(ti, 6))
        if msg is None:
            continue
        matched += 1
        assert len(c) == len(msg.invaders) == 1, "the invader scenario has exactly one invader"
        np.testing.assert_allclose(c, [i.position for i in msg.invaders], atol=FLOAT32)
        np.testing.assert_allclose(np.asarray(h)[:, 0], [i.radius for i in msg.invaders], atol=FLOAT32)
    assert matched >= 30, f"only {matched} of {len(t)} invader frames were seen by the test's subscriber"


def test_avoidance_ranges_are_hills_on_published_invader_positions(invader_recording):
    t_inv, centres = read_rows(invader_recording.rrd, E["invaders"], "Ellipsoids3D:centers")
    t_cmd, hill_centres = read_rows(invader_recording.rrd, E["avoidance"], "Ellipsoids3D:centers")
    _, hill_half = read_rows(invader_recording.rrd, E["avoidance"], "Ellipsoids3D:half_sizes")
    assert len(t_cmd) > 100, f"only {len(t_cmd)} commands drawn (50 Hz of simulated time expected)"
    assert {len(hc) for hc in hill_centres} <= {0, 1}, "one hill per invader (none in a safe stop or a hold)"
    reach = [(ti, hc, hh) for ti, hc, hh in zip(t_cmd, hill_centres, hill_half, strict=True) if hc]
    assert len(reach) > 50, f"only {len(reach)} reach commands with a hill"
    positions = np.array([c[0] for c in centres if c])
    t_inv = np.array([t for t, c in zip(t_inv, centres, strict=True) if c])
    radius = 0.06  # the crossing invader
    for ti, hc, hh in reach:
        assert hh[0][0] == pytest.approx(radius + 0.14, abs=1e-6), "avoidance range = radius + the policy's margin"
        # The command's time is mapped from its wall-clock stamp, the invaders' from the perception's clock.
        recent = positions[(t_inv <= ti + 0.5) & (t_inv >= ti - 1.0)]
        gap = np.linalg.norm(recent - np.asarray(hc[0]), axis=1).min()
        assert gap < 1e-6, f"the hill at t={ti:.2f} s is not on an invader position published then ({gap:.3f} m)"


def test_mode_log_shows_the_supervisors_mode(invader_recording):
    _, texts = read_rows(invader_recording.rrd, E["mode"], "TextLog:text")
    lines = [t[0] for t in texts]
    assert any(line.startswith("supervisor: ok (reach, target 1/5") for line in lines), lines
    axis_lines = [line for line in lines if line.startswith("axis")]
    # a status change only, not every command (the run sends ~400): each axis's consecutive lines differ in
    # status (holding -> ok -> stopping). A stall of the machine longer than a command's ttl (this VM's 50-250 ms
    # stalls, docs/performance.md; seen once in CI: command 248 expired, then 249 taken) adds holding -> ok.
    for axis in ("axis0", "axis1", "axis2"):
        statuses = [line.split(": ", 1)[1].split(" ", 1)[0] for line in axis_lines if line.startswith(axis + ":")]
        assert statuses[:2] == ["holding", "ok"] and statuses[-1] == "stopping", (axis, statuses)
        assert all(a != b for a, b in itertools.pairwise(statuses)), f"{axis} logs status changes only: {axis_lines}"
    assert len(axis_lines) <= 3 * 9, f"a few status changes, not every command: {axis_lines}"


def test_deadline_series_are_the_published_reports_per_axis(invader_recording):
    published = {round(d.t_s, 6): d for d in invader_recording.captured.deadlines}
    t, misses = read_rows(invader_recording.rrd, "plots/misses", "Scalars:scalars")
    _, lat = read_rows(invader_recording.rrd, "plots/latency", "Scalars:scalars")
    assert len(t) >= 30, f"only {len(t)} deadline reports logged (~10 Hz expected)"
    matched = 0
    for ti, m, la in zip(t, misses, lat, strict=True):
        d = published.get(round(ti, 6))
        if d is None:
            continue
        matched += 1
        assert m == [float(d.cycles - d.on_time[i]) for i in range(3)], f"missed periods per axis at t={ti:.2f} s"
        assert la == pytest.approx([d.latency_us.p50, d.latency_us.p99, d.latency_us.max])
    assert matched >= 10, f"only {matched} of {len(t)} reports were seen by the test's subscriber"
    assert all(np.diff(np.asarray(misses), axis=0).min(axis=0) >= 0), "missed periods are cumulative counts"
