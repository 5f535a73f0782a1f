"""Any serial arm from its description, over real zenoh with one worker process per axis: the 7-axis Panda through
the paper's Fig. 5 (targets reached, the invader avoided, speed under the energy bound), the 6-axis UR5 through
its targets. Lockstep: the plant waits for every effort, so the physics is the machine's speed's business only."""

import subprocess
import sys

import pytest

from marble.services.axis.step import FADE_MIN_STEP

pytestmark = pytest.mark.integration


def test_the_panda_runs_fig5_with_seven_axis_workers_reaching_every_target_without_collision(marble_up):
    r, out = marble_up("--model", "panda", "--clock", "lockstep", "--until-done", "--duration", "60", timeout=170)
    assert r["targets_reached"] == r["targets_total"] == 5, f"every target acquired:\n{out}"
    assert r["collisions"] == 0 and r["min_clearance_m"] is not None and r["min_clearance_m"] > 0.0, out
    assert r["link_collisions"] == 0 and r["min_link_clearance_m"] > 0.0, f"no link entered an invader:\n{out}"
    assert r["max_speed_mps"] > 0.05, "the arm actually moved"
    assert r["speed_bound_violations"] == 0, "every state's speed is below the bound of the command in force"
    assert r["deadline_misses"] == {f"axis{i}": 0 for i in range(7)}, "seven axes, each answered every state"
    fades = [f["fade_periods"] for f in r["axis_figures"].values()]
    assert len(fades) == 7 and min(fades) > 0.9 * max(fades) > 0, f"every axis fades the same commands in: {fades}"
    dropped = max(f["fade_dropped_share"] for f in r["axis_figures"].values())
    assert dropped < FADE_MIN_STEP, f"a command left a full mix with {dropped:.2%} of the effort: a step"


@pytest.mark.slow
def test_the_ur5_reaches_every_target_with_six_axis_workers(marble_up):
    r, out = marble_up("--model", "ur5", "--clock", "lockstep", "--until-done", "--duration", "90",
                       "--scenario", "free", timeout=240)
    assert r["targets_reached"] == r["targets_total"] == 5, f"every target acquired:\n{out}"
    assert r["speed_bound_violations"] == 0
    assert r["deadline_misses"] == {f"axis{i}": 0 for i in range(6)}


def test_marble_up_refuses_a_description_it_cannot_drive_and_starts_nothing(tmp_path):
    bad = tmp_path / "arm.urdf"
    bad.write_text('<robot name="x"><link name="a"/><link name="b"/>'
                   '<joint name="base_free" type="floating"><parent link="a"/><child link="b"/></joint></robot>')
    proc = subprocess.run([sys.executable, "-m", "marble", "up", "--model", str(bad), "--clock", "lockstep",
                           "--duration", "1"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and str(bad) in proc.stderr and "joint 'base_free'" in proc.stderr, proc.stderr
    assert "ready" not in proc.stdout, "nothing is started"
