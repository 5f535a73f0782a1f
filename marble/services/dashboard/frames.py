"""What the dashboard draws, as plain numpy: the links' capsules, the potential slice, circles, walls, decimation.

No rerun and no bus here (``recorder.py`` turns these arrays into Rerun archetypes), so the geometry is
testable on its own.

The potential slice is the vertical plane through the end-point that faces the arm: it contains the world
z axis direction and ``u = (-sin theta, cos theta, 0)``, the horizontal direction perpendicular to the arm's
azimuth ``theta``. With the arm pointing along +x (``theta = 0``) it is the plane ``x = x_ee`` and its
horizontal coordinate is ``y``: the vertical plane of the paper's Fig. 5.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from marble.core import fields

Arr = NDArray[np.float64]

GRID_N = 64
S_RANGE_M = (-0.7, 0.7)  # horizontal extent of the slice, along u
Z_RANGE_M = (0.1, 1.3)  # vertical extent of the slice, world z


@dataclass(frozen=True, slots=True)
class Capsules:
    """The links as Rerun draws a capsule: from ``starts`` along the local +z axis turned by ``rotations``
    (quaternions, x y z w), ``lengths`` long; the radii are the model's (static, :meth:`ArmModel.link_radii`)."""

    starts: Arr  # (l, 3) m, world
    rotations: Arr  # (l, 4) x y z w
    lengths: Arr  # (l,) m


def capsules(segments: Arr) -> Capsules:
    """The capsules of the links' segments (l, 2, 3) (``ArmModel.link_segments``, what the whole-arm avoidance
    uses). The shortest rotation taking ``e_z`` onto the unit direction ``d`` is the quaternion
    ``(e_z x d, 1 + e_z . d) = (-d_y, d_x, 0, 1 + d_z)`` normalised; for ``d = -e_z`` (norm 0) it is a half
    turn about x, ``(1, 0, 0, 0)``. A link of length 0 keeps the identity (drawn as a ball). Plain floats: a
    handful of 3-vectors, where numpy's per-call overhead would cost five times as much."""
    starts, rotations, lengths = [], [], []
    for (ax, ay, az), (bx, by, bz) in np.asarray(segments, dtype=float).reshape(-1, 2, 3).tolist():
        ux, uy, uz = bx - ax, by - ay, bz - az
        length = math.sqrt(ux * ux + uy * uy + uz * uz)
        dx, dy, dz = (ux / length, uy / length, uz / length) if length > 0.0 else (0.0, 0.0, 0.0)
        norm = math.sqrt(dx * dx + dy * dy + (1.0 + dz) * (1.0 + dz))
        rotations.append((-dy / norm, dx / norm, 0.0, (1.0 + dz) / norm) if norm > 1e-9 else (1.0, 0.0, 0.0, 0.0))
        starts.append((ax, ay, az))
        lengths.append(length)
    return Capsules(starts=np.array(starts, dtype=float).reshape(-1, 3),
                    rotations=np.array(rotations, dtype=float).reshape(-1, 4), lengths=np.array(lengths, dtype=float))


@dataclass(frozen=True, slots=True)
class Plane:
    """A vertical plane: points ``d n + s u + z e_z`` for plane coordinates ``(s, z)``."""

    normal: Arr  # horizontal unit normal n (the arm's radial direction)
    u: Arr  # horizontal unit in-plane direction
    d_m: float  # distance of the plane from the z axis along n

    def world(self, s: Arr, z: Arr) -> Arr:
        s, z = np.asarray(s, dtype=float), np.asarray(z, dtype=float)
        return self.d_m * self.normal + s[..., None] * self.u + z[..., None] * np.array([0.0, 0.0, 1.0])

    def coords(self, x: Arr) -> tuple[Arr, Arr, Arr]:
        """``(s, z, distance from the plane)`` of world points (..., 3)."""
        x = np.asarray(x, dtype=float)
        return x @ self.u, x[..., 2], x @ self.normal - self.d_m


