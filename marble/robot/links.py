"""Whole-arm avoidance: the invaders' hills on every link, not only on the end-point.

Each link is a capsule: the segment between two consecutive distinct points of the chain (the base, each joint's
origin, the end-point: :meth:`marble.robot.rigid.Robot.joint_origins`) and a radius ``rho``. A hill of centre ``c``,
height ``h`` and range ``R`` (the invader's radius plus the policy's margin) acts on each link at the point ``p`` of
its segment nearest ``c``, with its range enlarged by the link's radius (a hill on the capsule's surface is one on
its axis ``rho`` farther out)::

    phi_link(q) = h (1 - d(q)^2 / (R + rho)^2)^3  for d < R + rho, else 0,   d(q) = min_t |p(t, q) - c|
    p(t, q) = (1 - t) a(q) + t b(q),  t in [0, 1]       (a, b: the segment's ends)
    tau = -d phi_link / dq = J_p(q)^T F,   F = -grad phi (p) = 6 h u^2 / (R + rho)^2 (p - c),  u = 1 - d^2/(R + rho)^2

**Why this is conservative.** ``phi_link`` is a function of ``q`` alone (a minimum over ``t``). By the envelope
theorem its gradient is the partial one at the minimiser ``t*`` held fixed: inside the segment ``d|p - c|/dt = 0``,
at a clamped end ``t*`` stays put, so ``d phi_link/dq = grad phi(p)^T dp/dq|_t* = -F^T J_p``. ``J_p = (1 - t*) J_a +
t* J_b`` is the Jacobian of the material point at the fixed fraction ``t*`` of the segment: for a rigid link the
point of the link's body (the segment from origin ``k`` to origin ``k+1`` moves with joint ``k``'s body; the
revolute joint ``k+1`` does not move its own origin), for a prismatic joint's stroke the point that keeps its share
of the stroke. So the efforts are exactly ``-grad_q`` of ``sum phi_link``, which the energy bound counts
(tests/robot/test_links.py checks it against finite differences). ``d`` is not differentiable where ``c`` lies
on the segment, where the force is 0 anyway.

**The end-point keeps its own hill** (the command's field acts at ``x`` through the end-point Jacobian, as
today). The last link's segment ends at the end-point, so with ``end_point_hill=True`` the last link's potential
is counted net of the end-point's hill: ``phi_last - h (1 - |x - c|^2/R^2)^3``, never negative (``d <= |x - c|``
and ``R + rho >= R``), and with the end-point's hill the sum is the last link's hill counted once. Two links
that meet at a joint each have their hill there (two capsules, two potentials): no link is counted twice.

The hot path is plain floats (numpy's per-call overhead dominates 3-vectors); the world Jacobian is read only when
some hill reaches some link. :func:`link_hill_efforts_np` is its vectorised reference.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from marble.robot.rigid import Robot

Hill = tuple[float, float, float, float, float]  # cx, cy, cz, h, R^2: a scalar.PointField's hills, as they are
LINK_RADIUS_M = {"rrp": 0.04}  # a link's default radius by model; any other model: DEFAULT_LINK_RADIUS_M
DEFAULT_LINK_RADIUS_M = 0.06
_EPS_M = 1e-9


def link_radius_m(model: str) -> float:
    """The default radius of a model's links (m)."""
    return LINK_RADIUS_M.get(model, DEFAULT_LINK_RADIUS_M)


@dataclass(frozen=True, slots=True)
class Link:
    start: int  # the segment is points[start] -> points[start + 1]
    columns: int  # its start point moves with the joints 0 .. columns-1 (it is fixed on body ``columns``)
    extra: int  # the column that moves only its end point (the next joint, -1 when none): weighted by t
    radius_m: float


