"""Exudyn model of the R-R-P arm, stepped one control period at a time.

This is the only module in marble that imports exudyn. It builds the arm of :mod:`marble.core.arm` as an
``ObjectKinematicTree`` with joints ``[RevoluteZ, RevoluteZ, PrismaticX]`` (joint 1's frame is turned by
``Rx(pi/2)``, so the link frames are ``R0 = Rz(theta)``, ``R1 = R2 = Rz(theta) Rx(pi/2) Rz(phi)``) and integrates
it with Exudyn's explicit RK44, one step per period, driven from Python.

Inputs held constant over one period: the joint efforts ``tau`` (N m, N m, N) and an external end-point force
``f_ext_world`` (N, world frame; a ``LoadForceVector`` on the end-point, so it stays fixed in the world while the
arm moves inside the period).

Contacts are evaluated by the integrator at every stage (never once per period, which is unstable for stiff
walls), with the same one-sided spring-damper law for the wall and for the joint limit stops::

    pen = depth of penetration (>= 0),  v_in = rate of penetration
    f   = k pen + d max(0, v_in)   while pen > 0, else 0

so the contact only pushes, and damps only while it is being compressed (no sticky pull on release).
The law is written as Exudyn symbolic user functions, so no Python runs inside the integrator.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from marble.core.arm import ArmParams, gravity_potential, kinetic_energy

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
Vector3Like = Sequence[float] | NDArray[Any]  # three numbers: a tuple, a list or a numpy array
exu: Any = _exudyn  # exudyn's stubs misdeclare several classes used here (methods without self, list ctors)
_esym = exu.symbolic
_RX_90 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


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


def _as3(name: str, values: Vector3Like) -> list[float]:
    """Three finite floats as a list (the form every Exudyn vector parameter accepts)."""
    # exudynFast has no range checks: a wrong size would corrupt memory instead of raising.
    if len(values) != 3:
        raise ValueError(f"{name} must have 3 components, got {len(values)}")
    a, b, c = float(values[0]), float(values[1]), float(values[2])
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c)):
        raise ValueError(f"{name} must be finite, got {(a, b, c)}")
    return [a, b, c]


class ArmPlant:
    """The simulated arm: ``step`` advances exactly one period with efforts and an end-point force held.

    Joint limit stops sit at ``arm.q_min`` / ``arm.q_max`` with stiffness ``limit_stiffness``
    (N m/rad, N m/rad, N/m) and damping ``limit_damping`` (N m s/rad, N m s/rad, N s/m).
    Efforts are applied as given (no saturation at ``arm.effort_limit``: that is the caller's actuator model).
    """

    def __init__(
        self,
        arm: ArmParams = ArmParams(),
        period_s: float = 1e-3,
        q0: Vector3Like = (0.0, 0.3, 0.6),
        qd0: Vector3Like = (0.0, 0.0, 0.0),
        wall: WallSpec | None = None,
        limit_stiffness: Vector3Like = (2e4, 2e4, 1e5),
        limit_damping: Vector3Like = (200.0, 200.0, 1000.0),
    ) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        q0_list, qd0_list = _as3("q0", q0), _as3("qd0", qd0)
        k_limit, d_limit = _as3("limit_stiffness", limit_stiffness), _as3("limit_damping", limit_damping)
        self.arm = arm
        self.period_s = float(period_s)
        self.wall = wall
        self._k_limit = k_limit
        self._steps = 0
        self._keep_alive: list[Any] = []  # symbolic functions must outlive the items that use them

        self._sc = exu.SystemContainer()
        mbs = self._mbs = self._sc.AddSystem()
        node = mbs.AddNode(
            eii.NodeGenericODE2(
                referenceCoordinates=[0.0, 0.0, 0.0],  # so the node coordinates are q itself
                initialCoordinates=q0_list,
                initialCoordinates_t=qd0_list,
                numberOfODE2Coordinates=3,
            )
        )
        self._tree = mbs.AddObject(
            eii.ObjectKinematicTree(
                nodeNumber=node,
                jointTypes=[exu.JointType.RevoluteZ, exu.JointType.RevoluteZ, exu.JointType.PrismaticX],
                linkParents=[-1, 0, 1],
                jointTransformations=exu.Matrix3DList([np.eye(3), _RX_90, np.eye(3)]),
                jointOffsets=exu.Vector3DList([[0.0, 0.0, 0.0]] * 3),
                linkInertiasCOM=exu.Matrix3DList(
                    [
                        np.diag([0.0, 0.0, arm.turret_izz_kgm2]),  # the turret only ever turns about z
                        np.diag(arm.boom_inertia_com_kgm2),
                        np.diag(arm.slide_inertia_com_kgm2),
                    ]
                ),
                linkCOMs=exu.Vector3DList([[0.0, 0.0, 0.0], [arm.boom_com_m, 0.0, 0.0], [0.0, 0.0, 0.0]]),
                linkMasses=[0.0, arm.boom_mass_kg, arm.slide_mass_kg],
                baseOffset=[0.0, 0.0, arm.shoulder_height_m],
                gravity=[0.0, 0.0, -arm.gravity_mps2],
                jointForceVector=[0.0, 0.0, 0.0],
            )
        )
        tip = mbs.AddMarker(
            eii.MarkerKinematicTreeRigid(objectNumber=self._tree, linkNumber=2, localPosition=[0.0] * 3)
        )
        self._load = mbs.AddLoad(eii.LoadForceVector(markerNumber=tip, loadVector=[0.0, 0.0, 0.0]))
        self._sensor_x = mbs.AddSensor(
            eii.SensorKinematicTree(
                objectNumber=self._tree,
                linkNumber=2,
                localPosition=[0.0] * 3,
                writeToFile=False,
                outputVariableType=exu.OutputVariableType.Position,
            )
        )
        self._sensor_v = mbs.AddSensor(
            eii.SensorKinematicTree(
                objectNumber=self._tree,
                linkNumber=2,
                localPosition=[0.0] * 3,
                writeToFile=False,
                outputVariableType=exu.OutputVariableType.Velocity,
            )
        )

        ground_node = mbs.AddNode(eii.NodePointGround())
        ground_coordinate = mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=ground_node, coordinate=0))
        for i in range(3):
            joint = mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=node, coordinate=i))
            stop = mbs.AddObject(eii.ObjectConnectorCoordinateSpringDamper(markerNumbers=[ground_coordinate, joint]))
            law = _one_sided_limit(arm.q_min[i], arm.q_max[i], k_limit[i], d_limit[i])
            self._attach(stop, law)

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

    def _attach(self, connector: Any, law: Callable[..., Any]) -> None:
        symbolic = CreateSymbolicUserFunction(self._mbs, law, "springForceUserFunction", connector)
        self._keep_alive.append(symbolic)
        self._mbs.SetObjectParameter(connector, "springForceUserFunction", symbolic)

    # -- the hot path ---------------------------------------------------------------------------------

    def step(self, tau: Vector3Like, f_ext_world: Vector3Like = (0.0, 0.0, 0.0)) -> None:
        """Hold ``tau`` (N m, N m, N) and ``f_ext_world`` (N, on the end-point) for one period; advance time.

        After ``n`` calls ``t_s == n * period_s`` exactly.
        """
        mbs = self._mbs
        mbs.SetObjectParameter(self._tree, "jointForceVector", _as3("tau", tau))
        mbs.SetLoadParameter(self._load, "loadVector", _as3("f_ext_world", f_ext_world))
        # The solver is driven from outside: set its clock to this period, or it re-solves the first one.
        h = self.period_s
        it = self._solver.it
        it.startTime = it.currentTime = self._steps * h
        it.endTime = (self._steps + 1) * h
        self._solver.it = it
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
        """Joint coordinates ``(azimuth_rad, elevation_rad, radius_m)``, a fresh numpy array."""
        return np.asarray(self._sd.GetODE2Coordinates())

    @property
    def qd(self) -> Vec:
        """Joint velocities (rad/s, rad/s, m/s), a fresh numpy array."""
        return np.asarray(self._sd.GetODE2Coordinates_t())

    @property
    def x_ee(self) -> Vec:
        """End-point position ``x_ee_world`` (m), from an Exudyn sensor on link 2's origin."""
        return np.asarray(self._mbs.GetSensorValues(self._sensor_x))

    @property
    def v_ee(self) -> Vec:
        """End-point velocity ``v_ee_world`` (m/s), from an Exudyn sensor on link 2's origin."""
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

    def reset(self, q: Vector3Like, qd: Vector3Like = (0.0, 0.0, 0.0)) -> None:
        """Put the arm at ``q`` with velocity ``qd``; the clock keeps running."""
        self._sd.SetODE2Coordinates(_as3("q", q))
        self._sd.SetODE2Coordinates_t(_as3("qd", qd))

    def mass_matrix(self) -> Vec:
        """Exudyn's joint-space inertia ``M(q)`` (3x3) at the current state, from the solver's mass matrix."""
        self._solver.ComputeMassMatrix(self._mbs)
        return np.array(self._solver.GetSystemMassMatrix(), dtype=float)

    def limit_energy(self) -> float:
        """Energy stored in the joint limit springs (J)."""
        q = self.q
        e = 0.0
        for i in range(3):
            pen = max(0.0, q[i] - self.arm.q_max[i], self.arm.q_min[i] - q[i])
            e += 0.5 * self._k_limit[i] * pen * pen
        return e

    def wall_energy(self) -> float:
        """Energy stored in the wall spring (J)."""
        if self.wall is None:
            return 0.0
        pen = max(0.0, self.wall.offset_m - float(np.dot(self.wall.normal, self.x_ee)))
        return 0.5 * self.wall.stiffness_n_per_m * pen * pen

    def energy(self) -> float:
        """Kinetic + link gravity potential + limit-stop and wall spring energy (J)."""
        q = self.q
        return (
            kinetic_energy(q, self.qd, self.arm)
            + gravity_potential(q, self.arm)
            + self.limit_energy()
            + self.wall_energy()
        )
