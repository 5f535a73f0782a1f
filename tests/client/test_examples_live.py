"""The examples in ``examples/`` as processes against one live ``marble up`` (lockstep, free scenario), started once
for the module: each must do what it says, checked from what it prints and from what the robot says."""

from __future__ import annotations

import ast
import math
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import msgspec
import pytest
from faults.faultkit import MarbleUp

from marble.client import Robot
from marble.messages import keys
from marble.messages import types as T
from marble.runtime import BoundedQueue, BusConfig, Sample, open_bus

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
ROBOT = "arm1"
VEC = r"\(([-\d.e]+), ([-\d.e]+), ([-\d.e]+)\)"


@pytest.fixture(scope="module")
def marble_up(tmp_path_factory: pytest.TempPathFactory) -> Iterator[MarbleUp]:
    up = MarbleUp(tmp_path_factory.mktemp("marble-up"), "--clock", "lockstep", "--scenario", "free")
    refusals: BoundedQueue[Sample] = BoundedQueue(100_000)
    watcher = None
    try:
        up.wait_ready(60.0)
        watcher = open_bus(BusConfig(mode="client", connect=(up.endpoint,)))
        watcher.subscribe(keys.error(ROBOT), refusals)  # every refusal of the module's run, with its reason
        yield up
        report, out = up.stop()
        assert report["safe_stops"] == 0 and report["restarts"] == 0, f"a safe stop or a restart:\n{out[-2000:]}"
        reasons = [msgspec.msgpack.decode(s.payload, type=T.ErrorReport).reason for s in refusals.drain()]
        # Lockstep holds simulated time, not wall time: on a starved machine (a CPU hog beside the tests: 12 in
        # one module) a command can reach an axis more than its time to live after its stamp, and is dropped as
        # designed. Anything else is a refusal of what an example or the supervisor sent.
        other = [r for r in [*reasons, *report["rejected_last_reason"].values()] if "past its time to live" not in r]
        assert not other, f"a service refused a message: {report['rejected_by_key']}, why: {other[:3]}"
    finally:
        if watcher is not None:
            watcher.close()
        up.close()


def run_example(name: str, up: MarbleUp, *args: str, timeout_s: float = 60.0) -> list[str]:
    r = subprocess.run([sys.executable, str(EXAMPLES / name), "--connect", up.endpoint, "--robot", ROBOT, *args],
                       cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)
    assert r.returncode == 0, (f"{name} exited {r.returncode}:\n{r.stdout}\n{r.stderr}\n"
                              f"marble up:\n{up.output()[-2000:]}")
    return r.stdout.splitlines()


def test_reach_targets_reaches_each_target_within_its_tolerance(marble_up: MarbleUp) -> None:
    lines = run_example("reach_targets.py", marble_up)
    reached = [m for line in lines if (m := re.search(rf"target {VEC} reached, end-point at {VEC}", line))]
    assert len(reached) == 3, f"three targets reached: {lines}"
    for m in reached:
        target, x = [float(v) for v in m.groups()[:3]], [float(v) for v in m.groups()[3:]]
        assert math.dist(target, x) < 0.03, f"settled {math.dist(target, x):.3f} m from {target} (tolerance 0.03 m)"
    last = ast.literal_eval(re.search(r"target (\(.*?\))", lines[-1]).group(1))  # type: ignore[union-attr]
    with Robot(connect=marble_up.endpoint, robot=ROBOT) as robot:  # and the robot agrees, seen by another client
        x = robot.wait_for_state(5.0).x
    assert math.dist(x, last) < 0.05, f"observed end-point {x} is {math.dist(x, last):.3f} m from the last target"


def test_hold_is_acknowledged_and_prints_the_optimal_impedance(marble_up: MarbleUp) -> None:
    lines = run_example("hold_against_push.py", marble_up, "--force-tol", "10", "--position-tol", "0.02",
                        "--seconds", "1")
    assert any(re.match(r"hold task \d+ acknowledged by the supervisor", line) for line in lines), lines
    axes = [m for line in lines if (m := re.search(r"m = ([\d.]+) kg  k = ([\d.]+) N/m  b = ([\d.]+) N s/m  "
                                                     r"zeta = ([\d.]+)", line))]
    assert len(axes) == 3, f"the choice per eigen-axis: {lines}"
    for m in axes:
        mass, k, b, zeta = (float(v) for v in m.groups())
        assert k == pytest.approx(10 / 0.02, rel=1e-3), f"k = Ftol/Xtol = 500 N/m, got {k}"
        assert b == pytest.approx(math.sqrt(2 * k * mass), rel=2e-3), f"b = sqrt(2 k m), got {b} for m {mass}"
        assert zeta == pytest.approx(1 / math.sqrt(2), abs=2e-3), "the optimum's damping ratio is 0.707"


def test_custom_field_is_acknowledged_by_the_three_axes(marble_up: MarbleUp) -> None:
    acks: BoundedQueue[Sample] = BoundedQueue(10000)
    bus = open_bus(BusConfig(mode="client", connect=(marble_up.endpoint,)))
    try:
        bus.subscribe(keys.health(ROBOT, "*"), acks)
        time.sleep(0.5)  # the subscription reaches the router
        lines = run_example("custom_field.py", marble_up, "--seconds", "2")
    finally:
        bus.close()
    m = next((m for line in lines if (m := re.match(r"command (\d+) acknowledged by (.*)$", line))), None)
    assert m is not None and m.group(2) == "axis0, axis1, axis2", lines
    seq = int(m.group(1))
    healths = [msgspec.msgpack.decode(s.payload, type=T.Health) for s in acks.drain()]
    echoed = {h.service for h in healths if h.cmd_seq == seq}
    assert echoed == {"axis0", "axis1", "axis2"}, f"each axis's own health echoed command {seq}: {echoed}"
    copies = next(int(c.group(1)) for line in lines if (c := re.match(r"sent (\d+) copies in 2 s", line)))
    assert 12 <= copies <= 18, f"re-sent every ttl/2 = 0.125 s for 2 s: ~16 copies, got {copies}"
