"""The axis controller's pure step: one joint's effort from the latest state and impedance command.

``tau_i = J_i(q) . F(x, v) + g_i(q)``, with ``F = K (x0 - x) + B (v0 - v) - grad(phi)(x)``, ``x = fk(q)``,
``v = J(q) qd``: forward kinematics only, no inverse kinematics (Hogan 1985; one Z-80 per axis), of any serial
chain (:mod:`marble.robot.arm`: the R-R-P arm's own formulas, or pinocchio's). A command past its time-to-live
stops counting: the axis holds (damping only, gravity still compensated).

A pose impedance (an arm of more than 3 axes) adds the end-point's moment ``M = m_spring(R, R_d) - B_r w``
(:mod:`marble.core.rotation`: a true potential) through the angular column, ``tau_i += J_w,i . M``, and for a
redundant arm a posture ``tau_0 = k_p (q_p - q) - d_p qd`` projected into the null space of the end-point
(``tau_i += [(I - J^T Lambda J M^-1) tau_0]_i``), so that it exerts no force and no moment there; projected, it
draws on an energy account (:func:`_posture_effort`). A new command fades in over a few periods, as fast as the
energy allows (:func:`fade_step`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from marble.core import arm as arm_model
from marble.core import rotation, scalar
from marble.messages import types as T
from marble.messages.convert import to_point_field
from marble.robot.arm import ArmModel, potential_floor
from marble.robot.arm import arm_model as model_of

# ``ArmModel.pose_tick``'s pass: end-point x, v, rotation (rows), angular velocity, the axis's 6-column, g_i
PoseTick = tuple[scalar.Vec, scalar.Vec, rotation.M3, scalar.Vec, tuple[float, ...], float]


@dataclass(frozen=True, slots=True)
class AxisParams:
    axis: int
    arm: arm_model.ArmParams = field(default_factory=arm_model.ArmParams)
    hold_damping_ns_per_m: float = 40.0  # end-point damping while holding (no valid command)
    gravity_compensation: bool = True
    model: str = "rrp"  # a shipped model or a URDF path; "rrp" is the paper's arm with ``arm``'s parameters
    kin: ArmModel = field(init=False, repr=False, compare=False)  # the model's tick, resolved once
    whole_arm: bool = field(init=False, repr=False, compare=False)  # the model's (ArmModel.whole_arm), per tick
    posed: bool = field(init=False, repr=False, compare=False)  # the model has a pose tick (a chain on pinocchio)

    def __post_init__(self) -> None:
        object.__setattr__(self, "kin", model_of(self.model, self.arm))
        object.__setattr__(self, "whole_arm", self.kin.whole_arm)
        object.__setattr__(self, "posed", hasattr(self.kin, "pose_tick"))


@dataclass(frozen=True, slots=True)
class ActiveCommand:
    """An accepted impedance command, compiled once into what a tick needs (not per tick)."""

    seq: int
    field: scalar.PointField
    damping: tuple[float, ...]  # B row-major, N s/m
    v0: tuple[float, float, float]  # m/s
    effort_limit: float  # this axis
    expires_at_s: float  # receiver's monotonic clock
    pose: Pose | None = None  # the rotational and posture parts, if the command has any
    previous: ActiveCommand | None = None  # the command this one is fading in over (None: in force alone)
    weight: float = 1.0  # this command's share of the effort while fading in (the previous one's: 1 - weight)
    energy_cap_j: float | None = None  # while fading in: the energy the fade may not raise the arm's above
    posture_tank: PostureTank | None = None  # a posture's energy account (None: not started)


@dataclass(frozen=True, slots=True)
class Pose:
    """A pose impedance's parts beyond the end-point's position, compiled."""

    target: rotation.M3 | None  # R_d (world from tip, rows); None: no orientation spring
    rot_stiffness: tuple[float, ...]  # K_r, 9 row-major, N m/rad (the target's frame)
    rot_damping: tuple[float, ...]  # B_r, 9 row-major, N m s/rad (world)
    posture: tuple[float, ...] | None  # q_p per axis
    posture_stiffness: float  # N m/rad
    posture_damping: float  # N m s/rad
    quaternion_norm: float  # of the orientation as sent (normalised if it was not 1)


@dataclass(frozen=True, slots=True)
class PostureTank:
    """What the projected posture may still give the arm (:func:`_posture_effort`), and the last period's."""

    energy_j: float  # J; starts at the posture spring's k_p |q_p - q|^2 / 2, the energy bound's count
    q: tuple[float, ...]  # the state the efforts below were applied from
    spring: tuple[float, ...]  # the projected spring's efforts (every axis's) held over the period since
    damper: tuple[float, ...]  # ... and the projected damper's
    scale: float = 1.0  # what they were scaled by, not to overdraw the account (1: in full)


