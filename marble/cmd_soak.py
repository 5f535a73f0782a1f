"""``marble soak``: run the whole system for a long time, watch it, inject faults, judge it against thresholds.

It drives ``marble up --scenario soak`` as a subprocess (router, plant, three axes, perception, supervisor as
processes), joins its bus as a peer of the router to read ``marble/<robot>/deadline``, ``.../observe``,
``.../invaders``, ``.../health/*`` and the liveliness tokens ``.../alive/*``, samples CPU and RSS of every process
with psutil, shows a progress bar, and writes a JSON report and a PNG next to it (see ``marble.soak``).
The exit code is 0 when every threshold holds, 1 when one does not (the verdict names it), 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import random
import resource
import shlex
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from marble.cli import positive

FAULT_KINDS = ("axis", "perception", "plant", "router")
SETTLE_S = 3.0  # after a killed service is back: the rest of its fault window (plant warm-up, links)
RECOVERY_TIMEOUT_S = 30.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def plan_faults(duration_s: float, interval_s: float, kinds: list[str], seed: int,
                count: int | None = None) -> list[tuple[float, str]]:
    """Seeded fault times (s after the loop started) within 10-80 % of the run, one per slot, kinds cycled in a
    shuffled order so each kind comes up; ``axis`` becomes a random one of axis0..axis2."""
    rng = random.Random(seed)
    n = count if count is not None else max(1, int(duration_s // interval_s))
    slot = 0.7 * duration_s / n
    order: list[str] = []
    while len(order) < n:
        order += rng.sample(kinds, len(kinds))
    out = []
    for i, kind in enumerate(order[:n]):
        t = 0.1 * duration_s + slot * (i + rng.uniform(0.2, 0.8))
        out.append((t, f"axis{rng.randrange(3)}" if kind == "axis" else kind))
    return out


class SoakRun:
    def __init__(self, args: argparse.Namespace) -> None:
        from marble.soak import SoakData

        self.args = args
        self.data = SoakData(ticks_per_s=float(os.sysconf("SC_CLK_TCK")), cpus=os.cpu_count() or 1)
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.started = time.monotonic()
        self.alive: dict[str, tuple[bool, float]] = {}
        self.up: subprocess.Popen[bytes] | None = None
        self.known_pids: set[int] = set()
        self.tty = sys.stdout.isatty()
        self.newline = "\n" if self.tty else ""  # ends the \r-updated bar before a message

    def now(self) -> float:
        return time.monotonic() - self.started

    # --- the bus ------------------------------------------------------------------------------------------

    def listen(self) -> tuple[Any, list[Any]]:
        import msgspec

        from marble.messages import keys
        from marble.messages import types as T
        from marble.runtime.config import BusConfig
        from marble.runtime.service import open_bus

        robot, d = self.args.robot, self.data
        bus = open_bus(BusConfig(mode=self.args.bus_mode, connect=(self.args.router,), lowlatency=self.args.lowlatency))
        dec = {t: msgspec.msgpack.Decoder(t) for t in (T.DeadlineReport, T.PlantState, T.Invaders, T.Health)}

        def handler(kind: Any, fn: Any) -> Any:
            def on_sample(sample: Any) -> None:
                try:
                    msg = dec[kind].decode(sample.payload)
                except msgspec.MsgspecError:
                    return
                with self.lock:
                    fn(msg)
            return on_sample

        def on_deadline(r: T.DeadlineReport) -> None:
            d.t0_wall_s = self.now() if d.t0_wall_s is None else d.t0_wall_s
            d.deadline.add(self.now(), r)

        def on_alive(key: str, alive: bool) -> None:
            with self.lock:
                self.alive[key.rsplit("/", 1)[-1]] = (alive, self.now())

        subs = [
            bus.subscribe(keys.deadline(robot), handler(T.DeadlineReport, on_deadline)),
            bus.subscribe(keys.observe(robot), handler(T.PlantState, lambda st: d.observer.on_state(self.now(), st))),
            bus.subscribe(keys.invaders(robot), handler(T.Invaders, d.observer.on_invaders)),
            bus.subscribe(keys.health(robot, "*"), handler(T.Health, d.health.add)),
            bus.watch_liveliness(keys.alive(robot, "*"), on_alive),
        ]
        return bus, subs

    # --- processes ----------------------------------------------------------------------------------------

    def processes(self) -> dict[str, Any]:
        import psutil

        from marble.soak import service_name

        assert self.up is not None
        out: dict[str, Any] = {}
        try:
            top = psutil.Process(self.up.pid)
            for p in [top, *top.children(recursive=True)]:
                name = "supervisor" if p.pid == top.pid else service_name(p.cmdline())
                if name is not None:
                    out[name] = p
                    self.known_pids.add(p.pid)
        except psutil.Error:
            pass
        return out

    def probe(self, period_s: float = 0.01) -> None:
        """The machine's wake-up probe: a one-byte round trip through pipes with a child process that echoes it,
        every ``period_s``. It stops with the soak, or when the child is gone."""
        child = subprocess.Popen([sys.executable, "-c", _ECHO], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                 bufsize=0)
        assert child.stdin is not None and child.stdout is not None
        w, r = child.stdin.fileno(), child.stdout.fileno()
        try:
            while not self.stop.wait(period_s):
                t = time.perf_counter()
                os.write(w, b"x")
                if not os.read(r, 1):
                    return
                rtt_us = (time.perf_counter() - t) * 1e6
                with self.lock:
                    self.data.add_probe(self.now(), rtt_us)
        except OSError:
            return
        finally:
            child.kill()
            child.wait()

    def sampler(self, period_s: float) -> None:
        import psutil

        while not self.stop.is_set():
            for name, p in self.processes().items():
                try:
                    with p.oneshot():
                        if p.status() == psutil.STATUS_ZOMBIE:  # exited, not yet reaped: no memory to speak of
                            continue
                        rss, t = p.memory_info().rss, p.cpu_times()
                except psutil.Error:
                    continue
                with self.lock:
                    self.data.resources.add(self.now(), name, p.pid, rss, t.user + t.system)
            self.stop.wait(period_s)

    def injector(self, plan: list[tuple[float, str]]) -> None:
        import psutil

        for t_fault, service in plan:
            while not self.stop.is_set() and (self.data.t0_wall_s is None
                                              or self.now() < self.data.t0_wall_s + t_fault):
                self.stop.wait(0.1)
            if self.stop.is_set():
                return
            proc = self.processes().get(service)
            if proc is None:
                continue
            killed_t = self.now()
            try:
                proc.send_signal(signal.SIGKILL)
            except psutil.Error:
                continue
            fault = {"t_s": killed_t - (self.data.t0_wall_s or 0.0), "wall_s": killed_t, "kind": "SIGKILL",
                     "service": service, "pid": proc.pid, "recovered_s": None}
            with self.lock:
                self.data.faults.append(fault)
            print(f"{self.newline}soak: fault: SIGKILL {service} (pid {proc.pid})", flush=True)
            while not self.stop.is_set() and self.now() < killed_t + RECOVERY_TIMEOUT_S:
                if self._back(service, proc.pid, killed_t):
                    fault["recovered_s"] = round(self.now() - killed_t, 3)
                    break
                self.stop.wait(0.05)

    def _back(self, service: str, old_pid: int, killed_t: float) -> bool:
        if service == "router":
            p = self.processes().get("router")
            return p is not None and p.pid != old_pid and _port_open(self.args.router)
        alive, since = self.alive.get(service, (False, 0.0))
        return alive and since > killed_t

    def fault_windows(self) -> list[tuple[float, float]]:
        return [(f["wall_s"] - 0.1, f["wall_s"] + (f["recovered_s"] or RECOVERY_TIMEOUT_S) + SETTLE_S)
                for f in self.data.faults]

    # --- the run ------------------------------------------------------------------------------------------

    def up_argv(self, up_report: Path) -> list[str]:
        a = self.args
        argv = [sys.executable, "-m", "marble", "up", "--scenario", "soak", "--duration", str(a.duration),
                "--rate", str(a.rate), "--invaders", str(a.invaders), "--report", str(up_report),
                "--router", a.router, "--robot", a.robot, "--log-dir", str(a.log_dir), "--quiet"]
        if not a.dashboard:
            argv.append("--no-dashboard")
        if a.lowlatency:
            argv.append("--lowlatency")
        return argv + shlex.split(a.up_args)

    def supervise(self) -> None:
        """Show progress until marble up ends; stop it once the simulated duration is done (a restarted plant
        would run its --duration again), or when the loop stalls."""
        a, d = self.args, self.data
        assert self.up is not None
        from marble.runtime.service import steal_ticks

        tty = self.tty
        last_line, done_at, interrupted_at, last_steal = -math.inf, None, None, -math.inf
        while self.up.poll() is None:
            time.sleep(0.25)
            now = self.now()
            if now - last_steal >= 1.0:
                last_steal = now
                d.steal.append((now, steal_ticks()))
            with self.lock:
                sim = d.deadline.sim_s
                last_row = d.deadline.rows[-1] if d.deadline.rows else None
                line = self.progress_line(sim)
            if tty:
                print("\r" + line, end="", flush=True)
            elif now - last_line >= 10.0:
                print(line, flush=True)
                last_line = now
            if done_at is None and sim >= a.duration - 1e-6:
                done_at = now
            stalled = (last_row is None and now > a.startup_timeout) or (
                last_row is not None and now - last_row.wall_s > a.stall_timeout)
            # marble up ends by itself when its plant finishes; a restarted plant would run --duration again.
            # (No SIGINT otherwise: one that lands after marble up released its handlers loses its report.)
            restarted = len(d.deadline.last) > 1
            overdue = done_at is not None and (now - done_at > (1.0 if restarted else 60.0))
            if interrupted_at is None and (stalled or overdue or now > 2 * a.duration + a.startup_timeout + 120):
                if stalled:
                    print(f"{self.newline}soak: no deadline report for {a.stall_timeout:g} s: stopping", flush=True)
                self.up.send_signal(signal.SIGINT)
                interrupted_at = now
            if interrupted_at is not None and now - interrupted_at > 60.0:
                self.kill_everything()
        if tty:
            print()

    def progress_line(self, sim: float) -> str:
        d, a = self.data, self.args
        frac = min(1.0, sim / a.duration)
        bar = "#" * round(24 * frac) + "-" * (24 - round(24 * frac))
        cycles = max(1, d.deadline.cycles)
        p99 = d.deadline.rows[-1].p99_us if d.deadline.rows else 0.0
        clr = d.observer.min_clearance
        targets = d.health.figure("supervisor", "targets_reached")
        faults = f"  faults {len(d.faults)}" if a.faults else ""
        return (f"soak [{bar}] {100 * frac:3.0f}% {sim:7.1f}/{a.duration:g} s  "
                f"miss {100 * d.deadline.cycles_missed / cycles:.3f} %  p99 {p99:4.0f} us  "
                f"clearance {1000 * clr if math.isfinite(clr) else float('nan'):3.0f} mm  "
                f"collisions {d.observer.collisions}  targets {int(targets or 0)}{faults}  "
                f"rss {d.resources.total_rss_mb():.0f} MB")

    def kill_everything(self) -> None:
        import psutil

        for pid in [*self.known_pids]:
            with contextlib.suppress(psutil.Error):
                psutil.Process(pid).kill()


# the probe's other end: echo every byte back (a blocked read woken by a write, as every hop of the loop is)
_ECHO = "import os\nwhile (b := os.read(0, 1)):\n    os.write(1, b)\n"


def _interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def _port_open(endpoint: str) -> bool:
    host, _, port = endpoint.removeprefix("tcp/").rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=0.2):
            return True
    except OSError:
        return False


def thresholds_from_args(args: argparse.Namespace) -> Any:
    from marble.soak import Thresholds

    return Thresholds(
        max_miss_rate=args.max_miss_rate, max_collisions=args.max_collisions,
        max_rss_growth_mb_per_h=args.max_rss_growth_mb_per_h, min_rss_window_s=args.min_rss_window,
        max_rss_increase_mb=args.max_rss_increase_mb,
        max_latency_p99_us=args.max_latency_p99_us, min_targets=args.min_targets, max_rejected=args.max_rejected,
        min_ack_ratio=args.min_ack_ratio, max_safe_stops=args.max_safe_stops)


def judge(args: argparse.Namespace) -> int:
    """Judge a finished run's report again, against the thresholds given now (the report is not changed)."""
    from marble import soak

    report = json.loads(Path(args.judge).read_text())
    checks = soak.evaluate(report, thresholds_from_args(args), faults=bool(report["config"]["faults"]))
    print(soak.summary_text(report))
    print(soak.verdict_text(checks))
    return 1 if any(not c.passed for c in checks) else 0


