"""Clearance between the end-point and the invaders: the distance to the nearest invader's surface (m).

Negative inside an invader. The supervisor's monitor and the soak judge observed states with the same
:func:`state_clearance`; :func:`clearance` is its plain-float law and :func:`clearance_np` its numpy twin.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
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


def closing_speeds(x: Vec, v: Vec, inv: Invader, dt_s: float = 0.0) -> tuple[float, float]:
    """How fast the end-point and the invader close the gap between them (m/s, positive: closing), each by its own
    motion: ``(u . v_arm, -u . v_invader)`` with ``u`` the unit vector from the end-point to the invader's centre
    (moved on by ``dt_s``). Their sum is ``-d'(t)``, the rate at which the distance shrinks."""
    p, w = inv.position, inv.velocity
    c = (p[0] + w[0] * dt_s, p[1] + w[1] * dt_s, p[2] + w[2] * dt_s)
    d = (c[0] - x[0], c[1] - x[1], c[2] - x[2])
    n = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    if n == 0.0:
        return 0.0, 0.0
    u = (d[0] / n, d[1] / n, d[2] / n)
    return (u[0] * v[0] + u[1] * v[1] + u[2] * v[2]), -(u[0] * w[0] + u[1] * w[1] + u[2] * w[2])


class MovingEndPoint(EndPoint, Protocol):
    @property
    def v(self) -> Vec: ...


def collision_cause(st: MovingEndPoint, inv: InvaderSet) -> str:
    """Who moved into whom at a collision: ``"arm"`` when the end-point closed the gap at least as fast as the
    invader did (a control failure: the field should have kept it out; a tie is judged strictly, as the arm's),
    ``"invader"`` when the invader came at the arm faster than the arm moved toward it (no controller avoids an
    invader that runs into a stopped or braked arm)."""
    lead = inv.t_s - st.t_s
    dt = max(0.0, -lead)
    nearest = min(inv.invaders, key=lambda i: clearance(st.x, [i], dt))
    arm, invader = closing_speeds(st.x, st.v, nearest, dt)
    return "arm" if arm >= invader else "invader"


class CollisionCount:
    """Clearance and collisions over a stream of observed states: one collision per entry into an invader, counted
    by who moved (:func:`collision_cause`). ``by_arm`` are control failures, judged; ``by_invader`` are an invader
    running into the arm (braked, stopped or slower), counted and shown."""

    __slots__ = ("_inside", "by_arm", "by_invader", "min_clearance")

    def __init__(self) -> None:
        self.min_clearance = math.inf
        self.by_arm = 0
        self.by_invader = 0
        self._inside = False

    def observe(self, st: MovingEndPoint, inv: InvaderSet | None) -> float | None:
        """Take one state; its clearance (None when no invader says anything about it)."""
        c = state_clearance(st, inv)
        if c is None:
            return None
        self.min_clearance = min(self.min_clearance, c)
        hit = c < 0.0
        if hit and not self._inside:
            assert inv is not None
            if collision_cause(st, inv) == "arm":
                self.by_arm += 1
            else:
                self.by_invader += 1
        self._inside = hit
        return c


# --- the whole arm: each link a capsule (a segment and a radius, :mod:`marble.robot.links`) ----------------------


def segments_clearance(segments: np.ndarray, radii: np.ndarray, centres: np.ndarray, inv_radii: np.ndarray) -> float:
    """Smallest distance between a link's surface and an invader's (m; negative: they overlap): the minimum over
    the links ``segments`` (k, 2, 3) of radii ``radii`` (k,) and the invaders ``centres`` (m, 3) of radii
    ``inv_radii`` (m,) of ``dist(segment, centre) - link radius - invader radius``; ``inf`` without either."""
    if len(segments) == 0 or len(centres) == 0:
        return math.inf
    a, ab = segments[:, 0, :], segments[:, 1, :] - segments[:, 0, :]
    l2 = np.einsum("ki,ki->k", ab, ab)
    ac = centres[None, :, :] - a[:, None, :]  # (k, m, 3)
    dot = np.einsum("kmi,ki->km", ac, ab)
    t = np.clip(np.divide(dot, l2[:, None], out=np.zeros_like(dot), where=l2[:, None] > 0.0), 0.0, 1.0)
    d = ac - t[:, :, None] * ab[:, None, :]
    dist = np.sqrt(np.einsum("kmi,kmi->km", d, d)) - radii[:, None] - inv_radii[None, :]
    return float(dist.min())


