"""marble across three hosts (network namespaces joined by veths): the loop under link faults, measured.

Host a runs the plant, host b the three axis workers, host c the supervisor, the perception stub and an observer
(a peer that records the bus to a file; the figures are read from it). Every service is a peer that listens on its
host's address. Two topologies (``--topology``):

* ``mesh``: a router per host, meshed; each service connects to its own host's router. The routers do not
  introduce peers of other hosts to each other (gossip is one hop), so the loop's data goes plant -> router A ->
  router B -> axes and back: two router hops each way.
* ``star``: one router, on host a, that every service connects to (docs/deploy.md, "Running across several
  hosts"): it introduces the peers, and the plant and the axes link directly over the veth between a and b.

Either way the loop crosses host b's links, where the faults are put (tests/netns/netkit.py says how).

    .venv/bin/python benchmarks/multihost.py                      # star, every condition, ~2.5 min: the table
    .venv/bin/python benchmarks/multihost.py --topology mesh --rate 125
    .venv/bin/python benchmarks/multihost.py --phase-s 6 --conditions base,loss1,delay0.5

Conditions: ``base`` (no fault), ``lossP`` (P % of the packets in and out of b dropped), ``delayD`` (every TCP
packet in and out of b held D ms ± 20 %: D added to each one-way trip between b and the others), ``delay0`` (the
same queue without a hold: what the delay mechanism costs by itself) and ``partition`` (b's links down for
--partition-s, then up: the timeline of the brakes, the safe stop and the resumption). Needs root; run it under
``flock /tmp/marble-rt.lock`` like any real-time measurement.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "netns"))
import netkit  # noqa: E402

ROBOT = "arm1"
PORT = 7447
AXES = 3
JITTER_SHARE = 0.2  # the delay's jitter, a share of the delay (uniform)


def endpoint(host: str, port: int | str = PORT) -> str:
    return f"tcp/{netkit.host_addr(host)}:{port}"


def py(module: str, *args: str) -> list[str]:
    return [sys.executable, "-u", "-m", module, *args]


# --- the observer: runs in host c, records what it sees ----------------------------------------------------------


def observe_main(out_path: str, here: str, router: str) -> int:
    """Record deadline reports, health, observed states, commands, error reports and liveliness as JSON lines
    (``t``: CLOCK_MONOTONIC, the same in every namespace) until SIGTERM."""
    import signal
    import threading

    import msgspec

    from marble.messages import keys
    from marble.messages import types as T
    from marble.runtime.bus import Sample
    from marble.runtime.config import BusConfig
    from marble.runtime.zenoh_bus import open_bus

    out = open(out_path, "a", buffering=1)  # noqa: SIM115 (closed at the end)
    lock = threading.Lock()

    def write(kind: str, **fields: Any) -> None:
        line = json.dumps({"t": time.monotonic(), "w": time.time(), "k": kind, **fields})
        with lock:
            out.write(line + "\n")

    def record(key: str, kind: str, typ: type[msgspec.Struct]) -> None:
        dec = msgspec.msgpack.Decoder(typ)

        def on(s: Sample) -> None:
            try:
                m = dec.decode(s.payload)
            except msgspec.MsgspecError:
                return
            write(kind, m=msgspec.to_builtins(_slim(kind, m)))

        bus.subscribe(key, on)

    bus = open_bus(BusConfig(connect=(endpoint(router),), listen=(endpoint(here, 0),)))
    record(keys.deadline(ROBOT), "dl", T.DeadlineReport)
    record(keys.health(ROBOT, "*"), "h", T.Health)
    record(keys.observe(ROBOT), "st", T.PlantState)
    record(keys.impedance(ROBOT), "cmd", T.ImpedanceCommand)
    record(keys.error(ROBOT), "err", T.ErrorReport)
    bus.watch_liveliness(keys.alive(ROBOT, "*"), lambda k, a: write("alive", service=k.rsplit("/", 1)[-1], alive=a))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    write("ready")
    print("observer ready", flush=True)
    stop.wait()
    bus.close()
    out.close()
    return 0


def _slim(kind: str, m: Any) -> Any:
    """Only what the figures need (a state at 100 Hz, a command at 50 Hz: keep the file small)."""
    if kind == "st":
        return {"seq": m.seq, "t_s": m.t_s, "stamp_s": m.stamp_s, "speed": sum(c * c for c in m.v) ** 0.5,
                "cmd_seq": m.cmd_seq}
    if kind == "cmd":
        return {"seq": m.seq, "stamp_s": m.stamp_s, "ttl_s": m.ttl_s}
    if kind == "h":
        return {"service": m.service, "stamp_s": m.stamp_s, "status": m.status, "cmd_seq": m.cmd_seq,
                "detail": m.detail}
    return m


# --- the cell: marble on three hosts ------------------------------------------------------------------------------


@dataclass
class Cell:
    """marble on hosts a (plant), b (axes), c (supervisor, perception, observer); ``events()`` reads the record."""

    net: netkit.Hosts
    logs: Path
    rate_hz: float
    topology: str = "star"  # mesh: a router per host, meshed; star: one router, on host a (docs/deploy.md)
    record: Path = field(init=False)
    report: Path = field(init=False)
    procs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.logs.mkdir(parents=True, exist_ok=True)
        self.record = self.logs / "observed.jsonl"
        self.report = self.logs / "supervisor-report.json"
        for old in (self.record, self.report):
            old.unlink(missing_ok=True)

    def start(self, name: str, host: str, argv: list[str]) -> None:
        self.procs[name] = self.net.popen(host, argv, self.logs / f"{name}.log", cwd=ROOT)

    def wait_ready(self, name: str, timeout_s: float = 60.0) -> None:
        log = self.logs / f"{name}.log"
        deadline = time.monotonic() + timeout_s
        while " ready" not in (log.read_text(errors="replace") if log.exists() else ""):
            if self.procs[name].poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"{name} not ready:\n{log.read_text(errors='replace')[-2000:]}")
            time.sleep(0.05)

    def up(self) -> None:
        """Routers (meshed), observer, supervisor, perception and axes; the plant last, as marble up does."""
        hosts = ("a", "b", "c")
        routers = hosts if self.topology == "mesh" else ("a",)
        for i, h in enumerate(routers):
            mesh = [a for o in routers[:i] for a in ("--connect", endpoint(o))]  # each router dials the earlier ones
            self.start(f"router-{h}", h, py("marble.services.router", "--listen", endpoint(h), *mesh))
        for h in routers:
            self.wait_ready(f"router-{h}")
        bus = {h: ["--robot", ROBOT, "--connect", endpoint(h if h in routers else "a"), "--listen", endpoint(h, 0)]
               for h in hosts}
        self.start("observer", "c", [sys.executable, "-u", str(Path(__file__).resolve()), "observe",
                                     str(self.record), "c", "c" if "c" in routers else "a"])
        self.start("supervisor", "c", py("marble.services.supervisor", "--scenario", "soak", "--quiet", "--rate",
                                         str(self.rate_hz), "--report", str(self.report), *bus["c"]))
        self.start("perception", "c", py("marble.services.perception", "--scenario", "soak", *bus["c"]))
        for i in range(AXES):
            self.start(f"axis{i}", "b", py("marble.services.axis", "--axis", str(i), "--rt-priority", "50",
                                           *bus["b"]))
        for name in ("observer", "supervisor", "perception", *(f"axis{i}" for i in range(AXES))):
            self.wait_ready(name)
        self.start("plant", "a", py("marble.services.plant", "--rate", str(self.rate_hz), "--rt-priority", "51",
                                    *bus["a"]))
        self.wait_ready("plant")

    def down(self) -> dict[str, Any]:
        """Stop every service (the plant first); the supervisor's report."""
        for name in ("plant", *(f"axis{i}" for i in range(AXES)), "perception", "supervisor", "observer",
                     "router-c", "router-b", "router-a"):
            if name in self.procs:
                netkit._stop(self.procs[name])
        return dict(json.loads(self.report.read_text())) if self.report.exists() else {}

    def events(self) -> list[dict[str, Any]]:
        """The record so far; each message that carries its sender's wall clock (``stamp_s``) also gets ``sent``,
        that instant on CLOCK_MONOTONIC: timelines by when things happened, not by when the observer got them (a
        peer's deliveries from every link stalled for ~1.3 s while host b was cut off, then came in a burst)."""
        if not self.record.exists():
            return []
        lines = self.record.read_text().splitlines()
        ev = [json.loads(x) for x in lines if x.endswith("}")]
        for e in ev:
            stamp = e.get("m", {}).get("stamp_s") if isinstance(e.get("m"), dict) else None
            e["sent"] = e["t"] if stamp is None else stamp + (e["t"] - e["w"])
        return ev