def drive(run: SoakRun, up_report: Path, up_log: Path, plan: list[tuple[float, str]], sample_s: float) -> bool:
    """Start marble up, listen, sample, inject, show progress until it ends; True if interrupted (Ctrl-C)."""
    with open(up_log, "wb") as log:
        # its own session: a Ctrl-C reaches the soak only, which forwards exactly one SIGINT (a second one could
        # land after marble up released its signal handlers, and its report would be lost)
        run.up = subprocess.Popen(run.up_argv(up_report), stdin=subprocess.DEVNULL, stdout=log,
                                  stderr=subprocess.STDOUT, start_new_session=True)
    threads = [threading.Thread(target=run.sampler, args=(sample_s,), daemon=True),
               threading.Thread(target=run.probe, daemon=True)]
    if plan:
        threads.append(threading.Thread(target=run.injector, args=(plan,), daemon=True))
    bus, interrupted = None, False
    subs: list[Any] = []
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        # the router comes first, the plant last: listening from the router's start misses no loop message
        while run.up.poll() is None and not _port_open(run.args.router) and run.now() < run.args.startup_timeout:
            time.sleep(0.05)
        if run.up.poll() is None:
            bus, subs = run.listen()
        for t in threads:
            t.start()
        run.supervise()
    except KeyboardInterrupt:
        interrupted = True
        run.up.send_signal(signal.SIGINT)
        try:
            run.up.wait(60)
        except subprocess.TimeoutExpired:
            run.kill_everything()
    finally:
        signal.signal(signal.SIGTERM, previous)
        run.stop.set()
        for t in threads:
            if t.is_alive():
                t.join(5.0)
        for sub in subs:
            sub.close()
        if bus is not None:
            bus.close()
    return interrupted


def cmd_soak(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from marble import soak

    if args.judge is not None:
        return judge(args)
    if args.router is None:
        args.router = f"tcp/127.0.0.1:{_free_port()}"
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
    t.add_argument("--max-collisions", type=int, default=0, metavar="N", help="(default: %(default)s)")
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
