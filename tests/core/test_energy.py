"""Energy bounds speed: with curl-free fields and damping, kinetic + potential never grows."""

import numpy as np

from marble.core import arm as A
from marble.core import energy, fields


def simulate_point_mass(field, damping, mass, x, v, dt=1e-4, steps=20000):
    """Symplectic-Euler point mass under the impedance law; returns speeds and energies."""
    speeds, energies = [], []
    for _ in range(steps):
        f = fields.impedance_force(field, damping, np.zeros(3), x, v)
        v = v + dt * f / mass
        x = x + dt * v
        speeds.append(np.linalg.norm(v))
        energies.append(0.5 * mass * v @ v + fields.potential(field, x))
    return np.array(speeds), np.array(energies)


def demo_field():
    return (fields.valley([0.6, 0.0, 0.6], k_n_per_m=300.0, fmax_n=25.0)
            + fields.hill([0.35, 0.0, 0.62], height_j=4.0, range_m=0.15)
            + fields.hill([0.5, 0.1, 0.55], height_j=2.0, range_m=0.1))


def test_energy_never_grows_and_speed_stays_below_the_bound():
    mass = 3.0
    field = demo_field()
    x0, v0 = np.array([0.1, 0.05, 0.65]), np.array([0.0, 0.3, 0.0])
    bound = energy.speed_bound(0.5 * mass * v0 @ v0, float(fields.potential(field, x0)), 0.0, mass)
    speeds, energies = simulate_point_mass(field, np.eye(3) * 5.0, mass, x0, v0)
    assert np.all(np.diff(energies) <= 1e-6), f"energy rose by {np.diff(energies).max():.2e} J in one step"
    assert speeds.max() <= bound, f"top speed {speeds.max():.3f} m/s above the bound {bound:.3f} m/s"
    assert speeds.max() > 0.5 * bound, "the bound should be reasonably tight for a lightly damped run"


def test_speed_bound_formula():
    assert abs(energy.speed_bound(0.0, 8.0, 0.0, 4.0) - 2.0) < 1e-12, "sqrt(2*8/4) = 2 m/s"
    assert energy.speed_bound(1.0, 0.0, 5.0, 1.0) == 0.0, "never negative"


def test_potential_lower_bound_covers_a_uniform_field_over_the_workspace():
    field = fields.uniform([0.0, 0.0, 30.0]) + fields.valley([0.5, 0.0, 0.5], 100.0, 10.0)
    centre, radius = energy.workspace_ball()
    lb = fields.potential_lower_bound(field, centre, radius)
    pts = centre + radius * np.random.default_rng(1).uniform(-1, 1, (5000, 3)) / np.sqrt(3)
    assert np.all(fields.potential(field, pts) >= lb - 1e-12), "lower bound must hold over the workspace"


def test_command_speed_bound_of_the_arm_at_rest_comes_from_the_potential_alone():
    arm = A.ArmParams()
    q = np.array([0.0, 0.3, 0.6])
    x = A.forward_kinematics(q, arm)
    field = fields.valley(x + np.array([0.3, 0.0, 0.0]), k_n_per_m=200.0, fmax_n=20.0)
    phi = float(fields.potential(field, x))
    expected = np.sqrt(2 * phi / A.min_end_point_mass(arm))
    assert abs(energy.command_speed_bound(field, q, np.zeros(3), arm) - expected) < 1e-12
