"""Messages -> the pure core's types."""

from __future__ import annotations

import numpy as np

from marble.core import fields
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
