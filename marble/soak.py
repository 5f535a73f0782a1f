"""Soak runs: the figures gathered while the whole system runs, the thresholds, the verdict and the plot.

Bookkeeping over decoded messages and process samples only: no bus, no processes, no clock (``marble.cmd_soak``
feeds it). Times are seconds of wall clock since the soak started (``wall_s``).

The plant's ``DeadlineReport`` counts are cumulative since *that plant process* started: a restarted plant starts
again from zero, so the counts are summed over plant incarnations. Memory growth per hour is the slope of a
least-squares line through the RSS samples of one process (after a warm-up), not end minus start, which would read
a single late allocation as a leak; it is judged over long fits only, and end minus start is a separate, coarse
limit that holds at any run length.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from marble.messages import types as T
from services.supervisor.policy import clearance  # the supervisor's own definition of clearance

AXES = ("axis0", "axis1", "axis2")
MB = 1024.0 * 1024.0


def service_name(cmdline: Sequence[str]) -> str | None:
    """``python -m services.axis --axis 1 ...`` -> ``axis1``; ``... -m marble up`` -> ``supervisor``."""
    cmd = list(cmdline)
    for i, part in enumerate(cmd[:-1]):
        if part == "-m":
            module = cmd[i + 1]
            if module == "marble":
                return "supervisor"
            name = module.removeprefix("services.")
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
                                     missed, r.latency_us.p50, r.latency_us.p99))  # type: ignore[arg-type]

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
        self.min_clearance = math.inf
        self.collisions = 0
        self._in_collision = False
        self.clearance: dict[int, float] = {}  # wall-time bucket -> smallest clearance in it

    def on_invaders(self, inv: T.Invaders) -> None:
        self.invaders = inv

    def on_state(self, wall_s: float, st: T.PlantState) -> None:
        self.states += 1
        if st.cmd_seq > self.max_cmd_seq:
            if self.max_cmd_seq >= 0 and st.cmd_seq > self.max_cmd_seq + 1:
                self.gaps.append((wall_s, st.cmd_seq - self.max_cmd_seq - 1))
            self.max_cmd_seq = st.cmd_seq
            self.acknowledged += 1
        inv = self.invaders
        if inv is None or not inv.invaders:
            return
        c = clearance(st.x, inv.invaders, st.t_s - inv.t_s if st.t_s >= inv.t_s else 0.0)
        self.min_clearance = min(self.min_clearance, c)
        if c < 0.0 and not self._in_collision:
            self.collisions += 1
        self._in_collision = c < 0.0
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


# --- thresholds and the verdict ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Thresholds:
    max_miss_rate: float = 0.001
    max_collisions: int = 0
    max_rss_growth_mb_per_h: float = 5.0
    # Shorter fits say nothing per hour: RSS steps by ~1-2 MB at once under load bursts, which over a 90 s fit
    # reads as tens of MB/h. Reported, not judged. The end-minus-start limit below catches gross leaks at any
    # length (one 50-byte object per cycle at 1 kHz is 180 MB/h, 6 MB in two minutes).
    min_rss_window_s: float = 600.0
    max_rss_increase_mb: float = 25.0
    max_latency_p99_us: float | None = None
    min_targets: int = 1
    max_rejected: int = 0
    min_ack_ratio: float = 0.95
    max_safe_stops: int | None = None


@dataclass(frozen=True, slots=True)
class Check:
    name: str
    option: str
    value: Any
    limit: Any
    passed: bool
    detail: str = ""
    judged: bool = True  # False: reported only (e.g. a growth fit too short to say anything per hour)


def evaluate(r: dict[str, Any], th: Thresholds, *, faults: bool) -> list[Check]:
    """One check per threshold (plus "the run happened" checks); ``r`` is the soak report."""
    checks = [
        Check("marble up exited cleanly", "", r["marble_up_exit_code"], 0, r["marble_up_exit_code"] == 0),
        Check("the loop ran the whole duration", "--duration", round(r["duration_s"], 2),
              r["config"]["duration_s"], r["duration_s"] >= 0.99 * r["config"]["duration_s"]),
    ]
    rate_key = "miss_rate_outside_faults" if faults else "miss_rate"
    checks.append(Check("miss rate" + (" outside fault windows" if faults else ""), "--max-miss-rate",
                        r[rate_key], th.max_miss_rate, r[rate_key] <= th.max_miss_rate))
    checks.append(Check("collisions", "--max-collisions", r["collisions"], th.max_collisions,
                        r["collisions"] <= th.max_collisions))
    services = r["services"]
    fits = {n: s for n, s in services.items() if s["rss_growth_mb_per_h"] is not None}
    if fits:
        name, s = max(fits.items(), key=lambda kv: kv[1]["rss_growth_mb_per_h"])
        g, window = s["rss_growth_mb_per_h"], s["rss_fit_window_s"]
        short = [n for n, x in fits.items() if x["rss_fit_window_s"] < th.min_rss_window_s]
        judged = not short
        checks.append(Check("RSS growth (worst process)", "--max-rss-growth-mb-per-h", g, th.max_rss_growth_mb_per_h,
                            not judged or g <= th.max_rss_growth_mb_per_h,
                            f"{name}, line fit over {window:g} s"
                            + ("" if judged else f"; not judged: fits shorter than {th.min_rss_window_s:g} s"), judged))
    if services:
        name, s = max(services.items(), key=lambda kv: kv[1]["rss_end_mb"] - kv[1]["rss_start_mb"])
        inc = round(s["rss_end_mb"] - s["rss_start_mb"], 2)
        checks.append(Check("RSS increase (worst process)", "--max-rss-increase-mb", inc, th.max_rss_increase_mb,
                            inc <= th.max_rss_increase_mb, f"{name}, end minus start of the loop"))
    if th.max_latency_p99_us is not None:
        p99 = r["cycle_latency_us"]["p99"]
        checks.append(Check("cycle latency p99", "--max-latency-p99-us", p99, th.max_latency_p99_us,
                            p99 <= th.max_latency_p99_us))
    checks.append(Check("targets reached", "--min-targets", r["targets_reached"], th.min_targets,
                        r["targets_reached"] >= th.min_targets))
    checks.append(Check("rejected messages", "--max-rejected", r["rejected_messages"], th.max_rejected,
                        r["rejected_messages"] <= th.max_rejected))
    checks.append(Check("commands acknowledged / sent", "--min-ack-ratio", round(r["ack_ratio"], 4),
                        th.min_ack_ratio, r["ack_ratio"] >= th.min_ack_ratio,
                        f"{r['commands_acknowledged']} of {r['commands_sent']}"))
    if th.max_safe_stops is not None:
        checks.append(Check("safe stops", "--max-safe-stops", r["safe_stops"], th.max_safe_stops,
                            r["safe_stops"] <= th.max_safe_stops))
    if faults:
        lost = [f"{f['service']} at {f['t_s']:.0f} s" for f in r["faults"] if f.get("recovered_s") is None]
        checks.append(Check("every injected fault recovered", "--faults", len(r["faults"]) - len(lost),
                            len(r["faults"]), not lost and bool(r["faults"]),
                            "not recovered: " + ", ".join(lost) if lost else ""))
    return checks


def verdict_text(checks: Sequence[Check]) -> str:
    lines = []
    for c in checks:
        mark = "FAIL" if not c.passed else ("ok  " if c.judged else "--  ")
        limit = "" if c.option == "" else f"  (limit {c.limit} {c.option})"
        lines.append(f"  {mark} {c.name:<34} {c.value}{limit}{'  ' + c.detail if c.detail else ''}")
    failed = [c for c in checks if not c.passed]
    head = "soak PASSED" if not failed else "soak FAILED: " + "; ".join(
        f"{c.name} {c.value} beyond {c.limit}" + (f" ({c.option})" if c.option else "") for c in failed)
    return "\n".join([head, *lines])


def checks_json(checks: Sequence[Check]) -> list[dict[str, Any]]:
    return [asdict(c) for c in checks]


# --- the time line and the plot -----------------------------------------------------------------------------------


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

    def steal_per_bin(self, bin_s: float = 1.0) -> dict[int, float]:
        """Percent of the machine's CPU time the host took, per bin of wall time since t0 (each interval between
        two samples goes to the bin its middle falls in)."""
        t0 = self.t0_wall_s or 0.0
        out: dict[int, list[float]] = {}  # bin: [ticks, seconds]
        for (ta, na), (tb, nb) in itertools.pairwise(self.steal):
            x = out.setdefault(int(((ta + tb) / 2 - t0) // bin_s), [0.0, 0.0])
            x[0] += nb - na
            x[1] += tb - ta
        return {k: 100.0 * n / self.ticks_per_s / max(dt, 1e-9) / self.cpus for k, (n, dt) in out.items()}

    def steal_summary(self) -> dict[str, Any]:
        """The host's share of the CPUs over the run, and how many of the missed cycles fell in the seconds when
        it took some: misses that the loop could not have helped are told apart from its own."""
        if len(self.steal) < 2:
            return {"steal_pct": None, "seconds_with_steal": 0, "seconds": 0, "cycles_missed_in_them": 0,
                    "share_of_missed": None}
        (ta, na), (tb, nb) = self.steal[0], self.steal[-1]
        per_bin = self.steal_per_bin()
        stolen = {k for k, v in per_bin.items() if v > 0.0}
        t0 = self.t0_wall_s or 0.0
        missed = in_stolen = 0
        for _a, b, _n, m in self.deadline.deltas():
            missed += m
            if int((b - t0) // 1.0) in stolen:
                in_stolen += m
        return {"steal_pct": 100.0 * (nb - na) / self.ticks_per_s / max(tb - ta, 1e-9) / self.cpus,
                "seconds_with_steal": len(stolen), "seconds": len(per_bin), "cycles_missed_in_them": in_stolen,
                "share_of_missed": in_stolen / missed if missed else None}

    def timeline(self, bin_s: float = 1.0) -> dict[str, list[float | None]]:
        """Per bin of wall time since t0: cycles missed, worst window p50/p99 latency, smallest clearance, the
        host's steal time (None where it was not sampled)."""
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
        keys = sorted(k for k in bins if k >= 0)
        return {
            "t_s": [k * bin_s for k in keys],
            "cycles_missed": [bins[k][0] for k in keys],
            "latency_p50_us": [bins[k][1] for k in keys],
            "latency_p99_us": [bins[k][2] for k in keys],
            "clearance_m": [bins[k][3] if math.isfinite(bins[k][3]) else None for k in keys],
            "steal_pct": [steal.get(k) for k in keys],
        }