@dataclass(frozen=True, slots=True)
class Links:
    """Which points of a chain bound its links: the chain's ``n`` joints and ``n + 2`` points (base, origins, tip)."""

    n: int
    links: tuple[Link, ...]
    table: tuple[tuple[int, int, int, float], ...] = field(init=False, repr=False)  # the hot loop's plain tuples
    radius_max_m: float = field(init=False, repr=False)  # the thickest link's radius

    def __post_init__(self) -> None:
        object.__setattr__(self, "table", tuple((lk.start, lk.columns, lk.extra, lk.radius_m) for lk in self.links))
        object.__setattr__(self, "radius_max_m", max((lk.radius_m for lk in self.links), default=0.0))

    @property
    def radii_m(self) -> np.ndarray:
        return np.array([lk.radius_m for lk in self.links])

    def segments(self, points: np.ndarray) -> np.ndarray:
        """(k, 2, 3) the links' ends, from the chain's (n+2, 3) points."""
        idx = np.array([lk.start for lk in self.links])
        return np.stack((points[idx], points[idx + 1]), axis=1)

    def segment_pairs(self, points: Sequence[Sequence[float]]) -> list[tuple[Sequence[float], Sequence[float]]]:
        """:meth:`segments` as plain (start, end) pairs of the chain's points (plain floats in, plain out)."""
        return [(points[start], points[start + 1]) for start, _, _, _ in self.table]


def chain_links(lengths: Sequence[float], prismatic: Sequence[bool], radius_m: float) -> Links:
    """The links of a chain whose point ``j + 1`` sits ``lengths[j]`` from point ``j`` (0 for coincident joint
    origins, e.g. a wrist's axes: no link), ``j = 0 .. n``; a prismatic joint's stroke is a link whatever its
    length at rest. Point ``j`` is fixed on body ``min(j, n)`` (0: the base)."""
    n = len(prismatic)
    links = []
    for j in range(n + 1):
        if lengths[j] > _EPS_M or (j < n and prismatic[j]):
            body_a, body_b = min(j, n), min(j + 1, n)
            links.append(Link(start=j, columns=body_a, extra=body_a if body_b > body_a else -1, radius_m=radius_m))
    return Links(n=n, links=tuple(links))


@lru_cache(maxsize=16)
def robot_links(robot: Robot, radius_m: float | None = None) -> Links:
    """The links of a pinocchio :class:`~marble.robot.rigid.Robot` (one per robot and radius, cached)."""
    d = robot.description
    lengths = [math.hypot(*j.translation) for j in d.joints] + [math.hypot(*d.tip_translation)]
    return chain_links(lengths, [j.prismatic for j in d.joints],
                       link_radius_m(robot.name) if radius_m is None else radius_m)


