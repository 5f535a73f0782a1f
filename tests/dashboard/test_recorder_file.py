"""The Rerun side of the dashboard, in-process: samples in, an .rrd out, read back with rerun's own reader."""

from __future__ import annotations

import numpy as np
import pytest
from dashboard_samples import reach, state  # (tests/dashboard is on sys.path)

from marble.messages import types as T
from marble.messages.boundary import Boundary
from marble.messages.codec import encode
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
    assert {"/plots/effort/axis0", "/world/invaders", "/world/arm/links_and_joints"} <= paths, "styles up front"
