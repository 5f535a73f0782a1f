"""A pose impedance on a 6- and a 7-axis arm, each axis computing its own share: the wrench (F, M) through its
column, a posture that exerts nothing at the end-point, and the whole passive (the energy never grows)."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from marble import robot
from marble.core import fields as F
from marble.core import rotation, scalar
from marble.messages import types as T
from marble.robot.arm import arm_model
from marble.services.axis import FADE_ALPHA
from marble.services.axis.step import AxisParams, carry, compile_command, fade_in, fade_step, pose_potential, step
from marble.services.plant.model import ArmPlant, default_q0


def rot_angle(r: np.ndarray, r_d: np.ndarray) -> float:
    return math.acos(max(-1.0, min(1.0, (np.trace(r_d.T @ r) - 1) / 2)))


def mat(a: np.ndarray) -> T.Mat3:
    return tuple(tuple(float(v) for v in row) for row in a)  # type: ignore[return-value]


def turned(r: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return (np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k) @ r


def pose_command(x0, r_d, k=300.0, b=40.0, k_r=20.0, b_r=2.0, posture=None, k_p=0.0, d_p=0.0) -> T.ImpedanceCommand:
    return T.ImpedanceCommand(seq=1, stamp_s=0.0, ttl_s=1e9, x0=tuple(float(v) for v in x0),
                              stiffness=mat(np.eye(3) * k), damping=mat(np.eye(3) * b),
                              orientation=rotation.quaternion(mat(r_d)), rot_stiffness=mat(np.eye(3) * k_r),
                              rot_damping=mat(np.eye(3) * b_r),
                              posture=None if posture is None else tuple(float(v) for v in posture),
                              posture_stiffness=k_p, posture_damping=d_p)


def efforts(model: str, cmd: T.ImpedanceCommand, q, qd) -> np.ndarray:
    n = arm_model(model).n
    params = [AxisParams(axis=i, model=model) for i in range(n)]
    return np.array([step(compile_command(cmd, 0.0, p), tuple(q), tuple(qd), 0.0, p).tau for p in params])


@pytest.mark.parametrize("model", ["panda", "ur5"])
def test_each_axis_puts_its_share_of_the_commanded_wrench_on_the_end_point(model):
    r = robot.load(model)
    q = np.array(default_q0(r.description)) + 0.1
    qd = np.linspace(-0.3, 0.3, r.n)
    x, rot = r.pose(q)
    r_d = turned(rot, np.array([0.0, 0.0, 1.0]), 0.4)
    cmd = pose_command(x + np.array([0.03, 0.0, -0.02]), r_d)
    jac = r.jacobian(q)
    v, w = jac[:3] @ qd, jac[3:] @ qd
    force = F.impedance_force(F.spring(np.eye(3) * 300.0, np.array(cmd.x0)), np.eye(3) * 40.0, np.zeros(3), x, v)
    moment = np.array(rotation.spring(mat(rot), mat(r_d), tuple((np.eye(3) * 20.0).ravel()))[0]) - 2.0 * w
    expected = jac.T @ np.concatenate([force, moment]) + r.gravity(q)
    np.testing.assert_allclose(efforts(model, cmd, q, qd), np.clip(expected, -r.effort_limit, r.effort_limit),
                               rtol=1e-9, atol=1e-9)


def test_the_posture_of_a_redundant_arm_exerts_no_force_and_no_moment_at_the_end_point():
    r = robot.load("panda")
    q = np.array(default_q0(r.description))
    x, rot = r.pose(q)
    still = pose_command(x, rot, k=0.0, b=0.0, k_r=0.0, b_r=0.0)
    with_posture = pose_command(x, rot, k=0.0, b=0.0, k_r=0.0, b_r=0.0, posture=q + 0.3, k_p=20.0, d_p=1.0)
    qd = np.full(7, 0.2)
    ns = efforts("panda", with_posture, q, qd) - efforts("panda", still, q, qd)
    assert np.linalg.norm(ns) > 0.1, "the posture acts on the joints"
    accel = r.jacobian(q) @ np.linalg.solve(r.mass_matrix(q), ns)
    assert np.linalg.norm(accel) < 1e-9 * np.linalg.norm(ns), "... and accelerates the end-point not at all"


def run(model: str, cmd: T.ImpedanceCommand, q0, seconds: float) -> tuple[ArmPlant, list[float]]:
    """The plant closed by the per-axis steps, no bus: the arm's energy every period (kinetic, the command's
    springs and fields, the joint limit stops; gravity is compensated)."""
    kin = arm_model(model)
    plant = ArmPlant(period_s=1e-3, q0=q0, description=robot.describe(model))
    params = [AxisParams(axis=i, model=model) for i in range(kin.n)]
    active = [compile_command(cmd, 0.0, p) for p in params]
    pf = active[0].field
    energy = []
    for _ in range(int(seconds * 1000)):
        q, qd = tuple(plant.q.tolist()), tuple(plant.qd.tolist())
        energy.append(kin.kinetic_energy(q, qd) + scalar.potential(pf, kin.fk(q)) + plant.limit_energy()
                      + pose_potential(active[0].pose, q, kin))
        plant.step([step(a, q, qd, 0.0, p).tau for a, p in zip(active, params, strict=True)])
    return plant, energy


# Rotational gains each arm's wrist can take at a 1 ms period: the UR5's last link (~1e-4 kg m^2 about its axis)
# makes a held damping effort ring above b_r = 2 I / h = 0.2 N m s/rad (the Panda's is ten times heavier).
ROT_GAINS = {"panda": (15.0, 1.0), "ur5": (2.0, 0.05)}


@pytest.mark.parametrize("model", ["panda", "ur5"])
def test_the_orientation_spring_turns_the_end_point_to_its_target(model):
    r = robot.load(model)
    q0 = np.array(default_q0(r.description))
    x, rot = r.pose(q0)
    r_d = turned(rot, np.array([1.0, 0.0, 0.0]), 0.5)
    k_r, b_r = ROT_GAINS[model]
    plant, _ = run(model, pose_command(x, r_d, k_r=k_r, b_r=b_r), q0, 2.0)
    _, rot_end = r.pose(plant.q)
    assert rot_angle(rot_end, r_d) < 0.1 * 0.5, "within a tenth of the 0.5 rad it started away"


@settings(max_examples=12, deadline=None)
@given(model=st.sampled_from(["panda", "ur5"]), seed=st.integers(0, 2**31 - 1))
def test_a_passive_pose_impedance_never_gains_energy(model, seed):
    """No external force, curl-free fields, gravity compensated: T + phi + V_rot never grows (random poses and
    gains; what the zero-order hold of a 1 ms period adds is far below the damping's loss)."""
    rng = np.random.default_rng(seed)
    r = robot.load(model)
    q0 = np.array(default_q0(r.description)) + rng.uniform(-0.3, 0.3, r.n)
    x, rot = r.pose(q0)
    axis = rng.normal(size=3)
    r_d = turned(rot, axis / np.linalg.norm(axis), rng.uniform(0.1, 0.8))
    cmd = pose_command(x + rng.uniform(-0.08, 0.08, 3), r_d, k=rng.uniform(50, 400), b=rng.uniform(10, 40),
                       k_r=rng.uniform(0.2, 1.0) * ROT_GAINS[model][0], b_r=rng.uniform(0.5, 1.0) * ROT_GAINS[model][1])
    _, energy = run(model, cmd, q0, 0.6)
    e = np.array(energy)
    assert np.all(np.diff(e) <= 1e-4 * e[0] + 1e-7), f"energy grew by {np.diff(e).max():.3g} J from {e[0]:.3g} J"
    assert e[-1] < e[0], "the damping took energy out"


def test_an_orientation_that_is_not_unit_is_normalised_and_the_norm_it_had_is_reported():
    import time

    from marble.messages import keys
    from marble.messages.codec import encode
    from marble.runtime.bus import Sample
    from marble.runtime.memory import MemoryNetwork
    from marble.runtime.service import CommonConfig, ServiceShell
    from marble.services.axis import AxisConfig, AxisWorker

    r = robot.load("panda")
    q = np.array(default_q0(r.description))
    x, rot = r.pose(q)
    shell = ServiceShell(CommonConfig(), "axis3", MemoryNetwork().bus())
    worker = AxisWorker(AxisConfig(axis=3, model="panda"), shell)
    unit = rotation.quaternion(mat(rot))
    cmd = T.ImpedanceCommand(seq=5, stamp_s=time.time(), ttl_s=1.0, x0=tuple(float(v) for v in x),
                             orientation=tuple(2.0 * c for c in unit), rot_stiffness=mat(np.eye(3) * 5.0))
    worker.take_command(Sample(keys.impedance("arm1"), encode(cmd), "application/msgpack", None))
    assert worker.active is not None and worker.active.seq == 5, "a non-unit quaternion is taken, not refused"
    np.testing.assert_allclose(np.array(worker.active.pose.target), rot, atol=1e-12)  # type: ignore[union-attr]
    assert worker.status()[2]["orientation_norm"] == pytest.approx(2.0)
    worker.close()
    shell.close()


def fast_scene(seed: int) -> tuple[T.ImpedanceCommand, ArmPlant]:
    """A Panda moving fast (up to 1.5 rad/s a joint) and a pose impedance with a posture spring and damper (random
    pose, target, gains; the posture at or near the start)."""
    rng = np.random.default_rng(seed)
    r = robot.load("panda")
    q0 = np.array(default_q0(r.description)) + rng.uniform(-0.5, 0.5, r.n)
    x, rot = r.pose(q0)
    axis = rng.normal(size=3)
    r_d = turned(rot, axis / np.linalg.norm(axis), rng.uniform(0.1, 0.8))
    cmd = pose_command(x + rng.uniform(-0.15, 0.15, 3), r_d, k=rng.uniform(100, 600), b=rng.uniform(5, 20),
                       k_r=rng.uniform(3.0, 15.0), b_r=rng.uniform(0.2, 1.0),
                       posture=q0 + rng.uniform(-0.1, 0.1, r.n) * rng.integers(0, 2), k_p=rng.uniform(5.0, 40.0),
                       d_p=rng.uniform(0.0, 0.5))
    return cmd, ArmPlant(period_s=1e-3, q0=q0, qd0=rng.uniform(-1.5, 1.5, r.n), description=robot.describe("panda"))


def run_posture(seed: int) -> tuple[np.ndarray, np.ndarray, int]:
    """:func:`fast_scene` closed by the per-axis steps: per period ``T + V_fields + V_rot + stops + account`` and
    the posture's account, and the periods the account scaled the posture down."""
    r, kin = robot.load("panda"), arm_model("panda")
    cmd, plant = fast_scene(seed)
    params = [AxisParams(axis=i, model="panda") for i in range(kin.n)]
    active = [compile_command(cmd, 0.0, p) for p in params]
    pose = active[0].pose
    energy, account, held = [], [], 0
    for _ in range(600):
        q, qd = tuple(plant.q.tolist()), tuple(plant.qd.tolist())
        outs = [step(a, q, qd, 0.0, p) for a, p in zip(active, params, strict=True)]
        tank = outs[0].posture_tank
        assert len({o.posture_tank for o in outs}) == 1, "every axis keeps the same account"
        held += tank.scale < 1.0
        v_rot = rotation.spring(mat(r.pose(plant.q)[1]), pose.target, pose.rot_stiffness)[1]
        account.append(tank.energy_j)
        energy.append(kin.kinetic_energy(q, qd) + scalar.potential(active[0].field, kin.fk(q)) + plant.limit_energy()
                      + v_rot + tank.energy_j)
        active = [carry(a, o) for a, o in zip(active, outs, strict=True)]
        plant.step([o.tau for o in outs])
    return np.array(energy), np.array(account), held


@pytest.mark.parametrize("seed", [4, 9, 13])
def test_a_projected_posture_never_gives_the_arm_more_energy_than_the_bound_counts_for_it(seed):
    """The account starts with the posture spring's ``k_p |q_p - q|^2 / 2`` (the bound's count) and pays the
    projected posture's work; the posture is scaled down before it overdraws. So ``T + V + V_rot + account``
    never grows and the account stays (within the period's prediction) >= 0: the arm is no faster than the bound.
    In these scenes the bare projection overdraws it by 0.3-7.5 J (checked with the scaling off) and the Panda
    comes out up to 1.6 times as fast."""
    energy, account, held = run_posture(seed)
    assert account.min() >= -0.01 * energy[0], f"the account overdrawn by {-account.min():.3g} J"
    assert np.all(np.diff(energy) <= 1e-4 * energy[0] + 1e-7), f"grew by {np.diff(energy).max():.3g} J"
    assert held > 0, "the account limited the posture here"


def test_a_posture_command_fading_in_over_another_keeps_under_the_fades_ceiling_and_its_account():
    """The fast scene of seed 9 (where the bare projection overdraws by 8 J), with a second posture command coming
    in over the first after 60 ms: through the fade and after, ``T + stored`` (the mix's potentials and accounts)
    stays under the fade's ceiling (the tightest: the two commands' energies at its start), and the new command's
    account is not overdrawn. (While it fades in, the one beneath keeps its account as it was: in 12 such scenes,
    paying each its share instead changed the largest rise over the ceiling by less than 0.05 %.)"""
    kin = arm_model("panda")
    first, plant = fast_scene(9)
    second = msgspec.structs.replace(first, seq=2, x0=tuple(c - 0.05 for c in first.x0),
                                     posture=tuple(v + 0.1 for v in first.posture))
    params = [AxisParams(axis=i, model="panda") for i in range(kin.n)]
    active = [compile_command(first, 0.0, p) for p in params]
    worst, cap, lowest, fading = -np.inf, math.nan, np.inf, 0
    for k in range(600):
        if k == 60:
            active = [fade_in(compile_command(second, 0.0, p), a) for a, p in zip(active, params, strict=True)]
        q, qd = tuple(plant.q.tolist()), tuple(plant.qd.tolist())
        outs = [step(a, q, qd, 0.0, p, energy=True) for a, p in zip(active, params, strict=True)]
        h = kin.kinetic_energy(q, qd) + outs[0].stored_j + plant.limit_energy()
        assert outs[0].posture_tank is not None, "the fading-in command's account goes on through the fade"
        lowest = min(lowest, outs[0].posture_tank.energy_j)
        worst = max(worst, h / cap - 1.0) if math.isfinite(cap) else worst
        nxt = []
        for a, o, p in zip(active, outs, params, strict=True):
            a = carry(a, o)
            if a.previous is not None:
                a = fade_step(a, FADE_ALPHA, o, q, qd, p.kin, 0.0)[0]
            nxt.append(a)
        fading += active[0].previous is not None
        active = nxt
        if math.isnan(cap) and active[0].energy_cap_j is not None:
            cap = active[0].energy_cap_j
        plant.step([o.tau for o in outs])
    assert fading >= 20 and active[0].previous is None, "the second command faded in, and is in force alone"
    assert lowest >= -0.01 * cap, f"an account overdrawn by {-lowest:.3g} J"
    assert worst <= 2e-3, f"the arm's energy rose {100 * worst:.2f} % over the fade's ceiling"