def hill_efforts(points: Sequence[Sequence[float]], world_jacobian: Callable[[], Sequence[Sequence[float]]],
                 links: Links, hills: Sequence[Hill], end_point_hill: bool = True, axis: int | None = None
                 ) -> tuple[list[float], float, list[tuple[float, float, float]]]:
    """The links' hill efforts ``tau`` (one per joint), their potential ``phi`` (J) and the points where a hill
    reaches a link (world, m), in plain floats.

    ``points``: the chain's n+2 points (world). ``world_jacobian()``: its 6xN world Jacobian as rows (column ``i``
    is joint ``i``'s spatial motion at the world origin, ``(v_O, w)``; a point ``p`` it moves has velocity
    ``v_O + w x p``), called only when some hill reaches some link. ``F . (v_O + w x p) = F . v_O + w . (p x F)``.
    ``axis``: compute that joint's effort only (an axis worker's own; the others stay 0), ``phi`` still whole.
    """
    n = links.n
    tau = [0.0] * n
    phi = 0.0
    near: list[tuple[float, float, float]] = []
    rows: Sequence[Sequence[float]] | None = None
    lo, hi = (0, n) if axis is None else (axis, axis + 1)
    if not hills:
        return tau, phi, near
    # A force F at p adds F . v_O_i + w_i . (p x F) to every column i below the link's ``columns``: linear in
    # (F, p x F), so the forces are summed per such bound (``acc``: F and p x F, 6 floats) and every column reads
    # the sums of the bounds above it once, at the end (~7x fewer multiplications for a 7-axis arm's efforts).
    acc: list[list[float] | None] = [None] * (n + 1)
    summed = False
    # the box around the chain's points holds every link's segment and the end-point: a hill whose enlarged range
    # does not reach the box reaches nothing (exactly: u <= 0 for every link), and costs no pass over the links
    x_lo, y_lo, z_lo = points[0][0], points[0][1], points[0][2]
    x_hi, y_hi, z_hi = x_lo, y_lo, z_lo
    for p in points:  # (a loop: a fifth of what zip and min/max cost, 0.5 against 2.9 us for 5 points)
        px, py, pz = p[0], p[1], p[2]
        if px < x_lo:
            x_lo = px
        elif px > x_hi:
            x_hi = px
        if py < y_lo:
            y_lo = py
        elif py > y_hi:
            y_hi = py
        if pz < z_lo:
            z_lo = pz
        elif pz > z_hi:
            z_hi = pz
    for cx, cy, cz, h, r2 in hills:
        big_r = math.sqrt(r2)
        m = big_r + links.radius_max_m
        if cx < x_lo - m or cx > x_hi + m or cy < y_lo - m or cy > y_hi + m or cz < z_lo - m or cz > z_hi + m:
            continue
        for start, columns, extra, rho in links.table:
            a, b = points[start], points[start + 1]
            ax, ay, az = a[0], a[1], a[2]
            ux, uy, uz = b[0] - ax, b[1] - ay, b[2] - az
            l2 = ux * ux + uy * uy + uz * uz
            t = ((cx - ax) * ux + (cy - ay) * uy + (cz - az) * uz) / l2 if l2 > 0.0 else 0.0
            t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            px, py, pz = ax + t * ux, ay + t * uy, az + t * uz
            dx, dy, dz = px - cx, py - cy, pz - cz
            rr = (big_r + rho) * (big_r + rho)
            u = 1.0 - (dx * dx + dy * dy + dz * dz) / rr
            if u <= 0.0:  # exactly zero at and beyond the (enlarged) range
                continue
            phi += h * u * u * u
            s = 6.0 * h * u * u / rr
            fx, fy, fz = s * dx, s * dy, s * dz
            stop = columns if columns < hi else hi
            if stop > lo:
                _accumulate(acc, stop, px, py, pz, fx, fy, fz)
                summed = True
            if lo <= extra < hi:
                if rows is None:
                    rows = world_jacobian()
                _add_effort(tau, rows, extra, t, (b[0], b[1], b[2]), (fx, fy, fz))
            near.append((px, py, pz))
        if end_point_hill and links.table:  # the last link's hill net of the end-point's own (see the module's doc)
            x = points[-1]
            dx, dy, dz = x[0] - cx, x[1] - cy, x[2] - cz
            u = 1.0 - (dx * dx + dy * dy + dz * dz) / r2
            if u > 0.0:
                phi -= h * u * u * u
                s = -6.0 * h * u * u / r2
                _accumulate(acc, hi, x[0], x[1], x[2], s * dx, s * dy, s * dz)
                summed = True
    if summed:
        if rows is None:
            rows = world_jacobian()
        vx, vy, vz, wx, wy, wz = rows
        fx = fy = fz = mx = my = mz = 0.0
        for i in range(hi - 1, lo - 1, -1):  # the forces on links whose bound is above column i
            sums = acc[i + 1]
            if sums is not None:
                fx, fy, fz = fx + sums[0], fy + sums[1], fz + sums[2]
                mx, my, mz = mx + sums[3], my + sums[4], mz + sums[5]
            tau[i] += fx * vx[i] + fy * vy[i] + fz * vz[i] + wx[i] * mx + wy[i] * my + wz[i] * mz
    return tau, phi, near


def _accumulate(acc: list[list[float] | None], stop: int, px: float, py: float, pz: float, fx: float, fy: float,
                fz: float) -> None:
    """Add the force ``F`` at ``p`` (and its moment ``p x F`` about the world origin) to the columns below ``stop``."""
    mx, my, mz = py * fz - pz * fy, pz * fx - px * fz, px * fy - py * fx
    a = acc[stop]
    if a is None:
        acc[stop] = [fx, fy, fz, mx, my, mz]
    else:
        a[0] += fx
        a[1] += fy
        a[2] += fz
        a[3] += mx
        a[4] += my
        a[5] += mz


