"""The same laws as :mod:`marble.core.fields` and :mod:`marble.core.arm`, for ONE point, in plain floats.

This is the axis workers' hot path: for 3-vectors numpy's per-call overhead (~1 us a call) dominates, and a
tick needs a few dozen of them. Tests check every function here against the vectorised reference. For many
components (``VECTOR_THRESHOLD`` and more) the vectorised :func:`marble.core.fields.force` is faster.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from marble.core import fields
from marble.core.arm import ArmParams

VECTOR_THRESHOLD = 24
Vec = tuple[float, float, float]
Joints = tuple[float, ...]  # one number per axis (the R-R-P arm's three)


@dataclass(frozen=True, slots=True)
class PointField:
    """A :class:`~marble.core.fields.Field` unpacked into tuples for scalar evaluation."""

    springs: tuple[tuple[tuple[float, ...], Vec], ...]  # (K row-major 9, x0)
    valleys: tuple[tuple[float, float, float, float, float], ...]  # cx, cy, cz, k, fmax
    hills: tuple[tuple[float, float, float, float, float], ...]  # cx, cy, cz, h, R^2
    walls: tuple[tuple[float, float, float, float, float], ...]  # nx, ny, nz, offset, k
    uniform: Vec
    n_components: int
    vector: fields.Field | None  # the reference, used (and needed) only from VECTOR_THRESHOLD components on

    @staticmethod
    def of(f: fields.Field) -> PointField:
        u = f.uniform_force.sum(axis=0) if len(f.uniform_force) else (0.0, 0.0, 0.0)
        n = len(f.spring_k) + len(f.valley_k) + len(f.hill_height) + len(f.wall_k) + len(f.uniform_force)
        return PointField(
            springs=tuple((tuple(float(v) for v in k.ravel()), _v(x0)) for k, x0 in zip(f.spring_k, f.spring_x0,
                                                                                            strict=True)),
            valleys=tuple((*_v(c), float(k), float(fm)) for c, k, fm in zip(f.valley_centre, f.valley_k,
                                                                              f.valley_fmax, strict=True)),
            hills=tuple((*_v(c), float(h), float(r) ** 2) for c, h, r in zip(f.hill_centre, f.hill_height,
                                                                               f.hill_range, strict=True)),
            walls=tuple((*_v(nrm), float(o), float(k)) for nrm, o, k in zip(f.wall_normal, f.wall_offset, f.wall_k,
                                                                             strict=True)),
            uniform=_v(u), n_components=n, vector=f)


def _v(a: Any) -> Vec:
    return (float(a[0]), float(a[1]), float(a[2]))


def force(pf: PointField, x: Vec) -> Vec:
    """``-grad phi_total(x)`` (N): equals :func:`marble.core.fields.force` at one point."""
    if pf.n_components >= VECTOR_THRESHOLD:
        assert pf.vector is not None, "a PointField with many components carries its vectorised field"
        f = fields.force(pf.vector, x)  # type: ignore[arg-type]
        return (float(f[0]), float(f[1]), float(f[2]))
    px, py, pz = x
    fx, fy, fz = pf.uniform
    for km, (x0, y0, z0) in pf.springs:
        ex, ey, ez = px - x0, py - y0, pz - z0
        fx -= km[0] * ex + km[1] * ey + km[2] * ez
        fy -= km[3] * ex + km[4] * ey + km[5] * ez
        fz -= km[6] * ex + km[7] * ey + km[8] * ez
    for cx, cy, cz, k, fm in pf.valleys:
        dx, dy, dz = px - cx, py - cy, pz - cz
        s = k / math.sqrt(1.0 + (dx * dx + dy * dy + dz * dz) * (k / fm) ** 2)
        fx -= s * dx
        fy -= s * dy
        fz -= s * dz
    for cx, cy, cz, h, r2 in pf.hills:
        dx, dy, dz = px - cx, py - cy, pz - cz
        u = 1.0 - (dx * dx + dy * dy + dz * dz) / r2
        if u > 0.0:  # exactly zero at and beyond the range
            s = 6.0 * h * u * u / r2
            fx += s * dx
            fy += s * dy
            fz += s * dz
    for nx, ny, nz, off, k in pf.walls:
        pen = off - (nx * px + ny * py + nz * pz)
        if pen > 0.0:
            fx += k * pen * nx
            fy += k * pen * ny
            fz += k * pen * nz
    return (fx, fy, fz)


def kinematics(q: Joints, qd: Joints, arm: ArmParams) -> tuple[Vec, Vec, tuple[Vec, Vec, Vec]]:
    """End-point position, velocity and the three Jacobian columns ``J_i`` (see :mod:`marble.core.arm`)."""
    theta, phi, r = q
    ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(phi), math.sin(phi)
    j0 = (-r * cp * st, r * cp * ct, 0.0)
    j1 = (-r * sp * ct, -r * sp * st, r * cp)
    j2 = (cp * ct, cp * st, sp)
    x = (r * cp * ct, r * cp * st, arm.shoulder_height_m + r * sp)
    a, b, c = qd
    v = (j0[0] * a + j1[0] * b + j2[0] * c, j0[1] * a + j1[1] * b + j2[1] * c, j1[2] * b + j2[2] * c)
    return x, v, (j0, j1, j2)


def gravity_effort(q: Joints, axis: int, arm: ArmParams) -> float:
    """Component ``axis`` of :func:`marble.core.arm.gravity_effort`."""
    if axis == 0:
        return 0.0
    phi, r = q[1], q[2]
    g = arm.gravity_mps2
    if axis == 1:
        return g * math.cos(phi) * (arm.boom_mass_kg * arm.boom_com_m + arm.slide_mass_kg * r)
    return g * math.sin(phi) * arm.slide_mass_kg


# --- the energy bound, v_max = sqrt(2 (T(q, qd) + phi(x) - phi_min) / m_min), for one state -------------------


def kinetic_energy(q: Joints, qd: Joints, arm: ArmParams) -> float:
    """``T = qd^T M(q) qd / 2`` (J): equals :func:`marble.core.arm.kinetic_energy`.

    The boom and the slide turn with ``omega = theta' z + phi' a``, which is ``(sin phi, cos phi, 0) theta' +
    (0, 0, 1) phi'`` in the link-1 frame; their centres move on the boom at ``c1`` and ``r``.
    """
    _, phi, r = q
    td, pd, rd = qd
    c, s = math.cos(phi), math.sin(phi)
    b, sl = arm.boom_inertia_com_kgm2, arm.slide_inertia_com_kgm2
    m1c2 = arm.boom_mass_kg * arm.boom_com_m**2
    m2r2 = arm.slide_mass_kg * r * r
    t2 = td * td
    spin = (b[0] + sl[0]) * s * s + (b[1] + sl[1]) * c * c
    return 0.5 * (arm.turret_izz_kgm2 * t2 + (m1c2 + m2r2) * (c * c * t2 + pd * pd) + spin * t2
                  + (b[2] + sl[2]) * pd * pd + arm.slide_mass_kg * rd * rd)


def end_point_eigen(q: Joints, arm: ArmParams) -> tuple[Vec, tuple[Vec, Vec, Vec]]:
    """The end-point inertia's eigen-masses (kg) and eigen-axes (unit, world), in closed form: equals the
    eigendecomposition of :func:`marble.core.arm.end_point_inertia`. ``M(q)`` is diagonal (:func:`kinetic_energy`
    has no cross terms) and ``J``'s columns are orthogonal, ``(r cos phi e_theta, r e_phi, e_r)``, so
    ``Lambda = J^-T M J^-1`` has the axes ``e_theta, e_phi, e_r`` and the masses ``M_00 / (r cos phi)^2``,
    ``M_11 / r^2`` and ``M_22``. ValueError where ``J`` is singular (the boom vertical, or of no length)."""
    theta, phi, r = q
    ct, st, c, s = math.cos(theta), math.sin(theta), math.cos(phi), math.sin(phi)
    if r * c == 0.0:
        raise ValueError(f"the end-point inertia is unbounded at q = {tuple(q)} (J is singular)")
    b, sl = arm.boom_inertia_com_kgm2, arm.slide_inertia_com_kgm2
    m1c2 = arm.boom_mass_kg * arm.boom_com_m**2
    m2r2 = arm.slide_mass_kg * r * r
    m_theta = arm.turret_izz_kgm2 + (m1c2 + m2r2) * c * c + (b[0] + sl[0]) * s * s + (b[1] + sl[1]) * c * c
    m_phi = m1c2 + m2r2 + b[2] + sl[2]
    masses = (m_theta / (r * c) ** 2, m_phi / (r * r), arm.slide_mass_kg)
    axes = ((-st, ct, 0.0), (-s * ct, -s * st, c), (c * ct, c * st, s))
    return masses, axes


def potential(pf: PointField, x: Vec) -> float:
    """``phi_total(x)`` (J): equals :func:`marble.core.fields.potential` at one point."""
    if pf.n_components >= VECTOR_THRESHOLD:
        assert pf.vector is not None, "a PointField with many components carries its vectorised field"
        return float(fields.potential(pf.vector, x))  # type: ignore[arg-type]
    px, py, pz = x
    phi = -(pf.uniform[0] * px + pf.uniform[1] * py + pf.uniform[2] * pz)
    for km, (x0, y0, z0) in pf.springs:
        ex, ey, ez = px - x0, py - y0, pz - z0
        phi += 0.5 * (ex * (km[0] * ex + km[1] * ey + km[2] * ez) + ey * (km[3] * ex + km[4] * ey + km[5] * ez)
                      + ez * (km[6] * ex + km[7] * ey + km[8] * ez))
    for cx, cy, cz, k, fm in pf.valleys:
        d2 = (px - cx) ** 2 + (py - cy) ** 2 + (pz - cz) ** 2
        phi += (fm * fm / k) * (math.sqrt(1.0 + d2 * (k / fm) ** 2) - 1.0)
    for cx, cy, cz, h, r2 in pf.hills:
        u = 1.0 - ((px - cx) ** 2 + (py - cy) ** 2 + (pz - cz) ** 2) / r2
        if u > 0.0:
            phi += h * u * u * u
    for nx, ny, nz, off, k in pf.walls:
        pen = off - (nx * px + ny * py + nz * pz)
        if pen > 0.0:
            phi += 0.5 * k * pen * pen
    return phi


def potential_floor(pf: PointField, arm: ArmParams) -> float:
    """A lower bound of ``phi_total`` over the ball that holds the workspace: equals
    :func:`marble.core.fields.potential_lower_bound` (only the uniform component can go below zero)."""
    fx, fy, fz = pf.uniform
    return -(fz * arm.shoulder_height_m) - math.sqrt(fx * fx + fy * fy + fz * fz) * arm.q_max[2]


def speed_bound(pf: PointField, q: Joints, qd: Joints, arm: ArmParams, m_min_kg: float) -> float:
    """The top end-point speed (m/s) the field allows from the state ``(q, qd)``: equals
    :func:`marble.core.energy.command_speed_bound`."""
    x, _, _ = kinematics(q, qd, arm)
    energy = kinetic_energy(q, qd, arm) + potential(pf, x) - potential_floor(pf, arm)
    return math.sqrt(max(0.0, 2.0 * energy / m_min_kg))
