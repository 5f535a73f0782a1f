"""Exudyn model of a serial arm read from a robot description (URDF), stepped one control period at a time.

This is the only module in marble that imports exudyn. It builds the chain of a
:class:`~marble.robot.description.Description` (default: the R-R-P arm ``rrp``) as one ``ObjectKinematicTree``
and integrates it with Exudyn's explicit RK44, one step per period, driven from Python. Joints, axes, placements,
masses, centres of mass, inertias, limits and joint damping all come from the description, the same one the
rigid-body math (:mod:`marble.robot.rigid`, pinocchio) is built from.

The tree knows only ``RevoluteX/Y/Z`` and ``PrismaticX/Y/Z`` joints (the axis along a coordinate axis of the joint
frame). A joint whose axis is ``+x``, ``+y`` or ``+z`` of its URDF frame keeps that frame and type; any other axis
(unaligned, or a negative coordinate axis) gets its frame turned by a constant rotation ``R_a`` with
``R_a e_z = axis`` and becomes ``RevoluteZ``/``PrismaticZ``; its link's COM and inertia, the next joint's placement
and the tip are expressed in the turned frame. Joint coordinates and efforts are unchanged by this (the same
rotation or slide about the same axis), so ``q``, ``tau`` and the URDF's sign conventions are kept.

Inputs held constant over one period: the joint efforts ``tau`` (N m per revolute, N per prismatic joint, in the
description's order) and an external end-point force ``f_ext_world`` (N, world frame; a ``LoadForceVector`` on
the tip, so it stays fixed in the world while the arm moves inside the period).

Joint damping (URDF ``<dynamics damping>``) is viscous, ``-d qd`` on the joint, applied inside the tree (its
``jointDControlVector`` with a zero velocity offset), so the integrator sees it at every stage.

Contacts are evaluated by the integrator at every stage (never once per period, which is unstable for stiff
walls), with the same one-sided spring-damper law for the wall and for the joint limit stops::

    pen = depth of penetration (>= 0),  v_in = rate of penetration
    f   = k pen + d max(0, v_in)   while pen > 0, else 0

so the contact only pushes, and damps only while it is being compressed (no sticky pull on release). A continuous
joint has no stops. The law is written as Exudyn symbolic user functions, so no Python runs inside the integrator.
"""

from __future__ import annotations

import contextlib
import functools
import io
import logging
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from marble.core.arm import GRAVITY_MPS2, ArmParams
from marble.robot import describe
from marble.robot.description import Description

if TYPE_CHECKING:
    from marble.robot.rigid import Robot

if "exudyn" not in sys.modules:
    # The build without range checks is ~15 % faster; this model passes only sizes it has checked.
    setattr(sys, "exudynFast", True)  # noqa: B010 - exudyn reads this attribute at import
with contextlib.redirect_stdout(io.StringIO()) as _exudyn_banner:  # exudyn prints on import
    import exudyn as _exudyn
    import exudyn.itemInterface as eii
    from exudyn.advancedUtilities import CreateSymbolicUserFunction

_log = logging.getLogger(__name__)
for _line in _exudyn_banner.getvalue().splitlines():
    _log.debug("exudyn: %s", _line)

Vec = NDArray[np.float64]
VectorLike = Sequence[float] | NDArray[Any]  # numbers: a tuple, a list or a numpy array
Vector3Like = VectorLike  # three numbers
exu: Any = _exudyn  # exudyn's stubs misdeclare several classes used here (methods without self, list ctors)
_esym = exu.symbolic

# Joint limit stops by joint kind, (N m/rad, N m s/rad) or (N/m, N s/m): for the rrp arm these are the
# stops it always had, (2e4, 2e4, 1e5) and (200, 200, 1000). A light joint gets less (see stop_defaults).
LIMIT_STIFFNESS = {"revolute": 2e4, "continuous": 2e4, "prismatic": 1e5}
LIMIT_DAMPING = {"revolute": 200.0, "continuous": 200.0, "prismatic": 1000.0}
# The start pose of a named model when q0 is not given (others: the middle of each joint's range, 0 if unbounded).
# start poses: the paper's arm as it always started; the Panda in Franka's "ready" pose; the UR5 in its usual home
# (elbow up, tool down). The middle of each joint's range is a fine start for many arms but not these two: the
# UR5's all-zero pose lies stretched out flat, a singular pose, and the Panda's mid-range elbow is at its limit.
DEFAULT_Q0 = {
    "rrp": (0.0, 0.3, 0.6),
    "panda": (0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398),
    "ur5": (0.0, -1.570796, 1.570796, -1.570796, -1.570796, 0.0),
}
_ALIGNED = 1e-12  # an axis this close to +x, +y or +z of its joint frame is taken as that axis