def compile_pose(cmd: T.ImpedanceCommand) -> Pose | None:
    k = tuple(float(v) for row in cmd.rot_stiffness for v in row)
    b = tuple(float(v) for row in cmd.rot_damping for v in row)
    posture = None if cmd.posture is None else tuple(float(v) for v in cmd.posture)
    if (cmd.orientation is None and not any(b) and posture is None and not cmd.posture_damping):
        return None
    target, norm = None, 1.0
    if cmd.orientation is not None:
        unit, norm = rotation.normalised(tuple(float(v) for v in cmd.orientation))  # type: ignore[arg-type]
        target = rotation.matrix(unit)
    return Pose(target=target, rot_stiffness=k if target is not None else (0.0,) * 9, rot_damping=b,
                posture=posture, posture_stiffness=float(cmd.posture_stiffness) if posture is not None else 0.0,
                posture_damping=float(cmd.posture_damping), quaternion_norm=norm)


def compile_command(cmd: T.ImpedanceCommand, received_at_s: float, params: AxisParams) -> ActiveCommand:
    limit = params.kin.effort_limit[params.axis]
    if cmd.effort_limit is not None:
        limit = min(limit, cmd.effort_limit[params.axis])
    return ActiveCommand(seq=cmd.seq, field=to_point_field(cmd),
                         damping=tuple(float(v) for row in cmd.damping for v in row),
                         v0=(float(cmd.v0[0]), float(cmd.v0[1]), float(cmd.v0[2])), effort_limit=limit,
                         expires_at_s=received_at_s + cmd.ttl_s, pose=compile_pose(cmd))


def pose_potential(pose: Pose | None, q: tuple[float, ...], kin: ArmModel) -> float:
    """The energy a pose's springs hold at ``q`` (J): the orientation spring's ``V`` plus the posture's
    ``k_p |q_p - q|^2 / 2`` (what the energy bound adds to the fields' potential)."""
    if pose is None:
        return 0.0
    e = 0.0
    if pose.target is not None:
        _, _, r, _, _, _ = kin.pose_tick(q, (0.0,) * len(q), 0)  # type: ignore[attr-defined]
        e += rotation.spring(r, pose.target, pose.rot_stiffness)[1]
    return e + posture_energy(pose, q)


def posture_energy(pose: Pose, q: tuple[float, ...]) -> float:
    """The posture spring's ``k_p |q_p - q|^2 / 2`` (J; 0 without one): what the energy bound counts for it, and
    what its account starts with (:func:`_posture_effort`)."""
    if pose.posture is None:
        return 0.0
    return 0.5 * pose.posture_stiffness * sum((a - b) ** 2 for a, b in zip(pose.posture, q, strict=True))


@dataclass(frozen=True, slots=True)
class AxisOutput:
    tau: float  # N m or N, clamped
    holding: bool
    cmd_seq: int
    force_world: tuple[float, float, float]  # commanded end-point force, N (before the clamp)
    # while fading in (else 0): the potential energy the mix holds at this state, over its floor, as the energy
    # bound counts it (fields, links, orientation and posture springs), and how much more the new command alone
    # would hold than the rest of the mix (J): ``stored_j`` grows by ``dw * rise_j`` when its share grows by ``dw``
    stored_j: float = 0.0
    rise_j: float = 0.0
    posture_tank: PostureTank | None = None  # the command's posture account after this tick (pose commands)


