"""The loop's shape over plain Unix datagram sockets in Python: the floor under any Python loop on this machine.

One ping process and N pong processes (the plant and its axes) exchange 100-byte datagrams: at each tick the
ping sends one to every pong, each pong echoes it, and the round trip ends when the last echo is back. The ping
paces itself at the rate on absolute ticks (as the plant does) and runs SCHED_FIFO where permitted, one level
above the pongs (as the plant sits above the axes). No zenoh, no serialisation, no work: what is left is
Python's own cost of a wake-up, a syscall and a datagram.

    .venv/bin/python benchmarks/unixshape.py --rate 1000 --seconds 10 --pongs 3

Prints the round-trip percentiles, the share of round trips longer than a period, and the CPU of the ping and
its pongs together over the measured seconds (cores), as one JSON line with --json. ``run_unixshape`` returns the
same dict for other benchmarks (benchmarks/anatomy.py) to use as their floor.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

PRIORITY = 50  # the pongs; the ping one above


def _fifo(priority: int) -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (PermissionError, OSError):
        return False


def _pong(path: str, ping_path: str) -> None:
    _fifo(PRIORITY)
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.sendto(b"r", ping_path)  # ready
    while True:
        data = s.recv(2048)
        if data == b"q":
            break
        s.sendto(data, ping_path)
    s.close()


def _cpu_s(pids: list[int]) -> float:
    total = 0.0
    for pid in pids:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime
    return total


def run_unixshape(rate: float = 1000.0, seconds: float = 10.0, pongs: int = 3, size: int = 100,
                  warmup_s: float = 1.0) -> dict[str, Any]:
    """Run the shape for ``warmup_s + seconds``; figures are over the last ``seconds``."""
    fifo = _fifo(PRIORITY + 1)
    with tempfile.TemporaryDirectory(prefix="marble-unixshape-") as tmp:
        ping_path = str(Path(tmp) / "ping")
        s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        s.bind(ping_path)
        paths = [str(Path(tmp) / f"pong{i}") for i in range(pongs)]
        children = [subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--pong", p, ping_path])
                    for p in paths]
        try:
            s.settimeout(10.0)
            for _ in paths:
                s.recv(16)
            period = 1.0 / rate
            payload = bytes(size)
            rtts: list[float] = []
            over = 0
            n_warm = int(warmup_s * rate)
            n = n_warm + int(seconds * rate)
            s.settimeout(period * 20)
            t_next = time.perf_counter()
            cpu0 = wall0 = 0.0
            for i in range(n):
                if i == n_warm:
                    cpu0, wall0 = _cpu_s([os.getpid(), *(c.pid for c in children)]), time.perf_counter()
                t_next += period
                pause = t_next - time.perf_counter()
                if pause > 0:
                    time.sleep(pause)
                t0 = time.perf_counter()
                for p in paths:
                    s.sendto(payload, p)
                got = 0
                with contextlib.suppress(TimeoutError):
                    while got < pongs:
                        s.recv(2048)
                        got += 1
                rtt = time.perf_counter() - t0
                if i >= n_warm:
                    rtts.append(rtt)
                    over += got < pongs or rtt > period
            cpu = _cpu_s([os.getpid(), *(c.pid for c in children)]) - cpu0
            wall = time.perf_counter() - wall0
        finally:
            for p in paths:
                with contextlib.suppress(OSError):
                    s.sendto(b"q", p)
            for c in children:
                try:
                    c.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    c.kill()
                    c.wait()
            s.close()
    rtts.sort()

    def pct(q: float) -> float:
        return rtts[min(len(rtts) - 1, int(q * len(rtts)))] * 1e6 if rtts else float("nan")

    return {"shape": f"unix datagram 1->{pongs}->1", "rate_hz": rate, "seconds": seconds, "pongs": pongs,
            "fifo": fifo, "p50_us": pct(0.5), "p99_us": pct(0.99), "over_period": over / max(1, len(rtts)),
            "cpu_cores": cpu / max(wall, 1e-9), "round_trips": len(rtts)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rate", type=float, default=1000.0, help="round trips per second (default: %(default)s)")
    parser.add_argument("--seconds", type=float, default=10.0, help="measured seconds (default: %(default)s)")
    parser.add_argument("--pongs", type=int, default=3, help="pong processes (default: %(default)s)")
    parser.add_argument("--size", type=int, default=100, help="payload bytes (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON line")
    parser.add_argument("--pong", nargs=2, metavar=("PATH", "PING_PATH"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.pong:
        _pong(*args.pong)
        return 0
    r = run_unixshape(args.rate, args.seconds, args.pongs, args.size)
    if args.json:
        print(json.dumps(r))
    else:
        print(f"{r['shape']} at {r['rate_hz']:g} Hz for {r['seconds']:g} s (SCHED_FIFO: {r['fifo']}): "
              f"RTT p50 {r['p50_us']:.0f} us, p99 {r['p99_us']:.0f} us, over a period {100 * r['over_period']:.2f} %, "
              f"CPU {100 * r['cpu_cores']:.0f} % of a core (all {1 + r['pongs']} processes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
