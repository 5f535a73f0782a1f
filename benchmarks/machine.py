"""What the benchmarks share: the hypervisor's steal time, the CPU used by a process tree, percentiles, the
best mean time of a call."""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

import psutil

from marble.runtime.service import steal_ticks
from marble.tools.soak.data import nearest_rank, service_name

__all__ = ["TreeCpu", "best_us", "micro_args", "nearest_rank", "steal_percent", "steal_ticks"]


def micro_args(doc: str, argv: list[str] | None, repeat: int, what: str = "calls") -> argparse.Namespace:
    """A micro-benchmark's command line: ``--help`` from its docstring ``doc``, ``--repeat`` (``what`` per timing
    round, ``repeat`` by default)."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0], epilog=doc,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeat", type=int, default=repeat, help=f"{what} per timing round (default: %(default)s)")
    return p.parse_args(argv)


def best_us(fn: Callable[[], object], repeat: int, rounds: int = 5) -> float:
    """The best of ``rounds`` mean times over ``repeat`` calls (us per call)."""
    best = float("inf")
    for _ in range(rounds):
        t = time.perf_counter()
        for _ in range(repeat):
            fn()
        best = min(best, (time.perf_counter() - t) / repeat * 1e6)
    return best


def steal_percent(ticks_before: int, wall_s: float) -> float:
    """Percent of the machine's CPU time the hypervisor took since ``ticks_before`` (``steal_ticks()``)."""
    return 100.0 * (steal_ticks() - ticks_before) / os.sysconf("SC_CLK_TCK") / max(wall_s, 1e-9) / (os.cpu_count() or 1)


class TreeCpu:
    """CPU seconds of processes and all their descendants, sampled while they run (a process that exits keeps
    its last sample). ``sample()`` every half second or so; the top processes count as "supervisor"."""

    def __init__(self, *top_pids: int) -> None:
        self._tops = [psutil.Process(pid) for pid in top_pids]
        self._cpu: dict[int, tuple[str, float, float]] = {}  # pid: (service, CPU seconds, seconds alive)

    def sample(self) -> None:
        for top in self._tops:
            try:
                family = [top, *top.children(recursive=True)]
            except psutil.Error:
                continue
            for p in family:
                try:
                    t = p.cpu_times()
                    name = "supervisor" if p.pid == top.pid else service_name(p.cmdline()) or p.name()
                    self._cpu[p.pid] = (name, t.user + t.system, time.time() - p.create_time())
                except psutil.Error:
                    pass

    def percent_by_service(self) -> dict[str, float]:
        """Percent of one core per service, over each process's life (the last process of a name wins)."""
        return {name: round(100.0 * cpu / max(alive, 1e-9), 1)
                for name, cpu, alive in sorted(self._cpu.values())}

    def cores(self, wall_s: float) -> float:
        """All the processes together, in cores, over ``wall_s``."""
        return sum(cpu for _, cpu, _ in self._cpu.values()) / max(wall_s, 1e-9)