def carry(active: ActiveCommand, out: AxisOutput) -> ActiveCommand:
    """``active`` for the next tick: with the posture's energy account ``out`` left (:func:`_posture_effort`).
    While a command fades in, its account pays its posture's whole work (more than its share ``w``: on the safe
    side), and the one it fades in over keeps its account as it was (a fade lasts a few periods)."""
    if out.posture_tank is None or out.holding:
        return active
    return replace(active, posture_tank=out.posture_tank)


FADE_PERIODS = 5.0  # a new command's gains and fields take over with this time constant, in periods
FADE_DONE = 0.99  # ... and the rest at once from this share on (a step of 1 % of the change: ~FADE_MIN_STEP's)
MAX_FADES = 3  # commands fading into each other (the oldest is dropped beyond)
FADE_MIN_STEP = 0.01  # a command that steps no axis's effort by this share of its limit comes in at once


def fade_in(new: ActiveCommand, current: ActiveCommand | None) -> ActiveCommand:
    """``new``, fading in over ``current`` (the command in force, itself perhaps still fading in): its stiffness,
    damping, rotational and posture gains and its fields take over in a first-order filter (:func:`fade_step`), as
    franka_ros2's example Cartesian impedance controller moves its gains. A re-sent command (the same seq) only
    refreshes its time to live."""
    if current is None:
        return new
    if current.seq == new.seq:  # its fade, if any, goes on
        return replace(new, previous=current.previous, weight=current.weight, energy_cap_j=current.energy_cap_j,
                       posture_tank=current.posture_tank)
    if drops_oldest(new, current):
        current = _drop_oldest(current)
    return replace(new, previous=replace(current, expires_at_s=math.inf), weight=0.0)


def drops_oldest(new: ActiveCommand, current: ActiveCommand | None) -> bool:
    """Whether :func:`fade_in` of ``new`` over ``current`` makes the oldest of the mix leave at once (a new
    command over :data:`MAX_FADES` mixed already)."""
    return current is not None and current.seq != new.seq and fade_depth(current) >= MAX_FADES


def oldest_share(c: ActiveCommand) -> float:
    """The share of the effort that the oldest command in ``c``'s mix has (what :func:`fade_in` drops beyond
    :data:`MAX_FADES`; 1 for a command in force alone)."""
    share = 1.0
    while c.previous is not None:
        share, c = share * (1.0 - c.weight), c.previous
    return share


def fade_depth(c: ActiveCommand | None) -> int:
    """The commands in ``c``'s mix (0 for none, 1 for one in force alone)."""
    depth = 0
    while c is not None:
        depth, c = depth + 1, c.previous
    return depth


def _drop_oldest(c: ActiveCommand) -> ActiveCommand:
    if c.previous is None or c.previous.previous is None:
        return replace(c, previous=None, weight=1.0)
    return replace(c, previous=_drop_oldest(c.previous))


