"""The supervisor's pure policy: task + invaders + state -> one impedance command (no bus, no clock).

* **reach**: a target valley; damping chosen per eigen-axis of the end-point inertia at the current
  configuration with the dynamic optimum (``k = Ftol/Xtol``, ``b = sqrt(2 k m)``); one hill per invader.
  Each hill's range is the invader's radius plus a margin, and its height is chosen from the energy the arm
  has now (kinetic + commanded potential): a marble with energy ``E`` cannot climb where ``phi > E``, so a
  hill taller than ``E`` at the invader's surface keeps the arm out (for as long as the invader is still).
* **hold**: a spring at the target with ``K, B`` optimal for the tolerances (per eigen-axis).
* **manipulate / transport**: the static rules, ``Z = p Y`` / ``Z = 1/Y``, as the end-point damping
  (the linear dissipative element of the analysis) with the reach valley.
* **safe stop**: damping only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import msgspec
import numpy as np

from marble.core import arm as arm_model
from marble.core import impedance, scalar
from marble.messages import types as T
from marble.messages.convert import to_point_field
from marble.robot.arm import ArmModel, speed_bound
from marble.robot.arm import arm_model as model_of


@dataclass(frozen=True, slots=True)
class PolicyParams:
    arm: arm_model.ArmParams = arm_model.ArmParams()  # the R-R-P arm's parameters (model "rrp")
    model: str = "rrp"  # a shipped model or a URDF path: the plant's
    valley_k_n_per_m: float = 300.0
    valley_fmax_n: float = 15.0
    reach_force_tol_n: float = 15.0  # Ftol and Xtol of a reach task: k = 300 N/m, zeta = 0.707
    reach_position_tol_m: float = 0.05
    hill_margin_m: float = 0.14  # avoidance range beyond the invader's surface
    hill_energy_factor: float = 2.0  # hill at the invader's surface >= factor * available energy
    hill_min_height_j: float = 4.0
    hill_max_height_j: float = 60.0
    safe_damping_ns_per_m: float = 60.0
    ttl_s: float = 0.25

    kin: ArmModel = field(init=False, repr=False, compare=False)  # the robot's model, resolved once

    def __post_init__(self) -> None:
        # (one per process and model; resolved here, not per use: the cache's key hashes the arm's parameters,
        # ~5 us, four times per reach command)
        object.__setattr__(self, "kin", model_of(self.model, self.arm))


REACH_FMAX_STEPS = 12  # 0.8^12 = 7 % of the valley's pull at the least


def _mat(a: np.ndarray) -> T.Mat3:
    return tuple(tuple(float(v) for v in row) for row in a)  # type: ignore[return-value]


def reach_damping(q: np.ndarray, p: PolicyParams, force_tol: float, position_tol: float) -> np.ndarray:
    """The optimal damping of a reach (:func:`marble.core.impedance.optimal_impedance_tensor`, which tests keep as
    its reference): one ``k = Ftol/Xtol`` on every eigen-axis of the end-point inertia, ``b_i = sqrt(2 k m_i)``,
    so ``B = sqrt(2 k) Lambda^(1/2)``, from the inertia's eigen-axes (closed form on the R-R-P arm; the general
    tensor, numpy's inverse and eigendecomposition and per-axis checks, took most of every reach command)."""
    if not all(math.isfinite(v) and v > 0.0 for v in (force_tol, position_tol)):
        raise ValueError(f"tolerances must be finite numbers > 0, got {force_tol!r} N, {position_tol!r} m")
    masses, axes = p.kin.end_point_eigen(q)  # the R-R-P arm: closed form in plain floats
    if not min(masses) > 0.0:
        raise ValueError(f"inertia tensor must be positive definite, eigen-masses {masses}")
    g = 2.0 * force_tol / position_tol
    b = [[0.0] * 3 for _ in range(3)]
    for m, a in zip(masses, axes, strict=True):
        w = math.sqrt(g * m)
        for i in range(3):
            for j in range(3):
                b[i][j] += w * a[i] * a[j]
    return np.array(b)


