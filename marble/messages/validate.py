"""Semantic validation beyond types: what msgspec's constraints cannot say. Every failure has a reason a
human can act on. Numpy only (plus the message types)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from marble.core.arm import ArmParams
from marble.messages import types as T
from marble.robot.arm import ArmModel, as_arm

Arm = ArmParams | ArmModel  # the paper's arm by its parameters, or any model (marble.robot.arm)


class Rejected(ValueError):
    """A message that must be dropped; ``str(exc)`` is the reason."""


@dataclass(frozen=True, slots=True)
class Envelope:
    """Configured limits that every accepted command must respect (SI units).

    Checked by the supervisor before it publishes (first line) and by every axis worker before it puts a command
    in force and while it computes efforts (last line). The defaults leave the demo scenarios untouched (their
    commanded forces stay below 20 N, effort steps below 21 N m per 1 ms period, speed bounds below 2.4 m/s).
    """

    max_stiffness_n_per_m: float = 5000.0
    max_damping_ns_per_m: float = 500.0
    max_valley_force_n: float = 150.0
    max_valley_stiffness_n_per_m: float = 5000.0
    max_hill_height_j: float = 200.0
    min_hill_range_m: float = 1e-3  # a hill's force scales with height / range^2: a vanishing range is a spike
    max_wall_stiffness_n_per_m: float = 2e5
    max_uniform_force_n: float = 300.0
    max_components: int = 64  # bounds the axis's work per tick (the demo uses at most 6)
    max_ttl_s: float = 5.0
    max_clock_skew_s: float = 5.0
    max_speed_mps: float = 3.0  # |v0|, speed_limit_mps, and the energy bound of every command
    max_coordinate_m: float = 10.0
    # Attractors (x0 of a non-zero stiffness, valley centres) must lie within this distance of the shoulder and
    # above the floor (m, world frame): the arm reaches 1 m from the shoulder at 0.5 m.
    workspace_radius_m: float = 1.1
    workspace_floor_m: float = -0.1
    effort_fraction: float = 1.0  # |tau_i| <= this fraction of the arm's effort limit (80 N m, 160 N m, 200 N)
    max_effort_rate: float = 5e4  # |dtau_i/dt| per axis, N m/s (axes 0, 1) and N/s (axis 2), in simulated time
    max_interface_force_n: float = 150.0  # |F| commanded at the end-point (ISO/TS 15066-style force limit)
    max_rot_stiffness_nm_per_rad: float = 300.0  # rotational K of a pose impedance
    max_rot_damping_nms_per_rad: float = 50.0  # rotational B

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name != "workspace_floor_m" and not (math.isfinite(value) and value > 0):
                raise ValueError(f"envelope {f.name} must be a positive finite number, got {value}")
        if not 0 < self.effort_fraction <= 1:
            raise ValueError(f"envelope effort_fraction must be in (0, 1], got {self.effort_fraction}")

    def effort_limit(self, arm: Arm) -> tuple[float, ...]:
        """|tau_i| limit per axis (N m or N)."""
        f = self.effort_fraction
        return tuple(v * f for v in arm.effort_limit)


def parse_envelope(items: list[str] | tuple[str, ...], base: Envelope = Envelope()) -> Envelope:
    """``["max_speed_mps=1.5", "max_interface_force_n=80"]`` -> an :class:`Envelope` (command-line form)."""
    known = {f.name for f in dataclasses.fields(Envelope)}
    changes: dict[str, float | int] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip().replace("-", "_")
        if not sep or name not in known:
            raise ValueError(f"envelope setting {item!r}: expected NAME=VALUE with NAME one of {sorted(known)}")
        try:
            changes[name] = type(getattr(base, name))(text)
        except ValueError as exc:
            raise ValueError(f"envelope setting {item!r}: {exc}") from None
    return dataclasses.replace(base, **changes)  # type: ignore[arg-type]


def envelope_arguments(env: Envelope) -> list[str]:
    """The ``NAME=VALUE`` items that differ from the defaults (to hand an envelope to a child process)."""
    default = Envelope()
    return [f"{f.name}={getattr(env, f.name)!r}" for f in dataclasses.fields(Envelope)
            if getattr(env, f.name) != getattr(default, f.name)]


SYMMETRY_TOL = 1e-9


def _definite(m: T.Mat3, shift: float, sign: float = 1.0) -> bool:
    """Is ``sign * m + shift * I`` positive definite (``shift`` > 0)? That is: is every eigenvalue of ``sign * m``
    above ``-shift``. Pivoted LDL^T in plain floats, from the lower triangle as ``numpy.linalg.eigvalsh`` reads
    it; the pivots of a definite matrix are stable, so a singular PSD matrix (a spring along one direction) plus
    the small shift passes whatever the rounding of its zero eigenvalues."""
    l10, l20, l21 = sign * m[1][0], sign * m[2][0], sign * m[2][1]
    a = ((sign * m[0][0] + shift, l10, l20), (l10, sign * m[1][1] + shift, l21), (l20, l21, sign * m[2][2] + shift))
    p = max((0, 1, 2), key=lambda k: a[k][k])  # the largest pivot first
    i, j = (k for k in (0, 1, 2) if k != p)
    pivot = a[p][p]
    if not pivot > 0.0:  # also a NaN
        return False
    sii = a[i][i] - a[i][p] * a[i][p] / pivot  # the 2x2 Schur complement
    sjj = a[j][j] - a[j][p] * a[j][p] / pivot
    sij = a[i][j] - a[i][p] * a[j][p] / pivot
    if sii < sjj:
        sii, sjj = sjj, sii
    return sii > 0.0 and sjj - sij * sij / sii > 0.0


def _check_psd(name: str, m: T.Mat3, limit: float) -> None:
    """Symmetric, eigenvalues in ``[0, limit]`` (to ``SYMMETRY_TOL`` of the largest entry). Plain floats: every
    axis runs this for every command while its real-time callback waits for the GIL; numpy only words a refusal."""
    scale = max(abs(v) for row in m for v in row)
    if scale == 0.0 and limit >= 0.0:  # the common case: no spring (a reach is a valley and hills)
        return
    tol = SYMMETRY_TOL * max(1.0, scale)
    if max(abs(m[1][0] - m[0][1]), abs(m[2][0] - m[0][2]), abs(m[2][1] - m[1][2])) > tol:
        raise Rejected(f"{name} must be symmetric (got {[list(row) for row in m]}); send (M + M^T)/2")
    if not _definite(m, tol):  # every eigenvalue > -tol
        eig = np.linalg.eigvalsh(np.asarray(m, dtype=float))
        raise Rejected(f"{name} must be positive semi-definite; smallest eigenvalue {eig[0]:.6g} < 0")
    if not _definite(m, limit + tol, -1.0):  # every eigenvalue < limit + tol
        eig = np.linalg.eigvalsh(np.asarray(m, dtype=float))
        raise Rejected(f"{name} eigenvalue {eig[-1]:.6g} exceeds the envelope limit {limit:.6g}")


def _check_coords(name: str, v: T.Vec3, env: Envelope) -> None:
    lim = env.max_coordinate_m
    if abs(v[0]) > lim or abs(v[1]) > lim or abs(v[2]) > lim:
        raise Rejected(f"{name} {v} is more than {env.max_coordinate_m} m from the origin: not in this workspace")


def _check_workspace(name: str, v: T.Vec3, env: Envelope, arm: ArmModel) -> None:
    c = arm.shoulder
    r = math.sqrt((v[0] - c[0]) ** 2 + (v[1] - c[1]) ** 2 + (v[2] - c[2]) ** 2)
    if r > env.workspace_radius_m or v[2] < env.workspace_floor_m:
        raise Rejected(f"{name} {tuple(v)} is outside the workspace ({r:.3f} m from the shoulder, limit "
                       f"{env.workspace_radius_m} m; floor z = {env.workspace_floor_m} m): an attractor there "
                       "drives the arm against its limits (check the frame: world, metres)")


def check_state(st: T.PlantState) -> None:
    """One number per axis in each joint vector: ``q``, ``qd`` and ``tau`` of the same length N."""
    n = len(st.q)
    if len(st.qd) != n or len(st.tau) != n:
        raise Rejected(f"invalid PlantState: q has {n} numbers, qd {len(st.qd)}, tau {len(st.tau)}; each joint "
                       "vector needs one number per axis")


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
                    arm: Arm = ArmParams()) -> None:
    """Raise :class:`Rejected` unless ``cmd`` is safe to put in force."""
    arm = as_arm(arm)
    check_version(cmd)
    check_stamp(cmd.stamp_s, now_s, env)
    if cmd.ttl_s > env.max_ttl_s:
        raise Rejected(f"ttl_s {cmd.ttl_s} exceeds {env.max_ttl_s} s: re-send commands instead of long TTLs")
    _check_coords("x0", cmd.x0, env)
    if any(v != 0.0 for row in cmd.stiffness for v in row):
        _check_workspace("x0 (the spring's rest point)", cmd.x0, env, arm)
    _check_psd("stiffness K", cmd.stiffness, env.max_stiffness_n_per_m)
    _check_psd("damping B", cmd.damping, env.max_damping_ns_per_m)
    if math.hypot(*cmd.v0) > env.max_speed_mps:
        raise Rejected(f"|v0| {math.hypot(*cmd.v0):.3f} m/s exceeds the speed envelope {env.max_speed_mps} m/s")
    if len(cmd.fields) > env.max_components:
        raise Rejected(f"{len(cmd.fields)} field components exceed the envelope's {env.max_components}: "
                       "merge hills or drop far-away ones")
    for i, c in enumerate(cmd.fields):
        where = f"fields[{i}] ({c.__class__.__name__.lower()})"
        if isinstance(c, T.Valley):
            _check_coords(f"{where}.centre", c.centre, env)
            _check_workspace(f"{where}.centre", c.centre, env, arm)
            if c.k > env.max_valley_stiffness_n_per_m:
                raise Rejected(f"{where}.k {c.k} exceeds {env.max_valley_stiffness_n_per_m} N/m")
            if c.fmax > env.max_valley_force_n:
                raise Rejected(f"{where}.fmax {c.fmax} exceeds {env.max_valley_force_n} N")
        elif isinstance(c, T.Hill):
            _check_coords(f"{where}.centre", c.centre, env)
            if c.height > env.max_hill_height_j:
                raise Rejected(f"{where}.height {c.height} exceeds {env.max_hill_height_j} J")
            if c.range < env.min_hill_range_m:
                raise Rejected(f"{where}.range {c.range} m is below {env.min_hill_range_m} m: the hill's force "
                               "grows as height / range^2; give the obstacle's real size plus a margin")
        elif isinstance(c, T.Wall):
            if math.hypot(*c.normal) < 1e-9:
                raise Rejected(f"{where}.normal must be a non-zero vector")
            if abs(c.offset) > env.max_coordinate_m:
                raise Rejected(f"{where}.offset {c.offset} m puts the plane outside this workspace")
            if c.k > env.max_wall_stiffness_n_per_m:
                raise Rejected(f"{where}.k {c.k} exceeds {env.max_wall_stiffness_n_per_m} N/m")
        elif isinstance(c, T.Uniform) and math.hypot(*c.force) > env.max_uniform_force_n:
            raise Rejected(f"{where}.force magnitude exceeds {env.max_uniform_force_n} N")
    tops = env.effort_limit(arm)
    if cmd.effort_limit is not None:
        if len(cmd.effort_limit) != len(tops):
            raise Rejected(f"effort_limit has {len(cmd.effort_limit)} numbers; this robot has {len(tops)} axes: "
                           f"send {len(tops)} (N m or N per axis) or none")
        for i, (lim, top) in enumerate(zip(cmd.effort_limit, tops, strict=True)):
            if not 0 < lim <= top:
                raise Rejected(f"effort_limit[{i}] {lim} must be in (0, {top}] (the arm's and the envelope's limit)")
    if cmd.speed_limit_mps is not None and cmd.speed_limit_mps > env.max_speed_mps:
        raise Rejected(f"speed_limit_mps {cmd.speed_limit_mps} exceeds the envelope {env.max_speed_mps} m/s")
    _check_pose(cmd, env, arm, len(tops))


def _check_pose(cmd: T.ImpedanceCommand, env: Envelope, arm: ArmModel, n: int) -> None:
    """The pose impedance's parts: a quaternion of non-zero norm, rotational K and B within the envelope, a
    posture of N numbers within the joint limits. A 3-axis arm positions its end-point only: it refuses a
    rotational or posture part (it has no axes left to hold them)."""
    q = cmd.orientation
    if q is not None and math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]) < 1e-9:
        raise Rejected(f"orientation {tuple(q)} has norm 0: send a unit quaternion (x, y, z, w), e.g. "
                       "(0, 0, 0, 1) for the world's axes")
    _check_psd("rot_stiffness", cmd.rot_stiffness, env.max_rot_stiffness_nm_per_rad)
    _check_psd("rot_damping", cmd.rot_damping, env.max_rot_damping_nms_per_rad)
    if cmd.posture is not None:
        if len(cmd.posture) != n:
            raise Rejected(f"posture has {len(cmd.posture)} numbers; this robot has {n} axes: send {n} "
                           "(rad or m per axis)")
        for i, (v, lo, hi) in enumerate(zip(cmd.posture, arm.q_min, arm.q_max, strict=True)):
            if not lo <= v <= hi:
                raise Rejected(f"posture[{i}] {v} is outside the joint's limits [{lo}, {hi}]")
    rotational = q is not None or any(v != 0.0 for m in (cmd.rot_stiffness, cmd.rot_damping) for r in m for v in r)
    if n <= 3 and (rotational or cmd.posture is not None or cmd.posture_stiffness or cmd.posture_damping):
        raise Rejected(f"this robot has {n} axes: it positions the end-point and has none left for an orientation "
                       "or a posture; send only x0, K, B and fields")


def speed_limit(cmd: T.ImpedanceCommand, env: Envelope = Envelope()) -> float:
    """The top end-point speed a command may allow (m/s): its own ``speed_limit_mps``, within the envelope's."""
    if cmd.speed_limit_mps is None:
        return env.max_speed_mps
    return min(cmd.speed_limit_mps, env.max_speed_mps)


