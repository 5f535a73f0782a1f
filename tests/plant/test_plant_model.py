"""The Exudyn plant against the pure arm model: kinematics, inertia, gravity, energy, limits, wall, clock."""

from __future__ import annotations

import math

import numpy as np
import pytest

from marble.core.arm import (
    ArmParams,
    forward_kinematics,
    gravity_effort,
    gravity_potential,
    jacobian,
    kinetic_energy,
    mass_matrix,
)
from marble.services.plant.model import ArmPlant, WallSpec

NO_GRAVITY = ArmParams(gravity_mps2=0.0)
# Unequal principal inertias and a moved shoulder/COM, so that a swapped axis or frame would show in M(q).
LOPSIDED = ArmParams(
    shoulder_height_m=0.4,
    turret_izz_kgm2=0.15,
    boom_com_m=0.3,
    boom_inertia_com_kgm2=(0.01, 0.125, 0.3),
    slide_inertia_com_kgm2=(0.005, 0.02, 0.07),
)


def _random_q(rng: np.random.Generator, arm: ArmParams, n: int) -> np.ndarray:
    return rng.uniform(arm.q_min, arm.q_max, size=(n, 3))


def test_end_point_position_and_velocity_match_core_kinematics() -> None:
    rng = np.random.default_rng(11)
    for arm in (ArmParams(), LOPSIDED):
        plant = ArmPlant(arm=arm)
        for q in _random_q(rng, arm, 25):
            qd = rng.normal(size=3)
            plant.reset(q, qd)
            x_err = np.abs(plant.x_ee - forward_kinematics(q, arm)).max()
            v_err = np.abs(plant.v_ee - jacobian(q) @ qd).max()
            assert x_err < 1e-9, f"Exudyn end-point differs from forward_kinematics by {x_err:.2e} m at q={q}"
            assert v_err < 1e-9, f"Exudyn end-point velocity differs from J qd by {v_err:.2e} m/s at q={q}"


@pytest.mark.parametrize("arm", [ArmParams(), LOPSIDED], ids=["default", "lopsided"])
def test_exudyn_mass_matrix_matches_core_mass_matrix(arm: ArmParams) -> None:
    rng = np.random.default_rng(5)
    plant = ArmPlant(arm=arm)
    corners = [arm.q_min, arm.q_max, (0.0, 0.0, 0.6)]
    for q in [*corners, *_random_q(rng, arm, 8)]:
        plant.reset(q)
        m_exu, m_core = plant.mass_matrix(), mass_matrix(np.asarray(q), arm)
        rel = np.linalg.norm(m_exu - m_core) / np.linalg.norm(m_core)
        assert rel < 1e-6, f"M(q) differs by {rel:.2e} (relative) at q={q}:\n{m_exu}\nvs core\n{m_core}"


def test_unit_efforts_accelerate_the_joints_by_the_inverse_mass_matrix() -> None:
    # Independent of the solver's mass matrix: measure qdd = qd(h)/h from rest with a tiny period.
    h = 1e-6
    rng = np.random.default_rng(7)
    plant = ArmPlant(arm=LOPSIDED, period_s=h)
    for q in _random_q(rng, LOPSIDED, 3):
        m_inv = np.linalg.inv(mass_matrix(q, LOPSIDED))
        for i in range(3):
            plant.reset(q)
            plant.step(gravity_effort(q, LOPSIDED) + np.eye(3)[i])
            qdd = plant.qd / h
            err = np.abs(qdd - m_inv[:, i]).max() / np.abs(m_inv[:, i]).max()
            assert err < 1e-4, f"unit effort on joint {i} gave qdd={qdd}, expected M^-1 e_i={m_inv[:, i]}"


def test_end_point_force_acts_like_jacobian_transpose_efforts() -> None:
    h = 1e-6
    q = np.array([0.7, 0.4, 0.55])
    force = np.array([3.0, -2.0, 5.0])
    via_load, via_efforts = ArmPlant(period_s=h, q0=q), ArmPlant(period_s=h, q0=q)
    via_load.step(gravity_effort(q), f_ext_world=force)
    via_efforts.step(gravity_effort(q) + jacobian(q).T @ force)
    assert np.allclose(via_load.qd, via_efforts.qd, rtol=1e-6, atol=1e-12), (
        f"end-point force {force} N gave qd={via_load.qd}, J^T F efforts gave {via_efforts.qd}"
    )
    assert np.abs(via_load.qd).max() > 1e-7, "the end-point force should have moved the arm"
    for _ in range(2):  # a force taken away stops acting (and one held acts again), whatever Exudyn was last given
        via_load.step(gravity_effort(via_load.q))
        via_efforts.step(gravity_effort(via_efforts.q))
        via_load.step(gravity_effort(via_load.q), f_ext_world=force)
        via_efforts.step(gravity_effort(via_efforts.q) + jacobian(via_efforts.q).T @ force)
    assert np.allclose(via_load.qd, via_efforts.qd, rtol=1e-6, atol=1e-12), (via_load.qd, via_efforts.qd)


