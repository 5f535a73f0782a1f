"""Rigid-body math of a serial chain, by pinocchio: kinematics, frame Jacobians, gravity, inertias.

This is the only module in marble that imports pinocchio. The model is built from a checked
:class:`~marble.robot.description.Description` (not from the URDF a second time), so pinocchio and the Exudyn
plant see the same joints, placements and inertias.

Frames: world = the URDF's root link; the end-point is the description's tip link. Jacobians are
``LOCAL_WORLD_ALIGNED``: rows 0-2 map ``qd`` to the end-point's linear velocity (world axes), rows 3-5 to its
angular velocity (world axes). Column ``i`` is what axis ``i`` needs for ``tau_i = J_i . W + g_i``.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from functools import cached_property

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from marble.robot.description import Description

Vec = NDArray[np.float64]
V3 = tuple[float, float, float]
GRAVITY_MPS2 = 9.81
_WORLD = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _joint_model(kind: str, axis: tuple[float, float, float]) -> pin.JointModel:
    a = np.asarray(axis)
    for k, unit in enumerate(np.eye(3)):
        if np.max(np.abs(a - unit)) <= 1e-12:  # the plant's tolerance too: both see the same joint type
            return [pin.JointModelPX, pin.JointModelPY, pin.JointModelPZ][k]() if kind == "prismatic" else \
                [pin.JointModelRX, pin.JointModelRY, pin.JointModelRZ][k]()
    return pin.JointModelPrismaticUnaligned(a) if kind == "prismatic" else pin.JointModelRevoluteUnaligned(a)


class Robot:
    """One robot's rigid-body model. Thread-safe: each thread computes in its own pinocchio work data."""

    def __init__(self, description: Description, gravity_mps2: float = GRAVITY_MPS2) -> None:
        self.description = description
        self.name = description.name
        self.n = description.n
        self._lower = np.tril_indices(self.n, -1)  # below the diagonal, where crba leaves stale values
        m = pin.Model()
        m.name = description.name
        m.gravity.linear = np.array([0.0, 0.0, -gravity_mps2])
        parent = 0
        for j in description.joints:
            placement = pin.SE3(np.array(j.rotation), np.array(j.translation))
            parent = m.addJoint(parent, _joint_model(j.kind, j.axis), placement, j.name,
                                np.array([j.effort]), np.array([min(j.velocity, 1e10)]),
                                np.array([max(j.lower, -1e10)]), np.array([min(j.upper, 1e10)]))
            m.appendBodyToJoint(parent, pin.Inertia(j.mass, np.array(j.com), np.array(j.inertia)), pin.SE3.Identity())
        tip = pin.SE3(np.array(description.tip_rotation), np.array(description.tip_translation))
        self.tip_frame = m.addFrame(pin.Frame("marble_tip", parent, tip, pin.FrameType.OP_FRAME))
        self.model = m
        self._local = threading.local()
        self.gravity_mps2 = gravity_mps2
        self.q_min = np.array([j.lower for j in description.joints])
        self.q_max = np.array([j.upper for j in description.joints])
        self.effort_limit = np.array([j.effort for j in description.joints])
        self.prismatic = tuple(j.prismatic for j in description.joints)

    @property
    def data(self) -> pin.Data:
        """This thread's work data (the results of its last computation)."""
        try:
            return self._local.data
        except AttributeError:
            self._local.data = self.model.createData()
            return self._local.data

    # --- kinematics -------------------------------------------------------------------------------------

    def fk(self, q: Vec) -> Vec:
        """End-point position (m, world)."""
        return self.pose(q)[0]

    def pose(self, q: Vec) -> tuple[Vec, Vec]:
        """End-point position (m) and rotation matrix (world from tip)."""
        data = self.data
        pin.forwardKinematics(self.model, data, np.asarray(q, dtype=float))
        f = pin.updateFramePlacement(self.model, data, self.tip_frame)
        return f.translation.copy(), f.rotation.copy()

    def jacobian(self, q: Vec) -> Vec:
        """6xN end-point Jacobian (linear rows first), world-aligned."""
        return pin.computeFrameJacobian(self.model, self.data, np.asarray(q, dtype=float), self.tip_frame, _WORLD)

    def kinematics(self, q: Vec, qd: Vec) -> tuple[Vec, Vec, Vec, Vec]:
        """What one tick needs, in one pass: end-point position, linear velocity, rotation, 6xN Jacobian."""
        q = np.asarray(q, dtype=float)
        data = self.data
        jac = pin.computeFrameJacobian(self.model, data, q, self.tip_frame, _WORLD)  # also does the FK
        f = data.oMf[self.tip_frame]
        return f.translation.copy(), jac[:3] @ np.asarray(qd, dtype=float), f.rotation.copy(), jac

    def axis_pass(self, q: Sequence[float] | Vec, qd: Sequence[float] | Vec, axis: int
                  ) -> tuple[V3, V3, V3, tuple[float, ...], float, list[list[float]]]:
        """All one axis's tick needs, from one pinocchio pass, as plain floats: the end-point's position, linear
        and angular velocity (world), axis ``axis``'s 6-column ``(J_v, J_w)`` of the end-point Jacobian (as
        :meth:`jacobian`'s), ``g_axis(q)`` and the end-point's rotation (rows, world from tip).

        The pass is :meth:`origin_points`'s (the chain's world Jacobian ``data.J``, whose column ``i`` is joint
        ``i``'s spatial motion at the world origin ``(v_O, w)``; the end-point ``p`` moves with ``v_O + w x p``):
        right after it, ``origin_points(q, computed=True)`` reads the same work data without a second pass
        (``benchmarks/axis_effort.py``: 11.6 us for the Panda, 12.1 us by :meth:`kinematics` and :meth:`gravity`).
        """
        m, data = self.model, self.data
        qa = np.array(q, dtype=float)
        pin.computeJointJacobians(m, data, qa)  # also the forward kinematics
        tip = pin.updateFramePlacement(m, data, self.tip_frame)
        g = float(pin.computeGeneralizedGravity(m, data, qa)[axis])  # (leaves data.J as it is)
        jw = data.J
        vx, vy, vz, wx, wy, wz = (jw @ np.array(qd, dtype=float)).tolist()
        px, py, pz = tip.translation.tolist()
        cx, cy, cz, cwx, cwy, cwz = jw[:, axis].tolist()
        return ((px, py, pz), (vx + wy * pz - wz * py, vy + wz * px - wx * pz, vz + wx * py - wy * px),
                (wx, wy, wz), (cx + cwy * pz - cwz * py, cy + cwz * px - cwx * pz, cz + cwx * py - cwy * px,
                               cwx, cwy, cwz), g, tip.rotation.tolist())

    def end_point_columns(self, q: Sequence[float] | Vec, qd: Sequence[float] | Vec
                          ) -> tuple[V3, V3, V3, list[tuple[float, ...]], list[list[float]]]:
        """:meth:`axis_pass` for every axis at once, without gravity: the end-point's position, linear and angular
        velocity, every axis's 6-column ``(J_v, J_w)`` and the end-point's rotation (rows). It leaves the same
        work data, so ``origin_points(q, computed=True)`` may follow it (what an axis compares two commands by)."""
        m, data = self.model, self.data
        pin.computeJointJacobians(m, data, np.array(q, dtype=float))
        tip = pin.updateFramePlacement(m, data, self.tip_frame)
        jw = data.J
        px, py, pz = tip.translation.tolist()
        vx, vy, vz, wx, wy, wz = (jw @ np.array(qd, dtype=float)).tolist()
        cols: list[tuple[float, ...]] = [
            (cx + cwy * pz - cwz * py, cy + cwz * px - cwx * pz, cz + cwx * py - cwy * px, cwx, cwy, cwz)
            for cx, cy, cz, cwx, cwy, cwz in jw.T.tolist()]
        return ((px, py, pz), (vx + wy * pz - wz * py, vy + wz * px - wx * pz, vz + wx * py - wy * px),
                (wx, wy, wz), cols, tip.rotation.tolist())

    def joint_origins(self, q: Vec) -> Vec:
        """(N+2)x3 points along the chain, world: the base, each joint's origin, the end-point (for capsules)."""
        x, _ = self.pose(q)
        pts = [np.zeros(3)] + [self.data.oMi[i].translation.copy() for i in range(1, self.n + 1)] + [x]
        return np.array(pts)

    # --- dynamics ---------------------------------------------------------------------------------------

    def gravity(self, q: Vec) -> Vec:
        """``g(q) = dV/dq``: the joint efforts that hold the arm's own weight (N m or N per axis)."""
        return pin.computeGeneralizedGravity(self.model, self.data, np.asarray(q, dtype=float)).copy()

    def mass_matrix(self, q: Vec) -> Vec:
        """Joint-space inertia ``M(q)`` (NxN, symmetric): ``crba`` fills the upper triangle, mirrored here by
        index (5 us for the Panda; 24 us by two ``np.triu``)."""
        mm = pin.crba(self.model, self.data, np.asarray(q, dtype=float)).copy()
        lower = self._lower
        mm[lower] = mm.T[lower]
        return mm

    def end_point_inertia(self, q: Vec) -> Vec:
        """Translational end-point inertia ``Lambda = (J_v M^-1 J_v^T)^-1`` (3x3, kg): kinetic energy of an
        end-point motion ``v`` at least ``v^T Lambda v / 2`` (equal for a non-redundant arm)."""
        jv = self.jacobian(q)[:3]
        inv = jv @ np.linalg.solve(self.mass_matrix(q), jv.T)
        lam = np.linalg.inv(inv)
        return 0.5 * (lam + lam.T)

    def null_space_effort(self, q: Sequence[float] | Vec, tau0: Vec) -> Vec:
        """``(I - J^T Lambda J M^-1) tau0``, ``Lambda = (J M^-1 J^T)^-1``: the part of the joint efforts ``tau0``
        (N, or NxK for K at once) that exerts no force and no moment on the end-point (the dynamically consistent
        null space, Khatib 1987). At an exact singularity, and for fewer than 6 axes, ``Lambda`` is taken in the
        least-squares sense.

        ``J`` here is the chain's world Jacobian ``data.J`` (every column a joint's spatial motion at the world
        origin), not the end-point's: ``J_tip = X J`` with ``X`` the invertible shift of a twist from the origin
        to the end-point, so ``J_tip^T Lambda_tip J_tip = J^T Lambda J`` (the projection is the one onto
        ``null(J)``, orthogonal in the metric ``M``, which ``X`` leaves as it is). ``M^-1`` comes from pinocchio's
        ``computeMinverse`` (both triangles in pin 4.1.0). 25 us for the Panda, 38 us through the end-point's
        Jacobian and ``M`` solved (``benchmarks/axis_effort.py``; ``tests/robot`` checks the two agree)."""
        m, data = self.model, self.data
        qa = np.asarray(q, dtype=float)
        pin.computeJointJacobians(m, data, qa)
        minv = pin.computeMinverse(m, data, qa)
        jac = data.J
        m_inv_jt = minv @ jac.T  # M^-1 J^T
        inv = jac @ m_inv_jt  # J M^-1 J^T
        rhs = m_inv_jt.T @ tau0  # J M^-1 tau0
        if self.n >= 6:
            try:
                return tau0 - jac.T @ np.linalg.solve(inv, rhs)
            except np.linalg.LinAlgError:  # exactly singular: the least-squares Lambda, below
                pass
        return tau0 - jac.T @ np.linalg.lstsq(inv, rhs, rcond=1e-10)[0]  # (fewer than 6 axes: rank n < 6)

    def kinetic_energy(self, q: Vec, qd: Vec) -> float:
        """``qd^T M(q) qd / 2`` (J), from pinocchio's forward pass (1.4 us for the Panda; 29 us through
        :meth:`mass_matrix`)."""
        return float(pin.computeKineticEnergy(self.model, self.data, np.asarray(q, dtype=float),
                                              np.asarray(qd, dtype=float)))

    def gravity_potential(self, q: Vec) -> float:
        """Potential energy of the links in gravity (J), zero with every COM at the base's height."""
        return float(pin.computePotentialEnergy(self.model, self.data, np.asarray(q, dtype=float)))

    # --- points along the chain (whole-arm avoidance, :mod:`marble.robot.links`) ------------------------

    def origin_jacobians(self, q: Vec) -> tuple[Vec, Vec]:
        """The points of :meth:`joint_origins` ((N+2)x3, world) and their linear Jacobians ((N+2)x3xN, world
        axes), in one pinocchio pass: row 0 the fixed base (zero), row ``j`` joint ``j``'s origin as a point of
        body ``j`` (a revolute joint's own column is zero there, a prismatic one's is its axis), the last row the
        end-point (equal to ``jacobian(q)[:3]``).

        From the chain's world Jacobian (``data.J``: column ``i`` is joint ``i``'s spatial motion at the world
        origin, ``(v_O, w)``), a point ``p`` of body ``j`` moves with ``v_O + w x p`` in the columns ``i <= j``.
        """
        m, data = self.model, self.data
        pin.computeJointJacobians(m, data, np.asarray(q, dtype=float))  # also the forward kinematics
        pin.updateFramePlacement(m, data, self.tip_frame)
        pts = np.array(self._origin_views())
        jw = data.J  # 6xN, WORLD
        v, w = jw[:3], jw[3:]
        px, py, pz = pts[:, 0:1], pts[:, 1:2], pts[:, 2:3]
        # v_O + w x p = v_O - p x w, for every point and column at once
        jac = np.stack((v[0] - py * w[2] + pz * w[1], v[1] - pz * w[0] + px * w[2], v[2] - px * w[1] + py * w[0]),
                       axis=1)
        jac *= self._moves  # only the joints at or before a point's body move it
        return pts, jac

    def origin_points(self, q: Vec, computed: bool = False
                      ) -> tuple[list[list[float]], Callable[[], list[list[float]]]]:
        """The points of :meth:`joint_origins` as plain floats, and a reader of the chain's 6xN WORLD Jacobian
        (rows; column ``i`` is joint ``i``'s spatial motion at the world origin, ``(v_O, w)``) from the same pass:
        what :func:`marble.robot.links.hill_efforts` needs, the Jacobian read only if some hill reaches a link.
        ``computed``: this thread's last pinocchio call was :meth:`axis_pass` of this ``q`` (its pass is reused)."""
        m, data = self.model, self.data
        if not computed:
            pin.computeJointJacobians(m, data, np.asarray(q, dtype=float))
            pin.updateFramePlacement(m, data, self.tip_frame)
        return [v.tolist() for v in self._origin_views()], data.J.tolist

    def _origin_views(self) -> list[Vec]:
        """This thread's views of the base (zeros), ``data.oMi[1..N]`` and the end-point's translations: they read
        the work data in place (eigenpy maps them), so no per-call copies of the SE3 objects (~2.5 us each)."""
        data = self.data
        try:
            return self._local.views
        except AttributeError:
            self._local.views = [np.zeros(3)] + [data.oMi[i].translation for i in range(1, self.n + 1)] + \
                [data.oMf[self.tip_frame].translation]
            return self._local.views

    @cached_property
    def _moves(self) -> Vec:
        """(N+2)x1xN mask: point ``j`` (0 the base, N+1 the end-point on body N) moves with joints ``1..min(j, N)``."""
        body = np.minimum(np.arange(self.n + 2), self.n)
        return (np.arange(self.n)[None, :] < body[:, None]).astype(float)[:, None, :]
