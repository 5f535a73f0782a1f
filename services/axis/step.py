"""The axis controller's pure step: one joint's effort from the latest state and impedance command.

``tau_i = J_i(q) . F(x, v) + g_i(q)``, with ``F = K (x0 - x) + B (v0 - v) - grad(phi)(x)``, ``x = fk(q)``,
``v = J(q) qd``: forward kinematics only, no inverse kinematics (Hogan 1985; one Z-80 per axis). A command
past its time-to-live stops counting: the axis holds (damping only, gravity still compensated).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from marble.core import arm as arm_model
from marble.core import fields
from marble.messages import types as T
from marble.messages.convert import to_field

Arr = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class AxisParams:
    axis: int
    arm: arm_model.ArmParams = field(default_factory=arm_model.ArmParams)
    hold_damping_ns_per_m: float = 40.0  # end-point damping while holding (no valid command)
    gravity_compensation: bool = True


@dataclass(frozen=True, slots=True)
class ActiveCommand:
    """An accepted impedance command, compiled once into arrays (not per tick)."""

    seq: int
    field: fields.Field
    damping: Arr  # B, N s/m
    v0: Arr  # m/s
    effort_limit: float  # this axis
    expires_at_s: float  # receiver's monotonic clock


def compile_command(cmd: T.ImpedanceCommand, received_at_s: float, params: AxisParams) -> ActiveCommand:
    limit = params.arm.effort_limit[params.axis]
    if cmd.effort_limit is not None:
        limit = min(limit, cmd.effort_limit[params.axis])
    return ActiveCommand(
        seq=cmd.seq,
        field=to_field(cmd),
        damping=np.asarray(cmd.damping, dtype=float),
        v0=np.asarray(cmd.v0, dtype=float),
        effort_limit=limit,
        expires_at_s=received_at_s + cmd.ttl_s,
    )


@dataclass(frozen=True, slots=True)
class AxisOutput:
    tau: float  # N m or N, clamped
    holding: bool
    cmd_seq: int
    force_world: Arr  # commanded end-point force, N (before the clamp)


def step(active: ActiveCommand | None, q: T.Vec3, qd: T.Vec3, now_s: float, params: AxisParams) -> AxisOutput:
    """One tick of one axis. ``active`` is the shell's state (the last accepted command)."""
    qa, qda = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
    x = arm_model.forward_kinematics(qa, params.arm)
    v = arm_model.end_point_velocity(qa, qda)
    valid = active is not None and now_s <= active.expires_at_s
    if valid:
        assert active is not None
        force = fields.force(active.field, x) + active.damping @ (active.v0 - v)
        limit, seq = active.effort_limit, active.seq
    else:
        force = -params.hold_damping_ns_per_m * v
        limit, seq = params.arm.effort_limit[params.axis], -1
    tau = float(arm_model.axis_jacobian(qa, params.axis) @ force)
    if params.gravity_compensation:
        tau += float(arm_model.gravity_effort(qa, params.arm)[params.axis])
    if not np.isfinite(tau):  # never hand the plant a NaN: brake instead
        tau, valid = 0.0, False
    tau = min(max(tau, -limit), limit)
    return AxisOutput(tau=tau, holding=not valid, cmd_seq=seq, force_world=force)