@dataclass(frozen=True, slots=True)
class WallSpec:
    """A flat wall: the half-space ``normal . x < offset_m`` is solid.

    ``normal`` is the outward unit normal (pointing from the solid into free space), world frame.
    The wall pushes the end-point with ``F = (k pen + d max(0, -normal . v)) normal`` while
    ``pen = offset_m - normal . x_ee > 0``.
    """

    normal: tuple[float, float, float]
    offset_m: float
    stiffness_n_per_m: float = 2e4
    damping_ns_per_m: float = 50.0

    def __post_init__(self) -> None:
        norm = math.sqrt(sum(c * c for c in self.normal))
        if len(self.normal) != 3 or abs(norm - 1.0) > 1e-9:
            raise ValueError(f"WallSpec.normal must be a unit 3-vector, got {self.normal} (norm {norm})")
        if not (self.stiffness_n_per_m > 0.0 and self.damping_ns_per_m >= 0.0):
            raise ValueError("WallSpec needs stiffness > 0 and damping >= 0")


def _one_sided_limit(lower: float, upper: float, k: float, d: float) -> Callable[..., Any]:
    """Symbolic ``springForceUserFunction`` for a CoordinateSpringDamper: the two limit stops of one joint.

    Exudyn applies ``-f`` to the joint coordinate, so ``f > 0`` above ``upper`` pushes the joint back down.
    """

    def limit_force(mbs, t, itemNumber, displacement, velocity, stiffness, damping, offset):
        zero = _esym.Real(0.0)
        above = k * (displacement - upper) + d * _esym.max(velocity, zero)
        below = k * (displacement - lower) + d * _esym.min(velocity, zero)
        return _esym.IfThenElse(
            displacement > _esym.Real(upper),
            above,
            _esym.IfThenElse(displacement < _esym.Real(lower), below, zero),
        )

    return limit_force


def _wall_force(wall: WallSpec) -> Callable[..., Any]:
    """Symbolic ``springForceUserFunction`` for a CartesianSpringDamper from the world origin to the end-point.

    ``displacement`` is then ``x_ee`` and ``velocity`` is ``v_ee``; Exudyn applies ``-f`` to the end-point.
    """
    n = tuple(float(c) for c in wall.normal)
    offset, k, d = float(wall.offset_m), float(wall.stiffness_n_per_m), float(wall.damping_ns_per_m)

    def wall_force(mbs, t, itemNumber, displacement, velocity, stiffness, damping, offset_):
        zero = _esym.Real(0.0)
        pen = offset - (n[0] * displacement[0] + n[1] * displacement[1] + n[2] * displacement[2])
        v_n = n[0] * velocity[0] + n[1] * velocity[1] + n[2] * velocity[2]
        f_n = _esym.IfThenElse(pen > zero, k * pen - d * _esym.min(v_n, zero), zero)
        return [-f_n * n[0], -f_n * n[1], -f_n * n[2]]

    return wall_force


def _as_list(name: str, values: VectorLike, n: int) -> list[float]:
    """``n`` finite floats as a list (the form every Exudyn vector parameter accepts)."""
    # exudynFast has no range checks: a wrong size would corrupt memory instead of raising.
    if isinstance(values, np.ndarray):  # tolist is the fast way out of numpy
        if values.ndim != 1:
            raise ValueError(f"{name} must be a vector of {n} components, got shape {values.shape}")
        out = values.astype(float, copy=False).tolist()
    else:
        out = list(map(float, values))
    if len(out) != n:
        raise ValueError(f"{name} must have {n} components, got {len(out)}")
    if not all(map(math.isfinite, out)):
        raise ValueError(f"{name} must be finite, got {tuple(out)}")
    return out


def _as3(name: str, values: Vector3Like) -> list[float]:
    """Three finite floats as a list; the end-point force's path, kept short."""
    if len(values) != 3:
        raise ValueError(f"{name} must have 3 components, got {len(values)}")
    a, b, c = float(values[0]), float(values[1]), float(values[2])
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c)):
        raise ValueError(f"{name} must be finite, got {(a, b, c)}")
    return [a, b, c]


