"""The soak's report, its summary and its plot, built from what was gathered."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from marble.tools.soak.data import MB, SoakData

# --- the plot ----------------------------------------------------------------------------------------------------



def plot(data: SoakData, report: dict[str, Any], path: Path) -> Path:
    """Latency histogram, misses over time, clearance over time, RSS per service, and the machine over time (the
    wake-up probe and the host's steal time): one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = data.t0_wall_s or 0.0
    fig = plt.figure(figsize=(13, 11))
    grid = fig.add_gridspec(3, 2, height_ratios=(1.0, 1.0, 0.8))
    ax_h, ax_m = fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1])
    ax_c, ax_r = fig.add_subplot(grid[1, 0]), fig.add_subplot(grid[1, 1])
    ax_w = fig.add_subplot(grid[2, :], sharex=ax_m)
    rows = data.deadline.rows
    p50 = [r.p50_us for r in rows if r.p50_us > 0]
    p99 = [r.p99_us for r in rows if r.p99_us > 0]
    if p50:
        top = max(p99 + p50)
        edges = np.linspace(0, top * 1.05 + 1, 60).tolist()
        ax_h.hist(p50, bins=edges, alpha=0.6, label="window p50")
        ax_h.hist(p99, bins=edges, alpha=0.6, label="window p99")
    for q, style in (("p50", "-"), ("p99", "--"), ("p999", ":")):
        v = report["cycle_latency_us"][q]
        ax_h.axvline(v, color="k", ls=style, lw=1, label=f"run {q} {v:.0f} us")
    ax_h.set(title="cycle latency (state out -> last effort in), per 1000-cycle window",
             xlabel="us", ylabel="deadline reports")
    ax_h.legend(fontsize=8)
    tl = data.timeline()
    t_s = [float(t or 0.0) for t in tl["t_s"]]  # the time line's seconds are never None; its figures may be
    ax_m.bar(t_s, [float(m or 0.0) for m in tl["cycles_missed"]], width=1.0, color="tab:red", label="cycles missed")
    if any(tl["plant_overruns"]):  # the plant's own stalls (or the machine's), which it then caught up from
        ax_m.plot(t_s, [float(v or 0.0) for v in tl["plant_overruns"]], "k.", ms=3,
                  label="the plant's ticks that woke > half a period late")
        ax_m.legend(fontsize=8)
    ax_m.set(title=f"cycles missed per second (miss rate {100 * report['miss_rate']:.3f} %)",
             xlabel="run time, s", ylabel="cycles")
    # the machine: when its own wake-ups get slow, or the host takes the CPUs, the loop misses without any fault
    probe = [(t, v) for t, v in zip(t_s, tl["probe_rtt_p99_us"], strict=True) if v is not None]
    if probe:
        ax_w.plot([t for t, _ in probe], [v for _, v in probe], color="tab:blue", lw=0.6)
    ax_w.set(title="the machine: wake-up probe p99 per second (pipe ping-pong with another process) and the host's "
             "steal time", xlabel="run time, s", ylabel="probe round trip p99, us")
    ax_w.tick_params(axis="y", colors="tab:blue")
    minutes: dict[int, list[float]] = {}  # steal comes in 10 ms ticks: per second it is mostly 0 or 0.5 %
    for t, v in zip(t_s, tl["steal_pct"], strict=True):
        if v is not None:
            minutes.setdefault(int(t // 60), []).append(v)
    if minutes:
        ax_s = ax_w.twinx()
        ax_s.step([60 * m for m in sorted(minutes)], [sum(v) / len(v) for _, v in sorted(minutes.items())],
                  where="post", color="tab:gray", lw=1.0)
        ax_s.set_ylabel("steal time per minute, % of the CPUs", color="tab:gray")
    clr = [(t, c) for t, c in zip(t_s, tl["clearance_m"], strict=True) if c is not None]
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
        for ax in (ax_m, ax_c, ax_r, ax_w):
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
        "collisions": max(int(up_r.get("collisions", 0)), ob.collisions),  # the arm into an invader: judged
        "collisions_by_invader": max(int(up_r.get("collisions_by_invader", 0)), ob.collisions_by_invader),
        # any link inside an invader, whoever moved (marble up's monitor: it has the arm's model; not judged)
        "link_collisions": up_r.get("link_collisions"),
        "min_link_clearance_m": up_r.get("min_link_clearance_m"),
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
        "host": data.host_summary(),
        "plant_stalls": data.stall_summary(),
        "timeline": data.timeline(),
    }


def _mm(metres: float | None) -> str:
    return "n/a" if metres is None else f"{1000 * metres:.0f} mm"


def _links(r: dict[str, Any]) -> str:
    """``; N link collisions (min clearance M mm)``, when marble up's report said (whoever moved: not judged)."""
    n = r.get("link_collisions")
    return "" if n is None else f"; {n} link collisions (min clearance {_mm(r.get('min_link_clearance_m'))})"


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
        f"  safety           {r['collisions']} collisions"
        f"{f' (and {n} by an invader running into the arm)' if (n := r.get('collisions_by_invader')) else ''}"
        ", min clearance "
        f"{_mm(clr)}{_links(r)}, {r['targets_reached']} targets reached, "
        f"{r['safe_stops']} safe stops",
        f"  messages         {r['commands_acknowledged']} of {r['commands_sent']} commands acknowledged, "
        f"{r['rejected_messages']} rejected",
        f"  processes        worst RSS growth {growth}; CPU % of a core, mean: {cpu}"
        + (f"; this soak {r['soak_cpu_pct']:.0f}" if "soak_cpu_pct" in r else ""),
    ]
    host = r.get("host") or {}
    if host.get("probe_rtt_p99_us") is not None:
        mins = host["probe_p99_by_minute_us"]
        lines.append(f"  machine          wake-up probe (pipe ping-pong with another process) round trip p50 "
                     f"{host['probe_rtt_p50_us']:.0f} us, p99 {host['probe_rtt_p99_us']:.0f} us; p99 per minute "
                     f"{mins['first']:.0f} us in the first, {mins['best']:.0f} best, {mins['worst']:.0f} worst")
    if host.get("steal_pct") is not None:
        share = host["share_of_missed"]
        lines.append(f"  host             steal time {host['steal_pct']:.3f} % of the CPUs, in "
                     f"{host['seconds_with_steal']} of {host['seconds']} s; "
                     + ("no missed cycles" if share is None else
                        f"{100 * share:.0f} % of the missed cycles ({host['cycles_missed_in_them']}) fell in those "
                        "seconds"))
    stalls = r.get("plant_stalls") or {}
    if stalls.get("plant_overruns"):
        share = stalls["share_of_missed"]
        lines.append(f"  plant stalls     the plant woke more than half a period late on "
                     f"{stalls['plant_overruns']} ticks, in {stalls['seconds_with_overruns']} s"
                     + ("" if share is None else f"; {100 * share:.0f} % of the missed cycles "
                        f"({stalls['cycles_missed_in_them']}) fell in those seconds"))
    if r["faults"]:
        rec = [f["recovered_s"] for f in r["faults"]]
        lines.append(f"  faults           {len(r['faults'])} injected "
                     f"({', '.join(f['service'] for f in r['faults'])}), recovered in {rec} s; "
                     f"supervisor restarts {r['restarts']} {r['restarts_by_service']}")
    return "\n".join(lines)