def fade_step(active: ActiveCommand, alpha: float, out: AxisOutput, q: tuple[float, ...], qd: tuple[float, ...],
              kin: ArmModel, ceiling_j: float) -> tuple[ActiveCommand, bool]:
    """One period of the filter at the state ``(q, qd)`` (``out``: :func:`step`'s output for it), and whether the
    energy held it back. The new command's share ``w`` grows by ``alpha`` of what is left (``alpha = 1 -
    exp(-1 / FADE_PERIODS)``); from :data:`FADE_DONE` on the rest comes at once (24 periods), and then it is in
    force alone.

    The energy bounds the fade along the way, not only at its end. With ``H = T + w V_new + (1 - w) V_old`` (the
    kinetic energy and the mix's potential, each over its floor), the arm between two periods gives ``dH/dt =
    -v^T B v`` (passive at a fixed ``w``) and a step ``dw`` of the share adds ``dw (V_new - V_old)(x)``: where the
    new command's potential is the higher, the fade pumps energy in. So ``w`` grows by no more than keeps ``H``
    under a ceiling: ``dw <= (H_max - H) / (V_new - V_old)``. ``H_max`` is ``ceiling_j`` (the axis gives the speed
    limit's energy, ``m_min v_max^2 / 2``, the limit every command's bound is held to), or, set at the fade's first
    state, the larger of the two commands' energies there, ``T + max(V_new, V_old)``, if that is higher (a command
    accepted because it lowers the bound of an arm already too fast: then the fade adds nothing). A held fade goes
    on as the damping takes energy out. (A ceiling at the commands' own energies would hold a fade for good while
    an outside force, a hand or noise, works on the arm.)

    Every axis computes the same ``w`` from the same states (an axis that took the command one state later lags
    one period). A command that steps no axis's effort by :data:`FADE_MIN_STEP` of its limit or more comes in at
    once, on every axis alike (the shell's choice, :func:`effort_change`)."""
    w = active.weight
    target = w + alpha * (1.0 - w)
    if target >= FADE_DONE:  # the rest at once, as far as the energy allows, like any step of the share
        target = 1.0
    cap = active.energy_cap_j
    rise = out.rise_j
    kinetic = None
    if cap is None:  # the fade's first state
        kinetic = kin.kinetic_energy(q, qd)
        cap = max(ceiling_j, kinetic + out.stored_j + max((1.0 - w) * rise, -w * rise))
    held = False
    if rise > 0.0:
        if kinetic is None:
            kinetic = kin.kinetic_energy(q, qd)
        room = cap - (kinetic + out.stored_j)
        top = w + max(room, 0.0) / rise
        if top < target:
            target, held = top, True
    if target >= 1.0:
        return replace(active, previous=None, weight=1.0, energy_cap_j=None), held
    return replace(active, weight=target, energy_cap_j=cap), held


def step(active: ActiveCommand | None, q: tuple[float, ...], qd: tuple[float, ...], now_s: float,
         params: AxisParams, energy: bool = False, tick: PoseTick | None = None) -> AxisOutput:
    """One tick of one axis. ``active`` is the shell's state (the last accepted command). While it fades in over
    the one before, the effort is their mix, ``w tau_new + (1 - w) tau_previous``: every gain and field moves
    continuously from one command's to the next's. At a fixed ``w`` the mix of two passive impedances (the same
    arm, convex weights) is passive, its potential the mix of theirs; what a growing ``w`` adds, :func:`fade_step`
    bounds (from this output's ``stored_j`` and ``rise_j``, given while fading or with ``energy``). The commands
    of a mix share one pass of the arm's kinematics (``tick``: ``ArmModel.pose_tick``'s, made here)."""
    fading = active is not None and active.previous is not None
    if fading and tick is None and params.posed:
        tick = params.kin.pose_tick(q, qd, params.axis)  # type: ignore[attr-defined]
    out = _step_one(active, q, qd, now_s, params, fading or energy, tick)
    if not fading or out.holding:
        return out
    old = step(active.previous, q, qd, now_s, params, True, tick)  # type: ignore[union-attr]
    w = active.weight  # type: ignore[union-attr]
    f, g = out.force_world, old.force_world
    force = (w * f[0] + (1 - w) * g[0], w * f[1] + (1 - w) * g[1], w * f[2] + (1 - w) * g[2])
    return AxisOutput(tau=w * out.tau + (1 - w) * old.tau, holding=False, cmd_seq=out.cmd_seq, force_world=force,
                      stored_j=w * out.stored_j + (1 - w) * old.stored_j, rise_j=out.stored_j - old.stored_j,
                      posture_tank=out.posture_tank)  # the fading-in command's account goes on


