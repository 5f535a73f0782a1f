"""The two floors ``marble doctor`` measures, each in child processes so that the caller's scheduling is untouched.

    python -m marble.tools.doctor.probe cyclic --rates 500,1000 --seconds 2   # one JSON line, a list
    python -m marble.tools.doctor.probe shape --rates 500,1000 --seconds 2    # the same (starts 3 pongs once)

Both run the way marble's real-time services run: SCHED_FIFO where permitted (the ping one level above the pongs,
as the plant sits above the axes) and the CPU wake-up latency held at 0 us. The shape goes over marble's own bus
(peer to peer, realtime publishers, callbacks on zenoh's thread): what the plant and three axes cost with no work.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import sys
import threading
import time
from typing import Any

from marble.runtime.config import BusConfig, free_port

PRIORITY = 50  # the pongs (the axes' default --rt-priority); the ping and the cyclic thread one above
KEY = "marble/doctor/{run}"


def _realtime(priority: int) -> str:
    from marble.runtime.service import hold_cpu_wake_latency, try_realtime

    return f"{try_realtime(priority)}, {hold_cpu_wake_latency()}"


def _quantile_us(xs: list[float], p: float) -> float:
    if not xs:
        return float("nan")
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, round(p * len(s) + 0.5) - 1))] * 1e6


def cyclic(rate_hz: float, seconds: float, priority: int = PRIORITY + 1) -> dict[str, Any]:
    """Wake at every tick of a ``rate_hz`` clock for ``seconds``; how late each wake-up was."""
    scheduling = _realtime(priority)
    gc.disable()
    h = 1.0 / rate_hz
    n = max(1, round(seconds * rate_hz))
    late = [0.0] * n
    t0 = time.perf_counter()
    for k in range(n):
        tick = t0 + (k + 1) * h
        pause = tick - time.perf_counter()
        if pause > 0:
            time.sleep(pause)
        late[k] = time.perf_counter() - tick
    missed = sum(1 for x in late if x > h)
    return {"rate": rate_hz, "seconds": seconds, "ticks": n, "scheduling": scheduling, "missed": missed,
            "miss_rate": missed / n, "late_p50_us": _quantile_us(late, 0.5), "late_p99_us": _quantile_us(late, 0.99),
            "late_p999_us": _quantile_us(late, 0.999), "late_max_us": max(late) * 1e6}


def pong(connect: str, run: str, index: int, priority: int = PRIORITY) -> None:
    """Echo every ping on this pong's key from inside the callback, until stdin closes."""
    _realtime(priority)
    from marble.runtime import open_bus

    key = KEY.format(run=run)
    bus = open_bus(BusConfig(mode="peer", connect=(connect,)))
    try:
        pub = bus.publisher(f"{key}/pong/{index}", realtime=True)
        bus.subscribe(f"{key}/ping", lambda s: pub.put(s.payload), realtime=True)
        bus.declare_token(f"{key}/ready/{index}")
        sys.stdin.read()
    finally:
        bus.close()


