"""The axis worker's last line of the safety envelope, in plain floats (no numpy on the per-tick path).

Per command (before it is put in force): the energy bound from the last state,
``v_max = sqrt(2 (T(q, qd) + phi(x) - phi_min) / m_min)`` (:mod:`marble.core.energy`), must not exceed the speed
limit; :func:`speed_bound` evaluates it with the same laws as :mod:`marble.core.arm` and
:mod:`marble.core.fields` for one point.

Per tick (after the impedance step, :class:`Limiter`): the commanded end-point force is limited to
``max_interface_force_n`` (scaled, direction kept, gravity compensation unchanged), the effort to the
envelope's fraction of the arm's limit, and its change to ``max_effort_rate`` per second of simulated time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from marble.core import fields as core_fields
from marble.core import scalar
from marble.core.arm import ArmParams
from marble.messages.validate import Envelope
from services.axis.step import AxisOutput, AxisParams

Vec = tuple[float, float, float]


def kinetic_energy(q: Vec, qd: Vec, arm: ArmParams) -> float:
    """``T = qd^T M(q) qd / 2`` (J): equals :func:`marble.core.arm.kinetic_energy`.

    The boom and the slide turn with ``omega = theta' z + phi' a``, which is ``(sin phi, cos phi, 0) theta' +
    (0, 0, 1) phi'`` in the link-1 frame; their centres move on the boom at ``c1`` and ``r``.
    """
    _, phi, r = q
    td, pd, rd = qd
    c, s = math.cos(phi), math.sin(phi)
    b, sl = arm.boom_inertia_com_kgm2, arm.slide_inertia_com_kgm2
    m1c2 = arm.boom_mass_kg * arm.boom_com_m**2
    m2r2 = arm.slide_mass_kg * r * r
    t2 = td * td
    spin = (b[0] + sl[0]) * s * s + (b[1] + sl[1]) * c * c
    return 0.5 * (arm.turret_izz_kgm2 * t2 + (m1c2 + m2r2) * (c * c * t2 + pd * pd) + spin * t2
                  + (b[2] + sl[2]) * pd * pd + arm.slide_mass_kg * rd * rd)


def potential(pf: scalar.PointField, x: Vec) -> float:
    """``phi_total(x)`` (J): equals :func:`marble.core.fields.potential` at one point."""
    if pf.n_components >= scalar.VECTOR_THRESHOLD:
        assert pf.vector is not None, "a PointField with many components carries its vectorised field"
        return float(core_fields.potential(pf.vector, x))  # type: ignore[arg-type]
    px, py, pz = x
    phi = -(pf.uniform[0] * px + pf.uniform[1] * py + pf.uniform[2] * pz)
    for km, (x0, y0, z0) in pf.springs:
        ex, ey, ez = px - x0, py - y0, pz - z0
        phi += 0.5 * (ex * (km[0] * ex + km[1] * ey + km[2] * ez) + ey * (km[3] * ex + km[4] * ey + km[5] * ez)
                      + ez * (km[6] * ex + km[7] * ey + km[8] * ez))
    for cx, cy, cz, k, fm in pf.valleys:
        d2 = (px - cx) ** 2 + (py - cy) ** 2 + (pz - cz) ** 2
        phi += (fm * fm / k) * (math.sqrt(1.0 + d2 * (k / fm) ** 2) - 1.0)
    for cx, cy, cz, h, r2 in pf.hills:
        u = 1.0 - ((px - cx) ** 2 + (py - cy) ** 2 + (pz - cz) ** 2) / r2
        if u > 0.0:
            phi += h * u * u * u
    for nx, ny, nz, off, k in pf.walls:
        pen = off - (nx * px + ny * py + nz * pz)
        if pen > 0.0:
            phi += 0.5 * k * pen * pen
    return phi


def potential_floor(pf: scalar.PointField, arm: ArmParams) -> float:
    """A lower bound of ``phi_total`` over the ball that holds the workspace: equals
    :func:`marble.core.fields.potential_lower_bound` (only the uniform component can go below zero)."""
    fx, fy, fz = pf.uniform
    return -(fz * arm.shoulder_height_m) - math.sqrt(fx * fx + fy * fy + fz * fz) * arm.q_max[2]


def speed_bound(pf: scalar.PointField, q: Vec, qd: Vec, arm: ArmParams, m_min_kg: float) -> float:
    """The top end-point speed (m/s) the field allows from the state ``(q, qd)``: equals
    :func:`marble.core.energy.command_speed_bound`."""
    x, _, _ = scalar.kinematics(q, qd, arm)
    energy = kinetic_energy(q, qd, arm) + potential(pf, x) - potential_floor(pf, arm)
    return math.sqrt(max(0.0, 2.0 * energy / m_min_kg))


@dataclass(slots=True)
class Limiter:
    """Per-tick limits of one axis; holds the last effort (the state of the rate limit)."""

    params: AxisParams
    envelope: Envelope
    last_tau: float | None = None
    last_t_s: float = 0.0
    force_limited: int = 0  # ticks whose commanded force was scaled down
    rate_limited: int = 0  # ticks whose effort change was cut
    max_force_n: float = 0.0  # largest commanded |F| seen (before the limit)
    _fmax: float = field(init=False, default=0.0)
    _fmax2: float = field(init=False, default=0.0)
    _effort: float = field(init=False, default=0.0)
    _rate: float = field(init=False, default=0.0)

    def __post_init__(self) -> None:
        self._fmax = self.envelope.max_interface_force_n
        self._fmax2 = self._fmax * self._fmax
        self._effort = self.envelope.effort_limit(self.params.arm)[self.params.axis]
        self._rate = self.envelope.max_effort_rate

    def apply(self, out: AxisOutput, q: Vec, qd: Vec, t_s: float, cmd_limit: float) -> float:
        """The effort to publish: ``out.tau`` within the envelope. ``cmd_limit`` is the |tau| limit the step
        used (the command's own, or the arm's while holding); ``t_s`` the state's simulated time."""
        tau = out.tau
        fx, fy, fz = out.force_world
        f2 = fx * fx + fy * fy + fz * fz
        if f2 > self.max_force_n * self.max_force_n:
            self.max_force_n = math.sqrt(f2)
        if f2 > self._fmax2:  # rare: scale F to the limit (direction kept), gravity compensation unchanged
            p = self.params
            _, _, jac = scalar.kinematics(q, qd, p.arm)
            j = jac[p.axis]
            s = self._fmax / math.sqrt(f2)
            tau = s * (j[0] * fx + j[1] * fy + j[2] * fz)
            if p.gravity_compensation:
                tau += scalar.gravity_effort(q, p.axis, p.arm)
            tau = min(max(tau, -cmd_limit), cmd_limit) if math.isfinite(tau) else 0.0
            self.force_limited += 1
        lim = self._effort
        if tau > lim:
            tau = lim
        elif tau < -lim:
            tau = -lim
        last = self.last_tau
        dt = t_s - self.last_t_s
        if last is not None and dt >= 0.0:  # dt < 0: a new plant (its clock restarted): start afresh
            step = self._rate * dt
            if tau > last + step:
                tau = last + step
                self.rate_limited += 1
            elif tau < last - step:
                tau = last - step
                self.rate_limited += 1
        self.last_tau, self.last_t_s = tau, t_s
        return tau
