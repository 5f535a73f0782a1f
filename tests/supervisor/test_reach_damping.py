"""The reach's damping is the optimal impedance of the task on every eigen-axis of the end-point inertia."""

from __future__ import annotations

import numpy as np
import pytest

from marble.core import impedance
from marble.services.supervisor.policy import PolicyParams, reach_damping


@pytest.mark.parametrize("model", ["rrp", "panda"])
def test_reach_damping_is_the_optimal_impedance_tensors_damping(model):
    p = PolicyParams(model=model)
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = rng.uniform(-1.0, 1.0, p.kin.n)
        if model == "rrp":
            q[2] = rng.uniform(0.45, 0.8)  # the boom's stroke
        ftol, xtol = rng.uniform(1.0, 20.0), rng.uniform(0.005, 0.05)
        want = impedance.optimal_impedance_tensor(p.kin.end_point_inertia(q), ftol, xtol).damping
        got = reach_damping(q, p, ftol, xtol)
        assert np.allclose(got, want, rtol=1e-12, atol=1e-9), (q, got, want)
        assert np.allclose(got, got.T), "symmetric"


@pytest.mark.parametrize("tol", [(0.0, 0.01), (5.0, 0.0), (float("nan"), 0.01), (5.0, float("inf"))])
def test_reach_damping_refuses_tolerances_that_are_not_finite_and_positive(tol):
    with pytest.raises(ValueError, match="tolerances must be finite numbers > 0"):
        reach_damping(np.array([0.1, 0.3, 0.6]), PolicyParams(), *tol)


def test_the_rrp_arms_closed_form_eigen_masses_and_axes_rebuild_its_end_point_inertia():
    from marble.core import arm, scalar

    rng = np.random.default_rng(11)
    params = arm.ArmParams()
    for _ in range(50):
        q = (rng.uniform(-3, 3), rng.uniform(-1.4, 1.4), rng.uniform(0.45, 0.8))
        masses, axes = scalar.end_point_eigen(q, params)
        a = np.array(axes)
        assert np.allclose(a @ a.T, np.eye(3), atol=1e-12), "unit, orthogonal axes"
        lam = arm.end_point_inertia(np.array(q), params)
        assert np.allclose(a.T @ np.diag(masses) @ a, lam, rtol=1e-10, atol=1e-10)
    with pytest.raises(ValueError, match="unbounded"):
        scalar.end_point_eigen((0.0, 0.0, 0.0), params)  # a boom of no length: J is singular
