"""What a service needs of its robot, whatever the model: one axis's tick, energies, limits, the workspace.

``arm_model("rrp")`` is the paper's arm on its hand-derived plain-float formulas (:mod:`marble.core.scalar`,
2.7 us a tick); any other model (``panda``, ``ur5``, a URDF) runs on pinocchio (:mod:`marble.robot.rigid`, ~15 us a
tick for 7 axes). ``benchmarks/axis_effort.py`` measures both beside the plain-float chain
(:mod:`marble.robot.plain`); each is the others' test reference (``tests/robot``).

Thread-safe: the pinocchio model keeps a work area per thread.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import cached_property
from typing import TYPE_CHECKING, Protocol

import numpy as np

from marble.core import arm as rrp
from marble.core import scalar
from marble.core.arm import ArmParams
from marble.robot import links

if TYPE_CHECKING:
    from marble.robot.rigid import Robot

V3 = tuple[float, float, float]
M3 = tuple[V3, V3, V3]
Joints = Sequence[float] | np.ndarray  # one number per axis
M_MIN_SAMPLES = 2000  # random poses the lightest end-point direction is searched over (a chain, not the R-R-P arm)
M_MIN_MARGIN = 0.8  # ... and the share of the lightest found that the energy bound uses (a sampled minimum is high)


class ArmModel(Protocol):
    """The robot as an axis worker, the plant's fallback and the supervisor see it."""

    name: str
    n: int
    effort_limit: tuple[float, ...]  # N m or N per axis
    q_min: tuple[float, ...]
    q_max: tuple[float, ...]
    shoulder: V3  # the workspace's centre (the second joint's origin at q = 0; the R-R-P arm's shoulder), m
    reach_m: float  # no point of the end-point's path is farther than this from the shoulder
    # hills act on every link, not only the end-point (every model; off only where a test shows what it does)
    whole_arm: bool

    def tick(self, q: Joints, qd: Joints, axis: int) -> tuple[V3, V3, V3, float]:
        """End-point ``x``, ``v``, axis ``axis``'s Jacobian column ``J_i`` (linear part) and ``g_i(q)``."""
        ...

    def gravity_effort(self, q: Joints, axis: int) -> float: ...

    def columns(self, q: Joints, qd: Joints) -> tuple[V3, V3, V3, list[tuple[float, ...]], M3 | None]:
        """:meth:`tick` for every axis at once, without gravity: end-point ``x``, ``v``, angular velocity ``w``,
        every axis's Jacobian column (``(J_v, J_w)``; the R-R-P arm's: ``J_v``) and the rotation (rows; None for
        the R-R-P arm, which takes no orientation)."""
        ...

    def kinetic_energy(self, q: Joints, qd: Joints) -> float: ...

    def fk(self, q: Joints) -> V3: ...

    def end_point_inertia(self, q: Joints) -> np.ndarray: ...

    def end_point_eigen(self, q: Joints) -> tuple[Sequence[float], Sequence[Sequence[float]]]:
        """The end-point inertia's eigen-masses (kg) and unit eigen-axes (world): what a reach's damping needs."""
        ...

    def min_end_point_mass(self) -> float:
        """The lightest end-point mass anywhere (kg): ``|v| <= sqrt(2 E / m_min)`` bounds the speed."""
        ...

    def damping_rate(self, q: Joints, damping: Sequence[float], rot_damping: Sequence[float] | None = None,
                     posture_damping: float = 0.0) -> float:
        """How fast the commanded damping alone takes motion out at ``q`` (1/s): the largest eigenvalue of
        ``M(q)^-1 D``, ``D = J_v^T B J_v + J_w^T B_r J_w + d_p N(q)`` (``B``, ``B_r`` row-major 3x3, ``N`` the
        null-space projector of the posture). An effort held for a period ``h`` takes out ``rate * h`` of that
        motion: more than all of it reverses the motion (above 1 it rings; above 2 it grows)."""
        ...

    def workspace_m(self) -> float:
        """How far from the shoulder the end-point gets (m): what a scenario is scaled to."""
        ...

    def reach_reason(self, target: Sequence[float], margin_m: float = 0.0) -> str | None:
        """``None`` if the end-point can get to ``target``, else why not."""
        ...

    def points(self, q: Joints) -> np.ndarray:
        """(k, 3) points along the chain, world: the base, the joints, the end-point last (to draw the arm)."""
        ...

    def link_segments(self, q: Joints) -> np.ndarray:
        """(k, 2, 3) the links' segments, world (m): each link is the capsule of its segment and
        :meth:`link_radii` (:mod:`marble.robot.links`)."""
        ...

    def link_segment_pairs(self, q: Joints) -> list[tuple[Sequence[float], Sequence[float]]]:
        """:meth:`link_segments` as plain (start, end) pairs: the monitor's per-state clearance, without numpy."""
        ...

    def link_radii(self) -> np.ndarray:
        """(k,) the links' radii (m)."""
        ...

    def link_hill_efforts(self, q: Joints, hills: Sequence[links.Hill], axis: int | None = None,
                          after_tick: bool = False) -> tuple[list[float], float]:
        """The invaders' hills on every link: efforts ``tau = -d phi_links/dq`` (one per joint; only ``axis``'s
        when given) and ``phi_links`` (J), net of the end-point's own hill (:func:`marble.robot.links.hill_efforts`).
        ``hills``: a :class:`~marble.core.scalar.PointField`'s ``hills``. ``after_tick``: this thread's last call
        was :meth:`tick` or ``pose_tick`` of this ``q``; an arm on pinocchio reads that pass instead of a second."""
        ...