Point = Sequence[float]


def links_clearance(segments: Sequence[tuple[Point, Point]], radii: Sequence[float], inv: InvaderSet,
                    dt_s: float = 0.0) -> float:
    """:func:`segments_clearance` in plain floats, of the invaders moved on by their velocity for ``dt_s``: the
    supervisor's monitor takes it for every observed state, where a few links and a few invaders cost numpy ~8x
    more than the arithmetic (its small-array overhead). Equal to it within rounding (tests/core/test_clearance.py)."""
    best = math.inf
    sqrt = math.sqrt
    for i in inv.invaders:
        (px, py, pz), (vx, vy, vz), ri = i.position, i.velocity, i.radius
        cx, cy, cz = px + vx * dt_s, py + vy * dt_s, pz + vz * dt_s
        for ((ax, ay, az), (bx, by, bz)), rl in zip(segments, radii, strict=True):
            abx, aby, abz = bx - ax, by - ay, bz - az
            acx, acy, acz = cx - ax, cy - ay, cz - az
            l2 = abx * abx + aby * aby + abz * abz
            t = (acx * abx + acy * aby + acz * abz) / l2 if l2 > 0.0 else 0.0
            t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            dx, dy, dz = acx - t * abx, acy - t * aby, acz - t * abz
            d = sqrt(dx * dx + dy * dy + dz * dz) - rl - ri
            if d < best:
                best = d
    return best


def invader_arrays(inv: InvaderSet, dt_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The invaders' centres (moved on by their velocity for ``dt_s``), (m, 3), and radii (m,)."""
    c = np.array([[p + v * dt_s for p, v in zip(i.position, i.velocity, strict=True)] for i in inv.invaders])
    return c.reshape(-1, 3), np.array([i.radius for i in inv.invaders], dtype=float)


def state_links_clearance(t_s: float, segments: Callable[[], Sequence[tuple[Point, Point]]],
                          radii: Sequence[float], inv: InvaderSet | None) -> float | None:
    """The links' clearance of a state at ``t_s`` (``segments()``: its links' ends, computed only when the
    invaders say something about the state), by :func:`state_clearance`'s rules: None when there are no invaders
    yet, or they are of another plant's clock."""
    if inv is None or not inv.invaders:
        return None
    lead = inv.t_s - t_s
    if lead > OTHER_CLOCK_S:
        return None
    return links_clearance(segments(), radii, inv, max(0.0, -lead))


class LinkCollisionCount:
    """The links' clearance and collisions over a stream of observed states: one collision per entry of any link
    into any invader. Counted simply, not by who moved (a link's own speed toward the invader is not in the
    state); the end-point's :class:`CollisionCount` judges that."""

    __slots__ = ("_inside", "collisions", "min_clearance")

    def __init__(self) -> None:
        self.min_clearance = math.inf
        self.collisions = 0
        self._inside = False

    def observe(self, t_s: float, segments: Callable[[], Sequence[tuple[Point, Point]]], radii: Sequence[float],
                inv: InvaderSet | None) -> float | None:
        """Take the links of one state at time ``t_s`` (``segments()``: the k links' ends, computed only when
        invaders say something about the state); their clearance (None when none does: none yet, or of another
        plant's clock, as :func:`state_clearance`)."""
        c = state_links_clearance(t_s, segments, radii, inv)
        if c is None:
            return None
        self.min_clearance = min(self.min_clearance, c)
        hit = c < 0.0
        if hit and not self._inside:
            self.collisions += 1
        self._inside = hit
        return c
