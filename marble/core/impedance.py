"""Choosing the impedance from the task (Hogan 1985, Part III). Numpy only.

Static rules, one degree of freedom, manipulator impedance ``Z`` against environmental admittance ``Y``
(``V = Y F``, ``F = Z (V0 - V)``, so ``V = YZ V0/(1+YZ)``, ``F = Z V0/(1+YZ)``):

* **power transfer**: maximise ``P = F V = Y Z^2 V0^2 / (1+YZ)^2``. ``P`` grows with ``V0`` and with ``Z``
  (run at the edge of the performance envelope); the stationary condition, ``dP/dY = 0``, is ``Z Y = 1``:
  the machine's impedance matches the environment's impedance ``1/Y`` (impedance matching);
* **manipulation**: minimise ``Q = p (V0 - V)^2 + F^2 = (p + Z^2) V0^2 / (1+YZ)^2``  ->  ``Z = p Y``.

Dynamic optimum (derived here; the scanned appendix has typos, e.g. it writes ``p^2 = Ftol/Xtol``).
Mass ``m`` held by stiffness ``k`` and damping ``b`` against white-noise force of strength ``S``
(``E[F(t)F(t+s)] = S delta(s)``): ``m x'' = -k x - b x' + F_ext``. In steady state the covariance is
``E[x v] = 0``, ``E[x^2] = S/(2bk)``, ``E[v^2] = S/(2bm)``. With interface force ``F = k x + b v`` and cost
rate ``J = E[F^2]/Ftol^2 + E[x^2]/Xtol^2 + E[v^2]/Vtol^2``::

    J = S/(2 Ftol^2) (k/b + b/m) + S/(2 b k Xtol^2) + S/(2 b m Vtol^2)
    dJ/dk = 0  ->  k_opt = Ftol / Xtol
    dJ/db = 0  ->  b_opt^2 = 2 k_opt m + Ftol^2 / Vtol^2      (= 2 k m without a velocity penalty)

so the damping ratio ``zeta = b / (2 sqrt(k m))`` is ``1/sqrt(2) = 0.707`` without a velocity penalty and
larger with one. The numerical path (Lyapunov equation + minimiser) checks the closed form.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Arr = NDArray[np.float64]


def manipulation_impedance(admittance: float, weight: float) -> float:
    """``Z = p Y``: minimises ``p (V0 - V)^2 + F^2`` ("make the impedance proportional to the admittance")."""
    _positive(admittance=admittance, weight=weight)
    return weight * admittance


def power_transfer_impedance(admittance: float) -> float:
    """``Z = 1/Y``: maximises the power ``F V`` delivered into the admittance (impedance matching)."""
    _positive(admittance=admittance)
    return 1.0 / admittance


def manipulation_cost(z: float, admittance: float, weight: float, v0: float = 1.0) -> float:
    """``Q = (p + Z^2) V0^2 / (1 + YZ)^2``."""
    return (weight + z * z) * v0 * v0 / (1.0 + admittance * z) ** 2


def transmitted_power(z: float, admittance: float, v0: float = 1.0) -> float:
    """``P = Y Z^2 V0^2 / (1 + YZ)^2``."""
    return admittance * z * z * v0 * v0 / (1.0 + admittance * z) ** 2


@dataclass(frozen=True, slots=True)
class OptimalImpedance:
    k: float  # N/m
    b: float  # N s/m
    zeta: float  # damping ratio b / (2 sqrt(k m))


def damping_ratio(k: float, b: float, mass: float) -> float:
    return b / (2.0 * math.sqrt(k * mass))


def optimal_impedance(mass: float, force_tol: float, position_tol: float,
                      velocity_tol: float | None = None) -> OptimalImpedance:
    """Closed-form optimum: ``k = Ftol/Xtol``, ``b = sqrt(2 k m + (Ftol/Vtol)^2)``."""
    _positive(mass=mass, force_tol=force_tol, position_tol=position_tol)
    k = force_tol / position_tol
    b2 = 2.0 * k * mass
    if velocity_tol is not None:
        _positive(velocity_tol=velocity_tol)
        b2 += (force_tol / velocity_tol) ** 2
    b = math.sqrt(b2)
    return OptimalImpedance(k=k, b=b, zeta=damping_ratio(k, b, mass))


def steady_state_covariance(mass: float, k: float, b: float, noise: float) -> Arr:
    """Solve the Lyapunov equation ``A P + P A^T + G S G^T = 0`` for the state ``(x, v)``."""
    a = np.array([[0.0, 1.0], [-k / mass, -b / mass]])
    g = np.array([0.0, 1.0 / mass])
    eye = np.eye(2)
    lhs = np.kron(eye, a) + np.kron(a, eye)
    rhs = -(noise * np.outer(g, g)).reshape(-1, order="F")
    return np.linalg.solve(lhs, rhs).reshape(2, 2, order="F")


def expected_cost_rate(mass: float, k: float, b: float, noise: float, force_tol: float,
                       position_tol: float, velocity_tol: float | None = None) -> float:
    """Steady-state ``E[(F/Ftol)^2 + (x/Xtol)^2 (+ (v/Vtol)^2)]`` per unit time, ``F = k x + b v``."""
    p = steady_state_covariance(mass, k, b, noise)
    kb = np.array([k, b])
    cost = float(kb @ p @ kb) / force_tol**2 + p[0, 0] / position_tol**2
    if velocity_tol is not None:
        cost += p[1, 1] / velocity_tol**2
    return cost


def optimal_impedance_numeric(mass: float, force_tol: float, position_tol: float,
                              velocity_tol: float | None = None) -> OptimalImpedance:
    """Minimise :func:`expected_cost_rate` over ``(k, b) > 0`` numerically (Nelder-Mead in log space)."""
    _positive(mass=mass, force_tol=force_tol, position_tol=position_tol)
    k_guess = force_tol / position_tol
    start = np.log([k_guess, math.sqrt(k_guess * mass)])

    def cost(logs: Arr) -> float:
        k, b = np.exp(logs)
        return expected_cost_rate(mass, k, b, 1.0, force_tol, position_tol, velocity_tol)

    best = nelder_mead(cost, start, step=0.5)
    k, b = (float(v) for v in np.exp(best))
    return OptimalImpedance(k=k, b=b, zeta=damping_ratio(k, b, mass))


def nelder_mead(fun: Callable[[Arr], float], x0: Arr, step: float = 0.1, tol: float = 1e-12,
                max_iter: int = 5000) -> Arr:
    """A small Nelder-Mead simplex minimiser (numpy only, no scipy)."""
    n = len(x0)
    simplex = np.vstack([x0] + [x0 + step * np.eye(n)[i] for i in range(n)])
    values = np.array([fun(x) for x in simplex])
    for _ in range(max_iter):
        order = np.argsort(values)
        simplex, values = simplex[order], values[order]
        if values[-1] - values[0] < tol * (abs(values[0]) + tol) and np.ptp(simplex, axis=0).max() < 1e-10:
            break
        centroid = simplex[:-1].mean(axis=0)
        reflected = centroid + (centroid - simplex[-1])
        fr = fun(reflected)
        if fr < values[0]:
            expanded = centroid + 2.0 * (centroid - simplex[-1])
            fe = fun(expanded)
            simplex[-1], values[-1] = (expanded, fe) if fe < fr else (reflected, fr)
        elif fr < values[-2]:
            simplex[-1], values[-1] = reflected, fr
        else:
            contracted = centroid + 0.5 * (simplex[-1] - centroid)
            fc = fun(contracted)
            if fc < values[-1]:
                simplex[-1], values[-1] = contracted, fc
            else:
                simplex[1:] = simplex[0] + 0.5 * (simplex[1:] - simplex[0])
                values[1:] = [fun(x) for x in simplex[1:]]
    return simplex[int(np.argmin(values))]


@dataclass(frozen=True)
class AxisImpedance:
    """Multi-axis optimum: stiffness and damping tensors sharing the inertia tensor's eigenvectors."""

    stiffness: Arr  # K (3x3) N/m
    damping: Arr  # B (3x3) N s/m
    axes: Arr  # columns: eigen-axes of the inertia tensor (world frame)
    masses: Arr  # eigen-masses (kg)
    zetas: Arr  # damping ratio per eigen-axis


