"""Potential fields: force = -grad(phi), finite-range hills, plain superposition."""

import numpy as np
import pytest

from marble.core import fields as F

RNG = np.random.default_rng(7)


def numerical_gradient(field: F.Field, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    return np.array([(F.potential(field, x + h * e) - F.potential(field, x - h * e)) / (2 * h) for e in np.eye(3)])


def sample_fields() -> dict[str, F.Field]:
    k = np.array([[300.0, 20.0, 0.0], [20.0, 200.0, 10.0], [0.0, 10.0, 100.0]])
    return {
        "spring": F.spring(k, [0.1, 0.2, 0.6]),
        "valley": F.valley([0.5, 0.1, 0.7], k_n_per_m=400.0, fmax_n=30.0),
        "hill": F.hill([0.4, 0.0, 0.6], height_j=5.0, range_m=0.3),
        "wall": F.wall([0.0, 0.0, 1.0], offset_m=0.5, k_n_per_m=2e4),
        "uniform": F.uniform([0.0, 0.0, 29.43]),
    }


@pytest.mark.parametrize("name", list(sample_fields()))
def test_force_is_minus_gradient_of_potential(name):
    field = sample_fields()[name]
    for _ in range(50):
        x = np.array([0.4, 0.0, 0.6]) + RNG.uniform(-0.35, 0.35, 3)
        num = numerical_gradient(field, x)
        np.testing.assert_allclose(F.force(field, x), -num, atol=1e-5 * max(1.0, np.abs(num).max()),
                                   err_msg=f"{name}: force must equal -grad(phi) at {x}")


def test_sum_of_components_is_curl_free_and_additive():
    parts = list(sample_fields().values())
    total = parts[0]
    for p in parts[1:]:
        total = total + p
    pts = np.array([0.4, 0.0, 0.6]) + RNG.uniform(-0.4, 0.4, (200, 3))
    np.testing.assert_allclose(F.potential(total, pts), sum(F.potential(p, pts) for p in parts), rtol=1e-12,
                               err_msg="potential of a sum must be the sum of potentials")
    np.testing.assert_allclose(F.force(total, pts), sum(F.force(p, pts) for p in parts), rtol=1e-12, atol=1e-12,
                               err_msg="force of a sum must be the sum of forces")
    # curl-free: the Jacobian of the force is symmetric (crossed partials equal)
    h = 1e-6
    for x in pts[:20]:
        jac = np.column_stack([(F.force(total, x + h * e) - F.force(total, x - h * e)) / (2 * h) for e in np.eye(3)])
        np.testing.assert_allclose(jac, jac.T, atol=1e-3 * max(1.0, np.abs(jac).max()),
                                   err_msg=f"dF_i/dx_j must equal dF_j/dx_i (zero curl) at {x}")


def test_hill_force_is_zero_at_and_beyond_its_range():
    hill = F.hill([0.0, 0.0, 0.0], height_j=3.0, range_m=0.2)
    directions = RNG.normal(size=(500, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    for dist in (0.2, 0.2000001, 0.25, 1.0, 100.0):
        pts = dist * directions
        pts = pts[np.einsum("pk,pk->p", pts, pts) >= 0.2**2]  # beyond the range as the float sees it
        assert len(pts) > 100
        assert np.all(F.force(hill, pts) == 0.0), f"hill force must be exactly zero at distance {dist} >= range"
        assert np.all(F.potential(hill, pts) == 0.0), f"hill potential must be exactly zero at {dist}"
    on_edge = np.array([[0.2, 0.0, 0.0], [0.0, -0.2, 0.0], [0.0, 0.0, 0.2]])
    assert np.all(F.force(hill, on_edge) == 0.0), "exactly zero on the range sphere itself"
    inside = 0.19 * directions
    assert np.all(np.linalg.norm(F.force(hill, inside), axis=1) > 0), "inside the range the hill must push"


def test_hill_is_bounded_pushes_outward_and_is_smooth_at_its_edge():
    h, r = 3.0, 0.2
    hill = F.hill([0.0, 0.0, 0.0], height_j=h, range_m=r)
    d = np.linspace(1e-4, 0.25, 5001)
    pts = np.column_stack([d, np.zeros_like(d), np.zeros_like(d)])
    phi = F.potential(hill, pts)
    fx = F.force(hill, pts)[:, 0]
    assert phi.max() <= h + 1e-12, "hill potential is bounded by its height"
    assert np.all(fx >= 0), "hill force points away from its centre"
    assert abs(fx.max() - F.HILL_PEAK_FORCE_FACTOR * h / r) < 1e-3 * fx.max(), "peak push is 1.717 h/R"
    just_inside = F.force(hill, np.array([r * (1 - 1e-4), 0.0, 0.0]))[0]
    assert just_inside < 1e-6 * fx.max(), "force goes continuously to zero at the range (C1)"


def test_valley_is_quadratic_near_target_and_its_pull_saturates():
    k, fmax = 400.0, 30.0
    v = F.valley([0.0, 0.0, 0.0], k_n_per_m=k, fmax_n=fmax)
    small = np.array([1e-4, 0.0, 0.0])
    assert abs(F.force(v, small)[0] + k * 1e-4) < 1e-6 * k * 1e-4 * 1e3, "near the target F = -k d"
    assert abs(F.potential(v, small) - 0.5 * k * 1e-8) < 1e-3 * 0.5 * k * 1e-8, "near the target phi = k d^2/2"
    far = np.array([[d, 0.0, 0.0] for d in (1.0, 10.0, 1e3)])
    mags = np.linalg.norm(F.force(v, far), axis=1)
    assert np.all(mags < fmax) and mags[-1] > 0.999 * fmax, f"pull saturates at fmax={fmax}, got {mags}"
    assert F.potential(v, np.zeros(3)) == 0.0, "valley minimum is zero at the target"


def test_wall_pushes_only_when_penetrated():
    w = F.wall([0.0, 0.0, 2.0], offset_m=0.5, k_n_per_m=1e4)
    assert np.all(F.force(w, np.array([0.3, 0.1, 0.51])) == 0.0), "no force outside the wall"
    f_in = F.force(w, np.array([0.3, 0.1, 0.49]))
    np.testing.assert_allclose(f_in, [0.0, 0.0, 1e4 * 0.01], rtol=1e-9, err_msg="F = k * penetration * n")


def test_spring_and_uniform_field_units_and_symmetry():
    k = np.diag([100.0, 200.0, 300.0])
    s = F.spring(k, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(F.force(s, np.array([1.1, 2.0, 2.9])), [-10.0, 0.0, 30.0], atol=1e-12,
                               err_msg="F = K (x0 - x) in N for K in N/m and x in m")
    # symmetric about x0: opposite displacements give opposite forces and equal potentials
    d = np.array([0.05, -0.02, 0.03])
    np.testing.assert_allclose(F.force(s, s.spring_x0[0] + d), -F.force(s, s.spring_x0[0] - d), atol=1e-12)
    assert abs(F.potential(s, s.spring_x0[0] + d) - F.potential(s, s.spring_x0[0] - d)) < 1e-12
    g = F.uniform([0.0, 0.0, 29.43])  # holds 3 kg against gravity
    np.testing.assert_allclose(F.force(g, RNG.uniform(size=(5, 3))), np.tile([0.0, 0.0, 29.43], (5, 1)))


def test_impedance_force_adds_damping_about_virtual_velocity():
    field = F.spring(np.eye(3) * 100.0, [0.0, 0.0, 0.0])
    b = np.eye(3) * 20.0
    f = F.impedance_force(field, b, np.array([0.1, 0.0, 0.0]), np.zeros(3), np.array([0.0, 0.2, 0.0]))
    np.testing.assert_allclose(f, [2.0, -4.0, 0.0], atol=1e-12, err_msg="F = B (v0 - v) at x = x0")


def test_thousand_hills_evaluate_in_one_vectorised_call():
    centres = RNG.uniform(-1, 1, (1000, 3))
    many = F.Field(hill_centre=centres, hill_height=np.full(1000, 2.0), hill_range=np.full(1000, 0.1))
    x = np.array([0.1, 0.2, 0.3])
    one_by_one = sum(F.force(F.hill(c, 2.0, 0.1), x) for c in centres)
    np.testing.assert_allclose(F.force(many, x), one_by_one, atol=1e-9,
                               err_msg="vectorised sum of 1000 hills equals the loop")
