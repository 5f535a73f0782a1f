"""Messages -> the pure core's types."""

from __future__ import annotations

import math

import numpy as np

from marble.core import fields, scalar
from marble.messages import types as T


def to_field(cmd: T.ImpedanceCommand) -> fields.Field:
    """The potential part of an impedance command as a core :class:`~marble.core.fields.Field`."""
    total = fields.spring(np.asarray(cmd.stiffness), np.asarray(cmd.x0))
    valleys = [c for c in cmd.fields if isinstance(c, T.Valley)]
    hills = [c for c in cmd.fields if isinstance(c, T.Hill)]
    walls = [c for c in cmd.fields if isinstance(c, T.Wall)]
    uniforms = [c for c in cmd.fields if isinstance(c, T.Uniform)]
    normals = np.array([w.normal for w in walls], dtype=float).reshape(-1, 3)
    if len(normals):
        normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    return total + fields.Field(
        valley_centre=np.array([v.centre for v in valleys], dtype=float).reshape(-1, 3),
        valley_k=np.array([v.k for v in valleys], dtype=float),
        valley_fmax=np.array([v.fmax for v in valleys], dtype=float),
        hill_centre=np.array([h.centre for h in hills], dtype=float).reshape(-1, 3),
        hill_height=np.array([h.height for h in hills], dtype=float),
        hill_range=np.array([h.range for h in hills], dtype=float),
        wall_normal=normals,
        wall_offset=np.array([w.offset for w in walls], dtype=float),
        wall_k=np.array([w.k for w in walls], dtype=float),
        uniform_force=np.array([u.force for u in uniforms], dtype=float).reshape(-1, 3),
    )


def to_point_field(cmd: T.ImpedanceCommand) -> scalar.PointField:
    """The potential part of ``cmd`` for evaluation at one point: equals ``PointField.of(to_field(cmd))``.

    Built from the message in plain floats: every axis compiles every command it receives (~50 a second) while
    its real-time state callback waits for the GIL, and the numpy route cost ~80 us of the ~150 us a command
    took. The vectorised field is built only when there are enough components for the axis to use it."""
    k = cmd.stiffness
    x0 = cmd.x0
    springs = ((tuple(float(v) for row in k for v in row), (float(x0[0]), float(x0[1]), float(x0[2]))),)
    valleys: list[tuple[float, float, float, float, float]] = []
    hills: list[tuple[float, float, float, float, float]] = []
    walls: list[tuple[float, float, float, float, float]] = []
    ux = uy = uz = 0.0
    n_uniform = 0
    for c in cmd.fields:
        if isinstance(c, T.Valley):
            valleys.append((float(c.centre[0]), float(c.centre[1]), float(c.centre[2]), float(c.k), float(c.fmax)))
        elif isinstance(c, T.Hill):
            r = float(c.range)
            hills.append((float(c.centre[0]), float(c.centre[1]), float(c.centre[2]), float(c.height), r * r))
        elif isinstance(c, T.Wall):
            nx, ny, nz = (float(v) for v in c.normal)
            norm = math.sqrt(nx * nx + ny * ny + nz * nz)
            walls.append((nx / norm, ny / norm, nz / norm, float(c.offset), float(c.k)))
        elif isinstance(c, T.Uniform):
            ux, uy, uz = ux + float(c.force[0]), uy + float(c.force[1]), uz + float(c.force[2])
            n_uniform += 1
    n = len(springs) + len(valleys) + len(hills) + len(walls) + n_uniform
    return scalar.PointField(springs=springs, valleys=tuple(valleys), hills=tuple(hills), walls=tuple(walls),
                             uniform=(ux, uy, uz), n_components=n,
                             vector=to_field(cmd) if n >= scalar.VECTOR_THRESHOLD else None)