@contextlib.contextmanager
def cell(logs: Path, rate_hz: float, topology: str = "star", prefix: str | None = None) -> Iterator[Cell]:
    with netkit.Hosts(prefix) as net:
        c = Cell(net, logs, rate_hz, topology)
        c.up()
        yield c


# --- figures from the record ---------------------------------------------------------------------------------------


def deadline_reports(ev: list[dict[str, Any]], t0: float = 0.0, t1: float = float("inf")) -> list[dict[str, Any]]:
    return [e["m"] | {"t": e["sent"]} for e in ev if e["k"] == "dl" and t0 <= e["sent"] < t1]


@dataclass(frozen=True)
class LinkFigures:
    cycles: int
    miss_rate: float  # periods in which at least one axis missed its deadline
    braked: int  # axis-periods braked
    p50_us: float  # state published -> last effort back: the median of the plant's 0.1 s windows' p50
    p99_us: float  # the median of the windows' p99
    worst_us: float  # the largest of any window


def link_figures(ev: list[dict[str, Any]], t0: float, t1: float) -> LinkFigures:
    dl = deadline_reports(ev, t0, t1)
    if len(dl) < 2:
        return LinkFigures(0, float("nan"), 0, float("nan"), float("nan"), float("nan"))
    first, last = dl[0], dl[-1]
    cycles = last["cycles"] - first["cycles"]
    missed = last["cycles_missed"] - first["cycles_missed"]
    braked = sum(last["brake"]) - sum(first["brake"])
    lat = [d["latency_us"] for d in dl[1:] if d["window_cycles"] > 0]
    return LinkFigures(cycles, missed / max(1, cycles), braked, statistics.median(x["p50"] for x in lat),
                       statistics.median(x["p99"] for x in lat), max(x["max"] for x in lat))


