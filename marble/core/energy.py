"""Energy bounds speed (Hogan 1985, Part III). Numpy only.

With curl-free commanded fields, positive semi-definite damping, exact gravity compensation and no
external source, the total energy ``E = T(q, qd) + phi(x)`` never grows. Kinetic energy at the end-point is
``T = v^T Lambda v / 2 >= m_min |v|^2 / 2`` (``m_min``: the lightest end-point direction), hence, for as
long as that command is in force::

    |v| <= v_max = sqrt(2 (T_now + phi(x_now) - phi_min) / m_min)

``phi_min`` is a lower bound of the commanded potential over the workspace. The bound needs no trajectory:
the command alone (and the state when it takes effect) bounds the top speed. Conversely a supervisor can
refuse a command whose ``v_max`` exceeds a speed limit.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from marble.core import arm as arm_model
from marble.core import fields

Arr = NDArray[np.float64]


def speed_bound(kinetic_j: float, phi_now_j: float, phi_min_j: float, mass_kg: float) -> float:
    """``sqrt(2 (T + phi_now - phi_min) / m)`` (m/s)."""
    if mass_kg <= 0:
        raise ValueError(f"mass must be > 0, got {mass_kg}")
    return math.sqrt(max(0.0, 2.0 * (kinetic_j + phi_now_j - phi_min_j) / mass_kg))


def workspace_ball(arm: arm_model.ArmParams = arm_model.ArmParams()) -> tuple[Arr, float]:
    """A ball around the shoulder that contains every reachable end-point (centre m, radius m)."""
    return np.array([0.0, 0.0, arm.shoulder_height_m]), float(arm.q_max[2])


def command_speed_bound(field: fields.Field, q: Arr, qd: Arr, arm: arm_model.ArmParams = arm_model.ArmParams(),
                        m_min_kg: float | None = None) -> float:
    """Top end-point speed (m/s) that ``field`` can produce from the state ``(q, qd)`` with no external source."""
    centre, radius = workspace_ball(arm)
    phi_min = fields.potential_lower_bound(field, centre, radius)
    x = arm_model.forward_kinematics(q, arm)
    m = arm_model.min_end_point_mass(arm) if m_min_kg is None else m_min_kg
    return speed_bound(arm_model.kinetic_energy(q, qd, arm), float(fields.potential(field, x)), phi_min, m)


def total_energy(field: fields.Field, q: Arr, qd: Arr, arm: arm_model.ArmParams = arm_model.ArmParams()) -> float:
    """``T(q, qd) + phi(x(q))`` (J): the Lyapunov function of the compensated, impedance-controlled arm."""
    x = arm_model.forward_kinematics(q, arm)
    return arm_model.kinetic_energy(q, qd, arm) + float(fields.potential(field, x))
