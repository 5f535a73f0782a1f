"""What the supervisor watches, fed by bus callbacks: states, invaders, deadline reports, error reports,
liveliness.

Bus callbacks only decode and update plain fields (cheap, no asyncio); the supervisor's loop reads them, woken
by ``on_state`` (called on the bus thread after each new state is stored). Every
sample is decoded through the supervisor's boundary: one that fails is counted, reported on the error key and
dropped, and the last good value stays. Run figures for the report (top speed against the energy bound,
clearance, collisions of the end-point and of every link, the largest interface force, rejected messages of every
service) are accumulated here. The links' clearance is computed from ``q`` with the robot's model (``arm``).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable

from marble.core.clearance import CollisionCount, LinkCollisionCount
from marble.messages import types as T
from marble.messages.boundary import Boundary, ErrorTally, HotDecoder
from marble.messages.codec import Decoder
from marble.messages.validate import Envelope, check_invaders
from marble.robot.arm import ArmModel, arm_model
from marble.runtime.bus import Sample
from marble.runtime.service import HEALTH_PERIOD_S

log = logging.getLogger(__name__)

BOUND_TOLERANCE = 1.02  # discretisation (zero-order hold at the axis rate) and ~float noise
# The check's resolution. A command issued at rest at its minimum has a bound of ~0, so anything that moves the arm
# a little, not the command's field, shows: integrator noise, and on an overloaded machine most likely the plant's
# fallback (a missing effort applied once more, from the state before: close to passive, not exactly; not isolated
# yet). A second robot beside the first in containers (53 % of cycles missed) gave 0.6 mm/s over a bound of
# 0.27 mm/s (docker-check, 2026-12-17). A speed limit is a safety figure (hundreds of mm/s); 1 mm/s is far
# below any, and a plan from a stale state gave 10-40 mm/s over its bound: still seen.
BOUND_FLOOR_MPS = 1e-3
KEPT_VIOLATIONS = 5
# A service that has sent no health message for this long is said silent (it sends one every HEALTH_PERIOD_S):
# hung, or starved of CPU. Saying is all: a kill waits for its lease (marble up's watchdog) or its
# healthcheck (compose), which a machine busy for a moment does not trip (a 0.3 s lease did, beside a CPU hog).
SILENT_S = 0.3

BoundFn = Callable[[tuple[float, ...], tuple[float, ...]], float]  # a command's energy bound from (q, qd)


class Monitor:
    def __init__(self, boundary: Boundary | None = None, envelope: Envelope = Envelope(),
                 on_state: Callable[[], None] | None = None, arm: ArmModel | None = None) -> None:
        self._on_state = on_state
        self.arm = arm if arm is not None else arm_model("rrp")  # the links' clearance needs the robot's model
        self._link_radii = self.arm.link_radii().tolist()  # plain floats: core.clearance.links_clearance
        self.boundary = boundary if boundary is not None else Boundary("supervisor")
        self._state_dec = HotDecoder(self.boundary, T.PlantState)
        self._inv_dec = Decoder(T.Invaders, lambda m: check_invaders(m, envelope, time.time()))
        self._dl_dec = Decoder(T.DeadlineReport)
        self._health_dec = Decoder(T.Health)
        self.errors = ErrorTally(self.boundary, self.boundary.service)
        self._lock = threading.Lock()
        self.state: T.PlantState | None = None
        self.invaders: T.Invaders | None = None
        self.deadline: T.DeadlineReport | None = None
        self.deadline_first: T.DeadlineReport | None = None  # the first report of the plant's run (its clock's start)
        self.alive: dict[str, bool] = {}
        self.say_liveliness = False  # log each service's loss and return (compose mode: no watchdog says it)
        self.spoke: dict[str, float] = {}  # service -> monotonic time of its last health message (not stopping)
        self.figures: dict[str, dict[str, float]] = {}  # service -> the figures of its last health message
        self.silent: dict[str, float] = {}  # services said silent -> monotonic time of their last health message
        self.states = 0
        self.state_at = -1e9  # monotonic time the last state came
        self.max_speed = 0.0
        self.clearance = CollisionCount()
        self.links = LinkCollisionCount()  # every link (a capsule, marble.robot.links), from q: counted simply
        # cmd seq -> (a-priori speed bound, the command's bound from any (q, qd): for the state it took effect in)
        self.bounds: OrderedDict[int, tuple[float, BoundFn | None]] = OrderedDict()
        self._took_effect: tuple[T.PlantState | None, T.PlantState] | None = None  # states around the last switch
        self._effect_bound: float | None = None  # the command in force's bound from them, once asked for
        self._took_seq = -1  # the command they are of
        self.max_bound = 0.0
        self.bound_violations = 0
        self.min_bound_margin = math.inf
        self.violations: list[dict[str, float]] = []  # the first few, for the report (what broke which bound)
        self.acked_cmd_seq = -1
        self.max_interface_force = 0.0  # largest measured |f_contact| (N)

    @property
    def min_clearance(self) -> float:
        return self.clearance.min_clearance

    @property
    def collisions(self) -> int:
        """Collisions the arm moved into (control failures); ``collisions_by_invader`` are the others."""
        return self.clearance.by_arm

    @property
    def collisions_by_invader(self) -> int:
        return self.clearance.by_invader

    @property
    def link_collisions(self) -> int:
        """Entries of any link into an invader (whoever moved)."""
        return self.links.collisions

    @property
    def min_link_clearance(self) -> float:
        return self.links.min_clearance

    def add_bound(self, seq: int, bound: float, from_state: BoundFn | None = None) -> None:
        """Command ``seq``'s a-priori speed ``bound`` (from the state it was planned from) and ``from_state``, its
        bound from any ``(q, qd)`` (``policy.command_bound``): a state over the a-priori bound is judged by the
        energy the command took effect with (see ``on_state``)."""
        with self._lock:
            self.bounds[seq] = (bound, from_state)
            while len(self.bounds) > 2000:
                self.bounds.popitem(last=False)
        self.max_bound = max(self.max_bound, bound)

    def on_state(self, sample: Sample) -> None:
        st = self._state_dec.decode(sample.key, sample.payload, sample.encoding)
        if st is None:
            return
        prev = self.state
        if prev is not None and st.t_s < prev.t_s:
            # a restarted plant: its arm starts again at q0, a jump no field did. The bounds were computed from the
            # old plant's states, so they say nothing about this one; its own commands get their own bounds.
            with self._lock:
                self.bounds.clear()
        self.state = st
        self.states += 1
        self.state_at = time.monotonic()
        speed = math.sqrt(st.v[0] ** 2 + st.v[1] ** 2 + st.v[2] ** 2)
        self.max_speed = max(self.max_speed, speed)
        fc = st.f_contact
        force = math.sqrt(fc[0] ** 2 + fc[1] ** 2 + fc[2] ** 2)
        if force > self.max_interface_force:
            self.max_interface_force = force
        if st.cmd_seq != self.acked_cmd_seq:
            self.acked_cmd_seq = st.cmd_seq
            # a new command takes over here (not one back after a fallback period, -1 in between: the energy a
            # reused or braked effort added stays counted against the command's own take-over); the state before
            # counts only if it is the one just before (not one from before a gap in the states)
            if st.cmd_seq >= 0 and st.cmd_seq != self._took_seq:
                before = prev if prev is not None and prev.seq == st.seq - 1 else None
                self._took_seq, self._took_effect, self._effect_bound = st.cmd_seq, (before, st), None
        with self._lock:
            entry = self.bounds.get(st.cmd_seq)
        if entry is not None:
            bound = entry[0]
            if speed > bound * BOUND_TOLERANCE + BOUND_FLOOR_MPS and entry[1] is not None:
                bound = max(bound, self._bound_where_it_took_effect(entry[1]))
            self.min_bound_margin = min(self.min_bound_margin, bound - speed)
            if speed > bound * BOUND_TOLERANCE + BOUND_FLOOR_MPS:
                self.bound_violations += 1
                if len(self.violations) < KEPT_VIOLATIONS:
                    self.violations.append({"state_seq": st.seq, "t_s": st.t_s, "cmd_seq": st.cmd_seq,
                                            "speed_mps": speed, "bound_mps": bound})
                    log.warning("speed %.3g m/s over the energy bound %.3g m/s of command %d (state %d, t %.3f s)",
                                speed, bound, st.cmd_seq, st.seq, st.t_s)
        self.clearance.observe(st, self.invaders)
        if len(st.q) == self.arm.n:
            q = st.q
            self.links.observe(st.t_s, lambda: self.arm.link_segment_pairs(q), self._link_radii, self.invaders)
        if self._on_state is not None:
            self._on_state()

    def _bound_where_it_took_effect(self, from_state: BoundFn) -> float:
        """The command in force's energy bound from the states it took effect between: the last state under the
        previous command (its first efforts were computed from it) and the first under this one; the larger.

        The a-priori bound is the energy of the state the supervisor planned from. When states reach it late
        (a healed partition delivers 1.3 s of them in a burst; an overloaded machine), it plans from the past:
        the arm at rest then, moving by the time the axes take the command. The axes judge the command from their
        own, newer state (and refuse it over the speed limit); passivity bounds the speed from the energy it takes
        effect with. Computed only for a state over the a-priori bound, once per command."""
        if self._effect_bound is None:
            took = self._took_effect
            states = [] if took is None else [s for s in took if s is not None and len(s.q) == self.arm.n]
            self._effect_bound = max((from_state(s.q, s.qd) for s in states), default=0.0)
        return self._effect_bound

    def on_invaders(self, sample: Sample) -> None:
        inv = self.boundary.decode(self._inv_dec, sample.key, sample.payload, sample.encoding)
        if inv is not None:
            self.invaders = inv

    def on_deadline(self, sample: Sample) -> None:
        dl = self.boundary.decode(self._dl_dec, sample.key, sample.payload, sample.encoding)
        if dl is not None:
            last = self.deadline
            if self.deadline_first is None or (last is not None and dl.t_s < last.t_s):  # (a restarted plant)
                self.deadline_first = dl
            self.deadline = dl

    def on_error(self, sample: Sample) -> None:
        self.errors.on_sample(sample.key, sample.payload, sample.encoding)

    def on_health(self, sample: Sample) -> None:
        """Another service's health message: the time it last spoke (one that says it is stopping is not awaited)."""
        name = sample.key.rsplit("/", 1)[-1]
        if name == self.boundary.service:
            return
        h = self.boundary.decode(self._health_dec, sample.key, sample.payload, sample.encoding)
        if h is None:
            return
        self.figures[name] = h.figures
        if h.status == "stopping":
            self.spoke.pop(name, None)
            self.silent.pop(name, None)
        else:
            self.spoke[name] = time.monotonic()

    def say_silences(self, now: float, silent_s: float = SILENT_S, awake_since: float = -math.inf) -> None:
        """Say each service that went silent (no health message for ``silent_s``) and each that speaks again.
        ``awake_since``: when this supervisor itself last resumed from a stall (SIGSTOP, a starved process):
        silence is judged only from then, as what the others sent meanwhile is still on its way in."""
        for name, t in list(self.spoke.items()):
            quiet = now - max(t, awake_since)
            if quiet > silent_s and name not in self.silent:
                self.silent[name] = t
                log.warning("%s silent for %.2f s: no health message (it sends one every %g s): hung, or starved "
                            "of CPU", name, quiet, HEALTH_PERIOD_S)
            elif quiet <= silent_s and name in self.silent:
                log.info("%s speaks again, after %.2f s of silence", name, t - self.silent.pop(name, t))

    def on_liveliness(self, key: str, alive: bool) -> None:
        name = key.rsplit("/", 1)[-1]
        was = self.alive.get(name)
        self.alive[name] = alive
        if not self.say_liveliness or was is None or was == alive:
            return
        if alive:
            log.info("%s is back: its liveliness token is declared again", name)
        else:
            log.warning("%s lost its liveliness token: dead, or hung past its lease (the plant brakes a silent axis; "
                        "the container's healthcheck and restart policy bring it back)", name)