def _skew(v: Vec) -> Vec:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _axis_frame(axis: tuple[float, float, float]) -> tuple[int, Vec]:
    """The tree joint's coordinate axis (0 = x, 1 = y, 2 = z) for a joint ``axis``, and the constant rotation
    ``R_a`` from the tree joint's frame to the URDF joint frame (``R_a e_k = axis``; the identity when the axis
    already is ``+x``, ``+y`` or ``+z``)."""
    a = np.asarray(axis, dtype=float)
    for k in range(3):
        if np.abs(a - np.eye(3)[k]).max() <= _ALIGNED:
            return k, np.eye(3)
    c = float(a[2])  # cos of the angle between e_z and the axis
    if c < 0.0:  # pointing down: half a turn about x first, so the rest is a turn of less than 90 degrees
        base = np.diag([1.0, -1.0, -1.0])
        b = base.T @ a  # now in the upper half
        _, rest = _axis_frame((float(b[0]), float(b[1]), float(b[2])))
        return 2, base @ rest
    w = np.cross(np.array([0.0, 0.0, 1.0]), a)  # Rodrigues: the shortest turn taking e_z onto the axis
    wx = _skew(w)
    r = np.eye(3) + wx + wx @ wx / (1.0 + c)
    u, _, vt = np.linalg.svd(r)  # re-orthonormalise against rounding
    return 2, u @ vt


@dataclass(frozen=True, slots=True, eq=False)
class TreeLayout:
    """A description put in the form ``ObjectKinematicTree`` takes: tree joint types (``(kind, axis k)``),
    placements in the (turned) parent frame, link inertial data and the tip in the (turned) last joint frame."""

    types: tuple[tuple[str, int], ...]
    base_offset: Vec
    transformations: tuple[Vec, ...]
    offsets: tuple[Vec, ...]
    masses: tuple[float, ...]
    coms: tuple[Vec, ...]
    inertias: tuple[Vec, ...]
    tip: Vec
    turns: tuple[Vec, ...]  # R_a of each joint: URDF joint frame from tree joint frame


def tree_layout(description: Description) -> TreeLayout:
    """Turn each joint frame so its axis is a coordinate axis, and express everything in the turned frames."""
    types, transformations, offsets, coms, inertias, turns = [], [], [], [], [], []
    parent_turn = np.eye(3)
    base_offset = np.zeros(3)
    for i, j in enumerate(description.joints):
        k, turn = _axis_frame(j.axis)
        types.append(("prismatic" if j.prismatic else "revolute", k))
        transformations.append(parent_turn.T @ np.array(j.rotation) @ turn)
        offset = parent_turn.T @ np.array(j.translation)
        if i == 0:  # the first joint's origin is the tree's base offset (the base frame is the world's)
            base_offset, offset = offset, np.zeros(3)
        offsets.append(offset)
        coms.append(turn.T @ np.array(j.com))
        inertia = turn.T @ np.array(j.inertia) @ turn
        inertias.append(0.5 * (inertia + inertia.T))
        turns.append(turn)
        parent_turn = turn
    return TreeLayout(types=tuple(types), base_offset=base_offset, transformations=tuple(transformations),
                      offsets=tuple(offsets), masses=tuple(j.mass for j in description.joints), coms=tuple(coms),
                      inertias=tuple(inertias), tip=parent_turn.T @ np.array(description.tip_translation),
                      turns=tuple(turns))