def hill_height(available_j: float, radius_m: float, range_m: float, p: PolicyParams) -> float:
    """Height ``h`` with ``h (1 - r^2/R^2)^3 = factor * E`` (clipped to the envelope)."""
    shape = (1.0 - (radius_m / range_m) ** 2) ** 3
    h = p.hill_energy_factor * max(available_j, 0.0) / shape
    return float(min(max(h, p.hill_min_height_j), p.hill_max_height_j))


def hills_for(invaders: list[T.Invader], available_j: float, p: PolicyParams) -> list[T.Component]:
    out: list[T.Component] = []
    for inv in invaders:
        rng = inv.radius + p.hill_margin_m
        out.append(
            T.Hill(centre=inv.position, height=hill_height(available_j, inv.radius, rng, p), range=rng, id=inv.id)
        )
    return out


def reach_command(
    seq: int,
    stamp_s: float,
    target: T.Vec3,
    invaders: list[T.Invader],
    q: np.ndarray,
    qd: np.ndarray,
    p: PolicyParams,
    damping_override: float | None = None,
    label: str = "reach",
    speed_cap_mps: float | None = None,
) -> tuple[T.ImpedanceCommand, float]:
    """The reach command and its a-priori speed bound (m/s).

    With ``speed_cap_mps``, a valley whose bound would exceed it pulls less hard: its ``fmax`` is lowered (by
    steps of 20 %, at most :data:`REACH_FMAX_STEPS` times) until the bound fits, so a light arm (whose lightest
    end-point direction lets the same energy become more speed) reaches more slowly instead of stopping. The
    R-R-P arm's demo reaches never need it."""
    kin = p.kin
    x = kin.fk(q)
    kinetic = kin.kinetic_energy(q, qd)
    if damping_override is not None:
        b = np.eye(3) * damping_override
    else:
        b = reach_damping(q, p, p.reach_force_tol_n, p.reach_position_tol_m)
    fmax = p.valley_fmax_n
    for _ in range(REACH_FMAX_STEPS + 1):
        valley = T.Valley(centre=target, k=p.valley_k_n_per_m, fmax=fmax)
        phi_valley = scalar.potential(scalar.PointField(springs=(), valleys=((*target, valley.k, valley.fmax),),
                                                        hills=(), walls=(), uniform=(0.0, 0.0, 0.0), n_components=1,
                                                        vector=None), x)  # plain floats: one point
        comps: list[T.Component] = [valley, *hills_for(invaders, kinetic + phi_valley, p)]
        cmd = T.ImpedanceCommand(
            seq=seq, stamp_s=stamp_s, ttl_s=p.ttl_s, x0=target, damping=_mat(b), fields=comps, label=label
        )
        bound = command_bound(cmd, q, qd, p)
        if speed_cap_mps is None or bound <= speed_cap_mps:
            break
        fmax *= 0.8
    return cmd, bound


def hold_command(
    seq: int,
    stamp_s: float,
    target: T.Vec3,
    q: np.ndarray,
    qd: np.ndarray,
    force_tol: float,
    position_tol: float,
    velocity_tol: float | None,
    p: PolicyParams,
) -> tuple[T.ImpedanceCommand, float]:
    lam = p.kin.end_point_inertia(q)
    opt = impedance.optimal_impedance_tensor(lam, force_tol, position_tol, velocity_tol)
    cmd = T.ImpedanceCommand(
        seq=seq,
        stamp_s=stamp_s,
        ttl_s=p.ttl_s,
        x0=target,
        stiffness=_mat(opt.stiffness),
        damping=_mat(opt.damping),
        label="hold",
    )
    return cmd, command_bound(cmd, q, qd, p)


def describe_choice(cmd: T.ImpedanceCommand, q: np.ndarray, p: PolicyParams) -> dict[str, float]:
    """The impedance chosen, per eigen-axis of the end-point inertia (for health messages and the dashboard)."""
    lam = p.kin.end_point_inertia(q)
    masses, axes = np.linalg.eigh(lam)
    k_mat, b_mat = np.asarray(cmd.stiffness), np.asarray(cmd.damping)
    out: dict[str, float] = {}
    for i in range(3):
        a = axes[:, i]
        k, b = float(a @ k_mat @ a), float(a @ b_mat @ a)
        out[f"axis{i}_mass_kg"] = float(masses[i])
        out[f"axis{i}_k_n_per_m"] = k
        out[f"axis{i}_b_ns_per_m"] = b
        out[f"axis{i}_zeta"] = b / (2.0 * math.sqrt(k * masses[i])) if k > 0 else 0.0
    return out


