"""Round-trip time of a ping-pong between processes, peer to peer on loopback.

The ping side (this process) listens on tcp/127.0.0.1:<free port>; the pong side (a child process) connects
to it, and echoes each ping from inside its subscriber callback. Both use `BusConfig.to_zenoh_json`, so the
zenoh settings are the ones marble runs with.

    python benchmarks/pingpong.py --count 2000 --size 100 [--lowlatency] [--via bus] [--direct] [--pongs 3]

`--via zenoh` (default) is bare zenoh: the floor any marble loop sits on. `--via bus` runs the same exchange
through `marble.runtime` (ZenohBus), to see what the wrapper costs. `--direct` (bare zenoh only)
runs the callbacks on zenoh's network thread instead of a Python thread per subscriber. `--pongs N` is the
loop's shape: one ping answered by N pong processes (marble's plant and its three axes), and a round trip ends
when the last pong is back. `--as-loop` runs both sides the way marble's loop runs: marble's zenoh runtime (one
thread per process), callbacks on that thread, SCHED_FIFO (the ping one level above the pongs, as the plant sits
above the axes) where permitted, and the CPU wake-up latency held at 0 us. `run_pingpong` returns the figures
as a dict for other benchmarks to use as a baseline.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

_ROOT = Path(__file__).resolve().parent.parent
if str(_ROOT) not in sys.path:  # allow `python benchmarks/pingpong.py` from a checkout
    sys.path.insert(0, str(_ROOT))

sys.path.insert(0, str(_ROOT / "benchmarks"))
from machine import nearest_rank  # noqa: E402

from marble.runtime.config import BusConfig, free_port  # noqa: E402

_AS_LOOP_ENV = "MARBLE_PINGPONG_AS_LOOP"  # set in an --as-loop ping process: its pongs run as the loop's too
AS_LOOP_PRIORITY = 50  # the pongs; the ping one above (marble up's default --rt-priority for the axes)
PING_KEY = "bench/pingpong/ping"
PONG_KEY = "bench/pingpong/pong"
READY_KEY = "bench/pingpong/ready"


def percentiles_us(rtts_ns: list[int]) -> dict[str, float]:
    xs = sorted(rtts_ns)
    return {f"{name}_us": nearest_rank(xs, p) / 1000.0
            for name, p in (("p50", 0.50), ("p90", 0.90), ("p99", 0.99), ("p999", 0.999), ("max", 1.0))}


def _zenoh_config(cfg: BusConfig) -> Any:
    import zenoh

    return zenoh.Config.from_json5(json.dumps(cfg.to_zenoh_json()))


def _as_loop(priority: int) -> None:
    """This process as one of marble's real-time services (see the module's doc); before any zenoh session."""
    from marble.runtime.service import hold_cpu_wake_latency, try_realtime
    from marble.runtime.zenoh_bus import RUNTIME_DEFAULT

    os.environ.setdefault("ZENOH_RUNTIME", RUNTIME_DEFAULT)
    try_realtime(priority)
    hold_cpu_wake_latency()


def _pong(connect: str, lowlatency: bool, via: str, direct: bool, index: int = 0) -> None:
    cfg = BusConfig(mode="peer", connect=(connect,), lowlatency=lowlatency)
    pong_key, ready_key = f"{PONG_KEY}/{index}", f"{READY_KEY}/{index}"
    if via == "bus":
        from marble.runtime import open_bus

        bus = open_bus(cfg)
        try:
            bus_pub = bus.publisher(pong_key, realtime=True)
            bus.subscribe(PING_KEY, lambda s: bus_pub.put(s.payload, encoding=s.encoding))
            bus.declare_token(ready_key)
            sys.stdin.read()  # parent closes stdin when done
        finally:
            bus.close()
        return
    import zenoh

    session = zenoh.open(_zenoh_config(cfg))
    try:
        pub = session.declare_publisher(
            pong_key,
            express=True,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
        )
        echo: zenoh.handlers.Callback[zenoh.Sample] = zenoh.handlers.Callback(
            lambda s: pub.put(s.payload), indirect=not direct
        )
        sub = session.declare_subscriber(PING_KEY, echo)
        token = session.liveliness().declare_token(ready_key)
        sys.stdin.read()
        token.undeclare()
        sub.undeclare()
    finally:
        session.close()


class _PingSide:
    """Sends a ping, waits for all ``pongs`` answers: `rtt_ns(payload)`, from just before the put to the callback
    of the last answer; None when they did not all come back within the timeout."""

    def __init__(self, cfg: BusConfig, via: str, direct: bool, pongs: int = 1) -> None:
        self.via = via
        self.pongs = pongs
        self._reply = threading.Event()
        self._ready = threading.Event()
        self._lock = threading.Lock()
        self._answered = 0
        self._t_done = 0
        self._alive: set[str] = set()
        if via == "bus":
            from marble.runtime import open_bus

            self._bus = open_bus(cfg)
            self._bus.subscribe(f"{PONG_KEY}/*", lambda _s: self._on_pong())
            self._bus.watch_liveliness(f"{READY_KEY}/*", self._on_ready)
            self._pub = self._bus.publisher(PING_KEY, realtime=True)
        else:
            import zenoh

            self._session = zenoh.open(_zenoh_config(cfg))
            on_pong: zenoh.handlers.Callback[zenoh.Sample] = zenoh.handlers.Callback(
                lambda _s: self._on_pong(), indirect=not direct
            )
            self._zsub = self._session.declare_subscriber(f"{PONG_KEY}/*", on_pong)
            self._zwatch = self._session.liveliness().declare_subscriber(
                f"{READY_KEY}/*", lambda s: self._on_ready(str(s.key_expr), s.kind == zenoh.SampleKind.PUT),
                history=True,
            )
            self._zpub = self._session.declare_publisher(
                PING_KEY,
                express=True,
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME,
            )

    def _on_pong(self) -> None:
        t = time.perf_counter_ns()
        with self._lock:
            self._answered += 1
            if self._answered == self.pongs:
                self._t_done = t
                self._reply.set()

    def _on_ready(self, key: str, alive: bool) -> None:
        with self._lock:
            if alive:
                self._alive.add(key)
            else:
                self._alive.discard(key)
            if len(self._alive) >= self.pongs:
                self._ready.set()

    def wait_ready(self, timeout_s: float) -> bool:
        return self._ready.wait(timeout_s)

    def rtt_ns(self, payload: bytes, timeout_s: float = 1.0) -> int | None:
        with self._lock:
            self._answered = 0
            self._reply.clear()
        t0 = time.perf_counter_ns()
        if self.via == "bus":
            self._pub.put(payload)
        else:
            self._zpub.put(payload)
        if not self._reply.wait(timeout_s):
            return None
        return self._t_done - t0  # ends in the callback, where marble's plant stamps an effort's arrival

    def close(self) -> None:
        if self.via == "bus":
            self._bus.close()
        else:
            self._zsub.undeclare()
            self._zwatch.undeclare()
            self._session.close()


def run_pingpong(
    count: int = 2000,
    size: int = 100,
    lowlatency: bool = False,
    *,
    via: str = "zenoh",
    direct: bool = False,
    warmup: int = 200,
    period_s: float = 0.0,
    transport: str = "tcp",
    pongs: int = 1,
    as_loop: bool = False,
) -> dict[str, Any]:
    """Run `warmup + count` round trips; figures are over the last `count`.

    Returns {"count", "size", "lowlatency", "via", "direct", "pongs", "lost", "p50_us", "p90_us", "p99_us",
    "p999_us", "max_us", "mean_us", "over_period"}. `period_s` > 0 spaces pings (as a periodic control loop
    would) instead of sending the next one as soon as the pong is back; `over_period` is then the fraction of
    round trips (lost ones included) that took longer than the period: the deadlines a loop doing nothing but
    this exchange would have missed. `pongs` > 1: each ping is answered by that many pong processes.
    `as_loop`: marble's loop settings (the module's doc); the ping side then runs in a process of its own, since
    zenoh chooses its runtime once per process.
    """
    if pongs < 1:
        raise ValueError(f"pongs must be at least 1, got {pongs}")
    if as_loop:
        argv = [sys.executable, str(Path(__file__).resolve()), "--as-loop", "--json", "--count", str(count),
                "--size", str(size), "--via", via, "--warmup", str(warmup), "--period-ms", str(period_s * 1000.0),
                "--transport", transport, "--pongs", str(pongs)]
        argv += ["--lowlatency"] if lowlatency else []
        out = subprocess.run(argv, capture_output=True, text=True, check=False,
                             env={**os.environ, "PYTHONPATH": str(_ROOT)})
        if out.returncode != 0:
            raise RuntimeError(f"the ping-pong process failed ({out.returncode}): {out.stderr.strip()[-500:]}")
        return dict(json.loads(out.stdout.strip().splitlines()[-1]))
    if via not in ("zenoh", "bus"):
        raise ValueError(f"via must be 'zenoh' or 'bus', got {via!r}")
    if transport == "tcp":
        endpoint = f"tcp/127.0.0.1:{free_port()}"
    elif transport == "unixsock":
        endpoint = f"unixsock-stream//tmp/marble-pingpong-{os.getpid()}.sock"
    else:
        raise ValueError(f"transport must be 'tcp' or 'unixsock', got {transport!r}")
    ping = _PingSide(BusConfig(mode="peer", listen=(endpoint,), lowlatency=lowlatency), via, direct, pongs)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--pong", endpoint, "--via", via]
    cmd += ["--lowlatency"] if lowlatency else []
    cmd += ["--direct"] if direct else []
    cmd += ["--as-loop"] if os.environ.get(_AS_LOOP_ENV) else []
    children = [
        subprocess.Popen([*cmd, "--pong-index", str(i)], stdin=subprocess.PIPE,
                         env={**os.environ, "PYTHONPATH": str(_ROOT)})
        for i in range(pongs)
    ]
    rtts: list[int] = []
    lost = 0
    try:
        if not ping.wait_ready(10.0 + 5.0 * pongs):
            raise RuntimeError(f"{pongs} pong process(es) did not come up within {10 + 5 * pongs} s")
        payload = bytes(size)
        for i in range(warmup + count):
            rtt = ping.rtt_ns(payload)
            if i >= warmup:
                if rtt is None:
                    lost += 1
                else:
                    rtts.append(rtt)
            if period_s > 0:
                time.sleep(period_s)
    finally:
        for child in children:
            assert child.stdin is not None
            child.stdin.close()
        for child in children:
            try:
                child.wait(timeout=10)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
        ping.close()
    period_ns = period_s * 1e9
    over = lost + sum(1 for r in rtts if r > period_ns) if period_s > 0 else 0
    result: dict[str, Any] = {
        "count": count,
        "size": size,
        "lowlatency": lowlatency,
        "via": via,
        "direct": direct,
        "transport": transport,
        "pongs": pongs,
        "as_loop": bool(os.environ.get(_AS_LOOP_ENV)),
        "lost": lost,
        **percentiles_us(rtts),
        "mean_us": (sum(rtts) / len(rtts) / 1000.0) if rtts else float("nan"),
        "over_period": over / count if period_s > 0 else float("nan"),
    }
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--count", type=int, default=2000, help="measured round trips (default: %(default)s)")
    parser.add_argument("--size", type=int, default=100, help="payload bytes (default: %(default)s)")
    parser.add_argument("--lowlatency", action="store_true", help="zenoh low-latency transport on both sides")
    parser.add_argument("--via", choices=("zenoh", "bus"), default="zenoh", help="bare zenoh or marble's bus")
    parser.add_argument(
        "--direct", action="store_true", help="run callbacks on zenoh's network thread (indirect=False)"
    )
    parser.add_argument("--warmup", type=int, default=200, help="round trips not measured (default: %(default)s)")
    parser.add_argument("--period-ms", type=float, default=0.0, help="pause between pings (default: none)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON line")
    parser.add_argument("--transport", choices=("tcp", "unixsock"), default="tcp",
                        help="link between the two processes: TCP on 127.0.0.1 or a unix socket in /tmp")
    parser.add_argument("--pongs", type=int, default=1,
                        help="pong processes answering each ping (3: the loop's plant and three axes)")
    parser.add_argument("--as-loop", action="store_true",
                        help="run as marble's loop does: its zenoh runtime, callbacks on zenoh's thread, SCHED_FIFO "
                             "where permitted, CPU wake-up latency held at 0 us")
    parser.add_argument("--pong", metavar="ENDPOINT", help=argparse.SUPPRESS)
    parser.add_argument("--pong-index", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.as_loop:
        _as_loop(AS_LOOP_PRIORITY if args.pong else AS_LOOP_PRIORITY + 1)
        os.environ[_AS_LOOP_ENV] = "1"
        args.direct = True
    if args.pong:
        _pong(args.pong, args.lowlatency, args.via, args.direct, args.pong_index)
        return 0
    r = run_pingpong(
        args.count,
        args.size,
        args.lowlatency,
        via=args.via,
        direct=args.direct,
        warmup=args.warmup,
        period_s=args.period_ms / 1000.0,
        transport=args.transport,
        pongs=args.pongs,
    )
    if args.json:
        print(json.dumps(r))
    else:
        print(
            f"via={r['via']} transport={r['transport']} lowlatency={r['lowlatency']} direct={r['direct']} "
            f"pongs={r['pongs']} as_loop={r['as_loop']} size={r['size']} B "
            f"count={r['count']} lost={r['lost']}\n"
            f"RTT us: p50 {r['p50_us']:.0f}  p90 {r['p90_us']:.0f}  p99 {r['p99_us']:.0f}  "
            f"max {r['max_us']:.0f}  mean {r['mean_us']:.0f}"
            + (f"\nlonger than the {args.period_ms:g} ms period: {100 * r['over_period']:.3f} %"
               if args.period_ms > 0 else "")
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