def _step_one(active: ActiveCommand | None, q: tuple[float, ...], qd: tuple[float, ...], now_s: float,
              params: AxisParams, energy: bool = False, tick: PoseTick | None = None) -> AxisOutput:
    """One command's effort; with ``energy``, its ``stored_j`` too (from the same pass: the energy bound's count,
    :func:`marble.robot.arm.speed_bound`, less the kinetic energy). ``tick``: the pass, if made already."""
    if active is not None and active.pose is not None and now_s <= active.expires_at_s:
        return _pose_step(active, active.pose, q, qd, params, energy, tick)
    if tick is None:
        x, v, j, g = params.kin.tick(q, qd, params.axis)
    else:
        x, v, _, _, j6, g = tick
        j = (j6[0], j6[1], j6[2])
    stored = 0.0
    if active is not None and now_s <= active.expires_at_s:
        valid = True
        force = _end_point_force(active, x, v)
        limit, seq = active.effort_limit, active.seq
    else:
        valid = False
        c = params.hold_damping_ns_per_m
        force = (-c * v[0], -c * v[1], -c * v[2])
        limit, seq = params.kin.effort_limit[params.axis], -1
    tau = j[0] * force[0] + j[1] * force[1] + j[2] * force[2]
    if valid and params.whole_arm and active.field.hills:  # type: ignore[union-attr]
        effort, phi = params.kin.link_hill_efforts(q, active.field.hills, params.axis,  # type: ignore[union-attr]
                                                   after_tick=True)
        tau += effort[params.axis]
        stored = phi
    if valid and energy:
        stored += scalar.potential(active.field, x) - potential_floor(active.field, params.kin)  # type: ignore
    if params.gravity_compensation:
        tau += g
    if not math.isfinite(tau):  # never hand the plant a NaN: brake instead
        tau, valid = 0.0, False
    tau = min(max(tau, -limit), limit)
    return AxisOutput(tau=tau, holding=not valid, cmd_seq=seq, force_world=force, stored_j=stored if energy else 0.0)


def _end_point_force(active: ActiveCommand, x: scalar.Vec, v: scalar.Vec) -> scalar.Vec:
    """``F = -grad(phi)(x) + B (v0 - v)``: the fields (the stiffness among them) and the damping at the end-point."""
    fx, fy, fz = scalar.force(active.field, x)
    b = active.damping
    ex, ey, ez = active.v0[0] - v[0], active.v0[1] - v[1], active.v0[2] - v[2]
    return (fx + b[0] * ex + b[1] * ey + b[2] * ez, fy + b[3] * ex + b[4] * ey + b[5] * ez,
            fz + b[6] * ex + b[7] * ey + b[8] * ez)


def _pose_step(active: ActiveCommand, pose: Pose, q: tuple[float, ...], qd: tuple[float, ...],
               params: AxisParams, energy: bool = False, tick: PoseTick | None = None) -> AxisOutput:
    """The tick of a pose impedance (an arm of more than 3 axes: :func:`marble.messages.validate.check_impedance`
    refuses one for fewer): the wrench ``(F, M)`` through this axis's 6-column, plus the posture's share."""
    kin = params.kin
    x, v, r, w, j, g = kin.pose_tick(q, qd, params.axis) if tick is None else tick  # type: ignore[attr-defined]
    force = _end_point_force(active, x, v)
    (mx, my, mz), stored = _moment(pose, r, w)
    tau = (j[0] * force[0] + j[1] * force[1] + j[2] * force[2]) + (j[3] * mx + j[4] * my + j[5] * mz)
    if params.whole_arm and active.field.hills:
        effort, phi = kin.link_hill_efforts(q, active.field.hills, params.axis, after_tick=True)
        tau += effort[params.axis]
        stored += phi
    tank = None
    if pose.posture is not None or pose.posture_damping:
        effort, tank = _posture_effort(active, pose, q, qd, kin)
        tau += effort[params.axis]
    if energy:
        stored += scalar.potential(active.field, x) - potential_floor(active.field, kin)
        if tank is not None:  # what the posture may still give (at its start, k_p |q_p - q|^2 / 2)
            stored += tank.energy_j
    if params.gravity_compensation:
        tau += g
    valid = math.isfinite(tau)
    if not valid:  # never hand the plant a NaN: brake instead
        tau = 0.0
    limit = active.effort_limit
    tau = min(max(tau, -limit), limit)
    return AxisOutput(tau=tau, holding=not valid, cmd_seq=active.seq if valid else -1, force_world=force,
                      stored_j=stored if energy else 0.0, posture_tank=tank)


