"""The rate the real-time fault tests run at: what this machine holds now, measured once per session.

The faults tests judge recovery (restarts, brakes, the safe stop and its release) in real time. On a machine in a
slow phase (a loaded 2-core VM: the loop's bare shape missed 30-90 % of 1 kHz periods on 2026-12-17, and the loop
itself 33-63 % at 500 Hz) the supervisor never leaves its safe stop and the behaviour under test is hidden. So the
loop's bare shape is measured (as marble doctor does) at 500, 250 and 125 Hz, and each test runs at the highest that
the machine holds well enough; where it holds none, the test is skipped with the figures.
"""

from __future__ import annotations

import os

import pytest
from testkit import machine_rate

CANDIDATE_RATES = (500.0, 250.0, 125.0)


@pytest.fixture
def rt_rate() -> float:
    """The rate to run a real-time fault test at, or a skip saying why there is none. ``MARBLE_FAULT_RATE=HZ``
    runs them at that rate instead (to check the tests themselves at each candidate rate)."""
    if forced := os.environ.get("MARBLE_FAULT_RATE"):
        return float(forced)
    rate, said = machine_rate(CANDIDATE_RATES)
    if rate is None:
        pytest.skip(f"this machine holds none of {', '.join(f'{r:g}' for r in CANDIDATE_RATES)} Hz now ({said})")
    print(f"real-time fault test at {rate:g} Hz ({said})")
    return rate
