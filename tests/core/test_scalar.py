"""The scalar hot path computes exactly what the vectorised reference computes."""

import math

import numpy as np

from marble.core import arm as A
from marble.core import energy, scalar
from marble.core import fields as F

RNG = np.random.default_rng(5)


def mixed_field(n_hills: int) -> F.Field:
    k = np.array([[200.0, 10.0, 0.0], [10.0, 150.0, 5.0], [0.0, 5.0, 90.0]])
    f = (F.spring(k, [0.5, 0.0, 0.7]) + F.valley([0.6, 0.1, 0.6], 300.0, 15.0) + F.wall([0, 0, 1], 0.45, 2e4)
         + F.uniform([0.0, 1.0, 5.0]))
    for c in RNG.uniform([0.3, -0.3, 0.4], [0.8, 0.3, 0.9], (n_hills, 3)):
        f = f + F.hill(c, 5.0, 0.2)
    return f


def test_scalar_force_equals_vectorised_force_for_few_and_many_components():
    for n_hills in (0, 3, 40):
        f = mixed_field(n_hills)
        pf = scalar.PointField.of(f)
        for x in RNG.uniform([0.2, -0.4, 0.3], [0.9, 0.4, 1.0], (200, 3)):
            np.testing.assert_allclose(scalar.force(pf, tuple(x)), F.force(f, x), rtol=1e-12, atol=1e-10,
                                       err_msg=f"{n_hills} hills at {x}")


def test_scalar_kinematics_equal_the_arm_model():
    arm = A.ArmParams()
    for _ in range(100):
        q = RNG.uniform(arm.q_min, arm.q_max)
        qd = RNG.normal(size=3)
        x, v, jac = scalar.kinematics(tuple(q), tuple(qd), arm)
        np.testing.assert_allclose(x, A.forward_kinematics(q, arm), atol=1e-14)
        np.testing.assert_allclose(v, A.end_point_velocity(q, qd), atol=1e-13)
        np.testing.assert_allclose(np.column_stack(jac), A.jacobian(q), atol=1e-14)
        for i in range(3):
            assert abs(scalar.gravity_effort(tuple(q), i, arm) - A.gravity_effort(q, arm)[i]) < 1e-12


def test_scalar_energy_bound_equals_the_numpy_reference_over_the_joint_range():
    arm = A.ArmParams()
    m_min = A.min_end_point_mass(arm)
    for n_hills in (0, 3, 40):
        f = mixed_field(n_hills)
        pf = scalar.PointField.of(f)
        for _ in range(100):
            q, qd = RNG.uniform(arm.q_min, arm.q_max), RNG.normal(0.0, 1.0, 3)
            ref = energy.command_speed_bound(f, q, qd, arm, m_min)
            got = scalar.speed_bound(pf, tuple(q), tuple(qd), arm, m_min)  # type: ignore[arg-type]
            assert math.isclose(got, ref, rel_tol=1e-9, abs_tol=1e-12), f"bound {got} != reference {ref} at {q}"
            assert math.isclose(scalar.kinetic_energy(tuple(q), tuple(qd), arm),  # type: ignore[arg-type]
                                A.kinetic_energy(q, qd, arm), rel_tol=1e-9, abs_tol=1e-12), "T(q, qd)"