def potential_floor(pf: scalar.PointField, arm: ArmModel) -> float:
    """A lower bound of the field's potential over the ball that holds the end-point's workspace (only the
    uniform component goes below zero): ``-(F . c) - |F| R`` for the ball of centre ``c``, radius ``R``."""
    fx, fy, fz = pf.uniform
    c = arm.shoulder
    return -(fx * c[0] + fy * c[1] + fz * c[2]) - math.sqrt(fx * fx + fy * fy + fz * fz) * arm.reach_m


def speed_bound(pf: scalar.PointField, q: Joints, qd: Joints, arm: ArmModel,
                m_min_kg: float, extra_j: float = 0.0) -> float:
    """The top end-point speed (m/s) the field allows from the state ``(q, qd)`` with no external source; an arm
    with whole-arm avoidance holds the hills' potential on its links too. ``extra_j``: what other springs of the
    command hold there (a pose's orientation and posture, >= 0, each 0 at its rest), energy that can become speed
    too. The one law of the axes, the supervisor and the dashboard."""
    x = arm.fk(q)
    energy = arm.kinetic_energy(q, qd) + scalar.potential(pf, x) - potential_floor(pf, arm) + extra_j
    if arm.whole_arm and pf.hills:
        energy += arm.link_hill_efforts(q, pf.hills, 0)[1]
    return math.sqrt(2.0 * max(energy, 0.0) / m_min_kg)


