"""Kinematics of the spherical R-R-P arm: Jacobian, power balance, inertia, gravity."""

import numpy as np

from marble.core import arm as A

RNG = np.random.default_rng(3)


def random_q() -> np.ndarray:
    lo, hi = np.array(A.ArmParams().q_min), np.array(A.ArmParams().q_max)
    return RNG.uniform(lo, hi)


def test_forward_kinematics_is_spherical_coordinates_about_the_shoulder():
    q = np.array([np.pi / 2, 0.0, 0.8])
    np.testing.assert_allclose(A.forward_kinematics(q), [0.0, 0.8, 0.5], atol=1e-12,
                               err_msg="azimuth 90 deg, horizontal boom: end-point on +y at shoulder height")
    q = np.array([0.0, np.pi / 2 - 1e-12, 0.6])
    np.testing.assert_allclose(A.forward_kinematics(q), [0.0, 0.0, 1.1], atol=1e-9,
                               err_msg="elevation 90 deg: end-point straight above the shoulder")


def test_jacobian_matches_finite_differences():
    h = 1e-6
    for _ in range(50):
        q = random_q()
        num = np.column_stack([(A.forward_kinematics(q + h * e) - A.forward_kinematics(q - h * e)) / (2 * h)
                               for e in np.eye(3)])
        np.testing.assert_allclose(A.jacobian(q), num, atol=1e-8, err_msg=f"J(q) at q={q}")
        for i in range(3):
            np.testing.assert_allclose(A.axis_jacobian(q, i), num[:, i], atol=1e-8,
                                       err_msg=f"axis {i} column of J at q={q}")


def test_power_balance_tau_dot_qd_equals_force_dot_v():
    for _ in range(50):
        q, qd, f = random_q(), RNG.normal(size=3), RNG.normal(size=3) * 20
        tau = A.joint_efforts(q, f)
        v = A.end_point_velocity(q, qd)
        assert abs(tau @ qd - f @ v) < 1e-9 * max(1.0, abs(f @ v)), "joint power must equal end-point power"
        per_axis = np.array([A.axis_jacobian(q, i) @ f for i in range(3)])
        np.testing.assert_allclose(per_axis, tau, atol=1e-12, err_msg="per-axis tau_i = J_i . F equals J^T F")


def test_end_point_inertia_gives_the_same_kinetic_energy_as_joint_inertia():
    for _ in range(20):
        q, qd = random_q(), RNG.normal(size=3)
        v = A.end_point_velocity(q, qd)
        lam = A.end_point_inertia(q)
        assert np.all(np.linalg.eigvalsh(lam) > 0), "end-point inertia is positive definite away from singularity"
        assert abs(0.5 * v @ lam @ v - A.kinetic_energy(q, qd)) < 1e-9, "T = v^T Lambda v / 2 = qd^T M qd / 2"


def test_radial_inertia_is_the_slide_mass():
    arm = A.ArmParams()
    m = A.mass_matrix(np.array([0.2, 0.3, 0.7]), arm)
    assert abs(m[2, 2] - arm.slide_mass_kg) < 1e-12, "only the slide moves along the boom"


def test_gravity_effort_is_the_gradient_of_the_link_potential():
    h = 1e-6
    for _ in range(20):
        q = random_q()
        num = np.array([(A.gravity_potential(q + h * e) - A.gravity_potential(q - h * e)) / (2 * h) for e in np.eye(3)])
        np.testing.assert_allclose(A.gravity_effort(q), num, atol=1e-6, err_msg="g(q) = dV/dq")
