"""What a soak gathers while the system runs: deadline reports, observed states, health, process samples, steal time."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from marble.core.clearance import CollisionCount  # the supervisor's own count of clearance and collisions
from marble.messages import types as T

AXES = ("axis0", "axis1", "axis2")
MB = 1024.0 * 1024.0


def service_name(cmdline: Sequence[str]) -> str | None:
    """``python -m marble.services.axis --axis 1 ...`` -> ``axis1``; ``... -m marble up`` -> ``supervisor``."""
    cmd = list(cmdline)
    for i, part in enumerate(cmd[:-1]):
        if part == "-m":
            module = cmd[i + 1]
            if module == "marble":
                return "supervisor"
            name = module.removeprefix("marble.").removeprefix("services.")  # also a tree from before 0.1's move
            if name == "axis" and "--axis" in cmd[i:-1]:
                name += cmd[cmd.index("--axis", i) + 1]
            return name
    return None


# --- the deadline stream -----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class DeadlineRow:
    wall_s: float
    incarnation: int
    t_s: float
    cycles: int
    cycles_missed: int
    missed: tuple[int, int, int]  # cycles - on_time, per axis
    p50_us: float  # latency over the plant's window (the last 1000 cycles)
    p99_us: float
    overruns: int = 0  # the plant's ticks that woke more than half a period late (the plant itself stalled)


class DeadlineSeries:
    """Every DeadlineReport received, and the totals summed over plant incarnations."""

    def __init__(self) -> None:
        self.rows: list[DeadlineRow] = []
        self.last: list[T.DeadlineReport] = []  # the latest report of each incarnation

    def add(self, wall_s: float, r: T.DeadlineReport) -> None:
        prev = self.last[-1] if self.last else None
        if prev is None or r.cycles < prev.cycles or r.t_s < prev.t_s - 1e-9:
            self.last.append(r)  # a new plant process
        else:
            self.last[-1] = r
        missed = tuple(r.cycles - ok for ok in r.on_time)
        self.rows.append(DeadlineRow(wall_s, len(self.last) - 1, r.t_s, r.cycles, r.cycles_missed,
                                     missed, r.latency_us.p50, r.latency_us.p99,  # type: ignore[arg-type]
                                     r.overruns))

    @property
    def sim_s(self) -> float:
        return sum(r.t_s for r in self.last)

    @property
    def cycles(self) -> int:
        return sum(r.cycles for r in self.last)

    @property
    def cycles_missed(self) -> int:
        return sum(r.cycles_missed for r in self.last)

    def per_axis(self, what: str) -> dict[str, int]:
        """Summed over incarnations: "missed" (cycles - on_time), or a per-axis field ("late", "brake")."""
        def value(r: T.DeadlineReport, i: int) -> int:
            return r.cycles - r.on_time[i] if what == "missed" else int(getattr(r, what)[i])

        return {a: sum(value(r, i) for r in self.last) for i, a in enumerate(AXES)}

    def latency_total(self) -> dict[str, float]:
        """Exact (5 us bins) for one plant incarnation; over several, p50 is cycle-weighted and the tail the worst."""
        if not self.last:
            return {"p50": 0.0, "p99": 0.0, "p999": 0.0, "max": 0.0}
        lats = [r.latency_total_us for r in self.last]
        weights = [max(1, r.cycles) for r in self.last]
        return {
            "p50": float(np.average([x.p50 for x in lats], weights=weights)),
            "p99": max(x.p99 for x in lats),
            "p999": max(x.p999 for x in lats),
            "max": max(x.max for x in lats),
        }

    def deltas(self) -> list[tuple[float, float, int, int]]:
        """(from wall_s, to wall_s, cycles, cycles missed) between consecutive reports of one incarnation."""
        out = []
        prev: DeadlineRow | None = None
        for row in self.rows:
            if prev is not None and prev.incarnation == row.incarnation:
                out.append((prev.wall_s, row.wall_s, row.cycles - prev.cycles, row.cycles_missed - prev.cycles_missed))
            else:  # the first report of a plant process covers its start
                out.append((row.wall_s - row.t_s, row.wall_s, row.cycles, row.cycles_missed))
            prev = row
        return out

    def overruns_per_bin(self, t0: float, bin_s: float = 1.0) -> dict[int, int]:
        """The plant's overrun ticks per bin of wall time since ``t0``, by the report that counted them."""
        out: dict[int, int] = {}
        prev: DeadlineRow | None = None
        for row in self.rows:
            n = row.overruns - (prev.overruns if prev is not None and prev.incarnation == row.incarnation else 0)
            if n:
                k = int((row.wall_s - t0) // bin_s)
                out[k] = out.get(k, 0) + n
            prev = row
        return out

    @property
    def overruns(self) -> int:
        return sum(r.overruns for r in self.last)

    def miss_rate_outside(self, windows: Sequence[tuple[float, float]]) -> tuple[float, int]:
        """Miss rate over the report intervals that do not overlap a fault window; and the cycles counted."""
        cycles = missed = 0
        for a, b, n, m in self.deltas():
            if not any(a < w1 and b > w0 for w0, w1 in windows):
                cycles, missed = cycles + n, missed + m
        return (missed / cycles if cycles else 0.0), cycles


# --- observed states and invaders: acknowledgements and clearance -----------------------------------------------


class Observer:
    """Fed with ``marble/<robot>/observe`` and ``.../invaders``."""

    def __init__(self, bucket_s: float = 0.1) -> None:
        self.bucket_s = bucket_s
        self.invaders: T.Invaders | None = None
        self.max_cmd_seq = -1
        self.acknowledged = 0  # distinct command seqs echoed in PlantState.cmd_seq (seqs only increase)
        self.gaps: list[tuple[float, int]] = []  # (wall_s, seqs skipped) where the echoed seq jumped by > 1
        self.states = 0
        self.count = CollisionCount()
        self.clearance: dict[int, float] = {}  # wall-time bucket -> smallest clearance in it

    def on_invaders(self, inv: T.Invaders) -> None:
        self.invaders = inv

    @property
    def min_clearance(self) -> float:
        return self.count.min_clearance

    @property
    def collisions(self) -> int:
        """Collisions the arm moved into (control failures: judged); ``collisions_by_invader``: the others."""
        return self.count.by_arm

    @property
    def collisions_by_invader(self) -> int:
        return self.count.by_invader

    def on_state(self, wall_s: float, st: T.PlantState) -> None:
        self.states += 1
        if st.cmd_seq > self.max_cmd_seq:
            if self.max_cmd_seq >= 0 and st.cmd_seq > self.max_cmd_seq + 1:
                self.gaps.append((wall_s, st.cmd_seq - self.max_cmd_seq - 1))
            self.max_cmd_seq = st.cmd_seq
            self.acknowledged += 1
        c = self.count.observe(st, self.invaders)
        if c is None:
            return
        b = int(wall_s / self.bucket_s)
        self.clearance[b] = min(self.clearance.get(b, math.inf), c)


class HealthBook:
    """The latest Health of every service, with rejection counts summed over restarts of a service."""

    def __init__(self) -> None:
        self.latest: dict[str, T.Health] = {}
        self._rejected_before: dict[str, int] = {}

    def add(self, h: T.Health) -> None:
        prev = self.latest.get(h.service)
        if prev is not None and h.rejected < prev.rejected:  # a restarted process counts from zero
            self._rejected_before[h.service] = self._rejected_before.get(h.service, 0) + prev.rejected
        self.latest[h.service] = h

    def rejected(self) -> dict[str, int]:
        return {s: h.rejected + self._rejected_before.get(s, 0) for s, h in sorted(self.latest.items())}

    def figure(self, service: str, name: str) -> float | None:
        h = self.latest.get(service)
        return None if h is None else h.figures.get(name)


# --- processes: CPU and memory -----------------------------------------------------------------------------------


def linear_growth(t_s: Sequence[float], y: Sequence[float]) -> tuple[float, float]:
    """Least-squares slope of y against t (per second) and its standard error."""
    t, v = np.asarray(t_s, float), np.asarray(y, float)
    if t.size < 3 or np.ptp(t) <= 0:
        return 0.0, math.inf
    slope, icpt = np.polyfit(t, v, 1)
    resid = v - (slope * t + icpt)
    se = math.sqrt(float(resid @ resid) / (t.size - 2) / float(((t - t.mean()) ** 2).sum()))
    return float(slope), se


class ResourceLog:
    """Samples of (wall_s, pid, rss bytes, cpu seconds) per service."""

    def __init__(self) -> None:
        self.samples: dict[str, list[tuple[float, int, int, float]]] = {}

    def add(self, wall_s: float, name: str, pid: int, rss_bytes: int, cpu_s: float) -> None:
        self.samples.setdefault(name, []).append((wall_s, pid, rss_bytes, cpu_s))

    def total_rss_mb(self) -> float:
        last: dict[str, float] = {n: s[-1][2] / MB for n, s in self.samples.items() if s}
        return sum(last.values())

    @staticmethod
    def _cpu(a: tuple[float, int, int, float], b: tuple[float, int, int, float]) -> tuple[float, float] | None:
        """(CPU seconds, wall seconds) between two samples of one process."""
        if a[1] != b[1] or b[0] <= a[0]:
            return None
        return b[3] - a[3], b[0] - a[0]

    def summary(self, warmup_s: float, t0_wall_s: float | None = None) -> dict[str, dict[str, Any]]:
        """Per service; "start" is the first sample once the loop runs (``t0_wall_s``), "end" the last."""
        out: dict[str, dict[str, Any]] = {}
        for name, s in sorted(self.samples.items()):
            first = next((x for x in s if t0_wall_s is None or x[0] >= t0_wall_s), s[0])
            pids = list(dict.fromkeys(p for _, p, _, _ in s))
            cpus = [c for a, b in itertools.pairwise(s)
                    if a[0] >= first[0] and (c := self._cpu(a, b)) is not None]  # while the loop runs
            busy, wall = sum(c for c, _ in cpus), sum(w for _, w in cpus)
            # growth: the longest-lived process of this service, after its warm-up
            runs = {p: [x for x in s if x[1] == p] for p in pids}
            run = max(runs.values(), key=lambda r: r[-1][0] - r[0][0])
            fit = [x for x in run if x[0] >= run[0][0] + warmup_s]
            slope, se = linear_growth([x[0] for x in fit], [x[2] / MB for x in fit])
            out[name] = {
                "rss_start_mb": round(first[2] / MB, 2),
                "rss_end_mb": round(s[-1][2] / MB, 2),
                "rss_growth_mb_per_h": round(slope * 3600, 3) if len(fit) >= 3 else None,
                "rss_growth_stderr_mb_per_h": round(se * 3600, 3) if len(fit) >= 3 else None,
                "rss_fit_window_s": round(fit[-1][0] - fit[0][0], 1) if len(fit) >= 2 else 0.0,
                "cpu_start_pct": round(100 * cpus[0][0] / cpus[0][1], 1) if cpus else None,
                "cpu_end_pct": round(100 * cpus[-1][0] / cpus[-1][1], 1) if cpus else None,
                "cpu_mean_pct": round(100 * busy / wall, 1) if cpus else None,  # % of one core
                "processes": len(pids),
            }
        return out


# --- the whole run: everything above, and the time line



class HopProbe:
    """Round trips of the machine's own wake-up probe: a one-byte pipe ping-pong with a second process, a few times
    per second of wall time (``marble.tools.soak.run`` runs it). Every hop of the loop is such a wake-up of another
    process; when the host makes them slow, the loop misses, with or without any steal time to show for it.

    Kept per second (median, p99, max) and in one histogram of 10 us bins for the run, not sample by sample."""

    BIN_US = 10.0
    N_BINS = 5000  # up to 50 ms; later goes in the last bin

    def __init__(self) -> None:
        self.per_s: dict[int, tuple[float, float, float]] = {}  # second of wall time: (median, p99, max), us
        self._second: int | None = None
        self._current: list[float] = []
        self._hist = [0] * self.N_BINS
        self.count = 0

    def add(self, wall_s: float, rtt_us: float) -> None:
        second = int(wall_s // 1.0)
        if second != self._second:
            self._close()
            self._second = second
        self._current.append(rtt_us)
        self._hist[min(int(rtt_us / self.BIN_US), self.N_BINS - 1)] += 1
        self.count += 1

    def _close(self) -> None:
        if self._second is not None and self._current:
            xs = sorted(self._current)
            self.per_s[self._second] = (nearest_rank(xs, 0.5), nearest_rank(xs, 0.99), xs[-1])
        self._current = []

    def finish(self) -> None:
        """Close the second in progress (at the end of the run)."""
        self._close()
        self._second = None

    def quantile(self, p: float) -> float | None:
        if self.count == 0:
            return None
        rank, seen = p * self.count, 0
        for i, n in enumerate(self._hist):
            seen += n
            if seen >= rank and n:
                return (i + 0.5) * self.BIN_US
        return (self.N_BINS - 0.5) * self.BIN_US


def nearest_rank(sorted_xs: Sequence[float], p: float) -> float:
    """The ``p`` quantile (0..1) of already sorted values, by nearest rank; NaN when there are none."""
    if not sorted_xs:
        return float("nan")
    return sorted_xs[min(len(sorted_xs) - 1, round(p * (len(sorted_xs) - 1)))]


@dataclass
class SoakData:
    deadline: DeadlineSeries = field(default_factory=DeadlineSeries)
    observer: Observer = field(default_factory=Observer)
    health: HealthBook = field(default_factory=HealthBook)
    resources: ResourceLog = field(default_factory=ResourceLog)
    faults: list[dict[str, Any]] = field(default_factory=list)  # t_s, kind, service, pid, recovered_s
    t0_wall_s: float | None = None  # the first deadline report: the run's time zero
    # the hypervisor's steal time: (wall_s, clock ticks all CPUs were stolen since boot), about once a second
    steal: list[tuple[float, int]] = field(default_factory=list)
    ticks_per_s: float = 100.0
    cpus: int = 1
    hops: HopProbe = field(default_factory=HopProbe)  # the machine's wake-up probe, keyed by wall_s

    def steal_per_bin(self, bin_s: float = 1.0) -> dict[int, float]:
        """Percent of the machine's CPU time the host took, per bin of wall time since t0 (each interval between
        two samples goes to the bin its middle falls in)."""
        t0 = self.t0_wall_s or 0.0
        out: dict[int, list[float]] = {}  # bin: [ticks, seconds]
        for (ta, na), (tb, nb) in itertools.pairwise(self.steal):
            x = out.setdefault(int(((ta + tb) / 2 - t0) // bin_s), [0.0, 0.0])
            x[0] += nb - na
            x[1] += tb - ta
        return {k: self._steal_pct(n, dt) for k, (n, dt) in out.items()}

    def _steal_pct(self, ticks: float, seconds: float) -> float:
        """``ticks`` stolen from all CPUs over ``seconds``, in percent of the machine's CPU time."""
        return 100.0 * ticks / self.ticks_per_s / max(seconds, 1e-9) / self.cpus

    def steal_summary(self) -> dict[str, Any]:
        """The host's share of the CPUs over the run, and how many of the missed cycles fell in the seconds when
        it took some: misses that the loop could not have helped are told apart from its own."""
        if len(self.steal) < 2:
            return {"steal_pct": None, "seconds_with_steal": 0, "seconds": 0, "cycles_missed_in_them": 0,
                    "share_of_missed": None}
        (ta, na), (tb, nb) = self.steal[0], self.steal[-1]
        per_bin = self.steal_per_bin()
        stolen = {k for k, v in per_bin.items() if v > 0.0}
        missed, in_stolen = self._missed_in(stolen)
        return {"steal_pct": self._steal_pct(nb - na, tb - ta),
                "seconds_with_steal": len(stolen), "seconds": len(per_bin), "cycles_missed_in_them": in_stolen,
                "share_of_missed": in_stolen / missed if missed else None}

    def _missed_in(self, seconds: set[int]) -> tuple[int, int]:
        """All missed cycles, and those whose report came in one of ``seconds`` (since t0)."""
        t0 = self.t0_wall_s or 0.0
        missed = inside = 0
        for _a, b, _n, m in self.deadline.deltas():
            missed += m
            if int((b - t0) // 1.0) in seconds:
                inside += m
        return missed, inside

    def stall_summary(self) -> dict[str, Any]:
        """The plant's own stalls (or the machine's): the ticks that woke more than half a period late, the
        seconds they fell in, and the missed cycles in those seconds. The plant catches up after a stall and
        gives each state of the catch-up most of a period, so such a stall shows here more than as misses."""
        stalled = {k for k, v in self.deadline.overruns_per_bin(self.t0_wall_s or 0.0).items() if v > 0}
        missed, inside = self._missed_in(stalled)
        return {"plant_overruns": self.deadline.overruns, "seconds_with_overruns": len(stalled),
                "cycles_missed_in_them": inside, "share_of_missed": inside / missed if missed else None}

    def host_summary(self) -> dict[str, Any]:
        """The machine under the loop: the host's steal time and the wake-up probe (the report's ``host``)."""
        return {**self.steal_summary(), **self.probe_summary()}

    def add_probe(self, wall_s: float, rtt_us: float) -> None:
        """One round trip of the wake-up probe; those before the loop's first deadline report (start-up, when the
        services import and connect) are not the machine under the loop and are left out."""
        if self.t0_wall_s is not None and wall_s >= self.t0_wall_s:
            self.hops.add(wall_s, rtt_us)

    def probe_summary(self) -> dict[str, Any]:
        """The wake-up probe over the run: round-trip p50/p99, and the p99 of each minute (first, best, worst)."""
        hp = self.hops
        hp.finish()
        t0 = self.t0_wall_s or 0.0
        minutes: dict[int, list[float]] = {}
        for second, (_, p99, _) in hp.per_s.items():
            minutes.setdefault(int((second - t0) // 60.0), []).append(p99)
        by_minute = [sorted(v)[len(v) // 2] for _, v in sorted(minutes.items())]  # median per-second p99
        return {"probe_rtt_p50_us": hp.quantile(0.5), "probe_rtt_p99_us": hp.quantile(0.99),
                "probe_round_trips": hp.count,
                "probe_p99_by_minute_us": {"first": by_minute[0], "best": min(by_minute), "worst": max(by_minute)}
                if by_minute else None}

    def timeline(self, bin_s: float = 1.0) -> dict[str, list[float | None]]:
        """Per bin of wall time since t0: cycles missed, worst window p50/p99 latency, smallest clearance, the
        plant's overrun ticks, the host's steal time and the wake-up probe's p99 (None where they were not
        sampled)."""
        t0 = self.t0_wall_s or 0.0
        bins: dict[int, list[float]] = {}
        for _a, b, _n, m in self.deadline.deltas():
            bins.setdefault(int((b - t0) // bin_s), [0.0, 0.0, 0.0, math.inf])[0] += m
        for row in self.deadline.rows:
            x = bins.setdefault(int((row.wall_s - t0) // bin_s), [0.0, 0.0, 0.0, math.inf])
            x[1], x[2] = max(x[1], row.p50_us), max(x[2], row.p99_us)
        ob = self.observer
        for bucket, c in ob.clearance.items():
            k = int((bucket * ob.bucket_s - t0) // bin_s)
            x = bins.setdefault(k, [0.0, 0.0, 0.0, math.inf])
            x[3] = min(x[3], c)
        steal = self.steal_per_bin(bin_s)
        overruns = self.deadline.overruns_per_bin(t0, bin_s)
        self.hops.finish()
        keys = sorted(k for k in bins if k >= 0)
        return {
            "t_s": [k * bin_s for k in keys],
            "cycles_missed": [bins[k][0] for k in keys],
            "latency_p50_us": [bins[k][1] for k in keys],
            "latency_p99_us": [bins[k][2] for k in keys],
            "clearance_m": [bins[k][3] if math.isfinite(bins[k][3]) else None for k in keys],
            "plant_overruns": [float(overruns.get(k, 0)) for k in keys],
            "steal_pct": [steal.get(k) for k in keys],
            "probe_rtt_p99_us": [self._probe_p99(k, bin_s, t0) for k in keys],
        }

    def _probe_p99(self, k: int, bin_s: float, t0: float) -> float | None:
        """The worst per-second probe p99 within bin ``k``."""
        first, last = math.floor(t0 + k * bin_s), math.ceil(t0 + (k + 1) * bin_s)
        values = [v[1] for s in range(first, last) if (v := self.hops.per_s.get(s)) is not None
                  and t0 + k * bin_s <= s + 0.5 < t0 + (k + 1) * bin_s]
        return max(values) if values else None