def check_speed_bound(cmd: T.ImpedanceCommand, bound_mps: float, env: Envelope = Envelope()) -> None:
    """Refuse a command whose energy bound (``marble.core.energy``, from the state it takes effect in) exceeds
    the speed limit: with no external source the end-point can never move faster than that bound."""
    limit = speed_limit(cmd, env)
    if not bound_mps <= limit:  # also refuses a NaN bound
        raise Rejected(f"command {cmd.seq} would allow {bound_mps:.3f} m/s (energy bound from the current state) "
                       f"> the speed limit {limit:.3f} m/s: lower the valley force, stiffness or hill heights "
                       "near the arm, or slow the arm down first")


# A damping effort held for one period h takes out rate * h of the motion it damps (rate: the arm's fastest damped
# mode, ArmModel.damping_rate). Beyond all of it the held effort reverses the motion: above 1 it rings, above 2 it
# grows. At 1 kHz the UR5's last link (~1e-4 kg m^2 about its axis) reaches 1 at a rotational damping of ~0.1 N m
# s/rad and grew at 0.25, the Panda's at ~4.7 and 12 (tests/axis/test_sampled_damping.py); the envelope's own bounds
# know no inertia.
MAX_SAMPLED_DAMPING = 1.0


def check_sampled_damping(cmd: T.ImpedanceCommand, rate_per_s: float, period_s: float) -> None:
    """Refuse a command whose damping is too stiff for the loop's period at the arm's pose: ``rate_per_s *
    period_s`` over :data:`MAX_SAMPLED_DAMPING`."""
    share = rate_per_s * period_s
    if not share <= MAX_SAMPLED_DAMPING:  # also refuses a NaN
        raise Rejected(
            f"command {cmd.seq}: its damping is too stiff for the loop's period: at this pose the fastest damped "
            f"motion decays at {rate_per_s:.4g} 1/s, {share:.3g} of it per {1e3 * period_s:.3g} ms period (over "
            f"{MAX_SAMPLED_DAMPING:g}, the effort held for a period reverses the motion it damps: it rings, and from 2 "
            f"it grows); scale damping, rot_damping and posture_damping by {MAX_SAMPLED_DAMPING / share:.2g} or less, "
            "or run the loop faster")


