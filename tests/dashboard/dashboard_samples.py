"""Synthetic bus samples for the dashboard's unit tests (imported by them; not a test module)."""

from __future__ import annotations

import numpy as np

from marble.core import arm
from marble.messages import types as T
from marble.messages.codec import encode
from marble.runtime.bus import Sample


def state(seq: int, q=(0.0, 0.3, 0.6), qd=(0.0, 0.0, 0.0), rate_hz: float = 1000.0) -> Sample:
    q_a = np.asarray(q)
    x = tuple(float(c) for c in arm.forward_kinematics(q_a))
    v = tuple(float(c) for c in arm.end_point_velocity(q_a, np.asarray(qd)))
    st = T.PlantState(seq=seq, t_s=seq / rate_hz, stamp_s=0.0, q=q, qd=qd, x=x, v=v)
    return Sample("marble/a/state", encode(st))


def reach(target=(0.55, 0.3, 0.7), hill_at=(0.55, 0.0, 0.7)) -> Sample:
    cmd = T.ImpedanceCommand(seq=1, stamp_s=0.0, ttl_s=0.25, x0=target, damping=((20, 0, 0), (0, 20, 0), (0, 0, 20)),
                             fields=[T.Valley(centre=target, k=300.0, fmax=15.0),
                                     T.Hill(centre=hill_at, height=8.0, range=0.2, id=0)])
    return Sample("marble/a/command/impedance", encode(cmd))
