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

Then a pose impedance's whole tick (``marble.services.axis.step``: the wrench through the axis's 6-column, gravity)
for the 6- and 7-axis arms: without a posture, and with one (its null-space projection and energy account, the
account running), beside the projection alone and the definition it replaces in the same run (the end-point's
Jacobian and ``M`` solved).

    .venv/bin/python benchmarks/axis_effort.py [--repeat 5000]

Prints the best of 5 rounds per cell, us per tick. The issue's bound: <= 30 us for the 7-axis arm.
"""

from __future__ import annotations

import sys

import numpy as np
from machine import best_us, micro_args

from marble import robot
from marble.core import rotation, scalar
from marble.core.arm import ArmParams
from marble.messages import types as T
from marble.robot import plain
from marble.services.axis.step import AxisParams, carry, compile_command, step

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
    args = micro_args(__doc__, argv, 5000, "ticks")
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
    print(f"\n{'model':<6} {'axes':>4}  {'pose tick':>9}  {'with posture':>12}  {'projection':>10}  "
          f"{'by definition':>13}   us, best of 5 rounds")
    for name in ("ur5", "panda"):
        r = robot.load(name)
        q = tuple(np.clip(np.full(r.n, 0.3), r.q_min, r.q_max).tolist())
        qd = tuple(np.linspace(-0.5, 0.5, r.n).tolist())
        params = AxisParams(axis=r.n - 2, model=name)
        plain_pose, posture = (compile_command(pose_command(r, q, p), 0.0, params) for p in (False, True))
        posture = carry(posture, step(posture, q, qd, 0.0, params))  # the account running
        tau0 = np.column_stack((np.linspace(-2.0, 2.0, r.n), np.full(r.n, 0.3)))
        qa = np.asarray(q)
        t_pose = best_us(lambda: step(plain_pose, q, qd, 0.0, params), args.repeat)  # noqa: B023
        t_posture = best_us(lambda: step(posture, q, qd, 0.0, params), args.repeat)  # noqa: B023
        t_proj = best_us(lambda: r.null_space_effort(q, tau0), args.repeat)  # noqa: B023
        t_def = best_us(lambda: by_definition(r, qa, tau0), args.repeat)  # noqa: B023
        if not np.allclose(r.null_space_effort(q, tau0), by_definition(r, qa, tau0), rtol=1e-6, atol=1e-9):
            raise SystemExit(f"{name}: the projection and its definition disagree")
        print(f"{name:<6} {r.n:>4}  {t_pose:>9.1f}  {t_posture:>12.1f}  {t_proj:>10.1f}  {t_def:>13.1f}")
    return 0


def pose_command(r: robot.Robot, q: tuple[float, ...], posture: bool) -> T.ImpedanceCommand:
    """A pose impedance 3 cm and a few degrees from the arm's pose at ``q``; with ``posture``, a null-space
    spring and damper toward ``q`` turned by 0.1 rad."""
    x, rot = r.pose(np.asarray(q))
    eye = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    k, b = tuple(tuple(300.0 * e for e in row) for row in eye), tuple(tuple(40.0 * e for e in row) for row in eye)
    k_r, b_r = tuple(tuple(20.0 * e for e in row) for row in eye), tuple(tuple(2.0 * e for e in row) for row in eye)
    target = rotation.quaternion(tuple(tuple(float(v) for v in row) for row in rot))  # type: ignore[arg-type]
    return T.ImpedanceCommand(seq=1, stamp_s=0.0, ttl_s=1e9, x0=(float(x[0]) + 0.03, float(x[1]), float(x[2])),
                              stiffness=k, damping=b, orientation=target, rot_stiffness=k_r, rot_damping=b_r,
                              posture=tuple(v + 0.1 for v in q) if posture else None,
                              posture_stiffness=20.0 if posture else 0.0, posture_damping=1.0 if posture else 0.0)


def by_definition(r: robot.Robot, q: np.ndarray, tau0: np.ndarray) -> np.ndarray:
    """``(I - J^T Lambda J M^-1) tau0`` with the end-point's Jacobian and ``M`` solved (the projection before)."""
    jac = r.jacobian(q)
    m_inv_jt = np.linalg.solve(r.mass_matrix(q), jac.T)
    return tau0 - jac.T @ np.linalg.solve(jac @ m_inv_jt, m_inv_jt.T @ tau0)


if __name__ == "__main__":
    sys.exit(main())