def plot(data: SoakData, report: dict[str, Any], path: Path) -> Path:
    """Latency histogram, misses over time, clearance over time, RSS per service: one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = data.t0_wall_s or 0.0
    fig, ((ax_h, ax_m), (ax_c, ax_r)) = plt.subplots(2, 2, figsize=(13, 8))
    rows = data.deadline.rows
    p50 = [r.p50_us for r in rows if r.p50_us > 0]
    p99 = [r.p99_us for r in rows if r.p99_us > 0]
    if p50:
        top = max(p99 + p50)
        edges = np.linspace(0, top * 1.05 + 1, 60)
        ax_h.hist(p50, bins=edges, alpha=0.6, label="window p50")
        ax_h.hist(p99, bins=edges, alpha=0.6, label="window p99")
    for q, style in (("p50", "-"), ("p99", "--"), ("p999", ":")):
        v = report["cycle_latency_us"][q]
        ax_h.axvline(v, color="k", ls=style, lw=1, label=f"run {q} {v:.0f} us")
    ax_h.set(title="cycle latency (state out -> last effort in), per 1000-cycle window",
             xlabel="us", ylabel="deadline reports")
    ax_h.legend(fontsize=8)
    tl = data.timeline()
    ax_m.bar(tl["t_s"], tl["cycles_missed"], width=1.0, color="tab:red")
    ax_m.set(title=f"cycles missed per second (miss rate {100 * report['miss_rate']:.3f} %)",
             xlabel="run time, s", ylabel="cycles")
    stolen = [(t, v) for t, v in zip(tl["t_s"], tl["steal_pct"], strict=True) if v is not None]
    if stolen:  # what the host took: misses in those seconds are not the loop's doing
        ax_s = ax_m.twinx()
        ax_s.plot([t for t, _ in stolen], [v for _, v in stolen], color="tab:gray", lw=0.7, alpha=0.8)
        ax_s.set_ylabel("host steal time, % of the CPUs", color="tab:gray")
    clr = [(t, c) for t, c in zip(tl["t_s"], tl["clearance_m"], strict=True) if c is not None]
    if clr:
        ax_c.plot([t for t, _ in clr], [1000 * c for _, c in clr], lw=0.8)
    ax_c.axhline(0, color="tab:red", lw=1)
    ax_c.set(title=f"smallest clearance to an invader per second ({report['collisions']} collisions)",
             xlabel="run time, s", ylabel="mm")
    for name, s in sorted(data.resources.samples.items()):
        ax_r.plot([x[0] - t0 for x in s], [x[2] / MB for x in s], lw=0.8, label=name)
    ax_r.set(title="RSS per service", xlabel="run time, s", ylabel="MB")
    ax_r.legend(fontsize=7, ncol=2)
    for f in data.faults:
        for ax in (ax_m, ax_c, ax_r):
            ax.axvline(f["t_s"], color="tab:purple", ls="--", lw=0.9)
        ax_m.annotate(f"kill {f['service']}", (f["t_s"], 1.0), xycoords=("data", "axes fraction"), rotation=90,
                      va="top", ha="right", fontsize=7, color="tab:purple")
    cfg = report["config"]
    fig.suptitle(f"marble soak: {cfg['duration_s']:g} s at {report['rate_hz']:g} Hz, {cfg['invaders']} random invaders"
                 f"{', faults' if cfg['faults'] else ''}: {report['verdict'].upper()}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


# --- the report ----------------------------------------------------------------------------------------------------


def build_report(data: SoakData, up: dict[str, Any] | None, up_exit_code: int, config: dict[str, Any],
                 wall_s: float, fault_windows: Sequence[tuple[float, float]]) -> dict[str, Any]:
    """The soak report (before the verdict): the bus's figures, the processes', and marble up's own report."""
    dl, ob, up_r = data.deadline, data.observer, up or {}
    cycles = dl.cycles
    outside, counted = dl.miss_rate_outside(fault_windows)
    warmup = float(config["rss_warmup_s"])
    rejected = data.health.rejected()
    sup = data.health.latest.get("supervisor")
    sent = int(up_r.get("commands_sent", sup.cmd_seq if sup else 0))
    clearances = [c for c in (up_r.get("min_clearance_m"), ob.min_clearance) if c is not None and math.isfinite(c)]
    rows = dl.rows
    p50s = [r.p50_us for r in rows if r.p50_us > 0]
    p99s = [r.p99_us for r in rows if r.p99_us > 0]

    def fig(name: str) -> int:
        return int(up_r.get(name, data.health.figure("supervisor", name) or 0))

    return {
        "verdict": None,
        "config": config,
        "wall_s": round(wall_s, 2),
        "duration_s": dl.sim_s,
        "rate_hz": config["rate_hz"],
        "cycles": cycles,
        "cycles_missed": dl.cycles_missed,
        "miss_rate": dl.cycles_missed / cycles if cycles else 0.0,
        "miss_rate_outside_faults": outside,
        "cycles_outside_faults": counted,
        "deadline_misses": dl.per_axis("missed"),
        "late": dl.per_axis("late"),
        "braked_periods": dl.per_axis("brake"),
        "plant_processes": len(dl.last),
        "cycle_latency_us": dl.latency_total(),
        "window_latency_us": {
            "p50_median": float(np.median(p50s)) if p50s else 0.0,
            "p99_median": float(np.median(p99s)) if p99s else 0.0,
            "p99_max": max(p99s, default=0.0),
            "windows": len(rows),
        },
        "services": data.resources.summary(warmup, data.t0_wall_s),
        "min_clearance_m": min(clearances) if clearances else None,
        "collisions": max(int(up_r.get("collisions", 0)), ob.collisions),
        "targets_reached": fig("targets_reached"),
        "safe_stops": fig("safe_stops"),
        "restarts": int(up_r.get("restarts", 0)),
        "restarts_by_service": up_r.get("restarts_by_service", {}),
        "recovery_s": up_r.get("recovery_s", []),
        "rejected_messages": max(sum(rejected.values()), int(up_r.get("rejected_messages", 0))),
        "rejected_by_service": rejected,
        "commands_sent": sent,
        "commands_acknowledged": ob.acknowledged,
        "ack_ratio": ob.acknowledged / sent if sent else 0.0,
        # observe carries every 10th state: a command in force for less than that can go unseen (isolated gaps)
        "unacknowledged_gaps": {"count": len(ob.gaps), "longest": max((n for _, n in ob.gaps), default=0),
                                "t_s": [round(t - (data.t0_wall_s or 0.0), 2) for t, _ in ob.gaps[:200]]},
        "faults": [{k: v for k, v in f.items() if k != "wall_s"} for f in data.faults],
        "faults_injected": len(data.faults),
        "marble_up_exit_code": up_exit_code,
        "marble_up": up,
        "host": data.steal_summary(),
        "timeline": data.timeline(),
    }