def rrp_description(arm: ArmParams, base: Description | None = None) -> Description:
    """The shipped ``rrp`` description with the numbers of ``arm`` (geometry, masses, inertias, limits, efforts).

    The bridge for callers that still describe the R-R-P arm by :class:`~marble.core.arm.ArmParams`; for the
    default parameters it equals ``describe("rrp")``. The turret keeps the URDF's mass and ixx/iyy: they sit on
    the azimuth axis and change neither ``M(q)`` nor ``g(q)`` (ArmParams has only the turret's izz).
    """
    d = describe("rrp") if base is None else base
    if d.n != 3 or [j.kind for j in d.joints] != ["revolute", "revolute", "prismatic"]:
        raise ValueError(f"ArmParams describe the R-R-P arm; '{d.name}' has joints "
                         f"{', '.join(j.kind for j in d.joints)}: give a description instead")

    def diag(v: tuple[float, float, float]) -> tuple[tuple[float, float, float], ...]:
        return ((v[0], 0.0, 0.0), (0.0, v[1], 0.0), (0.0, 0.0, v[2]))

    j0, j1, j2 = (replace(j, lower=arm.q_min[i], upper=arm.q_max[i], effort=arm.effort_limit[i])
                  for i, j in enumerate(d.joints))
    (a, b, c), (e, f, g), (h, i_, _) = j0.inertia
    j0 = replace(j0, translation=(j0.translation[0], j0.translation[1], arm.shoulder_height_m),
                 inertia=((a, b, c), (e, f, g), (h, i_, arm.turret_izz_kgm2)))
    j1 = replace(j1, mass=arm.boom_mass_kg, com=(arm.boom_com_m, 0.0, 0.0), inertia=diag(arm.boom_inertia_com_kgm2))
    j2 = replace(j2, mass=arm.slide_mass_kg, inertia=diag(arm.slide_inertia_com_kgm2))
    return replace(d, joints=(j0, j1, j2))


def default_q0(description: Description) -> tuple[float, ...]:
    """A named model's start pose, else the middle of each joint's range (0 for an unbounded joint)."""
    if description.name in DEFAULT_Q0 and len(DEFAULT_Q0[description.name]) == description.n:
        return DEFAULT_Q0[description.name]
    return tuple(0.5 * (j.lower + j.upper) if math.isfinite(j.lower) and math.isfinite(j.upper) else 0.0
                 for j in description.joints)


def lightest_inertias(robot: Robot, samples: int = 256, seed: int = 0) -> Vec:
    """Each joint's smallest effective inertia ``1 / (M^-1)_ii`` (kg m^2 or kg) over ``samples`` configurations
    drawn in the joint ranges (a fixed seed: the same numbers every time): what a stop on that joint pushes
    against when every other joint is free."""
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(robot.q_min), robot.q_min, -math.pi)
    hi = np.where(np.isfinite(robot.q_max), robot.q_max, math.pi)
    lightest = np.full(robot.n, np.inf)
    for q in rng.uniform(lo, hi, size=(samples, robot.n)):
        lightest = np.minimum(lightest, 1.0 / np.diag(np.linalg.inv(robot.mass_matrix(q))))
    return lightest