def reachable(target: T.Vec3, arm: Arm = ArmParams(), margin_m: float = 0.0) -> str | None:
    """``None`` if the end-point can reach ``target``, else the reason (the R-R-P arm: the target's spherical
    coordinates against the joint limits; a chain: its distance from the shoulder against the reach)."""
    return as_arm(arm).reach_reason(target, margin_m)


def check_task(task: T.TaskCommand, env: Envelope = Envelope(), now_s: float | None = None,
               arm: Arm = ArmParams()) -> None:
    check_version(task)
    check_stamp(task.stamp_s, now_s, env)
    why = reachable(task.target, arm)
    if why:
        raise Rejected(why)
    if task.kind == "hold":
        if task.force_tol_n is None or task.position_tol_m is None:
            raise Rejected("a 'hold' task needs force_tol_n and position_tol_m (k_opt = Ftol/Xtol)")
        k = task.force_tol_n / task.position_tol_m
        if k > env.max_stiffness_n_per_m:
            raise Rejected(f"hold: force_tol_n / position_tol_m = {k:.6g} N/m exceeds the envelope's stiffness "
                           f"{env.max_stiffness_n_per_m} N/m: loosen a tolerance")
    if task.kind == "manipulate" and (task.admittance is None or task.weight is None):
        raise Rejected("a 'manipulate' task needs admittance and weight (Z = p Y)")
    if task.kind == "transport" and task.admittance is None:
        raise Rejected("a 'transport' task needs admittance (Z Y = 1)")
    if task.speed_limit_mps is not None and task.speed_limit_mps > env.max_speed_mps:
        raise Rejected(f"speed_limit_mps {task.speed_limit_mps} exceeds the envelope {env.max_speed_mps} m/s")


def check_invaders(msg: T.Invaders, env: Envelope = Envelope(), now_s: float | None = None) -> None:
    check_version(msg)
    check_stamp(msg.stamp_s, now_s, env)
    if len(msg.invaders) >= env.max_components:
        raise Rejected(f"{len(msg.invaders)} invaders: one hill each would exceed the envelope's "
                       f"{env.max_components} field components; merge them")
    for i, inv in enumerate(msg.invaders):
        _check_coords(f"invaders[{i}].position", inv.position, env)
        if inv.radius > env.max_coordinate_m:
            raise Rejected(f"invaders[{i}].radius {inv.radius} m is larger than the workspace")
