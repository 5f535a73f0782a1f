"""Deadline monitoring at the axis rate (pure bookkeeping: no clock, no bus).

Per period the plant publishes a state and waits, until the deadline, for the three efforts that answer it.
An axis whose effort is not there is a *miss*. What the axis gets instead (a reuse or the brake) is decided by
:func:`marble.services.plant.cycle.close_cycle`; this counts what it decided. An effort that turns up after its
deadline is counted *late*.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from marble.messages import types as T
from marble.services.plant.cycle import Action, Actions, all_effort

BIN_US = 5.0
N_BINS = 20000  # 5 us bins up to 100 ms; later goes in the last bin
GROUP = 100  # bins per group: a quantile is found in the 200 group counts, then in one group's 100 bins


@dataclass
class DeadlineMonitor:
    n_axes: int = 3
    window: int = 1000
    cycles: int = 0
    cycles_missed: int = 0
    overruns: int = 0
    on_time: list[int] = field(default_factory=lambda: [0, 0, 0])
    missed: list[int] = field(default_factory=lambda: [0, 0, 0])
    late: list[int] = field(default_factory=lambda: [0, 0, 0])
    brake: list[int] = field(default_factory=lambda: [0, 0, 0])
    _recent: np.ndarray = field(default_factory=lambda: np.full(1000, np.nan))
    _hist: np.ndarray = field(default_factory=lambda: np.zeros(N_BINS, dtype=np.int64))
    _groups: np.ndarray = field(default_factory=lambda: np.zeros(N_BINS // GROUP, dtype=np.int64))
    _count: int = 0  # latencies in the histogram
    _top_bin: int = -1  # highest bin used
    _all_effort: Actions = ()  # what close_cycle returns when every axis answered

    def __post_init__(self) -> None:
        self._all_effort = all_effort(self.n_axes)
        self._recent = np.full(self.window, np.nan)
        for counts in (self.on_time, self.missed, self.late, self.brake):
            counts[:] = [0] * self.n_axes

    def count_cycle(self, actions: Sequence[Action], latency_us: float | None) -> None:
        """Account one period, closed with ``actions`` (per axis ``"effort"``, ``"reuse"`` or ``"brake"``)."""
        if actions is self._all_effort:  # every effort came (the common case): no per-axis test
            on_time = self.on_time
            for i in range(self.n_axes):
                on_time[i] += 1
        else:
            any_miss = False
            for i, action in enumerate(actions):
                if action == "effort":
                    self.on_time[i] += 1
                    continue
                any_miss = True
                self.missed[i] += 1
                if action == "brake":
                    self.brake[i] += 1
            self.cycles_missed += any_miss
        self._recent[self.cycles % self.window] = latency_us if latency_us is not None else np.nan
        if latency_us is not None:
            self._add(latency_us)
        self.cycles += 1

    def late_latency(self, cycle: int, latency_us: float) -> None:
        """A missed cycle whose last effort came in after all: its latency counts too (else the percentiles would
        describe only the cycles that made their deadline, and read low exactly when many do not)."""
        if 0 <= self.cycles - 1 - cycle < self.window:
            self._recent[cycle % self.window] = latency_us
        self._add(latency_us)

    def _add(self, latency_us: float) -> None:
        b = min(int(latency_us / BIN_US), N_BINS - 1)
        self._hist[b] += 1
        self._groups[b // GROUP] += 1
        self._count += 1
        if b > self._top_bin:
            self._top_bin = b

    def count_overrun(self) -> None:
        """The plant's tick woke more than half a period late: the plant itself stalled (whoever closed the cycle)."""
        self.overruns += 1

    def count_late(self, axis: int) -> None:
        self.late[axis] += 1

    @property
    def miss_rate(self) -> float:
        return self.cycles_missed / self.cycles if self.cycles else 0.0

    def window_latency(self) -> T.Latency:
        # built inside the loop every 100th period: a sort of the window and three lookups (~15 us), not
        # np.percentile (~180 us for the whole report before)
        xs = np.sort(self._recent)  # NaN (no latency yet, or an incomplete cycle) sorts last
        n = int(np.count_nonzero(~np.isnan(xs)))
        if n == 0:
            return T.Latency()

        def q(p: float) -> float:  # linear interpolation between closest ranks, as np.percentile does
            pos = p * (n - 1)
            lo = int(pos)
            hi = min(lo + 1, n - 1)
            return float(xs[lo] + (xs[hi] - xs[lo]) * (pos - lo))

        return T.Latency(p50=q(0.5), p99=q(0.99), p999=q(0.999), max=float(xs[n - 1]))

    def total_latency(self) -> T.Latency:
        total = self._count
        if total == 0:
            return T.Latency()
        group_cdf = np.cumsum(self._groups)  # 200 sums, not 20,000: this runs inside the loop

        def q(p: float) -> float:
            rank = p * total
            g = int(np.searchsorted(group_cdf, rank))
            before = int(group_cdf[g - 1]) if g > 0 else 0
            inner = int(np.searchsorted(np.cumsum(self._hist[g * GROUP:(g + 1) * GROUP]), rank - before))
            return (g * GROUP + inner + 0.5) * BIN_US

        top = (self._top_bin + 1) * BIN_US
        return T.Latency(p50=q(0.5), p99=q(0.99), p999=q(0.999), max=top)

    def report(self, stamp_s: float, t_s: float, rate_hz: float, clock: str) -> T.DeadlineReport:
        never = [max(0, m - lt) for m, lt in zip(self.missed, self.late, strict=True)]
        return T.DeadlineReport(
            stamp_s=stamp_s,
            t_s=t_s,
            rate_hz=rate_hz,
            clock=clock,  # type: ignore[arg-type]
            cycles=self.cycles,
            on_time=tuple(self.on_time),
            late=tuple(self.late),
            missing=tuple(never),
            brake=tuple(self.brake),
            overruns=self.overruns,
            latency_us=self.window_latency(),
            window_cycles=min(self.cycles, self.window),
            cycles_missed=self.cycles_missed,
            latency_total_us=self.total_latency(),
        )
