"""Curl-free force fields given by potentials, and the impedance law that sums them.

The commanded end-point behaviour (Hogan 1985, Part III)::

    F(x, v) = K (x0 - x) + B (v0 - v) - grad(phi_total)(x)
    phi_total = sum of valleys + hills + walls + uniform fields        (plain addition)

Every component is a potential ``phi(x)`` with force ``F(x) = -grad phi(x)``, so any sum is curl-free and
``kinetic + potential`` energy can only fall while no external source acts (see ``marble.core.energy``).

* **valley** (target acquisition): ``phi = (f^2/k) (sqrt(1 + (k d/f)^2) - 1)``, ``d = |x - c|``. Quadratic
  with stiffness ``k`` near the target, force saturating at ``f`` far away (bounded pull). Minimum 0.
* **hill** (obstacle avoidance): ``phi = h (1 - d^2/R^2)^3`` for ``d < R``, else exactly 0. Bounded at the
  centre (``h``), C2 at ``d = R`` where potential and force are exactly zero. Peak push ``~1.72 h/R``
  at ``d = R/sqrt(5)``.
* **wall** (one-sided plane, solid where ``n.x < offset``): ``phi = k/2 max(0, offset - n.x)^2``.
* **uniform** (gravity-like): ``phi = -f.x``, force ``f`` everywhere (e.g. payload gravity compensation).
* **stiffness** ``K`` (symmetric PSD) about ``x0``: ``phi = (x-x0)^T K (x-x0) / 2``; damping ``B`` about ``v0``
  is the dissipative part and has no potential.

All functions take points of shape ``(3,)`` or ``(P, 3)`` and evaluate every component at once (vectorised).
Numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import NDArray

Arr = NDArray[np.float64]

HILL_PEAK_FORCE_FACTOR = 6.0 * (0.8**2) / np.sqrt(5.0)  # max |F| of a hill = factor * h / R


def _empty(n: int = 3) -> Arr:
    return np.zeros((0, n)) if n else np.zeros(0)


@dataclass(frozen=True)
class Field:
    """A superposition of potential field components (arrays, one row per component).

    ``a + b`` is plain superposition: every component list is concatenated, so
    ``potential(a + b, x) == potential(a, x) + potential(b, x)`` exactly.
    """

    spring_k: Arr = field(default_factory=lambda: np.zeros((0, 3, 3)))  # (Ns, 3, 3) N/m, symmetric PSD
    spring_x0: Arr = field(default_factory=_empty)  # (Ns, 3) virtual positions, m
    valley_centre: Arr = field(default_factory=_empty)  # (Nv, 3) m
    valley_k: Arr = field(default_factory=lambda: np.zeros(0))  # (Nv,) N/m
    valley_fmax: Arr = field(default_factory=lambda: np.zeros(0))  # (Nv,) N
    hill_centre: Arr = field(default_factory=_empty)  # (Nh, 3) m
    hill_height: Arr = field(default_factory=lambda: np.zeros(0))  # (Nh,) J
    hill_range: Arr = field(default_factory=lambda: np.zeros(0))  # (Nh,) m
    wall_normal: Arr = field(default_factory=_empty)  # (Nw, 3) unit
    wall_offset: Arr = field(default_factory=lambda: np.zeros(0))  # (Nw,) m
    wall_k: Arr = field(default_factory=lambda: np.zeros(0))  # (Nw,) N/m
    uniform_force: Arr = field(default_factory=_empty)  # (Nu, 3) N

    def __add__(self, other: Field) -> Field:
        return Field(**{
            f.name: np.concatenate([getattr(self, f.name), getattr(other, f.name)])
            for f in fields(Field)
        })


def valley(centre: Arr, k_n_per_m: float, fmax_n: float) -> Field:
    return Field(valley_centre=np.reshape(centre, (1, 3)).astype(float), valley_k=np.array([k_n_per_m]),
                 valley_fmax=np.array([fmax_n]))


def hill(centre: Arr, height_j: float, range_m: float) -> Field:
    return Field(hill_centre=np.reshape(centre, (1, 3)).astype(float), hill_height=np.array([height_j]),
                 hill_range=np.array([range_m]))


def wall(normal: Arr, offset_m: float, k_n_per_m: float) -> Field:
    n = np.asarray(normal, dtype=float)
    return Field(wall_normal=(n / np.linalg.norm(n)).reshape(1, 3), wall_offset=np.array([offset_m]),
                 wall_k=np.array([k_n_per_m]))


def uniform(force_n: Arr) -> Field:
    return Field(uniform_force=np.reshape(force_n, (1, 3)).astype(float))


def spring(stiffness_n_per_m: Arr, x0_m: Arr) -> Field:
    return Field(spring_k=np.asarray(stiffness_n_per_m, dtype=float).reshape(1, 3, 3),
                 spring_x0=np.asarray(x0_m, dtype=float).reshape(1, 3))


# --- per-kind evaluation: points (P,3) -> potentials (P,) and forces (P,3) ------------------------


def _valley(p: Arr, f: Field) -> tuple[Arr, Arr]:
    if f.valley_k.size == 0:
        return np.zeros(len(p)), np.zeros_like(p)
    d = p[:, None, :] - f.valley_centre[None, :, :]  # (P, N, 3)
    dist2 = np.einsum("pnk,pnk->pn", d, d)
    k, fm = f.valley_k[None, :], f.valley_fmax[None, :]
    s = np.sqrt(1.0 + dist2 * (k / fm) ** 2)
    phi = (fm**2 / k) * (s - 1.0)
    force = -(k / s)[:, :, None] * d
    return phi.sum(axis=1), force.sum(axis=1)


def _hill(p: Arr, f: Field) -> tuple[Arr, Arr]:
    if f.hill_height.size == 0:
        return np.zeros(len(p)), np.zeros_like(p)
    d = p[:, None, :] - f.hill_centre[None, :, :]
    r2 = f.hill_range[None, :] ** 2
    u = np.maximum(1.0 - np.einsum("pnk,pnk->pn", d, d) / r2, 0.0)  # exactly 0 at and beyond the range
    h = f.hill_height[None, :]
    phi = h * u**3
    force = (6.0 * h * u**2 / r2)[:, :, None] * d  # -grad: pushes away from the centre
    return phi.sum(axis=1), force.sum(axis=1)


def _wall(p: Arr, f: Field) -> tuple[Arr, Arr]:
    if f.wall_k.size == 0:
        return np.zeros(len(p)), np.zeros_like(p)
    pen = np.maximum(f.wall_offset[None, :] - p @ f.wall_normal.T, 0.0)  # (P, N)
    k = f.wall_k[None, :]
    phi = 0.5 * k * pen**2
    force = (k * pen) @ f.wall_normal
    return phi.sum(axis=1), force


def _uniform(p: Arr, f: Field) -> tuple[Arr, Arr]:
    if f.uniform_force.size == 0:
        return np.zeros(len(p)), np.zeros_like(p)
    total = f.uniform_force.sum(axis=0)
    return -(p @ total), np.broadcast_to(total, p.shape).copy()


def _spring(p: Arr, f: Field) -> tuple[Arr, Arr]:
    if f.spring_k.size == 0:
        return np.zeros(len(p)), np.zeros_like(p)
    e = p[:, None, :] - f.spring_x0[None, :, :]  # (P, N, 3)
    ke = np.einsum("nij,pnj->pni", f.spring_k, e)
    return 0.5 * np.einsum("pni,pni->p", e, ke), -ke.sum(axis=1)


_PARTS = (_spring, _valley, _hill, _wall, _uniform)


def _as_points(x: Arr) -> tuple[Arr, bool]:
    p = np.asarray(x, dtype=float)
    single = p.ndim == 1
    return (p[None, :] if single else p), single


def potential(f: Field, x: Arr) -> Arr:
    """``phi_total(x)`` (J) for points of shape (3,) or (P, 3)."""
    p, single = _as_points(x)
    phi = sum((part(p, f)[0] for part in _PARTS), np.zeros(len(p)))
    return phi[0] if single else phi


def force(f: Field, x: Arr) -> Arr:
    """``-grad phi_total(x)`` (N) for points of shape (3,) or (P, 3)."""
    p, single = _as_points(x)
    total = sum((part(p, f)[1] for part in _PARTS), np.zeros_like(p))
    return total[0] if single else total


def impedance_force(f: Field, damping_ns_per_m: Arr, v0_mps: Arr, x_m: Arr, v_mps: Arr) -> Arr:
    """The full commanded end-point force ``-grad phi(x) + B (v0 - v)`` (N) at one point."""
    return force(f, x_m) + np.asarray(damping_ns_per_m) @ (np.asarray(v0_mps) - np.asarray(v_mps))


def potential_lower_bound(f: Field, centre_m: Arr, radius_m: float) -> float:
    """A lower bound of ``phi_total`` over the ball (centre, radius) that contains the workspace (J).

    Every component but the uniform one is >= 0 with minimum 0; the uniform one is >= ``-f.c - |f| R``.
    The bound of a sum is the sum of the bounds, so this never over-estimates the minimum.
    """
    if f.uniform_force.size == 0:
        return 0.0
    total = f.uniform_force.sum(axis=0)
    return float(-(total @ np.asarray(centre_m)) - np.linalg.norm(total) * radius_m)