def shape(rates_hz: list[float], seconds: float, pongs: int = 3, priority: int = PRIORITY + 1,
          warmup_s: float = 0.3) -> list[dict[str, Any]]:
    """At each rate in turn (the same pong processes), one ping per period answered by ``pongs`` processes; a round
    trip ends at the last answer. A period whose answers are not all in by the next tick is a miss."""
    from marble.runtime import open_bus

    scheduling = _realtime(priority)  # before the bus: zenoh's threads, which run the callbacks, inherit it
    run = f"p{os.getpid()}"
    key = KEY.format(run=run)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = open_bus(BusConfig(mode="peer", listen=(endpoint,)))
    children: list[subprocess.Popen[bytes]] = []
    try:
        ready: set[str] = set()
        all_ready = threading.Event()

        def on_ready(k: str, alive: bool) -> None:
            if alive:
                ready.add(k)
                if len(ready) >= pongs:
                    all_ready.set()

        bus.watch_liveliness(f"{key}/ready/*", on_ready)
        lock = threading.Lock()
        answered = {"seq": -1, "n": 0, "t": 0.0}
        done = threading.Event()

        def on_pong(s: Any) -> None:
            seq = int.from_bytes(s.payload[:8], "little")
            now = time.perf_counter()
            with lock:
                if seq == answered["seq"]:
                    answered["n"] += 1
                    if answered["n"] == pongs:
                        answered["t"] = now
                        done.set()

        bus.subscribe(f"{key}/pong/*", on_pong, realtime=True)
        pub = bus.publisher(f"{key}/ping", realtime=True)
        argv = [sys.executable, "-m", "marble.tools.doctor.probe", "pong", "--connect", endpoint, "--run", run]
        children = [subprocess.Popen([*argv, "--index", str(i)], stdin=subprocess.PIPE) for i in range(pongs)]
        if not all_ready.wait(60.0):
            raise RuntimeError(f"the {pongs} pong processes did not come up within 60 s")
        results = [_paced(rate, seconds, warmup_s, pongs, pub, lock, answered, done) for rate in rates_hz]
        for r in results:
            r["scheduling"] = scheduling
        return results
    finally:
        for c in children:
            if c.stdin is not None:
                c.stdin.close()
        for c in children:
            try:
                c.wait(10)
            except subprocess.TimeoutExpired:
                c.kill()
                c.wait()
        bus.close()


def _paced(rate_hz: float, seconds: float, warmup_s: float, pongs: int, pub: Any, lock: threading.Lock,
           answered: dict[str, Any], done: threading.Event) -> dict[str, Any]:
    gc.disable()
    h = 1.0 / rate_hz
    n_warm, n = round(warmup_s * rate_hz), max(2, round(seconds * rate_hz))
    filler = bytes(92)  # ~100 B, a state's size
    rtts: list[float] = []
    missed = 0
    t0 = time.perf_counter()
    t_sent = 0.0
    for k in range(n_warm + n):
        tick = t0 + k * h
        pause = tick - time.perf_counter()
        if pause > 0:
            time.sleep(pause)
        if k > 0 and k - 1 >= n_warm:  # judge the previous period at this tick
            if done.is_set():
                rtt = answered["t"] - t_sent
                rtts.append(rtt)
                missed += rtt > h
            else:
                missed += 1
        with lock:
            answered["seq"], answered["n"] = k, 0
            done.clear()
        t_sent = time.perf_counter()
        pub.put(k.to_bytes(8, "little") + filler)
    gc.enable()
    time.sleep(0.05)  # the last answers, before the next rate's sequence numbers start again
    judged = n - 1
    return {"rate": rate_hz, "seconds": seconds, "pongs": pongs, "periods": judged, "missed": missed,
            "miss_rate": missed / judged, "rtt_p50_us": _quantile_us(rtts, 0.5), "rtt_p99_us": _quantile_us(rtts, 0.99),
            "rtt_max_us": max(rtts) * 1e6 if rtts else float("nan")}


def measure(kind: str, rates_hz: list[float], seconds: float) -> list[dict[str, Any]]:
    """Run one kind of measurement at every rate, in one child process (its real-time scheduling must not leak into
    the caller)."""
    argv = [sys.executable, "-m", "marble.tools.doctor.probe", kind, "--rates", ",".join(map(repr, rates_hz)),
            "--seconds", repr(seconds)]
    out = subprocess.run(argv, capture_output=True, text=True, timeout=120 + 3 * seconds * len(rates_hz))
    if out.returncode != 0:
        raise RuntimeError(f"the {kind} probe failed (exit {out.returncode}): {out.stderr.strip()[-500:]}")
    result: list[dict[str, Any]] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m marble.tools.doctor.probe", description=__doc__)
    p.add_argument("kind", choices=("cyclic", "shape", "pong"))
    p.add_argument("--rates", type=lambda s: [float(x) for x in s.split(",")], default=[1000.0])
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--connect", default="")
    p.add_argument("--run", default="")
    p.add_argument("--index", type=int, default=0)
    args = p.parse_args(argv)
    if args.kind == "pong":
        pong(args.connect, args.run, args.index)
        return 0
    if args.kind == "cyclic":
        result = [cyclic(rate, args.seconds) for rate in args.rates]
    else:
        result = shape(args.rates, args.seconds)
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
