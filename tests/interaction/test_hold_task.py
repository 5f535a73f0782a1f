"""A hold task through the supervisor: K and B chosen per eigen-axis of the end-point inertia (k = Ftol/Xtol,
b = sqrt(2 k m), zeta 0.707), commanded, and reported in the supervisor's health figures."""

import math
import time

import msgspec
import numpy as np
import pytest

from marble.core import arm, impedance
from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import encode

pytestmark = pytest.mark.integration

FTOL, XTOL = 15.0, 0.01


def wait_for(what: str, predicate, timeout_s: float = 30.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_a_hold_task_commands_and_reports_the_optimal_impedance_per_eigen_axis(start_loop):
    loop = start_loop()
    commands: list[T.ImpedanceCommand] = []
    dec = msgspec.msgpack.Decoder(T.ImpedanceCommand)
    loop.bus.subscribe(keys.impedance(loop.robot), lambda s: commands.append(dec.decode(s.payload)))
    loop.start_plant("--q0=0.3,0.2,0.6")
    loop.start_service("supervisor", "marble.services.supervisor", "--clock", "lockstep", "--quiet")
    target = tuple(float(c) for c in arm.forward_kinematics(np.array([0.3, 0.25, 0.55])))
    task = T.TaskCommand(seq=7, stamp_s=time.time(), kind="hold", target=target, force_tol_n=FTOL,
                         position_tol_m=XTOL)
    pub = loop.bus.publisher(keys.task(loop.robot))

    def acknowledged():
        pub.put(encode(msgspec.structs.replace(task, stamp_s=time.time())))
        h = loop.health.get("supervisor")
        return h is not None and h.task_seq == 7

    wait_for("the supervisor to take the hold task", acknowledged)
    t_task = loop.sim_time()
    settled = wait_for("the arm to settle at the target", lambda: (
        (s := loop.recorder.latest()) is not None and s.t_s > t_task + 2.0
        and math.dist(s.x, target) < 1e-3 and math.hypot(*s.v) < 1e-3 and s))
    q = np.asarray(settled.q)
    masses, axes = np.linalg.eigh(arm.end_point_inertia(q))
    expected = impedance.optimal_impedance_tensor(arm.end_point_inertia(q), FTOL, XTOL)

    cmd = wait_for("a hold command after settling", lambda: next(
        (c for c in reversed(commands) if c.label == "hold" and c.stamp_s > time.time() - 0.5), None))
    k_mat, b_mat = np.asarray(cmd.stiffness), np.asarray(cmd.damping)
    assert np.allclose(k_mat, expected.stiffness, rtol=1e-3, atol=0.5), f"K = Ftol/Xtol per axis: {k_mat}"
    assert np.allclose(b_mat, expected.damping, rtol=1e-3, atol=0.05), f"B per eigen-axis: {b_mat}"
    for m, a in zip(masses, axes.T, strict=True):
        b = float(a @ b_mat @ a)
        assert b == pytest.approx(math.sqrt(2 * (FTOL / XTOL) * m), rel=1e-3), f"b = sqrt(2 k m) along {a}"
        assert np.allclose(b_mat @ a, b * a, atol=1e-2), "B shares the inertia's eigen-axes"
    assert len(set(np.round(masses, 2))) == 3, f"three different eigen-masses here: {masses}"

    # health goes out every 0.5 s: a few seconds are plenty once the hold command is in force
    figures = wait_for("axisN_mass_kg/k_n_per_m/b_ns_per_m/zeta in the supervisor's health figures", lambda: (
        (h := loop.health.get("supervisor")) is not None and "axis0_zeta" in h.figures and h.figures),
        timeout_s=5.0)
    for i, m in enumerate(masses):
        assert figures[f"axis{i}_mass_kg"] == pytest.approx(m, rel=1e-3), f"eigen-mass {i} reported"
        assert figures[f"axis{i}_k_n_per_m"] == pytest.approx(FTOL / XTOL, rel=1e-6)
        assert figures[f"axis{i}_b_ns_per_m"] == pytest.approx(math.sqrt(2 * FTOL / XTOL * m), rel=1e-3)
        assert figures[f"axis{i}_zeta"] == pytest.approx(1 / math.sqrt(2), rel=1e-3), "zeta 0.707 on every axis"
    detail = loop.health["supervisor"].detail
    assert "chosen" in detail and "zeta=0.707" in detail, f"the choice is in the text the dashboard logs: {detail}"
