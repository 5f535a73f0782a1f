"""The dashboard's decisions, without Rerun: decode what the bus delivered, decimate, and build frames.

``DashboardLogic.ingest`` takes every sample received since the last call (per key, oldest first) and returns
the 3D/2D frames due now (a ``Scene``) and the scalar columns to append (a ``Batch``). ``recorder.py`` logs
them. Decimation runs on simulated time, so a lockstep run records what a real-time run would.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from marble.core import arm as arm_model
from marble.core import clearance
from marble.messages import keys
from marble.messages import types as T
from marble.messages.boundary import Boundary
from marble.messages.codec import Decoder
from marble.messages.convert import to_field, to_point_field
from marble.robot.arm import arm_model as model_of
from marble.robot.arm import speed_bound
from marble.runtime.bus import Sample
from marble.services.dashboard import frames

Arr = NDArray[np.float64]

ARM_PERIOD_S = 0.02  # 3D scene at 50 Hz of simulated time
FIELD_PERIOD_S = 0.1  # potential slice at 10 Hz
SCALAR_EVERY = 4  # efforts: every 4th axis period (250 Hz at 1 kHz)
TRAIL_POINTS = 150  # 3 s of end-point trail at 50 Hz
TRAIL_EVERY = 5  # the trail is re-logged at 10 Hz (it is the costliest 3D entity)


def subscriptions(robot: str, efforts: bool = True) -> list[tuple[str, str]]:
    """(name, key expression) of everything the dashboard reads. States come from the observers' copy
    (``observe``, every 10th state, ~100 Hz), not the 1 kHz ``state`` key that only the axes need. The efforts
    (three per period, 3 kHz) are about a third of the dashboard's cost: ``efforts=False`` leaves them out."""
    subs = [("state", keys.observe(robot)), ("command", keys.impedance(robot)), ("invaders", keys.invaders(robot)),
            ("deadline", keys.deadline(robot)), ("health", keys.health(robot, "*")), ("error", keys.error(robot))]
    return subs + ([("effort", keys.effort(robot, "*"))] if efforts else [])


@dataclass
class ArmFrame:
    t_s: float
    q: list[float]
    joints: Arr  # (k, 3) the base, the joints along the chain, the end-point last (ArmModel.points)
    trail: Arr | None  # (N, 3), in every TRAIL_EVERY-th frame
    links: frames.Capsules  # one per link, as the whole-arm avoidance sees them (radii: DashboardLogic.link_radii_m)


@dataclass
class InvaderFrame:
    t_s: float
    centres: Arr  # (N, 3)
    radii: Arr
    ids: list[int]
    labels: list[str]


@dataclass
class CommandFrame:
    t_s: float
    x0: Arr
    targets: Arr  # valley centres (N, 3)
    hill_centres: Arr
    hill_ranges: Arr
    wall_vertices: Arr  # (4 W, 3)
    wall_triangles: NDArray[np.uint32]  # (2 W, 3)


@dataclass
class FieldFrame:
    t_s: float
    phi: Arr  # (n, n) J
    phi_range: tuple[float, float]
    end_point_px: Arr
    targets_px: Arr
    hill_sections: list[Arr]
    invader_sections: list[Arr]


@dataclass
class Scene:
    arm_frames: list[ArmFrame] = field(default_factory=list)
    invader_frames: list[InvaderFrame] = field(default_factory=list)
    command_frames: list[CommandFrame] = field(default_factory=list)
    field_frames: list[FieldFrame] = field(default_factory=list)
    texts: list[tuple[float, str, str, str]] = field(default_factory=list)  # (t_s, text, level, "mode"/"errors")


@dataclass
class Batch:
    series: dict[str, tuple[list[float], list[float | tuple[float, ...]]]] = field(default_factory=dict)

    def add(self, path: str, t_s: float, value: float | tuple[float, ...]) -> None:
        t, v = self.series.setdefault(path, ([], []))
        t.append(t_s)
        v.append(value)

    def extend(self, other: Batch) -> None:
        for path, (t, v) in other.series.items():
            mine = self.series.setdefault(path, ([], []))
            mine[0].extend(t)
            mine[1].extend(v)


LEVELS = {"safe_stop": "ERROR", "degraded": "WARN", "holding": "WARN"}


