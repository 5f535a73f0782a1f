"""The spherical-coordinate R-R-P arm: parameters, forward kinematics, Jacobian, inertia, gravity.

Joint coordinates ``q = (azimuth_rad, elevation_rad, radius_m)``:

* joint 0 rotates about the world z axis (azimuth ``theta``);
* joint 1 rotates the boom up from the horizontal plane (elevation ``phi``), about the horizontal axis
  ``a = (sin theta, -cos theta, 0)`` through the shoulder at height ``shoulder_height_m``;
* joint 2 slides the end-point out along the boom (radius ``r``).

End-point (world frame, metres)::

    x_ee = (r cos(phi) cos(theta),  r cos(phi) sin(theta),  h0 + r sin(phi))

Link frames (used by the Exudyn plant and by the inertia below): ``R0 = Rz(theta)``,
``R1 = R2 = Rz(theta) Rx(pi/2) Rz(phi)``; the boom points along the link-1 x axis; link 2's origin is the
end-point. Inertias are given about each link's centre of mass in its own frame.

Numpy only: no I/O, no clock, no transport.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Vec = NDArray[np.float64]

GRAVITY_MPS2 = 9.81


@dataclass(frozen=True, slots=True)
class ArmParams:
    """Geometry, mass properties and limits of the R-R-P arm (SI units)."""

    shoulder_height_m: float = 0.5
    turret_izz_kgm2: float = 0.2
    boom_mass_kg: float = 6.0
    boom_com_m: float = 0.25  # along the boom (link-1 x) from the shoulder
    boom_inertia_com_kgm2: tuple[float, float, float] = (0.01, 0.125, 0.125)  # link-1 frame, about COM
    slide_mass_kg: float = 3.0
    slide_inertia_com_kgm2: tuple[float, float, float] = (0.005, 0.02, 0.02)  # link-2 frame; COM = end-point
    q_min: tuple[float, float, float] = (-2.8, -0.6, 0.25)
    q_max: tuple[float, float, float] = (2.8, 1.2, 1.0)
    effort_limit: tuple[float, float, float] = (80.0, 160.0, 200.0)  # N m, N m, N
    gravity_mps2: float = GRAVITY_MPS2


def _unit(theta: float, phi: float) -> Vec:
    cp = np.cos(phi)
    return np.array([cp * np.cos(theta), cp * np.sin(theta), np.sin(phi)])


def _rotations(q: Vec) -> tuple[Vec, Vec]:
    theta, phi = float(q[0]), float(q[1])
    ct, st, cp, sp = np.cos(theta), np.sin(theta), np.cos(phi), np.sin(phi)
    r0 = np.array([[ct, -st, 0.0], [st, ct, 0.0], [0.0, 0.0, 1.0]])
    rx90 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    rzp = np.array([[cp, -sp, 0.0], [sp, cp, 0.0], [0.0, 0.0, 1.0]])
    return r0, r0 @ rx90 @ rzp


def forward_kinematics(q: Vec, arm: ArmParams = ArmParams()) -> Vec:
    """End-point position ``x_ee_world`` (m) for joint coordinates ``q``."""
    x = float(q[2]) * _unit(float(q[0]), float(q[1]))
    x[2] += arm.shoulder_height_m
    return x


def jacobian(q: Vec) -> Vec:
    """End-point Jacobian ``J = d x_ee / d q`` (3x3); column i is the axis-i Jacobian ``J_i``."""
    theta, phi, r = float(q[0]), float(q[1]), float(q[2])
    ct, st, cp, sp = np.cos(theta), np.sin(theta), np.cos(phi), np.sin(phi)
    return np.array(
        [
            [-r * cp * st, -r * sp * ct, cp * ct],
            [r * cp * ct, -r * sp * st, cp * st],
            [0.0, r * cp, sp],
        ]
    )


def axis_jacobian(q: Vec, axis: int) -> Vec:
    """Column ``J_i`` of the Jacobian: what one axis controller needs for ``tau_i = J_i . F``."""
    theta, phi, r = float(q[0]), float(q[1]), float(q[2])
    ct, st, cp, sp = np.cos(theta), np.sin(theta), np.cos(phi), np.sin(phi)
    if axis == 0:
        return np.array([-r * cp * st, r * cp * ct, 0.0])
    if axis == 1:
        return np.array([-r * sp * ct, -r * sp * st, r * cp])
    if axis == 2:
        return np.array([cp * ct, cp * st, sp])
    raise ValueError(f"axis must be 0, 1 or 2, got {axis}")


def end_point_velocity(q: Vec, qd: Vec) -> Vec:
    """``v_ee_world = J(q) qd`` (m/s)."""
    return jacobian(q) @ np.asarray(qd, dtype=float)


def joint_efforts(q: Vec, force_world: Vec) -> Vec:
    """``tau = J(q)^T F``: joint efforts (N m, N m, N) that put force ``F`` (N) on the end-point."""
    return jacobian(q).T @ np.asarray(force_world, dtype=float)


def mass_matrix(q: Vec, arm: ArmParams = ArmParams()) -> Vec:
    """Joint-space inertia ``M(q)`` (3x3), summed over links: ``m Jv^T Jv + Jw^T (R I R^T) Jw``."""
    theta, phi, r = float(q[0]), float(q[1]), float(q[2])
    _, r1 = _rotations(q)
    u = _unit(theta, phi)
    du_dtheta = np.array([-np.cos(phi) * np.sin(theta), np.cos(phi) * np.cos(theta), 0.0])
    du_dphi = np.array([-np.sin(phi) * np.cos(theta), -np.sin(phi) * np.sin(theta), np.cos(phi)])
    z = np.array([0.0, 0.0, 1.0])
    a = np.array([np.sin(theta), -np.cos(theta), 0.0])
    jw = np.column_stack([z, a, np.zeros(3)])  # links 1 and 2 share the boom's rotation

    m = np.zeros((3, 3))
    m[0, 0] += arm.turret_izz_kgm2
    c1 = arm.boom_com_m
    jv1 = np.column_stack([c1 * du_dtheta, c1 * du_dphi, np.zeros(3)])
    i1 = r1 @ np.diag(arm.boom_inertia_com_kgm2) @ r1.T
    m += arm.boom_mass_kg * jv1.T @ jv1 + jw.T @ i1 @ jw
    jv2 = np.column_stack([r * du_dtheta, r * du_dphi, u])
    i2 = r1 @ np.diag(arm.slide_inertia_com_kgm2) @ r1.T
    m += arm.slide_mass_kg * jv2.T @ jv2 + jw.T @ i2 @ jw
    return m


def end_point_inertia(q: Vec, arm: ArmParams = ArmParams()) -> Vec:
    """End-point inertia tensor ``Lambda = J^-T M J^-1`` (kg), so that kinetic energy is ``v^T Lambda v / 2``."""
    j_inv = np.linalg.inv(jacobian(q))
    lam = j_inv.T @ mass_matrix(q, arm) @ j_inv
    return 0.5 * (lam + lam.T)


def kinetic_energy(q: Vec, qd: Vec, arm: ArmParams = ArmParams()) -> float:
    """``T = qd^T M(q) qd / 2`` (J)."""
    qd = np.asarray(qd, dtype=float)
    return 0.5 * float(qd @ mass_matrix(q, arm) @ qd)


def gravity_potential(q: Vec, arm: ArmParams = ArmParams()) -> float:
    """Potential energy of the arm's own links in gravity (J), zero with the boom horizontal at the shoulder."""
    sp = np.sin(float(q[1]))
    g = arm.gravity_mps2
    return g * sp * (arm.boom_mass_kg * arm.boom_com_m + arm.slide_mass_kg * float(q[2]))