def test_gravity_compensating_efforts_hold_the_arm_still() -> None:
    for q0 in [(0.4, 0.5, 0.7), (-1.0, -0.4, 0.3), (2.0, 1.0, 0.95)]:
        plant = ArmPlant(q0=q0)
        x0 = plant.x_ee
        for _ in range(2000):
            plant.step(gravity_effort(plant.q))
        drift = np.linalg.norm(plant.x_ee - x0)
        assert plant.t_s == pytest.approx(2.0), "the hold should last 2 s"
        assert drift < 1e-6, f"with tau = g(q) the end-point drifted {drift:.2e} m in 2 s from q0={q0}"


def test_kinetic_energy_is_conserved_without_gravity_or_efforts() -> None:
    plant = ArmPlant(arm=NO_GRAVITY, q0=(0.0, 0.3, 0.6), qd0=(0.4, -0.2, 0.05))
    t0 = kinetic_energy(plant.q, plant.qd, NO_GRAVITY)
    for _ in range(2000):
        plant.step((0.0, 0.0, 0.0))
        assert plant.limit_energy() == 0.0, f"the coasting arm hit a limit stop at q={plant.q}"
    rel = abs(kinetic_energy(plant.q, plant.qd, NO_GRAVITY) - t0) / t0
    assert rel < 1e-6, f"free coasting changed the kinetic energy by {rel:.2e} (relative) in 2 s"


def test_energy_balance_holds_with_gravity_compensation() -> None:
    """T + V - W is constant, W being the exact work of the efforts held over each period (tau . dq).

    With g(q) sampled once per period (not continuous), T itself drifts ~1 % over 2 s: an O(h) hold effect,
    not an integrator error, so the balance is what is asserted.
    """
    arm = ArmParams()
    plant = ArmPlant(arm=arm, q0=(0.0, 0.3, 0.6), qd0=(0.4, -0.2, 0.05))
    t0 = kinetic_energy(plant.q, plant.qd, arm)
    e0 = t0 + gravity_potential(plant.q, arm)
    work = 0.0
    for _ in range(2000):
        q = plant.q
        tau = gravity_effort(q, arm)
        plant.step(tau)
        work += float(tau @ (plant.q - q))
    assert plant.limit_energy() == 0.0, "the test motion should stay off the limit stops"
    imbalance = (kinetic_energy(plant.q, plant.qd, arm) + gravity_potential(plant.q, arm) - work - e0) / t0
    assert abs(imbalance) < 1e-6, f"T + V - W changed by {imbalance:.2e} of T0 over 2 s"
    assert abs(plant.energy() - work - e0) / t0 < 1e-6, "energy() should equal T + V away from stops and walls"


