"""Semantic validation beyond types: what msgspec's constraints cannot say. Every failure has a reason a
human can act on. Numpy only (plus the message types)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from marble.core.arm import ArmParams
from marble.messages import types as T


class Rejected(ValueError):
    """A message that must be dropped; ``str(exc)`` is the reason."""


@dataclass(frozen=True, slots=True)
class Envelope:
    """Configured limits that every accepted command must respect (SI units)."""

    max_stiffness_n_per_m: float = 5000.0
    max_damping_ns_per_m: float = 500.0
    max_valley_force_n: float = 150.0
    max_valley_stiffness_n_per_m: float = 5000.0
    max_hill_height_j: float = 200.0
    max_wall_stiffness_n_per_m: float = 2e5
    max_uniform_force_n: float = 300.0
    max_ttl_s: float = 5.0
    max_clock_skew_s: float = 5.0
    max_speed_mps: float = 3.0
    max_coordinate_m: float = 10.0


SYMMETRY_TOL = 1e-9


def _check_psd(name: str, m: T.Mat3, limit: float) -> None:
    a = np.asarray(m, dtype=float)
    scale = max(1.0, float(np.abs(a).max()))
    if np.abs(a - a.T).max() > SYMMETRY_TOL * scale:
        raise Rejected(f"{name} must be symmetric (got {a.tolist()}); send (M + M^T)/2")
    eig = np.linalg.eigvalsh(a)
    if eig[0] < -SYMMETRY_TOL * scale:
        raise Rejected(f"{name} must be positive semi-definite; smallest eigenvalue {eig[0]:.6g} < 0")
    if eig[-1] > limit:
        raise Rejected(f"{name} eigenvalue {eig[-1]:.6g} exceeds the envelope limit {limit:.6g}")


def _check_coords(name: str, v: T.Vec3, env: Envelope) -> None:
    if max(abs(c) for c in v) > env.max_coordinate_m:
        raise Rejected(f"{name} {v} is more than {env.max_coordinate_m} m from the origin: not in this workspace")


def check_version(msg: T.Message) -> None:
    if msg.version != T.VERSION:
        raise Rejected(f"unsupported version {msg.version} (this receiver understands {T.VERSION}); "
                       f"send version {T.VERSION} or upgrade the receiver")


def check_stamp(stamp_s: float, now_s: float | None, env: Envelope) -> None:
    if now_s is None:
        return
    skew = stamp_s - now_s
    if skew > env.max_clock_skew_s:
        raise Rejected(f"stamp_s is {skew:.3f} s in the future (limit {env.max_clock_skew_s} s): check the clock")
    if skew < -env.max_clock_skew_s:
        raise Rejected(f"stamp_s is {-skew:.3f} s old (limit {env.max_clock_skew_s} s): stale command dropped")


def check_impedance(cmd: T.ImpedanceCommand, env: Envelope = Envelope(), now_s: float | None = None,
                    arm: ArmParams = ArmParams()) -> None:
    """Raise :class:`Rejected` unless ``cmd`` is safe to put in force."""
    check_version(cmd)
    check_stamp(cmd.stamp_s, now_s, env)
    if cmd.ttl_s > env.max_ttl_s:
        raise Rejected(f"ttl_s {cmd.ttl_s} exceeds {env.max_ttl_s} s: re-send commands instead of long TTLs")
    _check_coords("x0", cmd.x0, env)
    _check_psd("stiffness K", cmd.stiffness, env.max_stiffness_n_per_m)
    _check_psd("damping B", cmd.damping, env.max_damping_ns_per_m)
    if math.hypot(*cmd.v0) > env.max_speed_mps:
        raise Rejected(f"|v0| {math.hypot(*cmd.v0):.3f} m/s exceeds the speed envelope {env.max_speed_mps} m/s")
    for i, c in enumerate(cmd.fields):
        where = f"fields[{i}] ({c.__class__.__name__.lower()})"
        if isinstance(c, T.Valley):
            _check_coords(f"{where}.centre", c.centre, env)
            if c.k > env.max_valley_stiffness_n_per_m:
                raise Rejected(f"{where}.k {c.k} exceeds {env.max_valley_stiffness_n_per_m} N/m")
            if c.fmax > env.max_valley_force_n:
                raise Rejected(f"{where}.fmax {c.fmax} exceeds {env.max_valley_force_n} N")
        elif isinstance(c, T.Hill):
            _check_coords(f"{where}.centre", c.centre, env)
            if c.height > env.max_hill_height_j:
                raise Rejected(f"{where}.height {c.height} exceeds {env.max_hill_height_j} J")
        elif isinstance(c, T.Wall):
            if math.hypot(*c.normal) < 1e-9:
                raise Rejected(f"{where}.normal must be a non-zero vector")
            if c.k > env.max_wall_stiffness_n_per_m:
                raise Rejected(f"{where}.k {c.k} exceeds {env.max_wall_stiffness_n_per_m} N/m")
        elif isinstance(c, T.Uniform) and math.hypot(*c.force) > env.max_uniform_force_n:
            raise Rejected(f"{where}.force magnitude exceeds {env.max_uniform_force_n} N")
    if cmd.effort_limit is not None:
        for i, (lim, arm_lim) in enumerate(zip(cmd.effort_limit, arm.effort_limit, strict=True)):
            if not 0 < lim <= arm_lim:
                raise Rejected(f"effort_limit[{i}] {lim} must be in (0, {arm_lim}] (the arm's limit)")
    if cmd.speed_limit_mps is not None and cmd.speed_limit_mps > env.max_speed_mps:
        raise Rejected(f"speed_limit_mps {cmd.speed_limit_mps} exceeds the envelope {env.max_speed_mps} m/s")


def reachable(target: T.Vec3, arm: ArmParams = ArmParams(), margin_m: float = 0.0) -> str | None:
    """``None`` if the end-point can reach ``target``, else the reason (spherical coordinates of the target)."""
    dx, dy, dz = target[0], target[1], target[2] - arm.shoulder_height_m
    r = math.sqrt(dx * dx + dy * dy + dz * dz)
    if not arm.q_min[2] + margin_m <= r <= arm.q_max[2] - margin_m:
        return f"target is {r:.3f} m from the shoulder; reach is [{arm.q_min[2]}, {arm.q_max[2]}] m"
    elevation = math.asin(dz / r)
    if not arm.q_min[1] <= elevation <= arm.q_max[1]:
        return f"target elevation {elevation:.3f} rad outside [{arm.q_min[1]}, {arm.q_max[1]}] rad"
    azimuth = math.atan2(dy, dx)
    if not arm.q_min[0] <= azimuth <= arm.q_max[0]:
        return f"target azimuth {azimuth:.3f} rad outside [{arm.q_min[0]}, {arm.q_max[0]}] rad"
    return None


def check_task(task: T.TaskCommand, env: Envelope = Envelope(), now_s: float | None = None,
               arm: ArmParams = ArmParams()) -> None:
    check_version(task)
    check_stamp(task.stamp_s, now_s, env)
    why = reachable(task.target, arm)
    if why:
        raise Rejected(why)
    if task.kind == "hold" and (task.force_tol_n is None or task.position_tol_m is None):
        raise Rejected("a 'hold' task needs force_tol_n and position_tol_m (k_opt = Ftol/Xtol)")
    if task.kind == "manipulate" and (task.admittance is None or task.weight is None):
        raise Rejected("a 'manipulate' task needs admittance and weight (Z = p Y)")
    if task.kind == "transport" and task.admittance is None:
        raise Rejected("a 'transport' task needs admittance (Z Y = 1)")
    if task.speed_limit_mps is not None and task.speed_limit_mps > env.max_speed_mps:
        raise Rejected(f"speed_limit_mps {task.speed_limit_mps} exceeds the envelope {env.max_speed_mps} m/s")


def check_invaders(msg: T.Invaders, env: Envelope = Envelope(), now_s: float | None = None) -> None:
    check_version(msg)
    check_stamp(msg.stamp_s, now_s, env)
    for i, inv in enumerate(msg.invaders):
        _check_coords(f"invaders[{i}].position", inv.position, env)
