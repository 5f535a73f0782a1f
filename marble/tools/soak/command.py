"""``marble soak``: run the whole system for a long time, watch it, inject faults, judge it against thresholds.

The run itself (``marble up`` as a subprocess, the bus listener, the samplers, the fault injector, the progress
line) is :mod:`marble.tools.soak.run`; the figures, the verdict, the JSON report and the PNG are
:mod:`marble.tools.soak`.
The exit code is 0 when every threshold holds, 1 when one does not (the verdict names it), 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import tempfile
from pathlib import Path
from typing import Any

from marble.runtime.config import free_port
from marble.tools.args import positive
from marble.tools.soak.run import FAULT_KINDS, SoakRun, drive, plan_faults


def thresholds_from_args(args: argparse.Namespace) -> Any:
    from marble.tools.soak import Thresholds

    return Thresholds(
        max_miss_rate=args.max_miss_rate, max_overrun_rate=args.max_overrun_rate, max_collisions=args.max_collisions,
        max_rss_growth_mb_per_h=args.max_rss_growth_mb_per_h, min_rss_window_s=args.min_rss_window,
        max_rss_increase_mb=args.max_rss_increase_mb,
        max_latency_p99_us=args.max_latency_p99_us, min_targets=args.min_targets, max_rejected=args.max_rejected,
        min_ack_ratio=args.min_ack_ratio, max_safe_stops=args.max_safe_stops)


def judge(args: argparse.Namespace) -> int:
    """Judge a finished run's report again, against the thresholds given now (the report is not changed)."""
    from marble.tools import soak

    report = json.loads(Path(args.judge).read_text())
    checks = soak.evaluate(report, thresholds_from_args(args), faults=bool(report["config"]["faults"]))
    print(soak.summary_text(report))
    print(soak.verdict_text(checks))
    return 1 if any(not c.passed for c in checks) else 0