@pytest.mark.parametrize("direction", [+1.0, -1.0], ids=["outward", "inward"])
def test_radial_push_is_stopped_by_the_limit_stop(direction: float) -> None:
    """Pushing the slide with 100 N from mid-stroke: it reaches the stop at ~5 m/s and must be held.

    Overshoot bound from energy: k x^2/2 <= m v^2/2 + F x, so x <= F/k + sqrt((F/k)^2 + m v^2/k)
    (with k = 1e5 N/m, m = 3 kg, v ~ 5 m/s: about 28 mm undamped; the stop's damping makes it ~11 mm).
    """
    arm = ArmParams()
    k_stop = 1e5
    push = 100.0
    plant = ArmPlant(arm=arm, q0=(0.0, 0.3, 0.6), limit_stiffness=(2e4, 2e4, k_stop))
    stop = arm.q_max[2] if direction > 0 else arm.q_min[2]
    overshoot, v_before = 0.0, 0.0
    for _ in range(1500):
        plant.step(gravity_effort(plant.q) + np.array([0.0, 0.0, direction * push]))
        past = direction * (plant.q[2] - stop)
        if past <= 0.0 and overshoot == 0.0:
            v_before = abs(plant.qd[2])
        overshoot = max(overshoot, past)
    v_impact = v_before + push / arm.slide_mass_kg * plant.period_s  # it speeds up until it touches
    static = push / k_stop
    bound = static + math.sqrt(static**2 + arm.slide_mass_kg * v_impact**2 / k_stop)
    assert v_impact > 3.0, f"the slide should hit the stop fast, hit at {v_impact:.2f} m/s"
    assert 0.0 < overshoot <= bound, f"overshoot {overshoot * 1e3:.2f} mm exceeds the energy bound {bound * 1e3:.2f} mm"
    assert overshoot < 0.015, f"overshoot {overshoot * 1e3:.2f} mm beyond the stop is more than the stated 15 mm"
    rest = direction * (plant.q[2] - stop)
    assert rest == pytest.approx(static, rel=0.02), f"resting penetration {rest:.3e} m, expected F/k = {static:.3e} m"
    assert abs(plant.qd[2]) < 1e-3, f"the slide should be at rest on the stop, moving at {plant.qd[2]:.2e} m/s"


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_limit_stops_are_one_sided_springs_damped_only_in_compression(axis: int) -> None:
    # Measure the stop's effort from qdd over a 0.1 us step: with only joint `axis` moving, M_ii qdd_i = -f.
    h, pen, speed = 1e-7, 2e-3, 0.1
    k_stop, d_stop = (3e4, 4e4, 1e5), (150.0, 250.0, 900.0)
    arm = ArmParams()
    plant = ArmPlant(arm=arm, period_s=h, limit_stiffness=k_stop, limit_damping=d_stop)
    for side, stop in ((+1.0, arm.q_max[axis]), (-1.0, arm.q_min[axis])):
        q = np.array([0.0, 0.3, 0.6])
        q[axis] = stop + side * pen
        m_ii = mass_matrix(q, arm)[axis, axis]
        for moving_in in (True, False):
            qd = np.zeros(3)
            qd[axis] = side * speed if moving_in else -side * speed
            plant.reset(q, qd)
            plant.step(gravity_effort(q, arm))
            effort = m_ii * (plant.qd[axis] - qd[axis]) / h
            expected = -side * (k_stop[axis] * pen + (d_stop[axis] * speed if moving_in else 0.0))
            assert effort == pytest.approx(expected, rel=1e-4), (
                f"axis {axis}, {'upper' if side > 0 else 'lower'} stop, {'entering' if moving_in else 'leaving'}: "
                f"stop effort {effort:.3f}, expected {expected:.3f} (k pen + d v while compressed, no pull)"
            )
        plant.reset(q - side * 2 * pen * np.eye(3)[axis])
        assert plant.limit_energy() == 0.0, "inside the range the stops store no energy"


# The wall faces the arm along -x: solid for x > 0.8 m; the end-point starts touching it, boom horizontal,
# where the radial joint is the only one that moves the end-point along x (no sliding along the wall).
WALL_X_M = 0.8
Q_AT_WALL = (0.0, 0.0, WALL_X_M)


@pytest.mark.parametrize("stiffness", [2e4, 1e5])
def test_steady_push_into_a_wall_gives_an_equal_contact_force_without_chatter(stiffness: float) -> None:
    wall = WallSpec(normal=(-1.0, 0.0, 0.0), offset_m=-WALL_X_M, stiffness_n_per_m=stiffness)
    plant = ArmPlant(q0=Q_AT_WALL, wall=wall)
    push = np.array([20.0, 0.0, 0.0])
    assert np.all(plant.f_contact_world == 0.0), "touching without penetration should give no force"
    forces, pens = [], []
    for _ in range(2000):
        plant.step(gravity_effort(plant.q), f_ext_world=push)
        forces.append(plant.f_contact_world)
        pens.append(plant.x_ee[0] - WALL_X_M)
    tail = np.array(forces[-500:])
    mean = tail.mean(axis=0)
    assert np.abs(mean + push).max() < 0.01 * push[0], f"contact force {mean} N should balance the push {push} N"
    assert tail[:, 0].std() < 0.01 * push[0], f"contact force chatters: std {tail[:, 0].std():.3f} N over 0.5 s"
    expected_pen = push[0] / stiffness
    assert np.mean(pens[-500:]) == pytest.approx(expected_pen, rel=0.01), "penetration should be F/k"
    assert np.all(np.isfinite(forces)), "the contact force must stay finite"


def test_wall_force_is_a_one_sided_spring_damped_only_in_compression() -> None:
    rng = np.random.default_rng(2)
    q = np.array([0.5, 0.2, 0.7])
    x = forward_kinematics(q)
    for _ in range(5):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        pen = 1e-3
        wall = WallSpec(normal=tuple(n), offset_m=float(n @ x) + pen, stiffness_n_per_m=3e4, damping_ns_per_m=80.0)
        plant = ArmPlant(q0=q, wall=wall)
        assert np.allclose(plant.f_contact_world, 3e4 * pen * n, rtol=1e-9), "at rest: F = k pen n"
        qd_in = np.linalg.solve(jacobian(q), -0.1 * n)  # end-point moving into the wall at 0.1 m/s
        plant.reset(q, qd_in)
        assert np.allclose(plant.f_contact_world, (3e4 * pen + 80.0 * 0.1) * n, rtol=1e-9), "compression is damped"
        plant.reset(q, -qd_in)
        assert np.allclose(plant.f_contact_world, 3e4 * pen * n, rtol=1e-9), "release is not damped (no pull)"
        plant.reset(q + np.linalg.solve(jacobian(q), 0.01 * n), qd_in)  # 9 mm clear of the wall, approaching
        assert np.all(plant.f_contact_world == 0.0), "out of contact the wall must not push"


