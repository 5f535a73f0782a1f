"""A damping effort is held for a period: a damping too stiff for the arm's inertia at the loop's period reverses
the motion it damps (it rings) and, past twice that, makes it grow. The axes refuse such a command, whatever the
envelope allows, from the arm's own inertia at its pose (``ArmModel.damping_rate``)."""

from __future__ import annotations

import time
from collections.abc import Iterator

import msgspec
import numpy as np
import pytest

from marble import robot
from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import encode
from marble.messages.validate import MAX_SAMPLED_DAMPING
from marble.robot.arm import arm_model
from marble.runtime.bus import Sample
from marble.runtime.memory import MemoryNetwork
from marble.runtime.service import CommonConfig, ServiceShell
from marble.services.axis import AxisConfig, AxisWorker
from marble.services.axis.step import AxisParams, compile_command, step
from marble.services.plant.model import ArmPlant, default_q0

PERIOD_S = 1e-3
EYE = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
ZERO = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def scaled(m: T.Mat3, s: float) -> T.Mat3:
    return tuple(tuple(s * v for v in row) for row in m)  # type: ignore[return-value]


def wrist_damping(model: str, share: float) -> tuple[T.ImpedanceCommand, tuple[float, ...], tuple[float, ...]]:
    """A damping-only pose command whose fastest damped mode takes ``share`` of the motion out per period, at the
    arm's initial pose, with the last joint turning at 1 rad/s."""
    kin, d = arm_model(model), robot.describe(model)
    q0 = tuple(default_q0(d))
    per_unit = kin.damping_rate(q0, [0.0] * 9, [v for row in EYE for v in row])
    b_r = share / (per_unit * PERIOD_S)
    cmd = T.ImpedanceCommand(seq=1, stamp_s=time.time(), ttl_s=1.0, x0=kin.fk(q0), damping=ZERO,
                             rot_damping=scaled(EYE, b_r), label=f"wrist damping {b_r:.3g} N m s/rad")
    qd0 = tuple(0.0 if i < kin.n - 1 else 1.0 for i in range(kin.n))
    return cmd, q0, qd0


def kinetic_energy_under(model: str, cmd: T.ImpedanceCommand, q0, qd0, seconds: float) -> np.ndarray:
    """The plant closed by the per-axis steps (no bus), its kinetic energy every period."""
    kin = arm_model(model)
    plant = ArmPlant(period_s=PERIOD_S, q0=q0, qd0=qd0, description=robot.describe(model))
    params = [AxisParams(axis=i, model=model) for i in range(kin.n)]
    active = [compile_command(cmd, 0.0, p) for p in params]
    energy = []
    for _ in range(round(seconds / PERIOD_S)):
        q, qd = tuple(plant.q.tolist()), tuple(plant.qd.tolist())
        energy.append(kin.kinetic_energy(q, qd))
        plant.step([step(a, q, qd, 0.0, p).tau for a, p in zip(active, params, strict=True)])
    return np.array(energy)


@pytest.mark.parametrize("model", ["ur5", "panda"])
def test_damping_within_the_sampled_limit_takes_the_motion_out_and_beyond_twice_it_makes_it_grow(model):
    cmd, q0, qd0 = wrist_damping(model, MAX_SAMPLED_DAMPING)
    held = kinetic_energy_under(model, cmd, q0, qd0, 0.3)
    # (the Panda keeps a little: its seventh axis has a motion no end-point damping reaches, the null space)
    assert held[-1] < 1e-2 * held[0], f"at the limit the wrist comes to rest: {held[0]:.3g} -> {held[-1]:.3g} J"
    cmd, q0, qd0 = wrist_damping(model, 2.5)
    rung = kinetic_energy_under(model, cmd, q0, qd0, 0.3)
    assert rung.max() > 100 * rung[0], \
        f"past twice the limit it spins the wrist up: {rung[0]:.3g} -> {rung.max():.3g} J"


