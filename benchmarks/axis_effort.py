"""One axis's effort per tick for 3, 6 and 7 axes: pinocchio (two calls, one pass) beside plain Python floats.

What an axis worker computes for each plant state: the end-point position and velocity, the Jacobian and the
gravity efforts from ``q, qd``, then ``tau_i = J_i . F + g_i`` for a reach's force. Three ways, in one run:

* ``hand-derived``: the R-R-P arm's own formulas in plain floats (``marble.core.scalar``), today's hot path (the
  baseline; 3 axes only);
* ``pinocchio, two calls``: ``marble.robot.rigid.Robot.kinematics`` and ``.gravity`` (a ``computeFrameJacobian``
  pass plus ``computeGeneralizedGravity``, numpy out: the hot path before ``axis_pass``; the baseline of the next);
* ``pinocchio, one pass``: ``Robot.axis_pass`` (``computeJointJacobians``, the end-point's column from the chain's
  world Jacobian, ``computeGeneralizedGravity``; plain floats out), today's hot path for any arm but the R-R-P;
* ``plain floats``: ``marble.robot.plain`` (one pass over any chain, no numpy).

    .venv/bin/python benchmarks/axis_effort.py [--repeat 5000]

Prints the best of 5 rounds per cell, us per tick. The issue's bound: <= 30 us for the 7-axis arm.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from machine import best_us

from marble import robot
from marble.core import scalar
from marble.core.arm import ArmParams
from marble.robot import plain

FORCE = (3.0, -2.0, 5.0)
ARM = ArmParams()


def pinocchio_tick(r: robot.Robot, q: np.ndarray, qd: np.ndarray, axis: int) -> float:
    _, _, _, jac = r.kinematics(q, qd)
    g = r.gravity(q)
    return float(jac[0, axis] * FORCE[0] + jac[1, axis] * FORCE[1] + jac[2, axis] * FORCE[2] + g[axis])


def pass_tick(r: robot.Robot, q: tuple[float, ...], qd: tuple[float, ...], axis: int) -> float:
    _, _, _, col, g, _ = r.axis_pass(q, qd, axis)
    return col[0] * FORCE[0] + col[1] * FORCE[1] + col[2] * FORCE[2] + g


def plain_tick(ch: plain.PlainChain, q: list[float], qd: list[float], axis: int) -> float:
    _, _, cols, g = plain.kinematics(ch, q, qd)
    c = cols[axis]
    return c[0] * FORCE[0] + c[1] * FORCE[1] + c[2] * FORCE[2] + g[axis]


def hand_tick(q: tuple[float, float, float], qd: tuple[float, float, float], axis: int) -> float:
    _, _, jac = scalar.kinematics(q, qd, ARM)
    j = jac[axis]
    return j[0] * FORCE[0] + j[1] * FORCE[1] + j[2] * FORCE[2] + scalar.gravity_effort(q, axis, ARM)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeat", type=int, default=5000, help="ticks per timing round (default: %(default)s)")
    args = p.parse_args(argv)
    print(f"{'model':<6} {'axes':>4}  {'hand-derived':>12}  {'pin, 2 calls':>12}  {'pin, 1 pass':>11}  "
          f"{'plain floats':>12}   us per tick, best of 5 rounds")
    for name in ("rrp", "ur5", "panda"):
        r = robot.load(name)
        ch = plain.PlainChain.of(r.description)
        q = np.clip(np.full(r.n, 0.3), r.q_min, r.q_max)
        qd = np.full(r.n, 0.1)
        ql, qdl = q.tolist(), qd.tolist()
        axis = r.n - 2
        ref = pinocchio_tick(r, q, qd, axis)
        if abs(plain_tick(ch, ql, qdl, axis) - ref) > 1e-9 * max(1.0, abs(ref)):
            raise SystemExit(f"{name}: plain floats and pinocchio disagree on tau_{axis}")
        qt, qdt = tuple(ql), tuple(qdl)
        if abs(pass_tick(r, qt, qdt, axis) - ref) > 1e-9 * max(1.0, abs(ref)):
            raise SystemExit(f"{name}: the one pass and the two calls disagree on tau_{axis}")
        hand = "-"
        if name == "rrp":
            q3 = (ql[0], ql[1], ql[2])
            qd3 = (qdl[0], qdl[1], qdl[2])
            if abs(hand_tick(q3, qd3, axis) - ref) > 1e-9 * max(1.0, abs(ref)):
                raise SystemExit("rrp: the hand-derived formulas and pinocchio disagree")
            hand = f"{best_us(lambda: hand_tick(q3, qd3, axis), args.repeat):.1f}"  # noqa: B023
        t_pin = best_us(lambda: pinocchio_tick(r, q, qd, axis), args.repeat)  # noqa: B023 - used at once
        t_pass = best_us(lambda: pass_tick(r, qt, qdt, axis), args.repeat)  # noqa: B023
        t_plain = best_us(lambda: plain_tick(ch, ql, qdl, axis), args.repeat)  # noqa: B023
        print(f"{name:<6} {r.n:>4}  {hand:>12}  {t_pin:>12.1f}  {t_pass:>11.1f}  {t_plain:>12.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