def test_impact_on_a_stiff_wall_is_stable_at_1khz_and_does_not_gain_energy() -> None:
    wall = WallSpec(normal=(-1.0, 0.0, 0.0), offset_m=-WALL_X_M, stiffness_n_per_m=1e5, damping_ns_per_m=50.0)
    plant = ArmPlant(arm=NO_GRAVITY, q0=(0.0, 0.0, WALL_X_M - 0.05), qd0=(0.0, 0.0, 0.5), wall=wall)
    e0 = plant.energy()
    max_pen, max_force = 0.0, 0.0
    for _ in range(400):
        plant.step((0.0, 0.0, 0.0))
        max_pen = max(max_pen, plant.x_ee[0] - WALL_X_M)
        max_force = max(max_force, float(np.linalg.norm(plant.f_contact_world)))
        assert plant.energy() <= e0 * (1.0 + 1e-6), f"energy grew to {plant.energy():.6f} J from {e0:.6f} J"
    v_free = 0.5 * math.sqrt(NO_GRAVITY.slide_mass_kg / 1e5)
    assert 0.5 * v_free < max_pen <= v_free, f"peak penetration {max_pen:.2e} m, undamped bound {v_free:.2e} m"
    assert max_force < 1e5 * v_free + 50.0 * 0.5, f"peak contact force {max_force:.1f} N is unphysical"
    assert plant.qd[2] < -0.4, f"the slide should rebound at most as fast as it came, got {plant.qd[2]:.3f} m/s"


@pytest.mark.parametrize("period_s", [1e-3, 2.5e-4])
def test_each_step_advances_exactly_one_period(period_s: float) -> None:
    # Without gravity and with the rotary joints at rest, the slide obeys m r'' = F exactly: a parabola,
    # which RK4 integrates exactly, so r tells how much time the integrator really covered.
    plant = ArmPlant(arm=NO_GRAVITY, period_s=period_s, q0=(0.0, 0.0, 0.4))
    accel = 1.0
    n = 537
    for i in range(1, n + 1):
        plant.step((0.0, 0.0, NO_GRAVITY.slide_mass_kg * accel))
        assert plant.t_s == i * period_s, f"after {i} steps t_s={plant.t_s!r}, expected {i * period_s!r}"
    t = n * period_s
    assert plant.steps == n
    assert plant.q[2] == pytest.approx(0.4 + 0.5 * accel * t * t, abs=1e-12), "the slide covered a different time"


def test_reset_then_stepping_repeats_a_fresh_run() -> None:
    efforts = [gravity_effort(np.array([0.0, 0.3, 0.6])) + np.array([1.0, -2.0, 3.0])] * 300
    fresh = ArmPlant(q0=(0.1, 0.3, 0.6), qd0=(0.2, 0.0, -0.1))
    for tau in efforts:
        fresh.step(tau)
    reused = ArmPlant(q0=(0.1, 0.3, 0.6), qd0=(0.2, 0.0, -0.1))
    for tau in efforts[:120]:
        reused.step(tau + 5.0)
    reused.reset((0.1, 0.3, 0.6), (0.2, 0.0, -0.1))
    for tau in efforts:
        reused.step(tau)
    assert np.allclose(reused.q, fresh.q, rtol=0, atol=1e-12), f"after reset: q={reused.q}, fresh run q={fresh.q}"
    assert np.allclose(reused.qd, fresh.qd, rtol=0, atol=1e-12), "after reset the velocities differ"


def test_bad_inputs_are_refused_before_they_reach_exudyn() -> None:
    plant = ArmPlant()
    with pytest.raises(ValueError, match="3 components"):
        plant.step((1.0, 2.0))
    with pytest.raises(ValueError, match="finite"):
        plant.step((0.0, math.nan, 0.0))
    with pytest.raises(ValueError, match="finite"):
        plant.step((0.0, 0.0, 0.0), f_ext_world=(math.inf, 0.0, 0.0))
    with pytest.raises(ValueError, match="unit"):
        WallSpec(normal=(1.0, 1.0, 0.0), offset_m=0.0)
    assert plant.steps == 0 and plant.t_s == 0.0, "a refused step must not advance the plant"
    assert np.all(plant.f_contact_world == 0.0), "no wall, no contact force"
