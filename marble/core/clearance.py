"""Clearance between the end-point and the invaders: the distance to the nearest invader's surface (m).

Negative inside an invader. The supervisor's monitor and the soak judge observed states with the same
:func:`state_clearance`; :func:`clearance` is its plain-float law and :func:`clearance_np` its numpy twin.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np

Vec = Sequence[float]

# Invaders stamped this much later than a state are of another plant's clock: a restarted plant counts its time from
# 0 again at its initial pose, and until perception has seen it the invaders on the bus are the old plant's world.
# (In one clock a state is at most a perception period, ~33 ms, older than the invaders that follow it.)
OTHER_CLOCK_S = 0.25


class Invader(Protocol):
    @property
    def position(self) -> Vec: ...
    @property
    def velocity(self) -> Vec: ...
    @property
    def radius(self) -> float: ...


class InvaderSet(Protocol):
    @property
    def t_s(self) -> float: ...
    @property
    def invaders(self) -> Sequence[Invader]: ...


class EndPoint(Protocol):
    @property
    def t_s(self) -> float: ...
    @property
    def x(self) -> Vec: ...


def clearance(x: Vec, invaders: Sequence[Invader], dt_s: float = 0.0) -> float:
    """Smallest distance from ``x`` to an invader's surface (m), invaders moved on by their velocity for ``dt_s``;
    ``inf`` without invaders."""
    best = math.inf
    for inv in invaders:
        p, v = inv.position, inv.velocity
        d = math.dist(x, (p[0] + v[0] * dt_s, p[1] + v[1] * dt_s, p[2] + v[2] * dt_s)) - inv.radius
        best = min(best, d)
    return best


def clearance_np(x: np.ndarray, centres: np.ndarray, velocities: np.ndarray, radii: np.ndarray,
                 dt_s: float = 0.0) -> float:
    """:func:`clearance` for arrays: ``centres`` and ``velocities`` (n, 3), ``radii`` (n,)."""
    if len(radii) == 0:
        return math.inf
    d = np.linalg.norm(centres + velocities * dt_s - np.asarray(x), axis=1) - radii
    return float(d.min())


def state_clearance(st: EndPoint, inv: InvaderSet | None) -> float | None:
    """The clearance of an observed state to the invaders last published (moved on to the state's time when they
    are older), or None when there are none yet, or they belong to another plant's clock and say nothing about
    this state."""
    if inv is None or not inv.invaders:
        return None
    lead = inv.t_s - st.t_s
    if lead > OTHER_CLOCK_S:
        return None
    return clearance(st.x, inv.invaders, max(0.0, -lead))
