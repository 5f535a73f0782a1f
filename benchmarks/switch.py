"""What one wake-up costs on this machine: a one-byte pipe ping-pong between two processes and between two threads.

Every hop of the loop (plant -> axis, axis -> plant) is one thread of one process waking another process's thread.
This measures the cheapest such hop the kernel offers, without zenoh: a byte written to a pipe wakes a reader
blocked in ``read``. Four placements: two processes on one CPU (each hop is a context switch between address
spaces), two processes on two CPUs (each hop wakes the other CPU), and the same for two threads of one process
(no address-space switch). On a virtual machine whose guest page tables are managed by the host, switching
address spaces costs far more than on bare metal, and the loop pays it on every hop.

    .venv/bin/python benchmarks/switch.py [--count 20000]
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import nearest_rank


def _echo(rfd: int, wfd: int, n: int, cpu: int | None) -> None:
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    for _ in range(n):
        os.write(wfd, os.read(rfd, 1))


def ping_pong(count: int, *, threads: bool, cpus: tuple[int, int] | None) -> dict[str, float]:
    """Round trips of one byte through two pipes; us per round trip (p50, p99) and per hop (p50 / 2)."""
    warm = count // 10
    a_r, a_w = os.pipe()  # ping
    b_r, b_w = os.pipe()  # pong
    n = count + warm
    echo_cpu = None if cpus is None else cpus[1]
    child = worker = None
    if threads:
        worker = threading.Thread(target=_echo, args=(a_r, b_w, n, echo_cpu), daemon=True)
        worker.start()
    else:
        child = os.fork()
        if child == 0:
            try:
                _echo(a_r, b_w, n, echo_cpu)
            finally:
                os._exit(0)
    before = os.sched_getaffinity(0)
    if cpus is not None:
        os.sched_setaffinity(0, {cpus[0]})
    rtts = []
    try:
        for i in range(n):
            t = time.perf_counter_ns()
            os.write(a_w, b"x")
            os.read(b_r, 1)
            if i >= warm:
                rtts.append(time.perf_counter_ns() - t)
    finally:
        os.sched_setaffinity(0, before)
        if child is not None:
            os.waitpid(child, 0)
        if worker is not None:
            worker.join()
        for fd in (a_r, a_w, b_r, b_w):
            os.close(fd)
    rtts.sort()
    p50 = nearest_rank(rtts, 0.5) / 1000
    return {"rtt_p50_us": p50, "rtt_p99_us": nearest_rank(rtts, 0.99) / 1000, "hop_us": p50 / 2}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--count", type=int, default=20000, help="measured round trips per placement (default: %(default)s)")
    args = p.parse_args(argv)
    two = (0, 1) if len(os.sched_getaffinity(0)) > 1 else None
    placements = [("processes, one CPU", False, (0, 0)), ("threads, one CPU", True, (0, 0))]
    if two is not None:
        placements += [("processes, two CPUs", False, two), ("threads, two CPUs", True, two)]
    print(f"{'placement':<22} {'RTT p50 us':>10} {'p99':>7} {'one hop us':>10}")
    for name, threads, cpus in placements:
        r = ping_pong(args.count, threads=threads, cpus=cpus)
        print(f"{name:<22} {r['rtt_p50_us']:>10.1f} {r['rtt_p99_us']:>7.1f} {r['hop_us']:>10.1f}", flush=True)
    print("(a one-byte pipe ping-pong; a hop is one blocked reader woken by a write)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