def _add_effort(tau: list[float], rows: Sequence[Sequence[float]], i: int, weight: float,
                p: tuple[float, float, float], f: tuple[float, float, float]) -> None:
    """``tau_i += weight * F . (v_O_i + w_i x p)``: one column."""
    fx, fy, fz = f
    mx, my, mz = p[1] * fz - p[2] * fy, p[2] * fx - p[0] * fz, p[0] * fy - p[1] * fx  # p x F
    vx, vy, vz, wx, wy, wz = rows
    tau[i] += weight * (fx * vx[i] + fy * vy[i] + fz * vz[i] + wx[i] * mx + wy[i] * my + wz[i] * mz)


def link_hill_efforts(robot: Robot, q: Sequence[float] | np.ndarray, hills: Sequence[Hill],
                      radius_m: float | None = None, end_point_hill: bool = True, axis: int | None = None
                      ) -> tuple[np.ndarray, float, list[tuple[float, float, float]]]:
    """``(tau, phi, points)`` of :func:`hill_efforts` for a pinocchio robot at ``q``: one pinocchio pass
    (:meth:`~marble.robot.rigid.Robot.origin_points`); the Jacobian is read only when a hill reaches a link."""
    points, jacobian = robot.origin_points(np.asarray(q, dtype=float))
    tau, phi, near = hill_efforts(points, jacobian, robot_links(robot, radius_m), hills, end_point_hill, axis)
    return np.array(tau), phi, near


def link_potential(robot: Robot, q: Sequence[float] | np.ndarray, hills: Sequence[Hill],
                   radius_m: float | None = None, end_point_hill: bool = True) -> float:
    """``sum phi_link(q)`` (J), from the minimum distance of each link's segment alone (the tests' reference)."""
    return link_hill_efforts_np(robot, q, hills, radius_m, end_point_hill)[1]


def _segment_nearest(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest points of the segments ``a -> b`` (k, 3) to the points ``c`` (m, 3): the fractions ``t`` (k, m) and
    the points (k, m, 3)."""
    ab = b - a
    l2 = np.einsum("ki,ki->k", ab, ab)
    dot = np.einsum("kmi,ki->km", c[None, :, :] - a[:, None, :], ab)
    t = np.clip(np.divide(dot, l2[:, None], out=np.zeros_like(dot), where=l2[:, None] > 0.0), 0.0, 1.0)
    return t, a[:, None, :] + t[:, :, None] * ab[:, None, :]


def link_hill_efforts_np(robot: Robot, q: Sequence[float] | np.ndarray, hills: Sequence[Hill],
                         radius_m: float | None = None, end_point_hill: bool = True) -> tuple[np.ndarray, float]:
    """The vectorised reference of :func:`link_hill_efforts`, on :meth:`~marble.robot.rigid.Robot.origin_jacobians`
    (each point's own Jacobian, interpolated along the segment)."""
    links = robot_links(robot, radius_m)
    pts, jac = robot.origin_jacobians(np.asarray(q, dtype=float))
    tau, phi = np.zeros(robot.n), 0.0
    if not hills or not links.links:
        return tau, phi
    hv = np.array(hills, dtype=float)
    c, h, big_r = hv[:, :3], hv[:, 3], np.sqrt(hv[:, 4])
    start = np.array([lk.start for lk in links.links])
    t, p = _segment_nearest(pts[start], pts[start + 1], c)
    rr = (big_r[None, :] + links.radii_m[:, None]) ** 2
    d = p - c[None, :, :]
    u = np.maximum(1.0 - np.einsum("kmi,kmi->km", d, d) / rr, 0.0)
    phi = float((h[None, :] * u**3).sum())
    force = (6.0 * h[None, :] * u**2 / rr)[:, :, None] * d  # (k, m, 3)
    jp = (1.0 - t)[:, :, None, None] * jac[start][:, None] + t[:, :, None, None] * jac[start + 1][:, None]
    tau = np.einsum("kmin,kmi->n", jp, force)
    if end_point_hill:
        dx = pts[-1][None, :] - c
        ux = np.maximum(1.0 - np.einsum("mi,mi->m", dx, dx) / big_r**2, 0.0)
        phi -= float((h * ux**3).sum())
        tau -= jac[-1].T @ ((6.0 * h * ux**2 / big_r**2)[:, None] * dx).sum(axis=0)
    return tau, phi