def optimal_impedance_tensor(inertia: Arr, force_tol: float | Arr, position_tol: float | Arr,
                             velocity_tol: float | Arr | None = None) -> AxisImpedance:
    """Diagonalise the (end-point) inertia tensor, choose ``k, b`` per eigen-axis, rotate back.

    Tolerances are scalars or one value per eigen-axis (ascending eigen-mass order).
    """
    inertia = 0.5 * (np.asarray(inertia, dtype=float) + np.asarray(inertia, dtype=float).T)
    masses, axes = np.linalg.eigh(inertia)
    if masses[0] <= 0:
        raise ValueError(f"inertia tensor must be positive definite, eigen-masses {masses}")
    n = len(masses)
    ftol = np.broadcast_to(np.asarray(force_tol, dtype=float), (n,))
    xtol = np.broadcast_to(np.asarray(position_tol, dtype=float), (n,))
    vtol = None if velocity_tol is None else np.broadcast_to(np.asarray(velocity_tol, dtype=float), (n,))
    per_axis = [optimal_impedance(float(masses[i]), float(ftol[i]), float(xtol[i]),
                                  None if vtol is None else float(vtol[i])) for i in range(n)]
    k = np.array([o.k for o in per_axis])
    b = np.array([o.b for o in per_axis])
    return AxisImpedance(stiffness=axes @ np.diag(k) @ axes.T, damping=axes @ np.diag(b) @ axes.T,
                         axes=axes, masses=masses, zetas=np.array([o.zeta for o in per_axis]))


def _positive(**values: float) -> None:
    for name, value in values.items():
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