@dataclass(frozen=True)
class Partition:
    braked_after_s: float | None  # first deadline report with every axis braked more, after the links went down
    safe_stop_after_s: float | None  # the supervisor's health says safe_stop
    max_speed_held_mps: float  # the arm's top speed from 0.5 s into the partition until it heals
    resumed_after_s: float | None  # after healing: the first report window with every axis on time, no brake
    ok_after_s: float | None  # after healing: the supervisor's health says ok again
    sent_during: int  # commands the supervisor sent while b was cut off
    applied_late: int  # of those, acknowledged by axis 0 only after healing (held in TCP, delivered on healing)


def partition_figures(ev: list[dict[str, Any]], t_cut: float, t_heal: float) -> Partition:
    dl = deadline_reports(ev)
    before = [d for d in dl if d["t"] < t_cut]
    braked = resumed = None
    if before:
        b0 = before[-1]["brake"]
        braked = next((d["t"] - t_cut for d in dl if d["t"] >= t_cut and all(
            x > y for x, y in zip(d["brake"], b0, strict=True))), None)
    prev = None
    for d in dl:
        if d["t"] >= t_heal and prev is not None:
            on_time = all(x - y >= 0.9 * (d["cycles"] - prev["cycles"]) for x, y in
                          zip(d["on_time"], prev["on_time"], strict=True))
            if on_time and d["brake"] == prev["brake"] and d["cycles"] > prev["cycles"]:
                resumed = prev["t"] - t_heal  # the window that ended with this report began at the previous one
                break
        prev = d
    sup = sorted((e for e in ev if e["k"] == "h" and e["m"]["service"] == "supervisor"), key=lambda e: e["sent"])
    safe = next((e["sent"] - t_cut for e in sup if e["sent"] >= t_cut and e["m"]["status"] == "safe_stop"), None)
    ok = next((e["sent"] - t_heal for e in sup if e["sent"] >= t_heal and e["m"]["status"] == "ok"), None)
    held = [e["m"]["speed"] for e in ev if e["k"] == "st" and t_cut + 0.5 <= e["sent"] < t_heal]
    cut_cmds = {e["m"]["seq"] for e in ev if e["k"] == "cmd" and t_cut <= e["sent"] < t_heal}
    first_ack: dict[int, float] = {}
    for e in ev:
        if e["k"] == "h" and e["m"]["service"] == "axis0":
            first_ack[e["m"]["cmd_seq"]] = min(e["sent"], first_ack.get(e["m"]["cmd_seq"], float("inf")))
    late = sum(first_ack.get(seq, 0.0) >= t_heal for seq in cut_cmds)
    return Partition(braked, safe, max(held, default=float("nan")), resumed, ok, len(cut_cmds), late)


