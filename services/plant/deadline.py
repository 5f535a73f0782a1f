"""Deadline monitoring at the axis rate (pure bookkeeping: no clock, no bus).

Per period the plant publishes a state and waits, until the deadline, for the three efforts that answer it.
An axis whose effort is not there is a *miss*: its previous effort is reused ``reuse`` times in a row, then
the axis is braked. An effort that turns up after its deadline is counted *late*.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from marble.messages import types as T

BIN_US = 5.0
N_BINS = 20000  # 5 us bins up to 100 ms; later goes in the last bin


@dataclass
class DeadlineMonitor:
    n_axes: int = 3
    window: int = 1000
    reuse: int = 1
    cycles: int = 0
    cycles_missed: int = 0
    overruns: int = 0
    on_time: list[int] = field(default_factory=lambda: [0, 0, 0])
    missed: list[int] = field(default_factory=lambda: [0, 0, 0])
    late: list[int] = field(default_factory=lambda: [0, 0, 0])
    brake: list[int] = field(default_factory=lambda: [0, 0, 0])
    consecutive: list[int] = field(default_factory=lambda: [0, 0, 0])
    _recent: np.ndarray = field(default_factory=lambda: np.full(1000, np.nan))
    _hist: np.ndarray = field(default_factory=lambda: np.zeros(N_BINS, dtype=np.int64))

    def __post_init__(self) -> None:
        self._recent = np.full(self.window, np.nan)

    def close_cycle(self, arrived: list[bool], latency_us: float | None, overrun: bool) -> list[str]:
        """Account one period; returns per axis ``"effort"``, ``"reuse"`` or ``"brake"`` (what to apply)."""
        actions = []
        any_miss = False
        for i, ok in enumerate(arrived):
            if ok:
                self.on_time[i] += 1
                self.consecutive[i] = 0
                actions.append("effort")
                continue
            any_miss = True
            self.missed[i] += 1
            self.consecutive[i] += 1
            if self.consecutive[i] <= self.reuse:
                actions.append("reuse")
            else:
                self.brake[i] += 1
                actions.append("brake")
        self.cycles_missed += any_miss
        self.overruns += overrun
        if latency_us is not None:
            self._recent[self.cycles % self.window] = latency_us
            self._hist[min(int(latency_us / BIN_US), N_BINS - 1)] += 1
        self.cycles += 1
        return actions

    def count_late(self, axis: int) -> None:
        self.late[axis] += 1

    @property
    def miss_rate(self) -> float:
        return self.cycles_missed / self.cycles if self.cycles else 0.0

    def window_latency(self) -> T.Latency:
        recent = self._recent[~np.isnan(self._recent)]
        if recent.size == 0:
            return T.Latency()
        p50, p99, p999 = np.percentile(recent, [50, 99, 99.9])
        return T.Latency(p50=float(p50), p99=float(p99), p999=float(p999), max=float(recent.max()))

    def total_latency(self) -> T.Latency:
        total = int(self._hist.sum())
        if total == 0:
            return T.Latency()
        cdf = np.cumsum(self._hist)

        def q(p: float) -> float:
            return (int(np.searchsorted(cdf, p * total)) + 0.5) * BIN_US

        top = (int(np.nonzero(self._hist)[0][-1]) + 1) * BIN_US
        return T.Latency(p50=q(0.5), p99=q(0.99), p999=q(0.999), max=top)

    def report(self, stamp_s: float, t_s: float, rate_hz: float, clock: str) -> T.DeadlineReport:
        never = [max(0, m - lt) for m, lt in zip(self.missed, self.late, strict=True)]
        return T.DeadlineReport(
            stamp_s=stamp_s,
            t_s=t_s,
            rate_hz=rate_hz,
            clock=clock,  # type: ignore[arg-type]
            cycles=self.cycles,
            on_time=_three(self.on_time),
            late=_three(self.late),
            missing=_three(never),
            brake=_three(self.brake),
            overruns=self.overruns,
            latency_us=self.window_latency(),
            window_cycles=min(self.cycles, self.window),
            cycles_missed=self.cycles_missed,
            latency_total_us=self.total_latency(),
        )


def _three(values: list[int]) -> tuple[int, int, int]:
    return (values[0], values[1], values[2])