def gravity_effort(q: Vec, arm: ArmParams = ArmParams()) -> Vec:
    """``g(q) = dV/dq``: the joint efforts that hold the arm's own weight (gravity compensation)."""
    phi, r = float(q[1]), float(q[2])
    g = arm.gravity_mps2
    return np.array(
        [
            0.0,
            g * np.cos(phi) * (arm.boom_mass_kg * arm.boom_com_m + arm.slide_mass_kg * r),
            g * np.sin(phi) * arm.slide_mass_kg,
        ]
    )


def min_end_point_mass(arm: ArmParams = ArmParams(), samples: int = 9) -> float:
    """Smallest eigenvalue of ``Lambda`` over a grid of the joint range (kg): the lightest direction anywhere.

    Used by the energy bound: ``|v| <= sqrt(2 E / m_min)`` whatever the configuration.
    """
    lo, hi = np.asarray(arm.q_min), np.asarray(arm.q_max)
    best = np.inf
    for phi in np.linspace(lo[1], hi[1], samples):
        for r in np.linspace(lo[2], hi[2], samples):
            # Lambda does not depend on azimuth (symmetry about z).
            lam = end_point_inertia(np.array([0.0, phi, r]), arm)
            best = min(best, float(np.linalg.eigvalsh(lam)[0]))
    return best
