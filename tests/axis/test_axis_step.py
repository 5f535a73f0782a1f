"""One axis worker's step: tau_i = J_i(q) . F + g_i(q) (+ the hills on the links), holding after the time-to-live,
limits, no NaN."""

import math

import numpy as np
import pytest

from marble import robot
from marble.core import arm as A
from marble.core import fields as F
from marble.messages import types as T
from marble.robot import links
from marble.services.axis.step import AxisParams, compile_command, step

Q = (0.2, 0.35, 0.65)
QD = (0.1, -0.2, 0.05)


def command(**kw) -> T.ImpedanceCommand:
    base = dict(seq=7, stamp_s=0.0, ttl_s=0.1, x0=(0.5, 0.1, 0.8),
                stiffness=((100.0, 0.0, 0.0), (0.0, 120.0, 0.0), (0.0, 0.0, 80.0)),
                damping=((20.0, 0.0, 0.0), (0.0, 20.0, 0.0), (0.0, 0.0, 20.0)),
                fields=[T.Valley(centre=(0.6, 0.0, 0.7), k=300.0, fmax=15.0),
                        T.Hill(centre=(0.45, 0.05, 0.7), height=5.0, range=0.25)])
    base.update(kw)
    return T.ImpedanceCommand(**base)


def reference_force(cmd: T.ImpedanceCommand, q, qd) -> np.ndarray:
    x = A.forward_kinematics(np.array(q))
    v = A.end_point_velocity(np.array(q), np.array(qd))
    f = (F.spring(np.array(cmd.stiffness), np.array(cmd.x0)) + F.valley(np.array([0.6, 0.0, 0.7]), 300.0, 15.0)
         + F.hill(np.array([0.45, 0.05, 0.7]), 5.0, 0.25))
    return F.impedance_force(f, np.array(cmd.damping), np.zeros(3), x, v)


def test_three_axis_efforts_together_put_the_commanded_force_on_the_end_point_and_the_hill_on_the_boom():
    cmd = command()
    tau = [step(compile_command(cmd, 0.0, AxisParams(axis=i)), Q, QD, 0.05, AxisParams(axis=i)).tau for i in range(3)]
    # the hill (0.25 m range) reaches the boom too: its push there, from the vectorised pinocchio reference
    on_links, phi = links.link_hill_efforts_np(robot.load("rrp"), Q, [(0.45, 0.05, 0.7, 5.0, 0.25**2)],
                                               radius_m=links.link_radius_m("rrp"))
    assert phi > 0.0 and np.abs(on_links).max() > 1.0, "the hill reaches the boom (else this checks nothing new)"
    expected = A.joint_efforts(np.array(Q), reference_force(cmd, Q, QD)) + on_links + A.gravity_effort(np.array(Q))
    np.testing.assert_allclose(tau, expected, rtol=1e-10, err_msg="tau = J^T F + hills on links + g(q), axis by axis")


def test_a_command_past_its_time_to_live_makes_the_axis_hold_with_damping_only():
    p = AxisParams(axis=2)
    active = compile_command(command(ttl_s=0.1), received_at_s=10.0, params=p)
    live = step(active, Q, QD, 10.05, p)
    expired = step(active, Q, QD, 10.11, p)
    assert not live.holding and live.cmd_seq == 7
    assert expired.holding and expired.cmd_seq == -1, "after ttl the command stops counting"
    v = A.end_point_velocity(np.array(Q), np.array(QD))
    hold = A.axis_jacobian(np.array(Q), 2) @ (-p.hold_damping_ns_per_m * v) + A.gravity_effort(np.array(Q))[2]
    assert math.isclose(expired.tau, hold, rel_tol=1e-12), "holding = damping only + gravity compensation"
    assert step(None, Q, (0.0, 0.0, 0.0), 0.0, p).tau == A.gravity_effort(np.array(Q))[2], "at rest it just holds"


def test_effort_is_clamped_to_the_command_and_arm_limits():
    p = AxisParams(axis=1)
    stiff = command(stiffness=((5000.0, 0, 0), (0, 5000.0, 0), (0, 0, 5000.0)), x0=(0.0, 0.0, 2.0),
                    effort_limit=(10.0, 12.5, 10.0))
    out = step(compile_command(stiff, 0.0, p), Q, QD, 0.0, p)
    assert out.tau == 12.5, f"clamped to the command's limit, got {out.tau}"


def test_a_non_finite_state_never_produces_a_non_finite_effort():
    p = AxisParams(axis=0)
    out = step(compile_command(command(), 0.0, p), (float("nan"), 0.3, 0.6), QD, 0.0, p)
    assert math.isfinite(out.tau) and out.holding


@pytest.mark.parametrize("model", ["panda", "ur5"])
def test_each_axis_of_any_chain_computes_its_own_share_of_the_end_point_force(model):
    """The paper's architecture on a 6- and a 7-axis arm: each axis, alone, from q and its own kinematics."""
    from marble import robot

    r = robot.load(model)
    q = np.clip(np.full(r.n, 0.3), r.q_min, r.q_max)
    qd = np.linspace(-0.2, 0.2, r.n)
    x = r.fk(q)
    cmd = command(x0=tuple(x + np.array([0.05, -0.02, 0.03])), fields=[T.Valley(centre=tuple(x + 0.1), k=300.0,
                                                                                 fmax=15.0)],
                  effort_limit=tuple(r.effort_limit))
    params = [AxisParams(axis=i, model=model) for i in range(r.n)]
    tau = [step(compile_command(cmd, 0.0, p), tuple(q), tuple(qd), 0.05, p).tau for p in params]
    v = r.jacobian(q)[:3] @ qd
    f = (F.spring(np.array(cmd.stiffness), np.array(cmd.x0)) + F.valley(x + 0.1, 300.0, 15.0))
    force = F.impedance_force(f, np.array(cmd.damping), np.zeros(3), x, v)
    expected = np.clip(r.jacobian(q)[:3].T @ force + r.gravity(q), -r.effort_limit, r.effort_limit)
    np.testing.assert_allclose(tau, expected, rtol=1e-9, atol=1e-9, err_msg="tau_i = J_i . F + g_i(q) per axis")
