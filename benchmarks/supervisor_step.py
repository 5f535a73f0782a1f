"""The supervisor's pure policy step: what a reach command costs, beside a step with no command due (same run).

``marble.services.supervisor.step.step`` driven without a bus on the R-R-P arm in the invaders scenario: one
observed state every 10 ms of simulated time (the plant's observe rate at 1 kHz), two invaders near the path, a
reach command every 20 ms (every other state). The step with a command builds the reach (valley, hills, damping
from the end-point inertia), checks it against the envelope and computes its speed bound; the other step only
looks at the deadlines and the targets. At 50 commands a second, 100 us per command is 0.5 % of a core.

    .venv/bin/python benchmarks/supervisor_step.py [--states 2000]

Prints the best of 5 rounds, us per step of each kind.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from marble.messages import types as T
from marble.services.supervisor import step
from marble.services.supervisor.supervisor import SupervisorConfig, step_params

INVADERS = T.Invaders(seq=1, stamp_s=0.0, invaders=[
    T.Invader(id=i, position=(0.5, -0.2 + 0.2 * i, 0.6), radius=0.08, velocity=(0.0, 0.1, 0.0)) for i in range(2)])


def states(n: int, wall_s: float) -> list[T.PlantState]:
    out = []
    for k in range(n):
        t = k * 0.01
        out.append(T.PlantState(seq=k * 10, t_s=t, stamp_s=wall_s, q=(0.1 * math.sin(t), 0.3, 0.6),
                                qd=(0.1, 0.0, 0.01), x=(0.6, 0.0, 0.5), v=(0.05, 0.0, 0.0), cmd_seq=k,
                                tau=(0.0, 0.0, 0.0)))
    return out


def one_round(p: step.StepParams, sts: list[T.PlantState], wall_s: float) -> tuple[float, int, float, int]:
    """Seconds spent in steps with a command and their count, and in the others and theirs."""
    s = step.SupervisorState()
    t_cmd = t_other = 0.0
    n_cmd = n_other = 0
    for st in sts:
        inputs = step.StepInputs(st, INVADERS, None, None, wall_s, time.monotonic())
        t0 = time.perf_counter()
        s, out = step.step(s, inputs, p)
        dt = time.perf_counter() - t0
        if out.command is not None:
            t_cmd, n_cmd = t_cmd + dt, n_cmd + 1
        else:
            t_other, n_other = t_other + dt, n_other + 1
    return t_cmd, n_cmd, t_other, n_other


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--states", type=int, default=2000, help="observed states per round (default: %(default)s)")
    args = parser.parse_args(argv)
    p = step_params(SupervisorConfig())
    wall_s = time.time()
    sts = states(args.states, wall_s)
    best_cmd = best_other = math.inf
    n_cmd = 0
    for _ in range(5):
        t_cmd, n_cmd, t_other, n_other = one_round(p, sts, wall_s)
        if n_cmd == 0 or n_other == 0:
            raise SystemExit(f"expected both kinds of step, got {n_cmd} with a command and {n_other} without")
        best_cmd, best_other = min(best_cmd, t_cmd / n_cmd), min(best_other, t_other / n_other)
    print(f"{args.states} observed states, {n_cmd} reach commands, best of 5 rounds:")
    print(f"  step with a reach command  {best_cmd * 1e6:7.1f} us")
    print(f"  step with none due         {best_other * 1e6:7.1f} us  (the baseline: deadlines and targets only)")
    print(f"  at 50 commands a second: {best_cmd * 50 * 100:.2f} % of a core")
    return 0


if __name__ == "__main__":
    sys.exit(main())
