"""The statistics the optimal-impedance experiment rests on (pure: no loop)."""

import math

import numpy as np
import pytest

from marble.core import arm, impedance
from marble.tools.experiment import (
    OptimalReport,
    OptimalSetup,
    PointResult,
    correlation_integrals,
    grid_axis,
    judge,
    linear_response,
    loop_bias,
    nearest_cells,
    needed_duration,
    sampled_covariance,
    spring_damper,
    variance_rel_std,
)


@pytest.mark.parametrize("slide_kg", [1.0, 3.0, 7.5])
def test_the_radial_axis_at_zero_azimuth_and_elevation_has_the_slide_mass(slide_kg):
    params = arm.ArmParams(slide_mass_kg=slide_kg)
    lam = arm.end_point_inertia(np.array([0.0, 0.0, 0.6]), params)
    assert np.allclose(lam, np.diag(np.diag(lam)), atol=1e-12), f"end-point inertia is diagonal there: {lam}"
    assert lam[0, 0] == pytest.approx(slide_kg, rel=1e-12), "the radial (world x) eigen-mass is the slide mass"
    axis, mass = OptimalSetup(mass_kg=slide_kg).radial_axis()
    assert np.allclose(axis, [1.0, 0.0, 0.0]) and mass == pytest.approx(slide_kg)


def test_the_sampled_loop_tends_to_the_continuous_covariance_as_the_period_shrinks():
    m, k, b, s = 3.0, 1200.0, math.sqrt(2 * 1200.0 * 3.0), 5.0
    biases = [abs(loop_bias(m, k, b, h)[1]) for h in (4e-3, 1e-3, 2.5e-4)]
    assert biases[0] > biases[1] > biases[2], f"the 1 kHz loop's bias shrinks with the period: {biases}"
    assert biases[1] / biases[2] == pytest.approx(4.0, rel=0.1), "the bias is first order in the period"
    p = sampled_covariance(m, k, b, s, 1e-5)
    assert p[0, 0] == pytest.approx(s / (2 * b * k), rel=1e-3) and p[1, 1] == pytest.approx(s / (2 * b * m), rel=1e-3)
    assert abs(p[0, 1]) < 1e-2 * math.sqrt(p[0, 0] * p[1, 1]), "E[XV] = 0 in the continuous limit"


def test_correlation_integrals_match_the_closed_form_at_the_optimum():
    m, k = 3.0, 1200.0
    b = math.sqrt(2 * k * m)  # zeta = 1/sqrt(2): rho_x = e^-as (cos as + sin as), a = zeta w
    a = b / (2 * m)
    ix, iv = correlation_integrals(m, k, b)
    assert ix == pytest.approx(3 / (4 * a), rel=1e-9) and iv == pytest.approx(1 / (4 * a), rel=1e-9)


def test_the_standard_error_of_a_variance_estimate_is_what_monte_carlo_gives():
    m, k, b, s, h, t = 3.0, 1200.0, math.sqrt(2 * 1200.0 * 3.0), 5.0, 1e-3, 8.0
    rng = np.random.default_rng(3)
    runs, n, burn = 60, int(8.0 / h), 2000
    ratios = []
    for _ in range(runs):
        z = linear_response(rng.normal(0, math.sqrt(s / h), n + burn), m, k, b, h)[burn + 1:]
        ratios.append(np.var(z, axis=0) / np.diag(sampled_covariance(m, k, b, s, h)))
    spread = np.std(ratios, axis=0)
    predicted = variance_rel_std(m, k, b, t)
    assert spread == pytest.approx(predicted, rel=0.3), f"sqrt(4 I / T) {predicted} vs Monte Carlo {spread}"


