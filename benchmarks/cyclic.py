"""The floor the machine sets: a real-time thread that does nothing but wake at every tick (like cyclictest).

A child process at SCHED_FIFO (when permitted), with the CPU wake-up latency held at 0 us as marble's real-time
services do, sleeps to each tick of a ``rate`` Hz clock and records how late it woke. Ticks it wakes more than
one period late are deadlines that no loop on this machine could have met: on a virtual machine they come
from the host taking the vCPU away (steal time), and they bound the miss rate a full loop can reach.

    .venv/bin/python benchmarks/cyclic.py --rate 1000 --seconds 30
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

_ROOT = Path(__file__).resolve().parent.parent
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))
sys.path.insert(0, str(_ROOT / "benchmarks"))
from machine import steal_percent, steal_ticks  # noqa: E402

from marble.tools.doctor.probe import cyclic as _measure  # noqa: E402  (marble doctor's floor: the same code)


def run_cyclic(rate: float = 1000.0, seconds: float = 10.0, priority: int = 50) -> dict[str, Any]:
    """Run the measurement in a child process (its scheduling must not leak into the caller); add steal time."""
    t0, st0 = time.monotonic(), steal_ticks()
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--rate", str(rate), "--seconds",
                          str(seconds), "--priority", str(priority), "--json"], capture_output=True, text=True,
                         check=True, env={**os.environ, "PYTHONPATH": str(_ROOT)})
    r: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    r["steal_pct"] = steal_percent(st0, time.monotonic() - t0)
    return r


def describe(r: dict[str, Any]) -> str:
    return (f"late p50 {r['late_p50_us']:.0f} us, p99 {r['late_p99_us']:.0f}, p99.9 {r['late_p999_us']:.0f}, "
            f"max {r['late_max_us']:.0f}; woke > 1 period late: {r['missed']} of {r['ticks']} "
            f"({100 * r['miss_rate']:.3f} %); steal {r['steal_pct']:.2f} % ({r['scheduling']})")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rate", type=float, default=1000.0, help="ticks per second (default: %(default)s)")
    p.add_argument("--seconds", type=float, default=10.0, help="how long (default: %(default)s)")
    p.add_argument("--priority", type=int, default=50, help="SCHED_FIFO priority, 0 for none (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="measure in this process and print one JSON line")
    args = p.parse_args(argv)
    if args.json:
        print(json.dumps(_measure(args.rate, args.seconds, args.priority)))
        return 0
    print(describe(run_cyclic(args.rate, args.seconds, args.priority)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
