"""Which rate a machine holds, from the floors measured at each candidate rate (pure: numbers in, numbers out)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

# A rate is held when the loop's bare shape and the cyclic floor miss at most this share of their periods ...
MAX_SHAPE_MISS = 0.005
# ... and its round trip's p99 leaves this share of the period for the work the loop does in it (marble's own
# work per cycle: the plant's step, four decodes and encodes, the axis laws)
MAX_SHAPE_P99_SHARE = 0.6


@dataclass(frozen=True, slots=True)
class Floor:
    """The floors measured at one rate."""

    rate_hz: float
    cyclic_miss: float  # share of ticks a do-nothing real-time thread woke more than a period late
    shape_miss: float  # share of paced round trips (1 ping, 3 pongs) longer than a period, or lost
    shape_p50_us: float
    shape_p99_us: float

    @property
    def period_us(self) -> float:
        return 1e6 / self.rate_hz

    @property
    def least_miss(self) -> float:
        """The least miss rate a loop at this rate can expect here: the worse of the two floors."""
        return max(self.cyclic_miss, self.shape_miss)

    @property
    def holds(self) -> bool:
        return self.least_miss <= MAX_SHAPE_MISS and self.shape_p99_us <= MAX_SHAPE_P99_SHARE * self.period_us


def best_rate(floors: Sequence[Floor], max_miss: float | None = None) -> Floor | None:
    """The highest rate the machine holds (``Floor.holds``), or, with ``max_miss``, the highest whose least miss rate
    is at most that (a looser judgement, e.g. for tests that tolerate a few missed deadlines); None when none."""
    held = [f for f in floors if (f.holds if max_miss is None else f.least_miss <= max_miss)]
    return max(held, key=lambda f: f.rate_hz) if held else None