def answered_commands(ev: list[dict[str, Any]], axis: int) -> set[int]:
    """Commands axis ``axis`` acknowledged (its Health.cmd_seq, published at once on acceptance) or reported."""
    acked = {e["m"]["cmd_seq"] for e in ev if e["k"] == "h" and e["m"]["service"] == f"axis{axis}"}
    reported = {e["m"]["seq"] for e in ev if e["k"] == "err" and e["m"]["service"] == f"axis{axis}"}
    return (acked | reported) - {-1}


def lost_commands(ev: list[dict[str, Any]], t0: float, t1: float, margin_s: float = 0.5) -> dict[int, list[int]]:
    """Per axis, the commands sent in [t0, t1 - margin) that the axis neither acknowledged nor reported."""
    sent = {e["m"]["seq"] for e in ev if e["k"] == "cmd" and t0 <= e["sent"] < t1 - margin_s}
    return {a: sorted(sent - answered_commands(ev, a)) for a in range(AXES)}


# --- the run ------------------------------------------------------------------------------------------------------


def condition(name: str) -> tuple[str, float]:
    for kind in ("loss", "delay"):
        if name.startswith(kind):
            return kind, float(name[len(kind):])
    if name in ("base", "partition"):
        return name, 0.0
    raise ValueError(f"unknown condition {name!r}: base, lossP (percent), delayD (ms) or partition")


@dataclass
class Row:
    name: str
    added_rtt_us: tuple[float, float] | None  # what the fault added to a TCP round trip a-b: p50, p99 (measured)
    figures: LinkFigures
    lost: int  # commands sent in the phase that some axis neither acknowledged nor reported


def measure_rtt(net: netkit.Hosts) -> tuple[float, float]:
    r = netkit.rtt(net, "a", "b", count=300, period_s=0.002)
    return r["p50_us"], r["p99_us"]


def run(args: argparse.Namespace) -> tuple[list[Row], Partition | None, dict[str, Any], dict[str, dict[str, float]]]:
    logs = Path(args.logs)
    rows: list[Row] = []
    part: Partition | None = None
    delay_stats: dict[str, dict[str, float]] = {}
    with cell(logs, args.rate, args.topology) as c:
        net = c.net
        netkit.echo(net, "b", logs)
        base_rtt = measure_rtt(net)
        time.sleep(args.settle_s)
        for name in args.conditions.split(","):
            kind, value = condition(name)
            if kind == "partition":
                t_cut = time.monotonic()
                net.partition("b")
                time.sleep(args.partition_s)
                t_heal = time.monotonic()
                net.heal("b")
                time.sleep(args.phase_s)
                part = partition_figures(c.events(), t_cut, t_heal)
                continue
            if kind == "loss":
                net.loss("b", value / 100)
            elif kind == "delay":
                net.delay("b", value / 1e3, JITTER_SHARE * value / 1e3, logs)
            rtt = measure_rtt(net)
            added = None if kind == "base" else (rtt[0] - base_rtt[0], rtt[1] - base_rtt[1])
            time.sleep(1.0)  # the condition's first second is not measured: what it settles to is
            t0 = time.monotonic()
            time.sleep(args.phase_s)
            t1 = time.monotonic()
            ev = c.events()
            lost = lost_commands(ev, t0, t1)
            rows.append(Row(name, added, link_figures(ev, t0, t1), len(set().union(*lost.values()))))
            net.loss("b", 0)
            if kind == "delay":
                delay_stats[name] = net.undelay("b")
            time.sleep(args.settle_s)
        report = c.down()
    return rows, part, report, delay_stats


