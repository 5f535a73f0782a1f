"""Cost of one plant period: the Exudyn arm with and without a wall, and a bare numpy RK4 point mass.

Run:  .venv/bin/python benchmarks/plant_step.py --steps 5000

Each case runs ``--repeat`` blocks of ``--steps`` periods and prints the best and the median block in µs
per step (the best is the cost, the median shows the machine's noise). "step" is ``ArmPlant.step`` alone;
"loop" adds what a 1 kHz plant service does every period: read q, qd, x_ee, v_ee (and the contact force).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from marble.core.arm import gravity_effort
from marble.services.plant.model import ArmPlant, WallSpec

WALL_X_M = 0.8


def _time_blocks(run_block: Callable[[int], None], steps: int, repeat: int) -> tuple[float, float]:
    per_step_us = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        run_block(steps)
        per_step_us.append((time.perf_counter() - t0) / steps * 1e6)
    return min(per_step_us), statistics.median(per_step_us)


def _plant_cases(with_wall: bool) -> tuple[Callable[[int], None], Callable[[int], None]]:
    if with_wall:  # pressed against the wall with 20 N, so the contact law is active at every stage
        wall = WallSpec(normal=(-1.0, 0.0, 0.0), offset_m=-WALL_X_M, stiffness_n_per_m=1e5)
        plant = ArmPlant(q0=(0.0, 0.0, WALL_X_M), wall=wall)
        push = [20.0, 0.0, 0.0]
    else:
        plant = ArmPlant(q0=(0.3, 0.3, 0.6))
        push = [0.0, 0.0, 0.0]
    tau = gravity_effort(plant.q).tolist()

    def step_only(n: int) -> None:
        for _ in range(n):
            plant.step(tau, push)

    def service_loop(n: int) -> None:
        for _ in range(n):
            plant.step(tau, push)
            _ = (plant.q, plant.qd, plant.x_ee, plant.v_ee, plant.f_contact_world)

    return step_only, service_loop


def _numpy_rk4_point_mass(period_s: float = 1e-3) -> Callable[[int], None]:
    """RK4 of a 3-D point mass on a spring: y = (x, v), a = (F - k x - d v) / m."""
    m, k, d = 3.0, 1e3, 5.0
    state = np.array([0.1, 0.0, 0.0, 0.0, 0.2, 0.0])
    force = np.array([1.0, 0.0, 0.0])

    def rhs(y: np.ndarray) -> np.ndarray:
        return np.concatenate((y[3:], (force - k * y[:3] - d * y[3:]) / m))

    def run(n: int) -> None:
        nonlocal state
        h = period_s
        y = state
        for _ in range(n):
            k1 = rhs(y)
            k2 = rhs(y + 0.5 * h * k1)
            k3 = rhs(y + 0.5 * h * k2)
            k4 = rhs(y + h * k3)
            y = y + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        state = y

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=5000, help="periods per timed block (default 5000)")
    parser.add_argument("--repeat", type=int, default=5, help="timed blocks per case (default 5)")
    args = parser.parse_args()
    if args.steps < 1 or args.repeat < 1:
        parser.error("--steps and --repeat must be >= 1")

    free_step, free_loop = _plant_cases(with_wall=False)
    wall_step, wall_loop = _plant_cases(with_wall=True)
    cases = [
        ("plant, no wall: step", free_step),
        ("plant, no wall: step + read state", free_loop),
        ("plant, wall in contact: step", wall_step),
        ("plant, wall in contact: step + read state", wall_loop),
        ("numpy RK4 point mass (baseline)", _numpy_rk4_point_mass()),
    ]
    for _, run in cases:  # warm up caches and lazy initialisation
        run(min(args.steps, 200))
    print(f"{'case':45s} {'best µs/step':>13s} {'median':>8s}   ({args.repeat} x {args.steps} steps, 1 ms period)")
    for name, run in cases:
        best, median = _time_blocks(run, args.steps, args.repeat)
        print(f"{name:45s} {best:13.2f} {median:8.2f}")


if __name__ == "__main__":
    main()