def cmd_soak(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from marble.tools import soak

    if args.judge is not None:
        return judge(args)
    if args.router is None:
        args.router = f"tcp/127.0.0.1:{free_port()}"
    args.report = Path(args.report)
    args.report.parent.mkdir(parents=True, exist_ok=True)
    args.log_dir = args.log_dir or args.report.parent / "logs"
    args.log_dir.mkdir(parents=True, exist_ok=True)
    kinds = [k.strip() for k in args.fault_kinds.split(",") if k.strip()]
    if bad := set(kinds) - set(FAULT_KINDS):
        parser.error(f"--fault-kinds: unknown {sorted(bad)}; choose from {', '.join(FAULT_KINDS)}")
    th = thresholds_from_args(args)
    plan = plan_faults(args.duration, args.fault_interval, kinds, args.seed, args.fault_count) if args.faults else []
    sample_s = args.sample_period or max(1.0, min(10.0, args.duration / 60))
    warmup = min(60.0, 0.25 * args.duration) if args.rss_warmup is None else args.rss_warmup
    run = SoakRun(args)
    with tempfile.TemporaryDirectory(prefix="marble-soak-") as tmp:
        up_report = Path(tmp) / "up.json"
        up_log = args.report.with_suffix(".up.log")
        print(f"soak: {args.duration:g} s at {args.rate:g} Hz, {args.invaders} random invaders"
              f"{f', {len(plan)} faults' if plan else ''}; router {args.router}; logs in {args.log_dir}", flush=True)
        interrupted = drive(run, up_report, up_log, plan, sample_s)
        up = json.loads(up_report.read_text()) if up_report.exists() else None
    assert run.up is not None
    code = run.up.wait()
    cfg = {"duration_s": args.duration, "rate_hz": args.rate, "invaders": args.invaders, "faults": args.faults,
           "fault_plan": plan, "seed": args.seed, "robot": args.robot, "router": args.router,
           "lowlatency": args.lowlatency, "bus_mode": args.bus_mode, "dashboard": args.dashboard,
           "up_args": args.up_args,
           "sample_period_s": sample_s, "rss_warmup_s": warmup, "thresholds": dataclasses.asdict(th)}
    report = soak.build_report(run.data, up, code, cfg, run.now(), run.fault_windows())
    own = resource.getrusage(resource.RUSAGE_SELF)
    report["soak_cpu_pct"] = round(100 * (own.ru_utime + own.ru_stime) / max(run.now(), 1e-9), 1)  # the observer
    checks = soak.evaluate(report, th, faults=args.faults)
    failed = [c for c in checks if not c.passed]
    report.update(verdict="fail" if failed or interrupted else "pass", failed=[c.name for c in failed],
                  checks=soak.checks_json(checks), interrupted=interrupted,
                  plot=str(args.report.with_suffix(".png")), marble_up_log=str(up_log))
    args.report.write_text(json.dumps(report, indent=2) + "\n")
    soak.plot(run.data, report, args.report.with_suffix(".png"))
    print(soak.summary_text(report))
    print(soak.verdict_text(checks))
    print(f"report {args.report}, plot {args.report.with_suffix('.png')}")
    return 130 if interrupted else (1 if failed else 0)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    p = sub.add_parser(
        "soak",
        help="run the whole system for a long time and judge it (pass/fail, JSON report, PNG)",
        description="Runs `marble up --scenario soak` (targets forever among a sweeping and N random invaders), "
        "reads the deadline, state, health and liveliness figures from the bus, samples CPU and RSS of every "
        "process, optionally injects faults, and ends with a verdict against the thresholds below. "
        "Exit code 1 names the failed thresholds.",
    )
    p.add_argument("--duration", type=positive, default=120.0, metavar="S",
                   help="simulated seconds of loop (default: %(default)s; the long soak is 3600)")
    p.add_argument("--rate", type=positive, default=1000.0, metavar="HZ", help="axis rate (default: %(default)s)")
    p.add_argument("--invaders", type=int, default=3, metavar="N", help="random invaders (default: %(default)s)")
    p.add_argument("--report", default="out/soak/report.json", metavar="PATH",
                   help="JSON report; the plot goes next to it as .png (default: %(default)s)")
    p.add_argument("--dashboard", action="store_true", help="also run the Rerun dashboard")
    p.add_argument("--robot", default="arm1", help="robot name (default: %(default)s)")
    p.add_argument("--router", default=None, metavar="ENDPOINT", help="router endpoint (default: a free port)")
    p.add_argument("--log-dir", type=Path, default=None, metavar="DIR",
                   help="service logs (default: logs/ next to the report)")
    p.add_argument("--lowlatency", action="store_true", help="zenoh low-latency transport on every node")
    p.add_argument("--bus-mode", choices=("peer", "client"), default="peer",
                   help="how the soak listens: peer (direct links, no gap when the router restarts) or client "
                   "(through the router, one link only) (default: %(default)s)")
    p.add_argument("--up-args", default="", metavar="ARGS",
                   help="more arguments for marble up, e.g. '--rt-priority 0'")
    p.add_argument("--sample-period", type=positive, default=None, metavar="S",
                   help="psutil sampling period (default: duration/60 within 1-10 s)")
    p.add_argument("--rss-warmup", type=float, default=None, metavar="S",
                   help="RSS samples left out of the growth fit at the start of each process (default: 25 %% of "
                   "the duration, at most 60 s)")
    p.add_argument("--judge", default=None, metavar="REPORT",
                   help="run nothing: judge the report of an earlier soak against the thresholds given now")
    p.add_argument("--startup-timeout", type=positive, default=120.0, metavar="S", help=argparse.SUPPRESS)
    p.add_argument("--stall-timeout", type=positive, default=60.0, metavar="S", help=argparse.SUPPRESS)
    f = p.add_argument_group("faults")
    f.add_argument("--faults", action="store_true", help="SIGKILL services and the router at random (seeded) times")
    f.add_argument("--fault-kinds", default=",".join(FAULT_KINDS), metavar="LIST",
                   help="of %(default)s (axis: a random one of the three)")
    f.add_argument("--fault-interval", type=positive, default=30.0, metavar="S",
                   help="one fault per this many seconds of run (default: %(default)s)")
    f.add_argument("--fault-count", type=int, default=None, metavar="N", help="exactly N faults")
    f.add_argument("--seed", type=int, default=1, help="of the fault times and victims (default: %(default)s)")
    t = p.add_argument_group("thresholds (a failed one exits 1)")
    t.add_argument("--max-miss-rate", type=float, default=0.001, metavar="F",
                   help="cycles with a missed deadline / cycles; with --faults outside the fault windows "
                   "(default: %(default)s)")
    t.add_argument("--max-overrun-rate", type=float, default=0.001, metavar="F",
                   help="the plant's ticks that woke more than half a period late / cycles: the plant (or the "
                   "whole machine) stalled and caught up (default: %(default)s)")
    t.add_argument("--max-collisions", type=int, default=0, metavar="N",
                   help="collisions the arm moved into (an invader running into the arm is counted apart, not judged; "
                   "default: %(default)s)")
    t.add_argument("--max-rss-growth-mb-per-h", type=float, default=5.0, metavar="MB",
                   help="per process, slope of a line fit (default: %(default)s)")
    t.add_argument("--min-rss-window", type=float, default=600.0, metavar="S",
                   help="judge RSS growth only over at least this long a fit (default: %(default)s)")
    t.add_argument("--max-rss-increase-mb", type=float, default=25.0, metavar="MB",
                   help="per process, RSS at the end minus at the start of the loop (default: %(default)s)")
    t.add_argument("--max-latency-p99-us", type=float, default=None, metavar="US",
                   help="cycle latency p99 (default: not judged)")
    t.add_argument("--min-targets", type=int, default=1, metavar="N", help="targets reached (default: %(default)s)")
    t.add_argument("--max-rejected", type=int, default=0, metavar="N",
                   help="messages rejected by all services (default: %(default)s)")
    t.add_argument("--min-ack-ratio", type=float, default=0.95, metavar="F",
                   help="commands acknowledged / commands sent (default: %(default)s)")
    t.add_argument("--max-safe-stops", type=int, default=None, metavar="N", help="(default: not judged)")
    p.set_defaults(handler=cmd_soak)
