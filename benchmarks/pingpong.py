"""Round-trip time of a ping-pong between two processes, peer to peer on loopback.

The ping side (this process) listens on tcp/127.0.0.1:<free port>; the pong side (a child process) connects
to it, and echoes each ping from inside its subscriber callback. Both use `BusConfig.to_zenoh_json`, so the
zenoh settings are the ones marble runs with.

    python benchmarks/pingpong.py --count 2000 --size 100 [--lowlatency] [--via bus] [--direct]

`--via zenoh` (default) is bare zenoh: the floor any marble loop sits on. `--via bus` runs the same exchange
through `marble.runtime` (ZenohBus + Latest), to see what the wrapper costs. `--direct` (bare zenoh only)
runs the callbacks on zenoh's network thread instead of a Python thread per subscriber. `run_pingpong` returns the
figures as a dict for other benchmarks to use as a baseline.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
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

from marble.runtime.config import BusConfig  # noqa: E402

PING_KEY = "bench/pingpong/ping"
PONG_KEY = "bench/pingpong/pong"
READY_KEY = "bench/pingpong/ready"


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def percentiles_us(rtts_ns: list[int]) -> dict[str, float]:
    xs = sorted(rtts_ns)
    return {f"{name}_us": nearest_rank(xs, p) / 1000.0
            for name, p in (("p50", 0.50), ("p90", 0.90), ("p99", 0.99), ("max", 1.0))}


def _zenoh_config(cfg: BusConfig) -> Any:
    import zenoh

    return zenoh.Config.from_json5(json.dumps(cfg.to_zenoh_json()))


def _pong(connect: str, lowlatency: bool, via: str, direct: bool) -> None:
    cfg = BusConfig(mode="peer", connect=(connect,), lowlatency=lowlatency)
    if via == "bus":
        from marble.runtime.zenoh_bus import open_bus

        bus = open_bus(cfg)
        try:
            bus_pub = bus.publisher(PONG_KEY, realtime=True)
            bus.subscribe(PING_KEY, lambda s: bus_pub.put(s.payload, encoding=s.encoding))
            bus.declare_token(READY_KEY)
            sys.stdin.read()  # parent closes stdin when done
        finally:
            bus.close()
        return
    import zenoh

    session = zenoh.open(_zenoh_config(cfg))
    try:
        pub = session.declare_publisher(
            PONG_KEY,
            express=True,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
        )
        echo: zenoh.handlers.Callback[zenoh.Sample] = zenoh.handlers.Callback(
            lambda s: pub.put(s.payload), indirect=not direct
        )
        sub = session.declare_subscriber(PING_KEY, echo)
        token = session.liveliness().declare_token(READY_KEY)
        sys.stdin.read()
        token.undeclare()
        sub.undeclare()
    finally:
        session.close()


class _PingSide:
    """Sends a ping, waits for its pong: `rtt_ns(payload)`; None when no pong came within the timeout."""

    def __init__(self, cfg: BusConfig, via: str, direct: bool) -> None:
        self.via = via
        self._reply = threading.Event()
        self._ready = threading.Event()
        if via == "bus":
            from marble.runtime.bus import Latest, Sample
            from marble.runtime.zenoh_bus import open_bus

            self._bus = open_bus(cfg)
            self._latest: Latest[Sample] = Latest()
            self._bus.subscribe(PONG_KEY, self._latest)
            self._bus.watch_liveliness(READY_KEY, self._on_ready)
            self._pub = self._bus.publisher(PING_KEY, realtime=True)
        else:
            import zenoh

            self._session = zenoh.open(_zenoh_config(cfg))
            on_pong: zenoh.handlers.Callback[zenoh.Sample] = zenoh.handlers.Callback(
                lambda _s: self._reply.set(), indirect=not direct
            )
            self._zsub = self._session.declare_subscriber(PONG_KEY, on_pong)
            self._zwatch = self._session.liveliness().declare_subscriber(
                READY_KEY, lambda _s: self._ready.set(), history=True
            )
            self._zpub = self._session.declare_publisher(
                PING_KEY,
                express=True,
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME,
            )

    def _on_ready(self, _key: str, alive: bool) -> None:
        if alive:
            self._ready.set()

    def wait_ready(self, timeout_s: float) -> bool:
        return self._ready.wait(timeout_s)

    def rtt_ns(self, payload: bytes, timeout_s: float = 1.0) -> int | None:
        if self.via == "bus":
            self._latest.take()
            t0 = time.perf_counter_ns()
            self._pub.put(payload)
            got = self._latest.wait(timeout_s)
            t1 = time.perf_counter_ns()
            return t1 - t0 if got is not None else None
        self._reply.clear()
        t0 = time.perf_counter_ns()
        self._zpub.put(payload)
        ok = self._reply.wait(timeout_s)
        t1 = time.perf_counter_ns()
        return t1 - t0 if ok else None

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
) -> dict[str, Any]:
    """Run `warmup + count` round trips; figures are over the last `count`.

    Returns {"count", "size", "lowlatency", "via", "direct", "lost", "p50_us", "p90_us", "p99_us",
    "max_us", "mean_us"}. `period_s` > 0 spaces pings (as a periodic control loop would) instead of
    sending the next one as soon as the pong is back.
    """
    if via not in ("zenoh", "bus"):
        raise ValueError(f"via must be 'zenoh' or 'bus', got {via!r}")
    if transport == "tcp":
        endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    elif transport == "unixsock":
        endpoint = f"unixsock-stream//tmp/marble-pingpong-{os.getpid()}.sock"
    else:
        raise ValueError(f"transport must be 'tcp' or 'unixsock', got {transport!r}")
    ping = _PingSide(BusConfig(mode="peer", listen=(endpoint,), lowlatency=lowlatency), via, direct)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--pong", endpoint, "--via", via]
    cmd += ["--lowlatency"] if lowlatency else []
    cmd += ["--direct"] if direct else []
    child = subprocess.Popen(cmd, stdin=subprocess.PIPE, env={**os.environ, "PYTHONPATH": str(_ROOT)})
    rtts: list[int] = []
    lost = 0
    try:
        if not ping.wait_ready(10.0):
            raise RuntimeError("pong process did not come up within 10 s")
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
        assert child.stdin is not None
        child.stdin.close()
        try:
            child.wait(timeout=10)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
        ping.close()
    result: dict[str, Any] = {
        "count": count,
        "size": size,
        "lowlatency": lowlatency,
        "via": via,
        "direct": direct,
        "transport": transport,
        "lost": lost,
        **percentiles_us(rtts),
        "mean_us": (sum(rtts) / len(rtts) / 1000.0) if rtts else float("nan"),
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
    parser.add_argument("--pong", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.pong:
        _pong(args.pong, args.lowlatency, args.via, args.direct)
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
    )
    if args.json:
        print(json.dumps(r))
    else:
        print(
            f"via={r['via']} transport={r['transport']} lowlatency={r['lowlatency']} direct={r['direct']} "
            f"size={r['size']} B "
            f"count={r['count']} lost={r['lost']}\n"
            f"RTT us: p50 {r['p50_us']:.0f}  p90 {r['p90_us']:.0f}  p99 {r['p99_us']:.0f}  "
            f"max {r['max_us']:.0f}  mean {r['mean_us']:.0f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
