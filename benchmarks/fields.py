"""Field evaluation per axis tick against the number of invaders (hills), with the numpy reference beside it.

For N = 1, 10, 100, 1000 invaders, a reach command (a target valley plus one hill per invader) is compiled the
way an axis worker compiles it, and one tick of :func:`marble.services.axis.step.step` (forward kinematics, the summed
field's force, damping, J_i^T F, gravity) is timed, as is :func:`marble.core.fields.force` on its own (the
vectorised reference). The axis uses plain floats below ``VECTOR_THRESHOLD`` components and the vectorised
evaluation from there on; the issue's bar is linear growth and under 100 us per axis at 1,000.

    .venv/bin/python benchmarks/fields.py [--counts 1,10,100,1000] [--repeat 2000]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from marble.core import fields
from marble.core.scalar import VECTOR_THRESHOLD
from marble.messages import types as T
from marble.services.axis.step import AxisParams, compile_command, step
from marble.services.supervisor import policy

X = np.array([0.5, 0.1, 0.6])  # where the reference evaluates the field


def invaders(n: int, seed: int = 0) -> list[T.Invader]:
    rng = np.random.default_rng(seed)
    centres = rng.uniform((-0.8, -0.8, 0.0), (0.8, 0.8, 1.0), (n, 3))
    return [T.Invader(id=i, position=tuple(map(float, c)), velocity=(0.0, 0.0, 0.0), radius=0.05)
            for i, c in enumerate(centres)]


def best_us(fn, repeat: int) -> tuple[float, float]:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    xs = np.array(times) * 1e6
    return float(np.min(xs)), float(np.median(xs))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--counts", default="1,10,100,1000", help="invader counts (default: %(default)s)")
    p.add_argument("--repeat", type=int, default=2000, help="ticks timed per count (default: %(default)s)")
    args = p.parse_args(argv)
    pp = policy.PolicyParams()
    q, qd = np.array([0.2, 0.3, 0.7]), np.array([0.1, -0.1, 0.05])
    qt, qdt = tuple(map(float, q)), tuple(map(float, qd))
    axis = AxisParams(axis=1)
    print(f"{'invaders':>8} {'components':>10} {'path':>8} {'axis tick us (best / median)':>30} "
          f"{'numpy force us':>15} {'tick us per invader':>20}")
    for n in (int(c) for c in args.counts.split(",")):
        cmd, _ = policy.reach_command(1, time.time(), (0.6, 0.2, 0.5), invaders(n), q, qd, pp)
        active = compile_command(cmd, time.monotonic(), axis)
        now = time.monotonic()
        tick = best_us(lambda a=active, t=now: step(a, qt, qdt, t, axis), args.repeat)  # type: ignore[misc]
        ref = best_us(lambda f=active.field.vector: fields.force(f, X), args.repeat)  # type: ignore[misc]
        comps = active.field.n_components
        path = "numpy" if comps >= VECTOR_THRESHOLD else "floats"
        print(f"{n:>8} {comps:>10} {path:>8} {tick[0]:>14.1f} / {tick[1]:>12.1f} {ref[1]:>15.1f} "
              f"{tick[1] / n:>20.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