def _moment(pose: Pose, r: rotation.M3, w: scalar.Vec) -> tuple[scalar.Vec, float]:
    """``M = m_spring(R, R_d) - B_r w`` at the end-point, and the orientation spring's energy (J)."""
    mx = my = mz = 0.0
    stored = 0.0
    if pose.target is not None:
        (mx, my, mz), stored = rotation.spring(r, pose.target, pose.rot_stiffness)
    c = pose.rot_damping
    return ((mx - (c[0] * w[0] + c[1] * w[1] + c[2] * w[2]), my - (c[3] * w[0] + c[4] * w[1] + c[5] * w[2]),
             mz - (c[6] * w[0] + c[7] * w[1] + c[8] * w[2])), stored)


def effort_change(new: ActiveCommand, current: ActiveCommand, q: tuple[float, ...], qd: tuple[float, ...],
                  now_s: float, params: AxisParams) -> float:
    """How far ``new`` would step the efforts from ``current`` at ``(q, qd)``: the largest change over every axis,
    as a share of that axis's limit. Every axis computes it from every axis's effort (one pass of the whole arm),
    so from the same state every axis makes the same choice between fading ``new`` in and taking it at once
    (:data:`FADE_MIN_STEP`): a fade mixes two passive impedances only if every axis mixes them alike.

    The links' hills enter as one pass over the links of both commands' hills, ``current``'s with their heights
    negated: a hill's efforts are linear in its height, so the pass gives the difference of the two commands'
    link efforts at once (a Panda with a hill at the elbow: one pass of ~50 us instead of two)."""
    kin = params.kin
    x, v, w, cols, r = kin.columns(q, qd)
    links = None
    if params.whole_arm:  # (before the efforts: the posture's pass overwrites the work data the links read)
        hills = _weighted_hills(new, 1.0, now_s) + _weighted_hills(current, -1.0, now_s)
        if hills:
            links = kin.link_hill_efforts(q, hills, None, after_tick=True)[0]
    a = _efforts(new, q, qd, now_s, params, x, v, w, cols, r, links=False)
    b = _efforts(current, q, qd, now_s, params, x, v, w, cols, r, links=False)
    if links is not None:
        a = [e + d for e, d in zip(a, links, strict=True)]
    return max(abs(e - f) / lim for e, f, lim in zip(a, b, kin.effort_limit, strict=True))


def _weighted_hills(active: ActiveCommand, weight: float, now_s: float
                   ) -> list[tuple[float, float, float, float, float]]:
    """The hills whose link efforts :func:`_efforts` adds for ``active`` (its mix's too), each with its height times
    its share of the effort and ``weight``."""
    if now_s > active.expires_at_s:  # holding: damping only
        return []
    share = weight if active.previous is None else weight * active.weight
    out = [(cx, cy, cz, share * h, r2) for cx, cy, cz, h, r2 in active.field.hills]
    if active.previous is not None:
        out += _weighted_hills(active.previous, weight * (1.0 - active.weight), now_s)
    return out


