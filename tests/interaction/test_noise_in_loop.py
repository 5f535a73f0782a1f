"""In the real loop (processes, zenoh, Exudyn, lockstep): the radial axis held by k, b against white noise is the
mass-spring-damper of Part III, with the mass given by --slide-mass."""

import math

import pytest

from marble.tools.experiment import OptimalSetup, loop_bias, run_point

pytestmark = pytest.mark.integration


def test_a_held_axis_against_white_noise_is_the_mass_spring_damper_of_the_theory(start_loop):
    # 2 kg, not the arm's 3 kg: the plant and the axis workers must both honour --slide-mass for this to hold
    setup = OptimalSetup(mass_kg=2.0, force_tol_n=12.0, position_tol_m=0.01, noise_n2s=5.0, seed=11)
    opt = setup.optimum()  # k 1200 N/m, b 69.3 N s/m
    loop = start_loop(slide_mass_kg=setup.mass_kg)
    p = run_point(loop, setup, opt.k, opt.b, run_s=setup.settle_s + 10.0)

    assert p.cmd_in_force == 1.0, "every state was answered with the command"
    assert p.missing <= 0.001 * p.samples, f"the recorder missed {p.missing} states"
    assert p.noise_measured_n2s == pytest.approx(setup.noise_n2s, rel=0.04), "the plant applies noise of strength S"
    # The realisation: X follows the ideal 1 kHz sampled loop m x'' = -k x - b x' + f driven by the recorded force,
    # sample by sample (with the arm's 3 kg instead of 2 kg it would be off by ~24 %, one period late by ~2.4 %).
    assert p.twin_error < 0.01, f"X differs from the ideal loop's response to the same force by {p.twin_error:.2%}"
    # The ensemble: over 10 s the variances carry a sampling error (stated), plus the known 1 kHz bias.
    bx, bv = loop_bias(setup.mass_kg, opt.k, opt.b, setup.period_s)
    assert abs(p.ratio_x - 1 - bx) <= 3 * p.rel_std_x, (
        f"var X = {p.ratio_x:.3f} S/(2bk); expected 1{bx:+.3f} +- {p.rel_std_x:.3f} (1 sigma)")
    assert abs(p.ratio_v - 1 - bv) <= 3 * p.rel_std_v, (
        f"var V = {p.ratio_v:.3f} S/(2bm); expected 1{bv:+.3f} +- {p.rel_std_v:.3f} (1 sigma)")
    # the mean of X over T has the standard error sqrt(S / (k^2 T)) (the spectrum of X at zero frequency is S/k^2)
    assert abs(p.mean_x_m) < 3 * math.sqrt(setup.noise_n2s / (opt.k**2 * 10.0)), f"no static offset: {p.mean_x_m} m"