def summary_text(r: dict[str, Any]) -> str:
    lat, clr = r["cycle_latency_us"], r["min_clearance_m"]
    worst = max(r["services"].items(), key=lambda kv: kv[1]["rss_growth_mb_per_h"] or -math.inf, default=None)
    growth = "n/a" if worst is None or worst[1]["rss_growth_mb_per_h"] is None else (
        f"{worst[1]['rss_growth_mb_per_h']:+.2f} MB/h ({worst[0]})")
    cpu = ", ".join(f"{n} {s['cpu_mean_pct']:.0f}" for n, s in r["services"].items() if s["cpu_mean_pct"] is not None)
    lines = [
        f"soak: {r['duration_s']:.1f} s simulated in {r['wall_s']:.1f} s wall, {r['cycles']} cycles at "
        f"{r['rate_hz']:g} Hz ({r['plant_processes']} plant process(es))",
        f"  miss rate        {100 * r['miss_rate']:.4f} % ({r['cycles_missed']} cycles; per axis "
        f"{list(r['deadline_misses'].values())}); outside fault windows {100 * r['miss_rate_outside_faults']:.4f} %",
        f"  cycle latency    p50 {lat['p50']:.0f} us, p99 {lat['p99']:.0f} us, p99.9 {lat['p999']:.0f} us, "
        f"max {lat['max']:.0f} us",
        f"  safety           {r['collisions']} collisions, min clearance "
        f"{'n/a' if clr is None else f'{1000 * clr:.0f} mm'}, {r['targets_reached']} targets reached, "
        f"{r['safe_stops']} safe stops",
        f"  messages         {r['commands_acknowledged']} of {r['commands_sent']} commands acknowledged, "
        f"{r['rejected_messages']} rejected",
        f"  processes        worst RSS growth {growth}; CPU % of a core, mean: {cpu}"
        + (f"; this soak {r['soak_cpu_pct']:.0f}" if "soak_cpu_pct" in r else ""),
    ]
    host = r.get("host") or {}
    if host.get("steal_pct") is not None:
        share = host["share_of_missed"]
        lines.append(f"  host             steal time {host['steal_pct']:.3f} % of the CPUs, in "
                     f"{host['seconds_with_steal']} of {host['seconds']} s; "
                     + ("no missed cycles" if share is None else
                        f"{100 * share:.0f} % of the missed cycles ({host['cycles_missed_in_them']}) fell in those "
                        "seconds"))
    if r["faults"]:
        rec = [f["recovered_s"] for f in r["faults"]]
        lines.append(f"  faults           {len(r['faults'])} injected "
                     f"({', '.join(f['service'] for f in r['faults'])}), recovered in {rec} s; "
                     f"supervisor restarts {r['restarts']} {r['restarts_by_service']}")
    return "\n".join(lines)