def static_rule_damping(task: T.TaskCommand) -> float:
    assert task.admittance is not None
    if task.kind == "manipulate":
        assert task.weight is not None
        return impedance.manipulation_impedance(task.admittance, task.weight)
    return impedance.power_transfer_impedance(task.admittance)


def safe_stop_command(seq: int, stamp_s: float, x: T.Vec3, p: PolicyParams,
                      invaders: list[T.Invader] | None = None, kinetic_j: float = 0.0) -> T.ImpedanceCommand:
    """A damped stop that still keeps the end-point out of the invaders' way: their hills stay in force."""
    return T.ImpedanceCommand(
        seq=seq,
        stamp_s=stamp_s,
        ttl_s=p.ttl_s,
        x0=x,
        damping=_mat(np.eye(3) * p.safe_damping_ns_per_m),
        fields=hills_for(invaders or [], kinetic_j, p),
        label="safe stop",
    )


def bounded_safe_stop(seq: int, stamp_s: float, x: T.Vec3, q: np.ndarray, qd: np.ndarray, p: PolicyParams,
                      invaders: list[T.Invader], limit_mps: float) -> tuple[T.ImpedanceCommand, float, bool]:
    """The safe stop, its energy bound kept within ``limit_mps``: (command, bound, hills lowered).

    Its hills are sized from the kinetic energy alone, but an end-point already inside a hill (an invader that
    came at the arm) starts with that hill's potential, which the bound ``sqrt(2 (T + phi(x) - phi_min) / m_min)``
    counts as energy the arm may turn into speed. ``phi`` of the hills is linear in their heights and
    ``phi_min = 0``, so ``bound^2`` is affine in a common scale ``s`` of the heights:
    ``b(s)^2 = b(0)^2 + s (b(1)^2 - b(0)^2)``. The hills are lowered by the ``s`` that brings the bound to the
    limit (1 % inside it), or dropped when even that does not fit (``b(0)`` is the damping-only stop's bound).
    """
    kinetic = p.kin.kinetic_energy(q, qd)
    cmd = safe_stop_command(seq, stamp_s, x, p, invaders, kinetic)
    bound = command_bound(cmd, q, qd, p)
    if bound <= limit_mps or not cmd.fields:
        return cmd, bound, False
    bare = msgspec.structs.replace(cmd, fields=[])
    b0 = command_bound(bare, q, qd, p)
    target = 0.99 * limit_mps
    scale = (target**2 - b0**2) / (bound**2 - b0**2) if target > b0 else 0.0
    if scale > 0.0:
        hills = [msgspec.structs.replace(h, height=h.height * scale) for h in cmd.fields if isinstance(h, T.Hill)]
        lowered = msgspec.structs.replace(cmd, fields=hills)
        bound = command_bound(lowered, q, qd, p)
        if bound <= limit_mps:
            return lowered, bound, True
    return bare, b0, True


def command_bound(cmd: T.ImpedanceCommand, q: np.ndarray, qd: np.ndarray, p: PolicyParams) -> float:
    """The command's a-priori speed bound from ``(q, qd)``: the axes' own law (marble.robot.arm.speed_bound, on
    the R-R-P arm the plain-float one tested against energy.command_speed_bound), so the supervisor and the axes
    judge a command alike."""
    kin = p.kin
    return speed_bound(to_point_field(cmd), tuple(q.tolist()), tuple(qd.tolist()), kin, kin.min_end_point_mass())


def command_bound_from(cmd: T.ImpedanceCommand, p: PolicyParams) -> Callable[[tuple[float, ...], tuple[float, ...]],
                                                                             float]:
    """:func:`command_bound` of ``cmd`` as a function of ``(q, qd)``: for the monitor to judge a command from the
    state it took effect in (called rarely, so the field is compiled at each call, not for every command sent)."""
    kin = p.kin
    return lambda q, qd: speed_bound(to_point_field(cmd), q, qd, kin, kin.min_end_point_mass())
