"""Choosing the impedance from the task: static rules and the dynamic optimum under white noise."""

import math

import numpy as np
import pytest

from marble.core import impedance as Z


def test_manipulation_rule_minimises_the_manipulation_cost():
    for y, p in [(0.01, 100.0), (2.0, 0.5), (0.3, 7.0)]:
        z_star = Z.manipulation_impedance(y, p)
        assert z_star == pytest.approx(p * y), "Z = p Y"
        grid = np.geomspace(z_star / 100, z_star * 100, 4001)
        best = grid[np.argmin([Z.manipulation_cost(z, y, p) for z in grid])]
        assert best == pytest.approx(z_star, rel=5e-3), f"numerical minimum of Q at {best}, rule says {z_star}"


def test_power_transfer_is_maximal_when_impedance_and_admittance_are_matched():
    for z in (0.01, 1.0, 40.0):
        y_star = 1.0 / z
        assert Z.power_transfer_impedance(y_star) * y_star == pytest.approx(1.0), "Z Y = 1"
        grid = np.geomspace(y_star / 100, y_star * 100, 4001)
        best = grid[np.argmax([Z.transmitted_power(z, y) for y in grid])]
        assert best == pytest.approx(y_star, rel=5e-3), f"power into the load peaks at Y={best}, rule says 1/Z"
    powers = [Z.transmitted_power(z, 0.5) for z in np.geomspace(0.01, 100, 50)]
    assert np.all(np.diff(powers) > 0), "for a given load, more impedance always transmits more power (envelope)"


def test_optimal_stiffness_is_force_over_position_tolerance_with_damping_ratio_0707():
    o = Z.optimal_impedance(mass=3.0, force_tol=10.0, position_tol=0.01)
    assert o.k == pytest.approx(1000.0), "k_opt = Ftol / Xtol"
    assert o.b == pytest.approx(math.sqrt(2 * 1000.0 * 3.0)), "b_opt = sqrt(2 k m)"
    assert o.zeta == pytest.approx(1 / math.sqrt(2)), "damping ratio 0.707"


@pytest.mark.parametrize("m,ftol,xtol", [(3.0, 10.0, 0.01), (0.5, 2.0, 0.1), (20.0, 50.0, 0.002)])
def test_numerical_optimum_agrees_with_the_closed_form(m, ftol, xtol):
    closed = Z.optimal_impedance(m, ftol, xtol)
    num = Z.optimal_impedance_numeric(m, ftol, xtol)
    assert num.k == pytest.approx(closed.k, rel=1e-4), "Lyapunov + minimiser finds k = Ftol/Xtol"
    assert num.b == pytest.approx(closed.b, rel=1e-4), "Lyapunov + minimiser finds b = sqrt(2km)"


def test_velocity_penalty_gives_a_more_heavily_damped_optimum():
    m, ftol, xtol = 3.0, 10.0, 0.01
    base = Z.optimal_impedance_numeric(m, ftol, xtol)
    for vtol in (1.0, 0.1, 0.02):
        with_v = Z.optimal_impedance_numeric(m, ftol, xtol, vtol)
        closed = Z.optimal_impedance(m, ftol, xtol, vtol)
        assert with_v.zeta > base.zeta + 1e-3, f"Vtol={vtol}: zeta {with_v.zeta} must exceed {base.zeta}"
        assert with_v.b == pytest.approx(closed.b, rel=1e-4), "numeric optimum matches b^2 = 2km + (Ftol/Vtol)^2"
        assert with_v.k == pytest.approx(ftol / xtol, rel=1e-4), "a velocity penalty does not change k_opt"
    huge = Z.optimal_impedance_numeric(m, ftol, xtol, 1e6)
    assert huge.zeta == pytest.approx(1 / math.sqrt(2), rel=1e-4), "reduces to 0.707 as Vtol -> infinity"


def test_lyapunov_covariance_matches_the_closed_form():
    m, k, b, s = 2.0, 500.0, 40.0, 3.0
    p = Z.steady_state_covariance(m, k, b, s)
    assert p[0, 0] == pytest.approx(s / (2 * b * k)), "E[x^2] = S/(2bk)"
    assert p[1, 1] == pytest.approx(s / (2 * b * m)), "E[v^2] = S/(2bm)"
    assert abs(p[0, 1]) < 1e-15, "E[xv] = 0 in steady state"


def test_monte_carlo_mass_spring_damper_has_the_predicted_variances():
    rng = np.random.default_rng(11)
    m, s = 2.0, 4.0
    o = Z.optimal_impedance(m, force_tol=20.0, position_tol=0.05)
    dt, n_steps, n_runs = 1e-3, 30000, 400
    x, v = np.zeros(n_runs), np.zeros(n_runs)
    xs, vs = [], []
    for i in range(n_steps):
        f = rng.normal(0.0, math.sqrt(s / dt), n_runs)  # white noise of strength S, held for dt
        v += dt * (-o.k * x - o.b * v + f) / m
        x += dt * v
        if i > 5000:
            xs.append(x.copy())
            vs.append(v.copy())
    var_x, var_v = np.var(np.array(xs)), np.var(np.array(vs))
    assert var_x == pytest.approx(s / (2 * o.b * o.k), rel=0.05), "position variance S/(2bk) within 5 %"
    assert var_v == pytest.approx(s / (2 * o.b * m), rel=0.05), "velocity variance S/(2bm) within 5 %"


def test_multi_axis_optimum_is_chosen_per_eigen_axis_of_the_inertia():
    rot = np.linalg.qr(np.random.default_rng(2).normal(size=(3, 3)))[0]
    masses = np.array([1.0, 4.0, 9.0])
    inertia = rot @ np.diag(masses) @ rot.T
    t = Z.optimal_impedance_tensor(inertia, force_tol=10.0, position_tol=0.02)
    for i in range(3):
        axis = t.axes[:, i]
        k_axis, b_axis = axis @ t.stiffness @ axis, axis @ t.damping @ axis
        assert k_axis == pytest.approx(500.0), "k_opt along every eigen-axis"
        assert b_axis == pytest.approx(math.sqrt(2 * 500.0 * t.masses[i])), f"b_opt for eigen-mass {t.masses[i]}"
    np.testing.assert_allclose(t.zetas, 1 / math.sqrt(2), rtol=1e-12)
    np.testing.assert_allclose(t.damping, t.damping.T, atol=1e-12, err_msg="B is symmetric")
    np.testing.assert_allclose(sorted(t.masses), masses, rtol=1e-12)


def test_bad_tolerances_are_refused_with_a_reason():
    with pytest.raises(ValueError, match="position_tol"):
        Z.optimal_impedance(1.0, 1.0, 0.0)
    with pytest.raises(ValueError, match="mass"):
        Z.optimal_impedance(float("nan"), 1.0, 1.0)