def _efforts(active: ActiveCommand, q: tuple[float, ...], qd: tuple[float, ...], now_s: float,
             params: AxisParams, x: scalar.Vec, v: scalar.Vec, w: scalar.Vec, cols: list[tuple[float, ...]],
             r: rotation.M3 | None, links: bool = True) -> list[float]:
    """Every axis's effort for ``active`` (and while it fades in, the mix), what :func:`step` gives each axis less
    gravity and before the limits, from the whole arm's pass ``x, v, w, cols, r`` (``ArmModel.columns``); without
    the links' hills if not ``links`` (:func:`effort_change` takes them in one pass)."""
    if now_s > active.expires_at_s:
        c = params.hold_damping_ns_per_m
        return [-c * (j[0] * v[0] + j[1] * v[1] + j[2] * v[2]) for j in cols]
    kin, pose = params.kin, active.pose
    f = _end_point_force(active, x, v)
    if pose is None:
        tau = [j[0] * f[0] + j[1] * f[1] + j[2] * f[2] for j in cols]
    else:
        (mx, my, mz), _ = _moment(pose, r, w)  # type: ignore[arg-type]  # (a pose only on an arm that has r)
        tau = [j[0] * f[0] + j[1] * f[1] + j[2] * f[2] + j[3] * mx + j[4] * my + j[5] * mz for j in cols]
    if links and params.whole_arm and active.field.hills:  # (before the posture: it reads the pass's work data)
        hills, _ = kin.link_hill_efforts(q, active.field.hills, None, after_tick=True)
        tau = [a + b for a, b in zip(tau, hills, strict=True)]
    if pose is not None and (pose.posture is not None or pose.posture_damping):
        posture, _ = _posture_effort(active, pose, q, qd, kin)
        tau = [a + b for a, b in zip(tau, posture, strict=True)]
    if active.previous is not None:
        old = _efforts(active.previous, q, qd, now_s, params, x, v, w, cols, r, links)
        s = active.weight
        tau = [s * a + (1.0 - s) * b for a, b in zip(tau, old, strict=True)]
    return tau


def _posture_effort(active: ActiveCommand, pose: Pose, q: tuple[float, ...], qd: tuple[float, ...],
                    kin: ArmModel) -> tuple[list[float], PostureTank]:
    """The posture's efforts (every axis's) and its energy account after this tick.

    ``tau_p = N^T tau_0``, ``tau_0 = k_p (q_p - q) - d_p qd``, projected by ``N^T = I - J^T Lambda J M^-1`` so that
    it exerts nothing at the end-point. Projected, neither part is what it was: the spring is no potential's
    gradient and the damping is not dissipative (``qd^T N^T qd`` can be < 0), so the posture can give the arm
    energy the bound never counted (random poses and gains: the count ``T + V + k_p |q_p - q|^2 / 2`` grew to
    2.2 times its start). So it draws on an account, an energy tank (Ferraguti et al. 2013): it starts with what
    the bound counts for the posture, ``k_p |q_p - q|^2 / 2``; each period the efforts held since the last state
    did the work ``tau . (q - q_prev)`` (exact for efforts held over the period): the spring's the account pays
    (or, negative, takes in), the damper's it pays (what the damper takes out is dissipated, not banked). The next
    efforts are scaled down so that the same displacement again would not overdraw it. So ``T + V_fields + V_rot
    + account`` never grows (as far as the period resolves it): the arm is no faster than the command's bound
    allows. Every axis computes the same account from the same states."""
    kp, dp = pose.posture_stiffness, pose.posture_damping
    target = q if pose.posture is None else pose.posture
    both = kin.null_space_effort(q, np.array([(kp * (t - a), -dp * v)  # type: ignore[attr-defined]
                                              for t, a, v in zip(target, q, qd, strict=True)]))
    spring, damper = both.T.tolist()
    prev = active.posture_tank
    scale = 1.0
    if prev is None:
        energy = posture_energy(pose, q)
    else:
        paid = taken = ahead = 0.0  # the held spring's and damper's work since, and the same displacement's again
        for a, b, s0, d0, s1, d1 in zip(q, prev.q, prev.spring, prev.damper, spring, damper, strict=True):
            moved = a - b
            paid, taken, ahead = paid + s0 * moved, taken + d0 * moved, ahead + (s1 + d1) * moved
        # the spring's work is paid or taken in; the damper's is paid, and what it takes out is dissipated
        energy = prev.energy_j - paid - max(taken, 0.0)
        if ahead > 0.0 and ahead > energy:
            scale = max(energy, 0.0) / ahead
            spring, damper = [scale * e for e in spring], [scale * e for e in damper]
    return ([a + b for a, b in zip(spring, damper, strict=True)],
            PostureTank(energy_j=energy, q=tuple(q), spring=tuple(spring), damper=tuple(damper), scale=scale))