def table(rows: list[Row], rate_hz: float) -> str:
    """The figures of each condition as a markdown table."""
    lines = [f"| condition ({rate_hz:g} Hz) | RTT a-b added | cycles | miss rate | braked axis-periods | "
             "cycle p50 | cycle p99 | worst | commands lost | rate it holds |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        f = r.figures
        added = "-" if r.added_rtt_us is None else " / ".join(f"{x / 1e3:+.2f}" for x in r.added_rtt_us) + " ms"
        lines.append(f"| {r.name} | {added} | {f.cycles} | {100 * f.miss_rate:.2f} % | {f.braked} | "
                     f"{f.p50_us / 1e3:.2f} ms | {f.p99_us / 1e3:.2f} ms | {f.worst_us / 1e3:.1f} ms | {r.lost} | "
                     f"{held_rate(r.name, f)} |")
    return "\n".join(lines)


def held_rate(name: str, f: LinkFigures) -> str:
    """The highest rate whose period leaves 40 % for the loop's work after the cycle's p99 (marble doctor's rule),
    in steps of 25 Hz; "none" on a lossy link: each lost packet stalls its TCP link for a retransmission timeout
    (>= 200 ms, the RTT's p99 shows it), which brakes the axes at any rate."""
    if condition(name)[0] == "loss":
        return "none"
    if not f.p99_us > 0:
        return "-"
    return f"{int(0.6e6 / f.p99_us / 25) * 25} Hz"


def partition_text(p: Partition, partition_s: float) -> str:
    def s(x: float | None) -> str:
        return "never" if x is None else f"{x:.2f} s"

    return (f"partition of host b for {partition_s:g} s: every axis braked {s(p.braked_after_s)} after the cut, "
            f"supervisor in safe stop {s(p.safe_stop_after_s)} after it, top speed while cut off "
            f"{p.max_speed_held_mps:.3f} m/s; after healing: loop on time again {s(p.resumed_after_s)}, supervisor "
            f"ok {s(p.ok_after_s)}; of the {p.sent_during} commands sent while cut off, {p.applied_late} were "
            "acknowledged only after healing (delivered late)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="benchmarks/multihost.py", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rate", type=float, default=250.0, help="axis rate, Hz (default: %(default)s)")
    parser.add_argument("--conditions", default="base,loss1,loss5,delay0,delay0.1,delay0.5,delay2,partition",
                        help="comma-separated, run in this order (default: %(default)s)")
    parser.add_argument("--phase-s", type=float, default=8.0, help="seconds measured per condition "
                        "(default: %(default)s)")
    parser.add_argument("--settle-s", type=float, default=2.0, help="seconds between conditions (default: %(default)s)")
    parser.add_argument("--partition-s", type=float, default=2.0, help="how long b is cut off (default: %(default)s)")
    parser.add_argument("--topology", choices=("mesh", "star"), default="star",
                        help="mesh: a router per host, meshed (the loop's data goes through routers A and B); star: "
                        "one router on host a, as in docs/deploy.md (plant and axes link directly) "
                        "(default: %(default)s)")
    parser.add_argument("--logs", default="out/multihost", help="service logs and the record (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON too")
    args = parser.parse_args(argv)
    reason = netkit.unavailable()
    if reason is not None:
        print(f"multihost: cannot make network namespaces here: {reason}", file=sys.stderr)
        return 2
    rows, part, report, delay_stats = run(args)
    print(f"topology {args.topology}, {args.rate:g} Hz, {args.phase_s:g} s per condition")
    print(table(rows, args.rate))
    if part is not None:
        print(partition_text(part, args.partition_s))
    for name, st in delay_stats.items():
        print(f"{name}: the delay released {st.get('packets', 0):.0f} packets, late against their due time by p50 "
              f"{st.get('late_p50_us', 0):.0f} us, p99 {st.get('late_p99_us', 0):.0f} us")
    print(f"supervisor: collisions {report.get('collisions')}, speed bound violations "
          f"{report.get('speed_bound_violations')}, top speed {report.get('max_speed_mps', 0):.3f} m/s of bound "
          f"{report.get('speed_bound_mps', 0):.3f} m/s, safe stops {report.get('safe_stops')}")
    if args.json:
        print(json.dumps({"rows": [r.__dict__ | {"figures": r.figures.__dict__} for r in rows],
                          "partition": part.__dict__ if part else None, "report": report, "delay": delay_stats}))
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "observe":
        sys.exit(observe_main(*sys.argv[2:5]))
    sys.exit(main())