class RRPArm:
    """The paper's R-R-P arm on its hand-derived formulas (plain floats)."""

    def __init__(self, params: ArmParams = ArmParams()) -> None:
        self.params = params
        self.name = "rrp"
        self.n = 3
        self.effort_limit = tuple(params.effort_limit)
        self.q_min = tuple(params.q_min)
        self.q_max = tuple(params.q_max)
        self.shoulder = (0.0, 0.0, params.shoulder_height_m)
        self.reach_m = params.q_max[2]
        self.whole_arm = True

    def tick(self, q: Joints, qd: Joints, axis: int) -> tuple[V3, V3, V3, float]:
        x, v, jac = scalar.kinematics(q, qd, self.params)  # type: ignore[arg-type]
        return x, v, jac[axis], scalar.gravity_effort(q, axis, self.params)  # type: ignore[arg-type]

    def gravity_effort(self, q: Joints, axis: int) -> float:
        return scalar.gravity_effort(q, axis, self.params)  # type: ignore[arg-type]

    def columns(self, q: Joints, qd: Joints) -> tuple[V3, V3, V3, list[tuple[float, ...]], M3 | None]:
        x, v, jac = scalar.kinematics(q, qd, self.params)  # type: ignore[arg-type]
        return x, v, (0.0, 0.0, 0.0), list(jac), None

    def kinetic_energy(self, q: Joints, qd: Joints) -> float:
        return scalar.kinetic_energy(q, qd, self.params)  # type: ignore[arg-type]

    def fk(self, q: Joints) -> V3:
        x, _, _ = scalar.kinematics(q, (0.0, 0.0, 0.0), self.params)  # type: ignore[arg-type]
        return x

    def end_point_inertia(self, q: Joints) -> np.ndarray:
        return rrp.end_point_inertia(np.asarray(q, dtype=float), self.params)

    def end_point_eigen(self, q: Joints) -> tuple[Sequence[float], Sequence[Sequence[float]]]:
        return scalar.end_point_eigen(tuple(float(v) for v in q), self.params)  # closed form, plain floats

    def damping_rate(self, q: Joints, damping: Sequence[float], rot_damping: Sequence[float] | None = None,
                     posture_damping: float = 0.0) -> float:
        masses, axes = self.end_point_eigen(q)  # Lambda^-1 = sum a a^T / m: the end-point's mobility
        a = np.asarray(axes, dtype=float)
        mobility = a.T @ np.diag([1.0 / m for m in masses]) @ a
        return _largest_real_eigenvalue(mobility @ np.asarray(damping, dtype=float).reshape(3, 3))

    @cached_property
    def _m_min(self) -> float:
        return rrp.min_end_point_mass(self.params)

    def min_end_point_mass(self) -> float:
        return self._m_min

    def workspace_m(self) -> float:
        return self.params.q_max[2]

    def points(self, q: Joints) -> np.ndarray:
        return np.array([(0.0, 0.0, 0.0), self.shoulder, self.fk(q)])

    @cached_property
    def _links(self) -> links.Links:
        # base -> shoulder (the column), the shoulder's two axes at one place, the slide's stroke to the end-point
        return links.chain_links((self.params.shoulder_height_m, 0.0, 0.0, 0.0), (False, False, True),
                                 links.link_radius_m(self.name))

    def _chain(self, q: Joints) -> tuple[list[tuple[float, float, float]], list[list[float]]]:
        """The chain's points (base, the azimuth's and elevation's origins at the shoulder, the slide's origin and
        the end-point, both at ``x``) and its 6x3 world Jacobian as rows (:func:`marble.robot.links.hill_efforts`)."""
        theta, phi, r = float(q[0]), float(q[1]), float(q[2])
        ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(phi), math.sin(phi)
        hgt = self.params.shoulder_height_m
        x = (r * cp * ct, r * cp * st, hgt + r * sp)
        s = (0.0, 0.0, hgt)
        # azimuth: w = z through the base; elevation: w = (sin t, -cos t, 0) through the shoulder, v_O = -w x s;
        # radius: v = the boom's direction
        rows = [[0.0, ct * hgt, cp * ct], [0.0, st * hgt, cp * st], [0.0, 0.0, sp],
                [0.0, st, 0.0], [0.0, -ct, 0.0], [1.0, 0.0, 0.0]]
        return [(0.0, 0.0, 0.0), s, s, x, x], rows

    def link_segments(self, q: Joints) -> np.ndarray:
        return self._links.segments(np.array(self._chain(q)[0]))

    def link_segment_pairs(self, q: Joints) -> list[tuple[Sequence[float], Sequence[float]]]:
        return self._links.segment_pairs(self._chain(q)[0])

    def link_radii(self) -> np.ndarray:
        return self._links.radii_m

    def link_hill_efforts(self, q: Joints, hills: Sequence[links.Hill], axis: int | None = None,
                          after_tick: bool = False) -> tuple[list[float], float]:
        if axis is not None:  # an axis's tick: the closed form (its test reference: the chain's form below)
            return self._axis_link_effort(q, hills, axis)
        points, rows = self._chain(q)
        tau, phi, _ = links.hill_efforts(points, lambda: rows, self._links, hills, axis=axis)
        return tau, phi

    def _axis_link_effort(self, q: Joints, hills: Sequence[links.Hill], axis: int) -> tuple[list[float], float]:
        """:func:`marble.robot.links.hill_efforts` for one axis of this arm, in closed form (2-3x faster: an
        axis's tick). The column (base to shoulder) moves with no joint: a potential, no effort. The boom's point
        ``P = S + t (X - S)`` nearest a hill moves with the azimuth as ``z x P``, the elevation as ``w x (P - S)``,
        ``w = (sin theta, -cos theta, 0)``, and the slide as ``t e``; the end-point's own hill is taken off (it acts
        through the end-point's impedance already) through the same columns at ``t = 1``."""
        theta, phi_e, r = float(q[0]), float(q[1]), float(q[2])
        ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(phi_e), math.sin(phi_e)
        hgt = self.params.shoulder_height_m
        ex, ey, ez = cp * ct, cp * st, sp  # the boom's direction
        rho = self._links.radius_max_m
        tau = 0.0
        phi = 0.0
        for cx, cy, cz, h, r2 in hills:
            big_r = math.sqrt(r2)
            rr = (big_r + rho) * (big_r + rho)
            # the column: (0, 0, 0) to (0, 0, hgt)
            tz = cz / hgt if hgt > 0.0 else 0.0
            tz = 0.0 if tz < 0.0 else (1.0 if tz > 1.0 else tz)
            dz = tz * hgt - cz
            u = 1.0 - (cx * cx + cy * cy + dz * dz) / rr
            if u > 0.0:
                phi += h * u * u * u
            # the boom: S = (0, 0, hgt) to X = S + r e
            t = ((cx * ex + cy * ey + (cz - hgt) * ez) / r) if r > 0.0 else 0.0
            t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            # the boom's nearest point (the range enlarged by the link's radius), then the end-point's own hill off
            for k, range2, sign in ((t, rr, 1.0), (1.0, r2, -1.0)):
                a = k * r  # P - S = a e
                px, py, pz = a * ex, a * ey, hgt + a * ez
                dx, dy, dz = px - cx, py - cy, pz - cz
                u = 1.0 - (dx * dx + dy * dy + dz * dz) / range2
                if u <= 0.0:
                    continue
                phi += sign * h * u * u * u
                s = sign * 6.0 * h * u * u / range2
                fx, fy, fz = s * dx, s * dy, s * dz
                if axis == 0:  # z x P
                    tau += fy * px - fx * py
                elif axis == 1:  # w x (P - S) = a (w x e), w x e = (-ct sp, -st sp, cp)
                    tau += a * (-fx * ct * sp - fy * st * sp + fz * cp)
                else:  # the slide moves P by k e
                    tau += k * (fx * ex + fy * ey + fz * ez)
        efforts = [0.0, 0.0, 0.0]
        efforts[axis] = tau
        return efforts, phi

    def reach_reason(self, target: Sequence[float], margin_m: float = 0.0) -> str | None:
        arm = self.params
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