def test_the_default_run_at_the_optimum_is_long_enough_for_a_ten_percent_test():
    s = OptimalSetup()
    opt = s.optimum()
    t = s.var_run_s()
    sx, sv = variance_rel_std(s.mass_kg, opt.k, opt.b, t)
    bx, bv = loop_bias(s.mass_kg, opt.k, opt.b, s.period_s)
    assert 3 * sx + abs(bx) <= 0.10 and 3 * sv + abs(bv) <= 0.10, "3 standard errors + bias within 10 %"
    assert needed_duration(s.mass_kg, opt.k, opt.b, s.period_s) == pytest.approx(t, abs=1.0)
    assert needed_duration(s.mass_kg, opt.k, opt.b, 0.05) == math.inf, "a coarse loop's bias alone exceeds 10 %"


def test_the_grid_is_log_spaced_around_the_prediction_and_inside_the_envelope():
    ks, bs = OptimalSetup().grid_values()
    assert ks[2] == pytest.approx(1200.0) and bs[2] == pytest.approx(math.sqrt(2 * 1200 * 3.0))
    assert np.allclose(np.diff(np.log(ks)), math.log(2.0)), "factor 2 between neighbours (span 4, 5 points)"
    assert list(grid_axis(5.0, 3.0, 1)) == [5.0] and nearest_cells(5) == {2} and nearest_cells(4) == {1, 2}
    with pytest.raises(ValueError, match="envelope"):
        OptimalSetup(span=8.0).check()


def test_the_commanded_impedance_is_soft_along_the_axis_and_stiff_across():
    k_mat, b_mat = spring_damper((1.0, 0.0, 0.0), 1200.0, 85.0, 3000.0, 200.0)
    assert np.allclose(k_mat, np.diag([1200.0, 3000.0, 3000.0])) and np.allclose(b_mat, np.diag([85.0, 200, 200]))
    k_mat, _ = spring_damper((1.0, 1.0, 0.0), 100.0, 1.0, 500.0, 1.0)
    e = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
    assert e @ k_mat @ e == pytest.approx(100.0) and np.allclose(k_mat, k_mat.T)


def _report(costs: dict[tuple[int, int], float], n: int = 3) -> OptimalReport:
    s = OptimalSetup(grid=n)
    ks, bs = s.grid_values()
    opt = s.optimum()
    pts = []
    for i in range(n):
        for j in range(n):
            k, b = float(ks[i]), float(bs[j])
            theory = impedance.expected_cost_rate(s.mass_kg, k, b, s.noise_n2s, s.force_tol_n, s.position_tol_m)
            vx, vv = s.noise_n2s / (2 * b * k), s.noise_n2s / (2 * b * s.mass_kg)
            pts.append(PointResult(i=i, j=j, k_n_per_m=k, b_ns_per_m=b, zeta=0.7, cost=costs.get((i, j), theory),
                                   cost_theory=theory, cost_sampled=theory, var_x_m2=vx * 1.05, var_x_theory=vx,
                                   var_x_sampled=vx, var_v_m2s2=vv * 0.97, var_v_theory=vv, var_v_sampled=vv,
                                   rel_std_x=0.03, rel_std_v=0.02, mean_x_m=0.0, twin_error=0.001,
                                   noise_measured_n2s=5.0, run_s=10.0, samples=10000, missing=0, cmd_in_force=1.0,
                                   deadline_misses=0, wall_s=1.0))
    return OptimalReport(setup=s, axis=(1.0, 0.0, 0.0), axis_mass_kg=s.mass_kg, optimum=opt, var_run_s=10.0,
                         var_needed_s=200.0, points=pts)


def test_the_verdict_passes_a_minimum_at_the_prediction_and_fails_one_beside_it():
    good = judge(_report({}))
    assert good["minimum"]["passed"] and good["variances"]["passed"] and good["loop"]["passed"]
    shifted = judge(_report({(2, 1): 0.5}))
    assert not shifted["minimum"]["passed"], "a minimum one cell off the prediction fails"
    assert shifted["minimum"]["measured_k_n_per_m"] == pytest.approx(4800.0)