@functools.lru_cache(maxsize=32)
def stop_defaults(description: Description, period_s: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Limit-stop stiffness and damping per joint: :data:`LIMIT_STIFFNESS` / :data:`LIMIT_DAMPING` by joint kind,
    capped so that explicit RK44 at ``period_s`` holds the stop: ``k <= m / h^2`` and ``d <= m / h`` (``omega h
    <= 1`` and ``d h / m <= 1``; RK44 is stable to ``omega h = 2.8``) with ``m`` the joint's
    :func:`lightest_inertias`. A heavy joint (every rrp joint) keeps the kind's default; a light wrist gets a
    softer stop (a UR5's last joint, 1e-4 kg m^2: 100 N m/rad at 1 kHz) instead of one that explodes."""
    from marble.robot.rigid import Robot  # pinocchio

    h = float(period_s)
    m = lightest_inertias(Robot(description))
    k = tuple(min(LIMIT_STIFFNESS[j.kind], float(m[i]) / h**2) for i, j in enumerate(description.joints))
    d = tuple(min(LIMIT_DAMPING[j.kind], float(m[i]) / h) for i, j in enumerate(description.joints))
    return k, d


_TREE_JOINTS = {
    ("revolute", 0): "RevoluteX", ("revolute", 1): "RevoluteY", ("revolute", 2): "RevoluteZ",
    ("prismatic", 0): "PrismaticX", ("prismatic", 1): "PrismaticY", ("prismatic", 2): "PrismaticZ",
}


class ArmPlant:
    """The simulated arm: ``step`` advances exactly one period with efforts and an end-point force held.

    The arm is ``description`` (default: the shipped ``rrp``); ``arm`` is the older way to give the R-R-P arm's
    numbers (:func:`rrp_description`) and cannot be combined with a description. Gravity is ``(0, 0, -g)``
    with ``g = gravity_mps2`` (default: ``arm.gravity_mps2``, else 9.81 m/s^2).

    Joint limit stops sit at each joint's ``lower`` / ``upper`` (none for a continuous joint) with stiffness
    ``limit_stiffness`` and damping ``limit_damping`` per joint (default: :data:`LIMIT_STIFFNESS` and
    :data:`LIMIT_DAMPING` by joint kind, softened where a light joint could not hold them at this period, see
    :func:`stop_defaults`; the values used are :attr:`limit_stiffness` and :attr:`limit_damping`). Joint damping
    is the description's. Efforts are applied as given (no saturation at the effort limits: that is the caller's
    actuator model).
    """

    def __init__(
        self,
        arm: ArmParams | None = None,
        period_s: float = 1e-3,
        q0: VectorLike | None = None,
        qd0: VectorLike | None = None,
        wall: WallSpec | None = None,
        limit_stiffness: VectorLike | None = None,
        limit_damping: VectorLike | None = None,
        *,
        description: Description | None = None,
        gravity_mps2: float | None = None,
    ) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        if description is not None and arm is not None:
            raise ValueError("give the arm either as a description or (the R-R-P arm only) as ArmParams, not both")
        if description is None:
            description = rrp_description(arm) if arm is not None else describe("rrp")
        if gravity_mps2 is None:
            gravity_mps2 = arm.gravity_mps2 if arm is not None else GRAVITY_MPS2
        if not math.isfinite(gravity_mps2):
            raise ValueError(f"gravity_mps2 must be finite, got {gravity_mps2}")
        n = self.n = description.n
        joints = description.joints
        q0_list = _as_list("q0", default_q0(description) if q0 is None else q0, n)
        qd0_list = _as_list("qd0", [0.0] * n if qd0 is None else qd0, n)
        self.arm = arm
        self.description = description
        self.gravity_mps2 = float(gravity_mps2)
        self.period_s = float(period_s)
        self.wall = wall
        self.q_min = np.array([j.lower for j in joints])
        self.q_max = np.array([j.upper for j in joints])
        self._rigid: Robot | None = None  # pinocchio, for energy(): made on first use
        k_default: tuple[float, ...] = ()
        d_default: tuple[float, ...] = ()
        if limit_stiffness is None or limit_damping is None:
            k_default, d_default = stop_defaults(description, self.period_s)
        k_limit = _as_list("limit_stiffness", k_default if limit_stiffness is None else limit_stiffness, n)
        d_limit = _as_list("limit_damping", d_default if limit_damping is None else limit_damping, n)
        if not all(k >= 0.0 for k in k_limit) or not all(d >= 0.0 for d in d_limit):
            raise ValueError("limit stiffness and damping must be >= 0")
        self.limit_stiffness, self.limit_damping = tuple(k_limit), tuple(d_limit)
        self._k_limit = k_limit
        self._steps = 0
        self._zero_n = [0.0] * n
        self._keep_alive: list[Any] = []  # symbolic functions must outlive the items that use them
        layout = self.layout = tree_layout(description)
        last = n - 1

        self._sc = exu.SystemContainer()
        mbs = self._mbs = self._sc.AddSystem()
        node = mbs.AddNode(
            eii.NodeGenericODE2(
                referenceCoordinates=[0.0] * n,  # so the node coordinates are q itself
                initialCoordinates=q0_list,
                initialCoordinates_t=qd0_list,
                numberOfODE2Coordinates=n,
            )
        )
        damping = [j.damping for j in joints]
        viscous: dict[str, Any] = {}
        if any(d > 0.0 for d in damping):  # -d qd on each joint, inside the tree (a D control to zero velocity)
            viscous = {"jointDControlVector": damping, "jointVelocityOffsetVector": [0.0] * n}
        self._tree = mbs.AddObject(
            eii.ObjectKinematicTree(
                nodeNumber=node,
                jointTypes=[getattr(exu.JointType, _TREE_JOINTS[t]) for t in layout.types],
                linkParents=list(range(-1, n - 1)),
                jointTransformations=exu.Matrix3DList(list(layout.transformations)),
                jointOffsets=exu.Vector3DList([o.tolist() for o in layout.offsets]),
                linkInertiasCOM=exu.Matrix3DList(list(layout.inertias)),
                linkCOMs=exu.Vector3DList([c.tolist() for c in layout.coms]),
                linkMasses=list(layout.masses),
                baseOffset=layout.base_offset.tolist(),
                gravity=[0.0, 0.0, -self.gravity_mps2],
                jointForceVector=[0.0] * n,
                **viscous,
            )
        )
        tip_local = layout.tip.tolist()
        tip = mbs.AddMarker(
            eii.MarkerKinematicTreeRigid(objectNumber=self._tree, linkNumber=last, localPosition=tip_local)
        )
        self._load = mbs.AddLoad(eii.LoadForceVector(markerNumber=tip, loadVector=[0.0, 0.0, 0.0]))
        self._sensor_x = mbs.AddSensor(
            eii.SensorKinematicTree(
                objectNumber=self._tree,
                linkNumber=last,
                localPosition=tip_local,
                writeToFile=False,
                outputVariableType=exu.OutputVariableType.Position,
            )
        )
        self._sensor_v = mbs.AddSensor(
            eii.SensorKinematicTree(
                objectNumber=self._tree,
                linkNumber=last,
                localPosition=tip_local,
                writeToFile=False,
                outputVariableType=exu.OutputVariableType.Velocity,
            )
        )

        ground_node = mbs.AddNode(eii.NodePointGround())
        ground_coordinate = mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=ground_node, coordinate=0))
        for i, j in enumerate(joints):
            if not (math.isfinite(j.lower) and math.isfinite(j.upper)):
                continue  # a continuous joint turns freely
            joint = mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=node, coordinate=i))
            stop = mbs.AddObject(eii.ObjectConnectorCoordinateSpringDamper(markerNumbers=[ground_coordinate, joint]))
            self._attach(stop, _one_sided_limit(j.lower, j.upper, k_limit[i], d_limit[i]))

        self._wall_connector = None
        if wall is not None:
            origin = mbs.AddMarker(eii.MarkerBodyPosition(bodyNumber=mbs.AddObject(eii.ObjectGround())))
            self._wall_connector = mbs.AddObject(eii.ObjectConnectorCartesianSpringDamper(markerNumbers=[origin, tip]))
            self._attach(self._wall_connector, _wall_force(wall))

        mbs.Assemble()
        self._sd = mbs.systemData

        ss = self._settings = exu.SimulationSettings()
        ti = ss.timeIntegration
        ti.solverType = exu.DynamicSolverType.RK44
        ti.numberOfSteps = 1
        ti.startTime = 0.0
        ti.endTime = self.period_s
        ti.verboseMode = 0
        ti.explicit.computeEndOfStepAccelerations = False  # nobody reads qdd; saves an RHS evaluation
        ss.solution.file.write = False
        ss.solution.sensors.active = False
        self._solver = exu.MainSolverExplicit()
        if not self._solver.InitializeSolver(mbs, ss):
            raise RuntimeError(f"Exudyn solver did not initialize: {self._solver.GetErrorString()}")
        # the solver's own time-integration record: a reference, set in place each period (reading and writing it
        # back whole, as a copy, cost 4.7 us of the step's 23.5)
        self._it = self._solver.it
        self._f_ext = [0.0, 0.0, 0.0]  # the end-point load set in Exudyn (set again only when it changes)

    def _attach(self, connector: Any, law: Callable[..., Any]) -> None:
        symbolic = CreateSymbolicUserFunction(self._mbs, law, "springForceUserFunction", connector)
        self._keep_alive.append(symbolic)
        self._mbs.SetObjectParameter(connector, "springForceUserFunction", symbolic)

    # -- the hot path ---------------------------------------------------------------------------------

    def step(self, tau: VectorLike, f_ext_world: Vector3Like = (0.0, 0.0, 0.0)) -> None:
        """Hold ``tau`` (N efforts: N m or N per joint) and ``f_ext_world`` (N, on the end-point) for one period.

        After ``n`` calls ``t_s == n * period_s`` exactly.
        """
        mbs = self._mbs
        mbs.SetObjectParameter(self._tree, "jointForceVector", _as_list("tau", tau, self.n))
        f = _as3("f_ext_world", f_ext_world)
        if f != self._f_ext:  # (it changes only with noise or a push)
            mbs.SetLoadParameter(self._load, "loadVector", f)
            self._f_ext = f
        # The solver is driven from outside: set its clock to this period, or it re-solves the first one (its
        # step size comes from the settings; the start time is not read again).
        h = self.period_s
        it = self._it
        it.currentTime = self._steps * h
        it.endTime = (self._steps + 1) * h
        if not self._solver.SolveSteps(mbs, self._settings):
            raise RuntimeError(f"Exudyn step failed at t={self.t_s}: {self._solver.GetErrorString()}")
        self._steps += 1

    @property
    def t_s(self) -> float:
        """Simulated time (s): Exudyn's clock, equal to ``steps * period_s``."""
        return float(self._sd.GetTime())

    @property
    def steps(self) -> int:
        """Number of periods stepped since construction."""
        return self._steps

    @property
    def q(self) -> Vec:
        """Joint coordinates (rad or m, the description's order; rrp: azimuth, elevation, radius), a fresh array."""
        return np.asarray(self._sd.GetODE2Coordinates())

    @property
    def qd(self) -> Vec:
        """Joint velocities (rad/s or m/s), a fresh numpy array."""
        return np.asarray(self._sd.GetODE2Coordinates_t())

    @property
    def x_ee(self) -> Vec:
        """End-point position ``x_ee_world`` (m), from an Exudyn sensor at the description's tip."""
        return np.asarray(self._mbs.GetSensorValues(self._sensor_x))

    @property
    def v_ee(self) -> Vec:
        """End-point velocity ``v_ee_world`` (m/s), from an Exudyn sensor at the description's tip."""
        return np.asarray(self._mbs.GetSensorValues(self._sensor_v))

    @property
    def f_contact_world(self) -> Vec:
        """The wall's force on the end-point now (N, world frame); zeros without a wall or out of contact."""
        if self._wall_connector is None:
            return np.zeros(3)
        # The connector reports f; the force it applies to the end-point (its second marker) is -f.
        f = self._mbs.GetObjectOutput(self._wall_connector, exu.OutputVariableType.Force)
        return -np.asarray(f, dtype=float)

    # -- diagnostics and tests ------------------------------------------------------------------------

    def reset(self, q: VectorLike, qd: VectorLike | None = None) -> None:
        """Put the arm at ``q`` with velocity ``qd`` (default: at rest); the clock keeps running."""
        self._sd.SetODE2Coordinates(_as_list("q", q, self.n))
        self._sd.SetODE2Coordinates_t(self._zero_n if qd is None else _as_list("qd", qd, self.n))

    def mass_matrix(self) -> Vec:
        """Exudyn's joint-space inertia ``M(q)`` (NxN) at the current state, from the solver's mass matrix."""
        self._solver.ComputeMassMatrix(self._mbs)
        return np.array(self._solver.GetSystemMassMatrix(), dtype=float)

    @property
    def rigid(self) -> Robot:
        """The rigid-body model (pinocchio) of the same description and gravity; made on first use."""
        if self._rigid is None:
            from marble.robot.rigid import Robot  # pinocchio: only the diagnostics need it

            self._rigid = Robot(self.description, gravity_mps2=self.gravity_mps2)
        return self._rigid

    def limit_energy(self) -> float:
        """Energy stored in the joint limit springs (J)."""
        q = self.q
        e = 0.0
        for i in range(self.n):
            pen = max(0.0, q[i] - self.q_max[i], self.q_min[i] - q[i])
            e += 0.5 * self._k_limit[i] * pen * pen
        return e

    def wall_energy(self) -> float:
        """Energy stored in the wall spring (J)."""
        if self.wall is None:
            return 0.0
        pen = max(0.0, self.wall.offset_m - float(np.dot(self.wall.normal, self.x_ee)))
        return 0.5 * self.wall.stiffness_n_per_m * pen * pen

    def kinetic_energy(self) -> float:
        """``qd^T M(q) qd / 2`` (J), by the rigid-body model."""
        return self.rigid.kinetic_energy(self.q, self.qd)

    def gravity_potential(self) -> float:
        """Potential energy of the links in gravity (J), zero with every COM at the height of the first joint's
        origin (for rrp: the boom horizontal at the shoulder, as :func:`marble.core.arm.gravity_potential`)."""
        total_mass = sum(j.mass for j in self.description.joints)
        zero = total_mass * self.gravity_mps2 * self.layout.base_offset[2]
        return self.rigid.gravity_potential(self.q) - zero

    def energy(self) -> float:
        """Kinetic + link gravity potential + limit-stop and wall spring energy (J)."""
        return self.kinetic_energy() + self.gravity_potential() + self.limit_energy() + self.wall_energy()