class DashboardLogic:
    def __init__(self, boundary: Boundary, arm: arm_model.ArmParams = arm_model.ArmParams(),
                 plant_wall: tuple[tuple[float, float, float], float] | None = None, model: str = "rrp") -> None:
        self.boundary = boundary
        self.arm = arm
        self.kin = model_of(model, arm)
        self.plant_wall = plant_wall
        self._effort_seen = False  # efforts subscribed at the full rate (--efforts) replace those from states
        self.m_min = self.kin.min_end_point_mass()
        self.link_radii_m = np.asarray(self.kin.link_radii(), dtype=float)  # the capsules' radii, as the axes use
        self._link_radii = self.link_radii_m.tolist()  # ... as plain floats (core.clearance.links_clearance)
        self._dec = {n: Decoder(t) for n, t in (("state", T.PlantState), ("effort", T.AxisEffort),
                                                 ("command", T.ImpedanceCommand), ("invaders", T.Invaders),
                                                 ("deadline", T.DeadlineReport), ("health", T.Health),
                                                 ("error", T.ErrorReport))}
        self.arm_due = frames.SimDecimator(ARM_PERIOD_S)
        self.field_due = frames.SimDecimator(FIELD_PERIOD_S)
        self.trail: deque[Arr] = deque(maxlen=TRAIL_POINTS)
        self.grid = frames.Grid()
        self.state: T.PlantState | None = None
        self.command: T.ImpedanceCommand | None = None
        self.invaders: T.Invaders | None = None
        self._seq_ref, self._t_ref, self._dt = 0, 0.0, 1e-3
        self._modes: dict[str, tuple[str, str]] = {}
        self.counts = dict.fromkeys(self._dec, 0)
        self._frames = 0
        self.states_missed = 0  # observer states that never arrived (gaps in the seq beyond the stride)
        self._stride: int | None = None  # periods between two observer states, learnt
        self._deferred: dict[str, list[Any]] = {}  # decoded, newer than the newest state seen (see ingest)

    @property
    def t_now(self) -> float:
        return self.state.t_s if self.state is not None else 0.0

    def _decode(self, name: str, samples: list[Sample]) -> list[Any]:
        out = []
        for s in samples:
            msg = self.boundary.decode(self._dec[name], s.key, s.payload, s.encoding)
            if msg is not None:
                out.append(msg)
        self.counts[name] += len(out)
        return out

    def ingest(self, drained: dict[str, list[Sample]], final: bool = False) -> tuple[Scene, Batch]:
        """Everything received since the last call, replayed in simulated-time order: commands and invaders
        take effect before the first state at or after their time, so each frame shows the command in force.

        Commands, health and errors carry only a wall-clock stamp; their simulated time is that of the state
        in force when they were stamped (``PlantState.stamp_s``, the same machine's clock). Messages newer than
        the newest state drained so far wait for the next call (the states may be behind, e.g. while a backlog
        is worked off in steps), unless ``final`` or no state came at all (nothing to wait for)."""
        scene, batch = Scene(), Batch()
        states = self._decode("state", drained.get("state", []))
        self._effort_seen = self._effort_seen or bool(drained.get("effort"))
        clock = ([self.state] if self.state is not None else []) + states
        stamps = [c.stamp_s for c in clock]
        hold = bool(states) and not final  # defer what is newer than the last state of this batch
        last_stamp, last_t = (clock[-1].stamp_s, clock[-1].t_s) if clock else (math.inf, math.inf)

        def state_at(stamp_s: float) -> T.PlantState | None:
            return clock[max(bisect.bisect_right(stamps, stamp_s) - 1, 0)] if clock else None

        def sim_time(stamp_s: float) -> float:
            st = state_at(stamp_s)
            return st.t_s if st is not None else 0.0

        def split(name: str, newer: Callable[[Any], bool]) -> list[Any]:
            msgs = self._deferred.pop(name, []) + self._decode(name, drained.get(name, []))
            if hold:
                self._deferred[name] = [m for m in msgs if newer(m)]
                return [m for m in msgs if not newer(m)]
            return msgs

        commands = []  # (simulated time, state in force when stamped, command), in time order
        for cmd in split("command", lambda m: m.stamp_s > last_stamp):
            at = state_at(cmd.stamp_s)
            commands.append((at.t_s if at is not None else -math.inf, at, cmd))
        commands.sort(key=lambda c: c[0])
        invaders = sorted(split("invaders", lambda m: m.t_s > last_t), key=lambda m: m.t_s)
        ci = ii = 0
        for st in states:
            while ci < len(commands) and commands[ci][0] <= st.t_s:
                self._on_command(commands[ci][1], commands[ci][2], scene, batch)
                ci += 1
            while ii < len(invaders) and invaders[ii].t_s <= st.t_s:
                self._on_invaders(invaders[ii], scene)
                ii += 1
            self._on_state(st, scene, batch)
            if not self._effort_seen:  # the efforts the plant applied, from the ~100 Hz observed states
                for i, tau in enumerate(st.tau):
                    batch.add(f"plots/effort/axis{i}", st.t_s, tau)
        for _, at, cmd in commands[ci:]:
            self._on_command(at, cmd, scene, batch)
        for inv in invaders[ii:]:
            self._on_invaders(inv, scene)
        for e in self._decode("effort", drained.get("effort", [])):
            if e.seq % SCALAR_EVERY == 0:
                batch.add(f"plots/effort/axis{e.axis}", self._t_of(e.seq), e.tau)
        for dl in self._decode("deadline", drained.get("deadline", [])):
            lat = dl.latency_us
            batch.add("plots/latency", dl.t_s, (lat.p50, lat.p99, lat.max))
            batch.add("plots/misses", dl.t_s, tuple(float(dl.cycles - on_time) for on_time in dl.on_time))
        for h in split("health", lambda m: m.stamp_s > last_stamp):
            self._on_health(h, sim_time(h.stamp_s), scene)
        for err in split("error", lambda m: m.stamp_s > last_stamp):
            text = f"rejected by {err.service} on {err.key}: {err.reason}"
            scene.texts.append((sim_time(err.stamp_s), text, "WARN", "errors"))
        return scene, batch

    def deferred(self) -> int:
        return sum(len(v) for v in self._deferred.values())

    # --- per message ------------------------------------------------------------------------------------

    def _on_state(self, st: T.PlantState, scene: Scene, batch: Batch) -> None:
        step = st.seq - self.state.seq if self.state is not None else 0
        if step > 0:
            assert self.state is not None
            self._dt = (st.t_s - self.state.t_s) / step
            self._stride = step if self._stride is None else min(self._stride, step)  # 10 periods at 1 kHz
            if self.counts["state"] > 20 and step > self._stride:  # lost by the bus or a full buffer: a gap
                if not self.states_missed:
                    scene.texts.append((st.t_s, "dashboard: fell behind, some states were not recorded",
                                        "WARN", "mode"))
                self.states_missed += step // self._stride - 1
        self.state = st
        self._seq_ref, self._t_ref = st.seq, st.t_s
        batch.add("plots/speed/end_point", st.t_s, math.sqrt(st.v[0] ** 2 + st.v[1] ** 2 + st.v[2] ** 2))
        if self.arm_due.due(st.t_s):
            segments = self.kin.link_segments(st.q)
            # The links are contiguous and skip only coincident points: their ends are ArmModel.points (tested),
            # at a third of its cost on a chain (one pinocchio pass, not two).
            joints = np.vstack((segments[:, 0], segments[-1:, 1])) if len(segments) else self.kin.points(st.q)
            self.trail.append(joints[-1])
            self._frames += 1
            trail = np.array(self.trail) if self._frames % TRAIL_EVERY == 1 else None
            scene.arm_frames.append(ArmFrame(st.t_s, list(st.q), joints, trail, frames.capsules(segments)))
            hand = clearance.state_clearance(st, self.invaders)  # as the supervisor's monitor judges them
            links = clearance.state_links_clearance(st.t_s, segments.tolist, self._link_radii, self.invaders)
            if hand is not None and links is not None:  # (both or neither: invaders of this clock)
                batch.add("plots/clearance", st.t_s, (hand, links))
        if self.command is not None and self.field_due.due(st.t_s):
            scene.field_frames.append(self._field_frame())

    def _t_of(self, seq: int) -> float:
        """Simulated time of period ``seq`` (efforts carry the seq of the state they answer)."""
        return self._t_ref + (seq - self._seq_ref) * self._dt

    def _on_command(self, at: T.PlantState | None, cmd: T.ImpedanceCommand, scene: Scene, batch: Batch) -> None:
        """``at``: the state in force when the command was stamped (its bound is computed from that state)."""
        self.command = cmd
        if at is not None:
            bound = speed_bound(to_point_field(cmd), at.q, at.qd, self.kin, self.m_min)
            batch.add("plots/speed/energy_bound", at.t_s, bound)
        scene.command_frames.append(self._command_frame(at.t_s if at is not None else self.t_now, cmd))

    def _on_invaders(self, inv: T.Invaders, scene: Scene) -> None:
        self.invaders = inv
        scene.invader_frames.append(self._invader_frame(inv))

    def _on_health(self, h: T.Health, t_s: float, scene: Scene) -> None:
        """The mode log: every status change, and the supervisor's mode ("reach, target 2/5", ...) changes.
        (Other services' details change with every command; they are not modes.)"""
        mode = (h.status, h.detail if h.service == "supervisor" else "")
        if self._modes.get(h.service) != mode:
            self._modes[h.service] = mode
            text = f"{h.service}: {h.status}" + (f" ({h.detail})" if h.detail else "")
            scene.texts.append((t_s, text, LEVELS.get(h.status, "INFO"), "mode"))

    # --- frames -----------------------------------------------------------------------------------------

    def _invader_frame(self, inv: T.Invaders) -> InvaderFrame:
        centres = np.array([i.position for i in inv.invaders], dtype=float).reshape(-1, 3)
        ids = [i.id for i in inv.invaders]
        return InvaderFrame(inv.t_s, centres, np.array([i.radius for i in inv.invaders], dtype=float), ids,
                            [f"invader {i}" for i in ids])

    def _walls(self, cmd: T.ImpedanceCommand) -> list[tuple[tuple[float, float, float], float]]:
        walls = [(w.normal, w.offset) for w in cmd.fields if isinstance(w, T.Wall)]
        return walls + ([self.plant_wall] if self.plant_wall is not None else [])

    def _command_frame(self, t_s: float, cmd: T.ImpedanceCommand) -> CommandFrame:
        hills = [c for c in cmd.fields if isinstance(c, T.Hill)]
        near = np.asarray(self.state.x) if self.state is not None else np.asarray(cmd.x0)
        quads = [frames.wall_quad(np.asarray(n), off, near) for n, off in self._walls(cmd)]
        tris = [np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32) + 4 * k for k in range(len(quads))]
        return CommandFrame(
            t_s=t_s,
            x0=np.asarray(cmd.x0, dtype=float),
            targets=np.array([c.centre for c in cmd.fields if isinstance(c, T.Valley)], dtype=float).reshape(-1, 3),
            hill_centres=np.array([h.centre for h in hills], dtype=float).reshape(-1, 3),
            hill_ranges=np.array([h.range for h in hills], dtype=float),
            wall_vertices=np.concatenate(quads) if quads else np.zeros((0, 3)),
            wall_triangles=np.concatenate(tris) if tris else np.zeros((0, 3), dtype=np.uint32),
        )

    def _field_frame(self) -> FieldFrame:
        assert self.state is not None and self.command is not None
        cmd, st = self.command, self.state
        plane = frames.plane_through(np.asarray(st.x), st.q[0])
        phi = frames.potential_slice(to_field(cmd), plane, self.grid)
        hills = [c for c in cmd.fields if isinstance(c, T.Hill)]
        valleys = np.array([c.centre for c in cmd.fields if isinstance(c, T.Valley)], dtype=float).reshape(-1, 3)
        s, z, _ = plane.coords(np.asarray(st.x))
        ts, tz, _ = plane.coords(valleys)
        inv = self.invaders.invaders if self.invaders is not None else []
        return FieldFrame(
            t_s=st.t_s,
            phi=phi,
            phi_range=(float(phi.min()), float(max(phi.max(), phi.min() + 1e-6))),
            end_point_px=self.grid.pixels(s, z),
            targets_px=self.grid.pixels(ts, tz).reshape(-1, 2),
            hill_sections=frames.sphere_sections(np.array([h.centre for h in hills]).reshape(-1, 3),
                                                 np.array([h.range for h in hills]), plane, self.grid),
            invader_sections=frames.sphere_sections(np.array([i.position for i in inv]).reshape(-1, 3),
                                                    np.array([i.radius for i in inv]), plane, self.grid),
        )