class ChainArm:
    """Any serial chain, on pinocchio."""

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        d = robot.description
        self.name = d.name
        self.n = d.n
        self.effort_limit = tuple(float(v) for v in robot.effort_limit)
        self.q_min = tuple(float(v) for v in robot.q_min)
        self.q_max = tuple(float(v) for v in robot.q_max)
        self.whole_arm = True
        origins = robot.joint_origins(np.clip(np.zeros(d.n), robot.q_min, robot.q_max))
        self.shoulder = _v(origins[2] if d.n > 1 else origins[1])  # origins[0] is the base, [1] joint 1
        # every link's length from the shoulder on, the tip's and each prismatic joint's full stroke
        self.reach_m = float(sum(np.linalg.norm(j.translation) for j in d.joints[2:])
                             + np.linalg.norm(d.tip_translation)
                             + sum(max(abs(j.lower), abs(j.upper)) for j in d.joints if j.prismatic))

    def tick(self, q: Joints, qd: Joints, axis: int) -> tuple[V3, V3, V3, float]:
        x, v, _, col, g, _ = self.robot.axis_pass(q, qd, axis)  # one pass, plain floats
        return x, v, (col[0], col[1], col[2]), g

    def gravity_effort(self, q: Joints, axis: int) -> float:
        return float(self.robot.gravity(np.asarray(q, dtype=float))[axis])

    def columns(self, q: Joints, qd: Joints) -> tuple[V3, V3, V3, list[tuple[float, ...]], M3 | None]:
        x, v, w, cols, r = self.robot.end_point_columns(q, qd)
        return x, v, w, cols, (_v(r[0]), _v(r[1]), _v(r[2]))

    def pose_tick(self, q: Joints, qd: Joints, axis: int) -> tuple[V3, V3, M3, V3, tuple[float, ...], float]:
        """A pose impedance's tick: end-point ``x``, ``v``, rotation ``R`` (world from tip, rows), angular velocity
        ``w`` (world), axis ``axis``'s 6-column ``(J_v, J_w)`` and ``g_i(q)``, from one pinocchio pass."""
        x, v, w, col, g, r = self.robot.axis_pass(q, qd, axis)
        return x, v, (_v(r[0]), _v(r[1]), _v(r[2])), w, col, g

    def null_space_effort(self, q: Joints, tau0: np.ndarray) -> np.ndarray:
        """``(I - J^T Lambda J M^-1) tau0``: the part of the joint efforts ``tau0`` that exerts no force and no
        moment on the end-point (:meth:`marble.robot.rigid.Robot.null_space_effort`). Near a singularity the
        projection grows, and the effort limits clamp it."""
        return self.robot.null_space_effort(q, tau0)

    def damping_rate(self, q: Joints, damping: Sequence[float], rot_damping: Sequence[float] | None = None,
                     posture_damping: float = 0.0) -> float:
        qa = np.asarray(q, dtype=float)
        jac, mass = self.robot.jacobian(qa), self.robot.mass_matrix(qa)
        b6 = np.zeros((6, 6))
        b6[:3, :3] = np.asarray(damping, dtype=float).reshape(3, 3)
        if rot_damping is not None:
            b6[3:, 3:] = np.asarray(rot_damping, dtype=float).reshape(3, 3)
        d = jac.T @ b6 @ jac
        if posture_damping:  # -d_p qd through the null-space projector: column by column
            d += posture_damping * self.null_space_effort(qa, np.eye(self.n))
        return _largest_real_eigenvalue(np.linalg.solve(mass, d))

    def kinetic_energy(self, q: Joints, qd: Joints) -> float:
        return self.robot.kinetic_energy(np.asarray(q, dtype=float), np.asarray(qd, dtype=float))

    def fk(self, q: Joints) -> V3:
        return _v(self.robot.fk(np.asarray(q, dtype=float)))

    def end_point_inertia(self, q: Joints) -> np.ndarray:
        return self.robot.end_point_inertia(np.asarray(q, dtype=float))

    def end_point_eigen(self, q: Joints) -> tuple[Sequence[float], Sequence[Sequence[float]]]:
        lam = self.end_point_inertia(q)
        masses, axes = np.linalg.eigh(0.5 * (lam + lam.T))
        return masses.tolist(), axes.T.tolist()  # (axes as rows: one unit vector each)

    @cached_property
    def _m_min(self) -> float:
        rng = np.random.default_rng(0)
        lo, hi = np.clip(self.robot.q_min, -np.pi, np.pi), np.clip(self.robot.q_max, -np.pi, np.pi)
        best = math.inf
        for _ in range(M_MIN_SAMPLES):
            try:
                lam = self.robot.end_point_inertia(rng.uniform(lo, hi))
            except np.linalg.LinAlgError:  # exactly singular: that pose has no light direction to offer
                continue
            best = min(best, float(np.linalg.eigvalsh(lam)[0]))
        return M_MIN_MARGIN * best

    def min_end_point_mass(self) -> float:
        return self._m_min

    @cached_property
    def _workspace(self) -> float:
        rng = np.random.default_rng(1)
        lo, hi = np.clip(self.robot.q_min, -np.pi, np.pi), np.clip(self.robot.q_max, -np.pi, np.pi)
        c = np.asarray(self.shoulder)
        return max(float(np.linalg.norm(self.robot.fk(rng.uniform(lo, hi)) - c)) for _ in range(M_MIN_SAMPLES))

    def workspace_m(self) -> float:
        return self._workspace

    def points(self, q: Joints) -> np.ndarray:
        pts = self.robot.joint_origins(np.asarray(q, dtype=float))
        keep = [0] + [i for i in range(1, len(pts)) if np.linalg.norm(pts[i] - pts[i - 1]) > 1e-9]
        return pts[keep]  # joints at one place (a wrist's three axes) drawn once

    def link_segments(self, q: Joints) -> np.ndarray:
        points, _ = self.robot.origin_points(np.asarray(q, dtype=float))
        return links.robot_links(self.robot).segments(np.array(points))

    def link_segment_pairs(self, q: Joints) -> list[tuple[Sequence[float], Sequence[float]]]:
        points, _ = self.robot.origin_points(np.asarray(q, dtype=float))
        return links.robot_links(self.robot).segment_pairs(points)

    def link_radii(self) -> np.ndarray:
        return links.robot_links(self.robot).radii_m

    def link_hill_efforts(self, q: Joints, hills: Sequence[links.Hill], axis: int | None = None,
                          after_tick: bool = False) -> tuple[list[float], float]:
        points, jacobian = self.robot.origin_points(np.asarray(q, dtype=float), computed=after_tick)
        tau, phi, _ = links.hill_efforts(points, jacobian, links.robot_links(self.robot), hills, axis=axis)
        return tau, phi

    def reach_reason(self, target: Sequence[float], margin_m: float = 0.0) -> str | None:
        c = self.shoulder
        r = math.dist(target, c)
        if r > self.reach_m - margin_m:
            return (f"target is {r:.3f} m from {self.name}'s shoulder at ({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}) m; "
                    f"its reach is {self.reach_m - margin_m:.3f} m")
        return None


