"""``marble soak`` end to end: the whole system as processes, a verdict against thresholds, a report and a plot."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from testkit import machine_rate

from marble.tools.soak.verdict import Thresholds

ROOT = Path(__file__).resolve().parents[2]
MARBLE = [sys.executable, "-m", "marble", "soak"]
# Thresholds that any run that completes meets (the short runs check the machinery, not this machine's figures)
GENEROUS = ["--max-miss-rate", "1", "--max-overrun-rate", "1", "--max-collisions", "1000000",
            "--max-rss-increase-mb", "1e9", "--min-targets", "0", "--max-rejected", "1000000", "--min-ack-ratio", "0"]
SERVICES = {"router", "plant", "axis0", "axis1", "axis2", "perception", "supervisor"}
REPORT_KEYS = {"verdict", "failed", "checks", "config", "miss_rate", "miss_rate_outside_faults", "deadline_misses",
               "cycle_latency_us", "services", "min_clearance_m", "collisions", "targets_reached", "safe_stops",
               "restarts", "restarts_by_service", "recovery_s", "rejected_messages", "commands_sent",
               "commands_acknowledged", "ack_ratio", "faults", "timeline", "marble_up", "plot", "host", "plant_stalls"}


def soak(tmp: Path, *args: str, timeout: float) -> tuple[int, dict, str]:
    report = tmp / "soak.json"
    proc = subprocess.run([*MARBLE, "--report", str(report), *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)
    out = proc.stdout + proc.stderr
    assert report.exists(), f"no report written (exit {proc.returncode}):\n{out[-3000:]}"
    return proc.returncode, json.loads(report.read_text()), out


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("soak")
    return (tmp, *soak(tmp, "--duration", "20", *GENEROUS, timeout=170))


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_short_soak_within_generous_thresholds_passes_with_a_full_report_and_a_plot(short_run):
    tmp, code, r, out = short_run
    assert code == 0 and r["verdict"] == "pass" and r["failed"] == [], f"generous thresholds hold:\n{out[-3000:]}"
    assert "soak PASSED" in out
    assert set(r) >= REPORT_KEYS, f"missing {REPORT_KEYS - set(r)}"
    assert r["cycles"] == 20000 and r["plant_processes"] == 1, "one plant step per period for 20 simulated seconds"
    assert r["cycles"] == r["marble_up"]["cycles"], "the bus's count agrees with marble up's own report"
    assert set(r["deadline_misses"]) == {"axis0", "axis1", "axis2"}
    assert 0 < r["cycle_latency_us"]["p50"] <= r["cycle_latency_us"]["p99"] <= r["cycle_latency_us"]["max"]
    assert set(r["services"]) >= SERVICES, f"every process sampled: {sorted(r['services'])}"
    for name in SERVICES:
        s = r["services"][name]
        assert s["rss_start_mb"] > 5 and s["rss_end_mb"] > 5, f"{name}: a Python process has a real RSS"
        assert s["cpu_start_pct"] is not None and s["cpu_end_pct"] is not None, f"{name}: CPU at start and end"
    assert r["services"]["plant"]["cpu_mean_pct"] > r["services"]["router"]["cpu_mean_pct"], \
        "the 1 kHz plant works harder than the router, which only introduces peers"
    assert 0 < r["commands_acknowledged"] <= r["commands_sent"], "commands were echoed in the plant's states"
    assert r["commands_sent"] == r["marble_up"]["commands_sent"]
    assert r["min_clearance_m"] is not None, "clearance to the soak scenario's invaders was measured"
    assert 15 <= len(r["timeline"]["t_s"]) <= 30, "one timeline bin per second of run"
    host = r["host"]
    assert host["steal_pct"] is not None and host["steal_pct"] >= 0.0 and host["seconds"] >= 15, \
        "the host's steal time was sampled about once a second"
    assert sum(v is not None for v in r["timeline"]["steal_pct"]) >= 15
    assert host["probe_round_trips"] > 1000 and 0 < host["probe_rtt_p50_us"] <= host["probe_rtt_p99_us"], \
        "the wake-up probe ran at ~100 Hz through the run"
    assert sum(v is not None for v in r["timeline"]["probe_rtt_p99_us"]) >= 15
    png = Path(r["plot"])
    assert png.parent == tmp and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_judging_the_run_against_an_impossible_threshold_exits_1_and_names_it(short_run):
    tmp, _, _, _ = short_run
    proc = subprocess.run([*MARBLE, "--judge", str(tmp / "soak.json"), *GENEROUS, "--max-latency-p99-us", "1"],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    verdict = next(line for line in proc.stdout.splitlines() if line.startswith("soak "))
    assert proc.returncode == 1, proc.stdout
    assert verdict.startswith("soak FAILED: cycle latency p99") and "--max-latency-p99-us" in verdict, verdict


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_verdict_under_default_thresholds_follows_the_reported_figures(short_run):
    tmp, _, r, _ = short_run
    proc = subprocess.run([*MARBLE, "--judge", str(tmp / "soak.json")], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)
    th = Thresholds()  # the defaults (RSS growth is not judged over a 20 s fit)
    increase = max(s["rss_end_mb"] - s["rss_start_mb"] for s in r["services"].values())
    overruns = r["plant_stalls"]["plant_overruns"] / r["cycles"]
    expect_fail = (r["miss_rate"] > th.max_miss_rate or overruns > th.max_overrun_rate
                   or r["collisions"] > th.max_collisions or r["targets_reached"] < th.min_targets
                   or r["rejected_messages"] > th.max_rejected or r["ack_ratio"] < th.min_ack_ratio
                   or increase > th.max_rss_increase_mb)
    assert proc.returncode == (1 if expect_fail else 0), proc.stdout


@pytest.mark.integration
@pytest.mark.timeout(200)
def test_fault_run_counts_every_kill_and_restart_and_a_failed_threshold_exits_1(tmp_path):
    code, r, out = soak(tmp_path, "--duration", "30", "--faults", "--fault-count", "4", "--seed", "3", *GENEROUS,
                        "--max-latency-p99-us", "1", timeout=190)
    assert code == 1 and r["verdict"] == "fail" and r["failed"] == ["cycle latency p99"], out[-3000:]
    killed = [f["service"] for f in r["faults"]]
    assert len(killed) == 4 and {"perception", "plant", "router"} <= set(killed), f"one of each kind: {killed}"
    assert any(k.startswith("axis") for k in killed)
    assert all(f["recovered_s"] is not None and f["recovered_s"] < 30 for f in r["faults"]), r["faults"]
    for name in set(killed):
        assert r["restarts_by_service"].get(name, 0) >= killed.count(name), f"the supervisor restarted {name}"
    assert r["restarts"] >= 4 and len(r["recovery_s"]) >= 4
    assert r["plant_processes"] == 2, "the killed plant came back as a second process"
    assert r["duration_s"] >= 30 and r["cycles"] >= 30000, "the loop ran its whole duration across the restart"
    checks = {c["name"]: c for c in r["checks"]}
    assert checks["every injected fault recovered"]["passed"]
    assert "miss rate outside fault windows" in checks, "with faults, the miss rate is judged outside them"


# The CI soak judges what must hold on any machine (nothing lost, nothing leaked, the arm safe) at the default
# thresholds. The miss rate is a figure of this machine's scheduling, measured by the benchmark and printed here; CI
# gates it only at the level that means the loop is broken (without SCHED_FIFO it misses ~90 % here), not at the 0.1 %
# target, which a shared 2-vCPU runner does not reach reliably: 1-3 % measured under CI load, and 4.96 % and once
# over 5 % here while the host had slowed its cross-CPU wake-ups (the soak's wake-up probe shows such phases).
CI_MISS_GATE = "0.20"


@pytest.mark.soak
@pytest.mark.timeout(480)
def test_two_minute_soak_at_1khz_loses_nothing_leaks_nothing_and_keeps_the_arm_safe(tmp_path):
    """At 1 kHz when the machine holds it now; on a machine in a slow phase at the highest of 500 and 250 Hz that it
    holds (marble doctor's measurement, in the same test), and skipped, with the figures, if it holds none."""
    rate, said = machine_rate((1000.0, 500.0, 250.0))
    if rate is None:
        pytest.skip(f"this machine holds none of 1000, 500, 250 Hz now ({said})")
    print(f"soak at {rate:g} Hz ({said})")
    duration = os.environ.get("MARBLE_SOAK_DURATION", "120")
    code, r, out = soak(tmp_path, "--duration", duration, "--rate", str(rate), "--max-miss-rate", CI_MISS_GATE,
                        "--max-overrun-rate", CI_MISS_GATE, timeout=470)
    assert r["cycles"] == round(float(duration) * rate), "every period of the run was stepped"
    judged = {c["name"] for c in r["checks"] if c["judged"]}
    assert {"RSS increase (worst process)", "miss rate", "plant overruns", "collisions", "commands acknowledged / sent",
            "rejected messages"} <= judged
    print(f"\nsoak figures: miss rate {100 * r['miss_rate']:.3f} % (target 0.1 %), plant overruns "
          f"{100 * r['plant_stalls']['plant_overruns'] / r['cycles']:.3f} %, cycle latency p50/p99 "
          f"{r['cycle_latency_us']['p50']:.0f}/{r['cycle_latency_us']['p99']:.0f} us, "
          f"{r['collisions']} collisions, {r['targets_reached']} targets")
    assert code == 0 and r["verdict"] == "pass", f"soak failed {r['failed']}:\n{out[-4000:]}"
