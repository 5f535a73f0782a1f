"""The paper's Fig. 5 as separate processes over real zenoh: targets reached, invaders avoided by the end-point
and by every link (the invader sweeps through the boom's place too), speed bounded."""

import signal
import time

import psutil
import pytest

pytestmark = pytest.mark.integration

REPORT_KEYS = {"duration_s", "rate_hz", "cycles", "deadline_misses", "miss_rate", "cycle_latency_us",
               "min_clearance_m", "collisions", "targets_reached", "max_speed_mps", "speed_bound_mps",
               "safe_stops", "restarts", "rejected_messages"}


def test_lockstep_invader_scenario_reaches_every_target_without_collision_below_the_energy_bound(marble_up):
    r, out = marble_up("--clock", "lockstep", "--until-done", "--duration", "60", timeout=115)
    assert r["targets_reached"] == r["targets_total"] == 5, f"every target acquired:\n{out}"
    assert r["collisions"] == 0, f"the end-point never entered an invader:\n{out}"
    assert r["min_clearance_m"] is not None and r["min_clearance_m"] > 0.0, out
    assert r["link_collisions"] == 0 and r["min_link_clearance_m"] > 0.0, f"neither the column nor the boom:\n{out}"
    assert r["max_speed_mps"] > 0.05, "the arm actually moved"
    assert r["max_speed_mps"] < r["speed_bound_mps"], "kinetic + potential energy never grows: speed stays bounded"
    assert r["speed_bound_violations"] == 0, "every state's speed is below the bound of the command in force"
    assert r["deadline_misses"] == {"axis0": 0, "axis1": 0, "axis2": 0}, "lockstep waits for every effort"
    figures = r["axis_figures"]
    assert set(figures) == {"axis0", "axis1", "axis2"}, "every axis worker's last health figures are reported"
    assert all(f["answered"] > 0.9 * r["cycles"] for f in figures.values()), "... as of the run's end"
    assert all(f["fade_held_by_energy"] <= f["fade_periods"] < f["answered"] for f in figures.values())


def test_realtime_run_at_1khz_produces_a_complete_report(marble_up):
    r, out = marble_up("--duration", "10", "--rate", "1000")
    assert set(r) >= REPORT_KEYS, f"missing {REPORT_KEYS - set(r)}"
    assert r["cycles"] == 10000, "exactly one plant step per period for 10 simulated seconds"
    assert set(r["cycle_latency_us"]) == {"p50", "p99", "p999", "max"}
    assert 0 < r["cycle_latency_us"]["p50"] <= r["cycle_latency_us"]["p99"] <= r["cycle_latency_us"]["max"]
    assert 0.0 <= r["miss_rate"] <= 1.0 and r["clock"] == "realtime"
    assert "targets reached" in out and "cycle latency" in out, "a readable summary is printed"


def signal_axis_mid_run(axis: int, sig: int):
    def hook(proc):
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            kids = psutil.Process(proc.pid).children(recursive=True)
            cmds = [(k, k.cmdline()) for k in kids]
            target = [k for k, c in cmds if "marble.services.axis" in c and c[c.index("--axis") + 1] == str(axis)]
            if target and any("marble.services.plant" in c for _, c in cmds):
                time.sleep(4.0)  # mid-run
                target[0].send_signal(sig)
                return
            time.sleep(0.2)
        raise AssertionError(f"axis{axis} never started")

    return hook


def test_killed_axis_worker_is_restarted_while_the_plant_brakes_that_axis(marble_up):
    r, out = marble_up("--duration", "14", popen_hook=signal_axis_mid_run(1, signal.SIGKILL))
    assert r["restarts_by_service"].get("axis1", 0) >= 1, f"the supervisor restarted axis1:\n{out}"
    assert r["braked_periods"]["axis1"] > 0, "the plant fell back to braking the silent axis"
    assert r["deadline_misses"]["axis1"] > r["deadline_misses"]["axis0"], "the misses are on the killed axis"
    assert r["cycles"] == 14000, "the loop kept running through the fault"
    assert r["recovery_s"] and r["recovery_s"][0] < 10.0, "restart measured and reported"


def test_hung_axis_worker_is_detected_by_its_lease_killed_and_restarted(marble_up):
    r, out = marble_up("--duration", "14", popen_hook=signal_axis_mid_run(2, signal.SIGSTOP))
    assert "hung; killing it" in out, f"the supervisor noticed the vanished liveliness token:\n{out}"
    assert r["restarts_by_service"].get("axis2", 0) >= 1, out
    assert r["braked_periods"]["axis2"] > 0, "the plant braked the hung axis meanwhile"
    assert r["cycles"] == 14000