def _v(a: Sequence[float] | np.ndarray) -> V3:
    return (float(a[0]), float(a[1]), float(a[2]))


_CACHE: dict[tuple[str, ArmParams | None], ArmModel] = {}


def arm_model(model: str = "rrp", params: ArmParams | None = None) -> ArmModel:
    """The arm of a model name or URDF path, one per process and model. ``params`` (the R-R-P arm's numbers: a
    variant of the paper's arm) count for ``rrp`` only: any other model's numbers are its description's."""
    if model != "rrp":
        params = None
    key = (model, params)
    if key not in _CACHE:
        if model == "rrp":
            _CACHE[key] = RRPArm(params or ArmParams())
        else:
            from marble.robot import load

            _CACHE[key] = ChainArm(load(model))
    return _CACHE[key]


def as_arm(arm: ArmParams | ArmModel) -> ArmModel:
    """An :class:`ArmModel` for either: the R-R-P arm's parameters (a variant of the paper's arm) or a model."""
    return arm_model("rrp", arm) if isinstance(arm, ArmParams) else arm


def _largest_real_eigenvalue(a: np.ndarray) -> float:
    """The largest real part of ``a``'s eigenvalues (``M^-1 D`` is similar to a symmetric matrix when ``D`` is
    symmetric: real; a posture's projector makes it only nearly so)."""
    return float(np.max(np.linalg.eigvals(a).real))