def test_the_rate_of_the_paper_s_arm_is_its_damping_over_the_end_point_mass_along_each_eigen_axis():
    kin = arm_model("rrp")
    q = (0.2, 0.35, 0.65)
    masses, axes = kin.end_point_eigen(q)
    for m, a in zip(masses, axes, strict=True):  # a damping along one eigen-axis only: rate b / m
        b = 30.0 * np.outer(a, a)
        assert kin.damping_rate(q, b.ravel().tolist()) == pytest.approx(30.0 / m, rel=1e-9)


def _state(seq: int, robot_name: str, q: tuple[float, ...], qd: tuple[float, ...]) -> Sample:
    kin = arm_model("ur5")
    st = T.PlantState(seq=seq, t_s=seq * PERIOD_S, stamp_s=time.time(), q=q, qd=qd, x=kin.fk(q), v=(0, 0, 0),
                      f_contact=(0, 0, 0), f_ext=(0, 0, 0), cmd_seq=-1, tau=(0.0,) * kin.n)
    return Sample(keys.state(robot_name), encode(st), "application/msgpack", None)


@pytest.fixture
def wrist_worker() -> Iterator[tuple[AxisWorker, list[T.ErrorReport]]]:
    """The UR5's wrist axis (axis 5) on an in-memory bus, and the error reports it publishes."""
    reports: list[T.ErrorReport] = []
    net = MemoryNetwork()
    shell = ServiceShell(CommonConfig(), "axis5", net.bus())
    net.bus().subscribe(keys.error(shell.robot), lambda s: reports.append(msgspec.msgpack.decode(
        s.payload, type=T.ErrorReport)))
    worker = AxisWorker(AxisConfig(axis=5, model="ur5"), shell)
    yield worker, reports
    worker.close()
    shell.close()


def test_an_axis_refuses_a_damping_that_rings_at_the_plant_s_period_and_keeps_the_command_in_force(
        wrist_worker):
    worker, reports = wrist_worker
    shell = worker.shell
    fits, q0, qd0 = wrist_damping("ur5", 0.5)
    too_stiff, _, _ = wrist_damping("ur5", 3.0)
    too_stiff = msgspec.structs.replace(too_stiff, seq=2)
    for seq in (1, 2):  # two consecutive states: the plant's period
        worker.on_state(_state(seq, shell.robot, q0, qd0))
    worker.take_command(Sample(keys.impedance(shell.robot), encode(fits), "application/msgpack", None))
    assert worker.shell.cmd_seq == 1, f"a damping within the limit is taken: {reports}"
    worker.take_command(Sample(keys.impedance(shell.robot), encode(too_stiff), "application/msgpack", None))
    assert worker.shell.cmd_seq == 1, "the command in force stays"
    assert worker.status()[2]["refused_too_stiff"] == 1.0
    assert reports and reports[-1].seq == 2, reports
    why = reports[-1].reason
    assert "too stiff for the loop's period" in why and "3 of it per 1 ms period" in why, why
    assert "by 0.33 or less" in why, "it says how much to scale the damping by"


@pytest.mark.parametrize("states_before", [0, 1])
def test_a_damping_taken_before_the_plant_s_period_is_known_is_judged_once_it_is_and_withdrawn(
        states_before, wrist_worker):
    """A command that came before two consecutive states (no period to judge its damping by) is in force at once,
    judged at the state that gives the period, and, too stiff, withdrawn there (reported; the axis holds)."""
    worker, reports = wrist_worker
    shell = worker.shell
    too_stiff, q0, qd0 = wrist_damping("ur5", 3.0)
    for seq in range(1, states_before + 1):
        worker.on_state(_state(seq, shell.robot, q0, qd0))
    worker.take_command(Sample(keys.impedance(shell.robot), encode(too_stiff), "application/msgpack", None))
    assert worker.shell.cmd_seq == too_stiff.seq, "no period yet: taken"
    for seq in range(states_before + 1, 3):
        worker.on_state(_state(seq, shell.robot, q0, qd0))
    assert worker.shell.cmd_seq == -1 and worker.active is None, "withdrawn at the state that gave the period"
    assert worker.status()[2]["refused_too_stiff"] == 1.0
    assert reports and reports[-1].seq == too_stiff.seq and "too stiff" in reports[-1].reason, reports
    worker.on_state(_state(3, shell.robot, q0, qd0))
    assert worker.holding, "the axis holds (damping only) from there"