def plane_through(x_ee: Arr, azimuth_rad: float) -> Plane:
    n = np.array([math.cos(azimuth_rad), math.sin(azimuth_rad), 0.0])
    u = np.array([-math.sin(azimuth_rad), math.cos(azimuth_rad), 0.0])
    return Plane(normal=n, u=u, d_m=float(np.asarray(x_ee) @ n))


@dataclass(frozen=True, slots=True)
class Grid:
    """Pixel ``(col, row)`` <-> plane ``(s, z)``: column 0 at ``s_min``, row 0 at the top (``z_max``)."""

    n: int = GRID_N
    s_range: tuple[float, float] = S_RANGE_M
    z_range: tuple[float, float] = Z_RANGE_M

    def axes(self) -> tuple[Arr, Arr]:
        """Cell-centre coordinates: ``s`` per column, ``z`` per row (top row first)."""
        s0, s1 = self.s_range
        z0, z1 = self.z_range
        ds, dz = (s1 - s0) / self.n, (z1 - z0) / self.n
        cells = np.arange(self.n, dtype=float) + 0.5
        return np.asarray(s0 + ds * cells, dtype=float), np.asarray(z1 - dz * cells, dtype=float)

    def pixels(self, s: Arr, z: Arr) -> Arr:
        """Plane coordinates -> continuous pixel coordinates (..., 2) as (col, row)."""
        s0, s1 = self.s_range
        z0, z1 = self.z_range
        col = (np.asarray(s) - s0) / (s1 - s0) * self.n
        row = (z1 - np.asarray(z)) / (z1 - z0) * self.n
        return np.stack([col, row], axis=-1)

    @property
    def pixels_per_m(self) -> float:
        return self.n / (self.s_range[1] - self.s_range[0])


def potential_slice(field: fields.Field, plane: Plane, grid: Grid = Grid()) -> Arr:
    """``phi_total`` (J) on the grid, shape (n, n), row 0 at the top."""
    s, z = grid.axes()
    ss, zz = np.meshgrid(s, z)
    pts = plane.world(ss.ravel(), zz.ravel())
    return np.asarray(fields.potential(field, pts)).reshape(grid.n, grid.n)


def circle(centre_px: Arr, radius_px: float, segments: int = 48) -> Arr:
    a = np.linspace(0.0, 2.0 * math.pi, segments + 1)
    return np.column_stack([centre_px[0] + radius_px * np.cos(a), centre_px[1] + radius_px * np.sin(a)])


def sphere_sections(centres: Arr, ranges_m: Arr, plane: Plane, grid: Grid = Grid()) -> list[Arr]:
    """Where spheres (hill ranges) cut the plane, as closed pixel polylines (spheres that miss are left out)."""
    out = []
    centres = np.asarray(centres, dtype=float).reshape(-1, 3)
    for c, r in zip(centres, np.asarray(ranges_m, dtype=float), strict=True):
        s, z, dist = plane.coords(c)
        if abs(dist) < r:
            out.append(circle(grid.pixels(s, z), math.sqrt(r * r - dist * dist) * grid.pixels_per_m))
    return out


def wall_quad(normal: Arr, offset_m: float, near: Arr, half_size_m: float = 0.6) -> Arr:
    """Corners (4, 3) of a square piece of the plane ``n . x = offset`` centred at the point nearest ``near``."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    centre = np.asarray(near, dtype=float) + (offset_m - float(n @ near)) * n
    helper = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    a = np.cross(n, helper)
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    h = half_size_m
    return np.array([centre + h * (sa * a + sb * b) for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))])


class SimDecimator:
    """True once per ``period_s`` of simulated time (and again at once if the clock goes back: a new run)."""

    __slots__ = ("_next", "period_s")

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self._next = -math.inf

    def due(self, t_s: float) -> bool:
        if t_s + 1e-9 >= self._next or t_s < self._next - 2 * self.period_s:
            self._next = (math.floor(t_s / self.period_s + 1e-9) + 1) * self.period_s
            return True
        return False
