"""The soak's thresholds and its verdict over a report."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True, slots=True)
class Thresholds:
    max_miss_rate: float = 0.001
    # the plant's late ticks: its clock slipped (a stall of the plant or of the whole machine), which a real arm's
    # interface would see as a silent controller when the machine stalled. Judged beside the misses, so that the
    # plant's catch-up, which spares the axes the blame, does not make the verdict any easier
    max_overrun_rate: float = 0.001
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
    stalls = r.get("plant_stalls")  # absent from the reports of older soaks
    if stalls is not None and r["cycles"]:
        rate = stalls["plant_overruns"] / r["cycles"]
        checks.append(Check("plant overruns", "--max-overrun-rate", rate, th.max_overrun_rate,
                            rate <= th.max_overrun_rate, f"{stalls['plant_overruns']} late ticks"))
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
