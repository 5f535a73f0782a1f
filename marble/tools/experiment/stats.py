"""Statistics of the sampled loop (pure numpy): what a finite run of a 1 kHz mass-spring-damper under white
noise should measure, and how sure a measurement can be."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from marble.core import impedance

Arr = NDArray[np.float64]


# --- statistics of the sampled loop (pure) ------------------------------------------------------------------


def sampled_covariance(mass: float, k: float, b: float, noise: float, period_s: float) -> Arr:
    """Stationary covariance of ``(X, V)`` at the sampling instants of the real loop.

    Per period ``h`` the effort ``-k X_n - b V_n`` (computed from the state at ``t_n``) and the disturbance
    (variance ``S/h``) are held constant: ``z_{n+1} = A z_n + G w_n`` with the exact double-integrator step.
    Tends to ``diag(S/(2bk), S/(2bm))`` as ``h -> 0``; the difference is the bias of a 1 kHz loop.
    """
    h = period_s
    g = np.array([h * h / (2.0 * mass), h / mass])
    a = np.array([[1.0, h], [0.0, 1.0]]) - np.outer(g, [k, b])
    q = np.outer(g, g) * noise / h
    return np.asarray(np.linalg.solve(np.eye(4) - np.kron(a, a), q.reshape(-1)).reshape(2, 2), dtype=np.float64)


def correlation_integrals(mass: float, k: float, b: float) -> tuple[float, float]:
    """``I = int_0^inf rho(s)^2 ds`` (s) for ``X`` and for ``V`` of the continuous process.

    ``rho_j(s) = e_j' exp(A s) P e_j / P_jj``, so ``rho_j^2`` is ``(e_j x e_j)' exp((A (+) A) s) (p_j x p_j)``
    with the Kronecker sum ``A (+) A``: the integral is one linear solve.
    """
    a = np.array([[0.0, 1.0], [-k / mass, -b / mass]])
    p = impedance.steady_state_covariance(mass, k, b, 1.0)
    eye = np.eye(2)
    ksum = np.kron(a, eye) + np.kron(eye, a)
    out = []
    for j in range(2):
        e, pj = eye[j], p[:, j]
        out.append(float(-np.kron(e, e) @ np.linalg.solve(ksum, np.kron(pj, pj))) / p[j, j] ** 2)
    return out[0], out[1]


def variance_rel_std(mass: float, k: float, b: float, duration_s: float) -> tuple[float, float]:
    """Relative standard error of the sample variances of ``X`` and ``V`` over ``duration_s``: ``sqrt(4 I/T)``."""
    ix, iv = correlation_integrals(mass, k, b)
    return math.sqrt(4.0 * ix / duration_s), math.sqrt(4.0 * iv / duration_s)


def loop_bias(mass: float, k: float, b: float, period_s: float) -> tuple[float, float]:
    """``sampled / continuous - 1`` for the variances of ``X`` and ``V``."""
    p = sampled_covariance(mass, k, b, 1.0, period_s)
    return p[0, 0] * 2.0 * b * k - 1.0, p[1, 1] * 2.0 * b * mass - 1.0


def needed_duration(mass: float, k: float, b: float, period_s: float, tol: float = 0.10,
                    sigmas: float = 3.0) -> float:
    """Shortest run in which ``sigmas`` standard errors plus the sampled-loop bias fit within ``tol``, for both
    variances (``inf`` if the bias alone exceeds ``tol``)."""
    need = 0.0
    for integral, bias in zip(correlation_integrals(mass, k, b), loop_bias(mass, k, b, period_s), strict=True):
        room = (tol - abs(bias)) / sigmas
        if room <= 0:
            return math.inf
        need = max(need, 4.0 * integral / room**2)
    return need


def linear_response(w: Arr, mass: float, k: float, b: float, period_s: float,
                    z0: tuple[float, float] = (0.0, 0.0)) -> Arr:
    """``(X, V)`` of the ideal sampled loop driven by the force sequence ``w`` (``w[n]`` held over period n):
    the same recursion as :func:`sampled_covariance`, for one realisation. Row ``n`` is the state at ``t_n``."""
    h = period_s
    g0, g1 = h * h / (2.0 * mass), h / mass
    a00, a01, a10, a11 = 1.0 - g0 * k, h - g0 * b, -g1 * k, 1.0 - g1 * b
    x, v = float(z0[0]), float(z0[1])
    out = [(x, v)]
    for f in np.asarray(w, dtype=float).tolist():  # plain floats: ~10x faster than 2x2 numpy products
        x, v = a00 * x + a01 * v + g0 * f, a10 * x + a11 * v + g1 * f
        out.append((x, v))
    return np.array(out)


def grid_axis(centre: float, span: float, n: int) -> Arr:
    """``n`` values log-spaced from ``centre/span`` to ``centre*span`` (just ``centre`` for ``n = 1``)."""
    if n == 1:
        return np.array([centre])
    return np.asarray(centre * span ** np.linspace(-1.0, 1.0, n), dtype=np.float64)


def nearest_cells(n: int) -> set[int]:
    """Grid indices nearest the centre: the predicted optimum's cell(s) (one for odd ``n``, two for even)."""
    return {n // 2} if n % 2 else {n // 2 - 1, n // 2}
