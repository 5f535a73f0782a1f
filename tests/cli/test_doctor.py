"""``marble doctor``: the floors it measures and the rate it picks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from marble.tools.doctor.verdict import Floor, best_rate

ROOT = Path(__file__).resolve().parents[2]


def floor(rate: float, cyclic: float = 0.0, shape: float = 0.0, p99_share: float = 0.3) -> Floor:
    return Floor(rate_hz=rate, cyclic_miss=cyclic, shape_miss=shape, shape_p50_us=0.2e6 / rate,
                 shape_p99_us=p99_share * 1e6 / rate)


def test_the_highest_rate_whose_bare_loop_shape_holds_is_chosen():
    floors = [floor(250), floor(500), floor(1000, shape=0.02), floor(2000, p99_share=0.9)]
    best = best_rate(floors)
    assert best is not None and best.rate_hz == 500, "1 kHz misses 2 % bare; 2 kHz leaves no time for the work"


def test_a_looser_miss_limit_picks_the_highest_rate_within_it():
    floors = [floor(250), floor(500, shape=0.015), floor(1000, cyclic=0.03)]
    best = best_rate(floors, max_miss=0.02)
    assert best is not None and best.rate_hz == 500, "1.5 % is within 2 %; 1 kHz's cyclic floor of 3 % is not"
    assert best_rate(floors) is not None and best_rate(floors).rate_hz == 250, "the strict judgement: 250 Hz"  # type: ignore[union-attr]


def test_no_rate_holds_on_a_machine_that_misses_everywhere():
    assert best_rate([floor(500, shape=0.03), floor(1000, shape=0.2)]) is None


def test_the_least_miss_rate_to_expect_is_the_worse_of_the_two_floors():
    assert floor(1000, cyclic=0.002, shape=0.001).least_miss == 0.002
    assert floor(1000, cyclic=0.001, shape=0.003).least_miss == 0.003


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_doctor_measures_both_floors_at_each_rate_and_reports_json():
    proc = subprocess.run([sys.executable, "-m", "marble", "doctor", "--rates", "200,400", "--seconds", "0.5",
                           "--json"], cwd=ROOT, capture_output=True, text=True, timeout=110)
    assert proc.returncode in (0, 1), proc.stderr
    report = json.loads(proc.stdout)
    assert [f["rate_hz"] for f in report["floors"]] == [200.0, 400.0]
    for f in report["floors"]:
        assert 0.0 <= f["cyclic_miss"] <= 1.0 and 0.0 <= f["shape_miss"] <= 1.0, f
        assert 0.0 < f["shape_p50_us"] <= f["shape_p99_us"], "round trips were measured"
    assert (proc.returncode == 0) == (report["best_rate_hz"] is not None)
