"""Axis worker: one process per joint, like the paper's one Z-80 per axis.

Reads ``marble/<robot>/command/impedance`` (ImpedanceCommand) and ``marble/<robot>/state`` (PlantState);
writes ``marble/<robot>/effort/<axis>`` (AxisEffort, one per state, answered inside the state callback for
the lowest latency), ``marble/<robot>/health/axis<axis>``, ``marble/<robot>/error``; liveliness token
``marble/<robot>/alive/axis<axis>``.

The last line of the safety envelope (:mod:`marble.services.axis.envelope`): a command is refused unless it passes
:func:`~marble.messages.validate.check_impedance` and its energy bound from the last state is within the speed
limit; every effort is limited in interface force, magnitude and rate. A refused command is reported on the
error key and the command in force stays in force; an accepted one is acknowledged at once by a health message
carrying its seq (and then by every effort that applies it).

A command costs the axis ~40 us of Python (~140 us in the running system), and the state callback cannot run
while it holds the GIL: a state that arrived during one waited for it, and these waits were most of the loop's
slow cycles. While states flow, the command is therefore taken up right after the axis has sent an effort, in
the slack before the next state (it then applies from the state after that: at most one period later).

Topology: one process per axis by default. :class:`AxisGroup` (``--axes G``; ``marble up --axes-per-worker G``)
serves G consecutive axes in one process for a machine with fewer cores than axes: each axis keeps its own
:class:`AxisWorker` (its own kinematics, step and effort key) and its own shell (name, liveliness token, health,
error boundary); the zenoh session, the state subscription (one delivery and decode per state) and the command
subscription (one delivery, decode and validation per command, then every axis judges and takes it up) are shared.

Fault injection for tests (:class:`AxisFault`, off by default): drop or delay a fraction of the efforts for a
while, to exercise the plant's deadline monitoring and the supervisor's safe stop.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import random
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from marble.core import scalar
from marble.core.arm import ArmParams
from marble.core.fields import Field
from marble.messages import keys
from marble.messages import types as T
from marble.messages.boundary import HotDecoder
from marble.messages.codec import Decoder, encode
from marble.messages.validate import (
    MAX_SAMPLED_DAMPING,
    Envelope,
    Rejected,
    check_impedance,
    check_sampled_damping,
    check_speed_bound,
)
from marble.robot import DEFAULT_MODEL
from marble.robot.arm import speed_bound
from marble.runtime.bus import Bus, Sample, Subscription
from marble.runtime.service import HEALTH_PERIOD_S, CommonConfig, ServiceShell, handle_stop_signals
from marble.services.axis.envelope import Limiter
from marble.services.axis.step import (
    FADE_MIN_STEP,
    FADE_PERIODS,
    ActiveCommand,
    AxisParams,
    carry,
    compile_command,
    drops_oldest,
    effort_change,
    fade_in,
    fade_step,
    oldest_share,
    pose_potential,
    step,
)

ALIGN_FLOWING_S = 0.05  # states are flowing if one was answered this recently
FADE_ALPHA = 1.0 - math.exp(-1.0 / FADE_PERIODS)  # a new command's share grows by this much of the rest per period
ALIGN_WAIT_S = 0.02  # the longest a command waits for the slack after an effort
# A command that comes more than its time to live plus this after its stamp is dropped (reported): a link that held
# it (a partition healing delivered 25-35 queued commands at once, and the axes applied them one per period, the
# arm then beating the bound computed for them). Hosts' clocks must agree to within this.
STALE_AFTER_TTL_S = 0.25
NO_STATE_S = 0.5  # a command in force with no state for this long applies nothing: the status says so
_NO_FIELD = scalar.PointField.of(Field())  # what a holding axis applies: no potential, damping only


@dataclass(frozen=True, slots=True)
class AxisFault:
    """Test hook: while active, drop ``drop_fraction`` of the efforts and delay the others by ``delay_us``.

    Active from ``after_s`` to ``after_s + for_s`` (wall seconds after the first state; ``for_s=None``: for ever).
    """

    drop_fraction: float = 0.0
    delay_us: float = 0.0
    seed: int = 0
    after_s: float = 0.0
    for_s: float | None = None

    @property
    def enabled(self) -> bool:
        return self.drop_fraction > 0.0 or self.delay_us > 0.0


@dataclass(frozen=True, slots=True)
class AxisConfig:
    axis: int
    common: CommonConfig = field(default_factory=CommonConfig)
    arm: ArmParams = field(default_factory=ArmParams)  # the R-R-P arm's parameters (model "rrp")
    model: str = DEFAULT_MODEL  # a shipped model or a URDF path: the same as the plant's
    envelope: Envelope = field(default_factory=Envelope)
    fault: AxisFault = field(default_factory=AxisFault)
    group: int = 1  # serve the axes axis .. axis + group - 1 in this one process (AxisGroup)


class _FaultInjector:
    def __init__(self, fault: AxisFault) -> None:
        self.fault = fault
        self._rng = random.Random(fault.seed)
        self._start: float | None = None
        self.dropped = 0
        self.delayed = 0
        self._line: deque[tuple[float, Callable[[], None]]] = deque()
        self._wake = threading.Condition()
        if fault.delay_us > 0.0:
            threading.Thread(target=self._delay_line, name="fault-delay", daemon=True).start()

    def handle(self, send: Callable[[], None]) -> None:
        """Called once per effort with the function that sends it: drop it, send it late, or send it now.

        A late effort waits on a thread of its own, like an effort held up on its way: the axis goes on
        receiving (blocking the callback would stall zenoh's one thread of this process, and every later state)."""
        now = time.monotonic()
        if self._start is None:
            self._start = now
        t = now - self._start - self.fault.after_s
        if t < 0.0 or (self.fault.for_s is not None and t > self.fault.for_s):
            send()
            return
        if self._rng.random() < self.fault.drop_fraction:
            self.dropped += 1
            return
        if self.fault.delay_us > 0.0:
            self.delayed += 1
            with self._wake:
                self._line.append((now + self.fault.delay_us * 1e-6, send))
                self._wake.notify()
            return
        send()

    def _delay_line(self) -> None:
        while True:
            with self._wake:
                while not self._line:
                    self._wake.wait()
                due, send = self._line[0]
            pause = due - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            with self._wake:
                self._line.popleft()
            try:
                send()
            except Exception:  # the bus closed under a late effort: the worker is stopping
                return


Memo = dict[tuple[object, ...], float]  # one command's figures, by what they were worked out from (AxisWorker.accept)


def _shared(memo: Memo | None, key: tuple[object, ...], work: Callable[[], float]) -> float:
    """``work()``, or what it gave for the same ``key`` in ``memo`` already."""
    if memo is None:
        return work()
    value = memo.get(key)
    if value is None:
        value = memo[key] = work()
    return value


def _mix(c: ActiveCommand | None) -> tuple[tuple[int, float], ...]:
    """What a command in force is, for :data:`Memo`: its seq and share, and those of the commands it fades in
    over."""
    out = []
    while c is not None:
        out.append((c.seq, c.weight))
        c = c.previous
    return tuple(out)


class _Slack:
    """When a command is taken up while states flow: right after the efforts for a state went out (the module's
    docstring says why). The state's thread calls :meth:`answered`; the command's thread calls :meth:`wait`."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self._waiting = False
        self._last_state_s = -1e9  # monotonic time of the last state answered
        self._state_thread = -1

    def wait(self) -> None:
        """Wait (at most ALIGN_WAIT_S) for the next effort to go out, if states are flowing. On zenoh a command comes
        on a thread of its own; a bus that delivers both on one thread (the in-memory one, driven synchronously)
        has no slack to wait for."""
        if (time.monotonic() - self._last_state_s < ALIGN_FLOWING_S
                and threading.get_ident() != self._state_thread):
            self._event.clear()
            self._waiting = True
            self._event.wait(ALIGN_WAIT_S)
            self._waiting = False

    def answered(self, now_s: float) -> None:
        self._last_state_s = now_s
        self._state_thread = threading.get_ident()
        if self._waiting:
            self._event.set()


class AxisWorker:
    """The shell around :func:`marble.services.axis.step.step`: holds the active command, answers states."""

    def __init__(self, config: AxisConfig, shell: ServiceShell, *, express: bool = True,
                 subscribe: bool = True) -> None:
        """``express``: send each effort at once as a real-time message (one axis a process); else in the bus's
        ordinary batches (several axes in one process: :class:`AxisGroup` says why). ``subscribe=False``: the
        states and commands come through :meth:`answer` and :meth:`accept` from the caller's own subscriptions (an
        :class:`AxisGroup`'s), and the caller keeps the slack a command waits for."""
        self.params = AxisParams(axis=config.axis, arm=config.arm, model=config.model)
        self.kin = self.params.kin
        self.config = config
        self.shell = shell
        self.active: ActiveCommand | None = None
        self.answered = 0
        self.holding = True
        self.refused = 0  # commands refused by the envelope's speed bound
        self.lowered = 0  # commands over the speed limit accepted because they lower the bound in force
        self.stale = 0  # commands dropped: they came after their time to live (STALE_AFTER_TTL_S)
        self.limiter = Limiter(self.params, config.envelope)
        self._arm_limit = self.kin.effort_limit[config.axis]
        self._m_min = self.kin.min_end_point_mass()
        self._ceiling_j = 0.5 * self._m_min * config.envelope.max_speed_mps**2  # the speed limit's energy
        self._state: T.PlantState | None = None  # the last state: the energy bound of a new command starts there
        self._period_s = 0.0  # the plant's period, from two consecutive states (0: not seen yet)
        self.too_stiff = 0  # commands refused because their damping rings at this period
        self.fade_periods = 0  # periods answered while a new command faded in
        self.fade_held = 0  # ... of them, those its share grew less than its filter's, not to raise the energy
        self.fade_dropped = 0  # commands that came while MAX_FADES were mixed: the oldest of them left at once
        self.fade_dropped_share = 0.0  # ... the largest share of the effort one of those had
        self.posture_scaled = 0  # periods a posture was scaled down, not to overdraw its energy account
        self._unchecked: T.ImpedanceCommand | None = None  # accepted before any state: checked at the first one
        self._undamped: T.ImpedanceCommand | None = None  # accepted before the period was known: checked once it is
        self._last_state_s = -1e9  # monotonic time of the last state answered
        self._slack = _Slack() if subscribe else None  # (a group keeps its own, after its last axis's effort)
        self._fault = _FaultInjector(config.fault) if config.fault.enabled else None
        self._commands = Decoder(
            T.ImpedanceCommand, lambda c: check_impedance(c, config.envelope, time.time(), self.kin)
        )
        self._states = HotDecoder(shell.boundary, T.PlantState)
        self._pub = shell.bus.publisher(keys.effort(shell.robot, config.axis), realtime=express)
        self._cmd_key = keys.impedance(shell.robot)
        self._subs: list[Subscription] = []
        if subscribe:
            self._subs.append(shell.bus.subscribe(self._cmd_key, self.on_command))
            self._subs.append(shell.bus.subscribe(keys.state(shell.robot), self.on_state, realtime=True))

    def on_command(self, sample: Sample) -> None:
        """On zenoh, a thread of its own (not the one that answers states): waits for the slack after the next
        effort (:class:`_Slack`), then takes the command up."""
        if self._slack is not None:
            self._slack.wait()
        self.take_command(sample)

    def take_command(self, sample: Sample) -> None:
        cmd = self.decode_command(sample)
        if cmd is not None:
            self.accept(cmd, sample.key)

    def decode_command(self, sample: Sample) -> T.ImpedanceCommand | None:
        """The command in ``sample``, decoded and validated for this arm, or ``None`` (counted and reported on this
        axis's error key)."""
        return self.shell.boundary.decode(self._commands, sample.key, sample.payload, sample.encoding)

    def accept(self, cmd: T.ImpedanceCommand, key: str, memo: Memo | None = None) -> None:
        """Judge a decoded and validated command (:meth:`decode_command`) for this axis: its age, its energy bound
        from the last state and its damping at this period; take it up (fading in) and acknowledge it, or refuse it
        (reported, the command in force stays). ``memo``: what axes of one process that judge ``cmd`` in turn
        share of the arithmetic (an :class:`AxisGroup`'s, one per command): a figure another axis worked out from
        the same inputs (the same state, the same commands in force) is read, not worked out again."""
        age = time.time() - cmd.stamp_s
        if age > cmd.ttl_s + STALE_AFTER_TTL_S:
            self.stale += 1
            self.shell.boundary.reject(key, f"command {cmd.seq} came {age:.2f} s after its stamp, past its time "
                                       f"to live ({cmd.ttl_s:g} s; a link that held it, or clocks more than "
                                       f"{STALE_AFTER_TTL_S:g} s apart): dropped, the command in force stays", cmd.seq)
            return
        active = compile_command(cmd, time.monotonic(), self.params)  # a re-sent seq refreshes its time-to-live
        state = self._state
        if state is not None and not self._within_speed_limit(cmd, active, state, memo):
            return
        if state is not None and self._period_s > 0.0 and not self._damping_fits(cmd, active, state, memo):
            return
        self._unchecked = cmd if state is None else None
        self._undamped = cmd if self._period_s <= 0.0 else None
        # its gains and fields take over over a few periods, when the effort would step (a re-command that moves
        # the target or a hill a little changes the effort a little: at once; so does one taken while holding)
        # (every axis judges it from every axis's effort, so from the same state all make the same choice)
        current = None if self.holding else self.active
        if current is not None and state is not None and current.seq != active.seq:
            in_force, st = current, state
            change = _shared(memo, ("change", st.seq, _mix(in_force)), lambda: effort_change(
                active, in_force, st.q, st.qd, time.monotonic(), self.params))
            if change < FADE_MIN_STEP:
                current = None
        if drops_oldest(active, current):
            self.fade_dropped += 1  # the oldest of the mix goes at once: its share of the effort steps
            self.fade_dropped_share = max(self.fade_dropped_share, oldest_share(current))  # type: ignore[arg-type]
        self.active = fade_in(active, current)
        self.shell.cmd_seq = cmd.seq
        # the acknowledgement goes out at once: a command replaced within one tick is never echoed by an effort
        if not self.shell.stop.is_set():
            self.shell.publish_health("ok", f"command {cmd.seq} accepted: in force", self.status()[2])

    def _within_speed_limit(self, cmd: T.ImpedanceCommand, active: ActiveCommand, state: T.PlantState,
                            memo: Memo | None = None) -> bool:
        """The energy bound of ``cmd`` from ``state``; refuse (report, keep the command in force) above the limit,
        unless ``cmd`` lowers the ceiling: a command whose bound is no higher than that of what is in force now
        (holding: the kinetic energy alone) makes nothing faster, so a stop is never refused because the arm is
        already too fast."""
        bound = _shared(memo, ("bound", state.seq), lambda: speed_bound(
            active.field, state.q, state.qd, self.kin, self._m_min, pose_potential(active.pose, state.q, self.kin)))
        try:
            check_speed_bound(cmd, bound, self.config.envelope)
        except Rejected as exc:
            if bound <= self._bound_in_force(state) * (1.0 + 1e-9):
                self.lowered += 1
                return True
            self.refused += 1
            self.shell.boundary.reject(self._cmd_key, str(exc), cmd.seq)
            return False
        return True

    def _damping_fits(self, cmd: T.ImpedanceCommand, active: ActiveCommand, state: T.PlantState,
                      memo: Memo | None = None) -> bool:
        """Refuse (report, keep the command in force) a command whose damping is too stiff for the plant's period
        at this pose (:func:`marble.messages.validate.check_sampled_damping`). A translational damping alone is
        judged first against the lightest end-point mass anywhere (a bound of its rate, in plain floats): only a
        command near the limit, or with rotational or posture damping, costs an eigenvalue."""
        pose = active.pose
        rot = None if pose is None or not any(pose.rot_damping) else pose.rot_damping
        posture = 0.0 if pose is None else pose.posture_damping
        b = [v for row in cmd.damping for v in row]
        h = self._period_s
        if rot is None and not posture and math.sqrt(sum(v * v for v in b)) / self._m_min * h <= MAX_SAMPLED_DAMPING:
            return True
        try:
            check_sampled_damping(cmd, _shared(memo, ("rate", state.seq), lambda: self.kin.damping_rate(
                state.q, b, rot, posture)), h)
        except Rejected as exc:
            self.too_stiff += 1
            self.shell.boundary.reject(self._cmd_key, str(exc), cmd.seq)
            return False
        return True

    def _bound_in_force(self, state: T.PlantState) -> float:
        """The energy bound, from ``state``, of what the axis applies now: the command in force, or (holding,
        damping only) no potential at all."""
        active = self.active
        if active is None or self.holding:
            return speed_bound(_NO_FIELD, state.q, state.qd, self.kin, self._m_min)
        return speed_bound(active.field, state.q, state.qd, self.kin, self._m_min,
                           pose_potential(active.pose, state.q, self.kin))

    def on_state(self, sample: Sample) -> None:
        t0 = time.perf_counter()
        state = self.decode_state(sample)
        if state is not None:
            self.answer(state, t0)

    def decode_state(self, sample: Sample) -> T.PlantState | None:
        """The state in ``sample``, or ``None`` (reported on this axis's error key): not a PlantState, or not of
        this worker's number of axes."""
        state = self._states.decode(sample.key, sample.payload, sample.encoding)
        if state is None:
            return None
        if len(state.q) != self.kin.n:  # the contract carries N axes (q, qd and tau alike: the decoder checks)
            self.shell.boundary.reject(sample.key, f"state of {len(state.q)} axes, but this worker drives the "
                                                   f"{self.kin.n} axes of {self.kin.name}: start it for the same "
                                                   "model as the plant (--model)", state.seq)
            return None
        return state

    def answer(self, state: T.PlantState, t0: float) -> None:
        """This axis's effort for ``state`` (decoded and checked: :meth:`decode_state`), sent on its own key;
        ``t0``: ``perf_counter()`` when the work for it began (the effort's ``compute_us`` counts from there)."""
        prev = self._state
        if prev is not None and state.seq == prev.seq + 1:
            self._period_s = state.t_s - prev.t_s
        self._state = state
        active = self.active
        if self._unchecked is not None:  # rare: a command that arrived before the first state
            cmd, self._unchecked = self._unchecked, None
            if active is not None and active.seq == cmd.seq and not self._within_speed_limit(cmd, active, state):
                self.active = active = None
                self.shell.cmd_seq = -1
        if self._undamped is not None and self._period_s > 0.0:  # rare: the period became known with this state
            cmd, self._undamped = self._undamped, None
            if active is not None and active.seq == cmd.seq and not self._damping_fits(cmd, active, state):
                self.active = active = None
                self.shell.cmd_seq = -1
        now = time.monotonic()
        out = step(active, state.q, state.qd, now, self.params)
        if active is not None:
            after = carry(active, out)  # a posture's energy account
            if out.posture_tank is not None and out.posture_tank.scale < 1.0:
                self.posture_scaled += 1
            if after.previous is not None:  # fading in: one period of the filter
                after, held = fade_step(after, FADE_ALPHA, out, state.q, state.qd, self.kin, self._ceiling_j)
                self.fade_periods += 1
                self.fade_held += held
            if after is not active and self.active is active:  # (unless a newer command was taken meanwhile)
                self.active = after
        self.holding = out.holding
        limit = active.effort_limit if active is not None and not out.holding else self._arm_limit
        tau = self.limiter.apply(out, state.q, state.qd, state.t_s, limit)
        compute_us = (time.perf_counter() - t0) * 1e6
        payload = encode(T.AxisEffort(axis=self.params.axis, seq=state.seq, tau=tau, compute_us=compute_us,
                                      cmd_seq=out.cmd_seq, holding=out.holding))
        if self._fault is not None:
            self._fault.handle(lambda: self._pub.put(payload))
        else:
            self._pub.put(payload)
        self.answered += 1
        self._last_state_s = now
        if self._slack is not None:
            self._slack.answered(now)

    def status(self) -> tuple[T.Status, str, dict[str, float]]:
        lim = self.limiter
        figures = {"answered": float(self.answered), "refused_speed": float(self.refused),
                   "accepted_lowering_bound": float(self.lowered), "stale_dropped": float(self.stale),
                   "refused_too_stiff": float(self.too_stiff), "fade_periods": float(self.fade_periods),
                   "fade_held_by_energy": float(self.fade_held),
                   "fade_dropped": float(self.fade_dropped), "fade_dropped_share": self.fade_dropped_share,
                   "posture_scaled": float(self.posture_scaled),
                   "force_limited": float(lim.force_limited), "rate_limited": float(lim.rate_limited),
                   "max_force_n": lim.max_force_n}
        if self._fault is not None:
            figures.update(fault_dropped=float(self._fault.dropped), fault_delayed=float(self._fault.delayed))
        pose = self.active.pose if self.active is not None else None
        if pose is not None and pose.target is not None:  # 1 unless the orientation sent was not unit: normalised
            figures["orientation_norm"] = pose.quaternion_norm
        if self.active is None:
            return "holding", "no impedance command yet: holding (damping only)", figures
        silent_s = time.monotonic() - self._last_state_s
        if silent_s > NO_STATE_S:  # nothing to answer: the command waits (the plant's to fix, not this axis's)
            since = "no state yet" if self.answered == 0 else f"no state for {silent_s:.1f} s"
            return "ok", f"command {self.active.seq} accepted, but {since} from the plant: nothing applied", figures
        if self.holding:
            return "holding", f"command {self.active.seq} expired: holding (damping only)", figures
        return "ok", f"command {self.active.seq} in force", figures

    def close(self) -> None:
        for s in self._subs:
            s.close()


class AxisGroup:
    """The axes ``config.axis .. config.axis + config.group - 1`` in one process: per axis its own shell and
    :class:`AxisWorker`; one bus (``bus``, or the one the first shell opens: after its scheduling is set, so the
    bus's threads inherit it, and closed last). One stop event for all: a signal stops every axis.

    One state subscription for the G axes: each state is delivered and decoded once, then every axis computes its
    own effort from its own kinematics (:meth:`AxisWorker.answer`) and sends it on its own key, in turn. A state
    the group cannot use is reported once, on the first axis's error key. (G subscriptions cost G deliveries of
    every state through zenoh and G decodes.) One command subscription likewise: a command is delivered, decoded
    and validated once (reported once, on the first axis's error key, if it is bad), then every axis judges it
    from its own last state and takes it up or refuses it (:meth:`AxisWorker.accept`), each with its own
    acknowledgement, in the slack after the group's last effort. (G subscriptions woke G threads per command, each
    waiting for the same slack and then holding the GIL in turn through it, with G decodes and validations.)

    With several axes the efforts go out in the bus's ordinary batches, not as express real-time messages: the
    axes answer a state one after another on zenoh's network thread, which sends nothing until they are done. With
    zenoh's default queue of two express messages per link the third effort waited out the drop timeout (1 ms) and
    was dropped; marble's queue now holds 16 (``marble.runtime.config.REALTIME_QUEUE``), and express efforts then
    arrive, but the loop missed more (panda as 4 + 3 axes at 1 kHz, 15 s, twice each, same run: 27-29 % express
    against 18 % batched). In a batch, all G leave together once the last axis has answered (lockstep on 2 cores:
    5 s simulated in 7.1 s wall, 14.7 s as 7 processes)."""

    def __init__(self, config: AxisConfig, bus: Bus | None = None) -> None:
        if config.group < 1:
            raise ValueError(f"an axis process serves at least one axis, not {config.group}")
        self.shells: list[ServiceShell] = []
        self.workers: list[AxisWorker] = []
        self._subs: list[Subscription] = []  # the group's one state and one command subscription (G > 1)
        self._slack = _Slack()
        try:
            for axis in range(config.axis, config.axis + config.group):
                shell = ServiceShell(config.common, f"axis{axis}", bus)
                if self.shells:
                    shell.stop = self.shells[0].stop
                bus = shell.bus
                self.shells.append(shell)
                worker = AxisWorker(dataclasses.replace(config, axis=axis, group=1), shell,
                                    express=config.group == 1, subscribe=config.group == 1)
                shell.model, shell.axes = worker.kin.name, worker.kin.n
                self.workers.append(worker)
            if config.group > 1:
                first = self.shells[0]
                self._subs.append(first.bus.subscribe(keys.impedance(first.robot), self.on_command))
                self._subs.append(first.bus.subscribe(keys.state(first.robot), self.on_state, realtime=True))
        except BaseException:
            self.close()
            raise
        self.stop = self.shells[0].stop

    def on_state(self, sample: Sample) -> None:
        """Decode once, answer with every axis of the group in turn."""
        t0 = time.perf_counter()
        state = self.workers[0].decode_state(sample)
        if state is None:
            return
        for worker in self.workers:
            worker.answer(state, t0)
            t0 = time.perf_counter()
        self._slack.answered(time.monotonic())

    def on_command(self, sample: Sample) -> None:
        """Decode and validate once, in the slack after the group's efforts; every axis judges and takes it up."""
        self._slack.wait()
        cmd = self.workers[0].decode_command(sample)
        if cmd is None:
            return
        memo: Memo = {}  # the axes judge it from the same state: each figure once
        for worker in self.workers:
            worker.accept(cmd, sample.key, memo)

    def announce(self) -> None:
        """Every axis's token and ready line (``axis<i> ready ...``): ready once all G have said so."""
        for shell in self.shells:
            shell.announce()

    def run_until_stopped(self, health_period_s: float = HEALTH_PERIOD_S) -> None:
        """Each axis's health on its own key until SIGINT/SIGTERM (or :attr:`stop`)."""
        with handle_stop_signals(self.stop):
            while not self.stop.is_set():
                for shell, worker in zip(self.shells, self.workers, strict=True):
                    shell.publish_health(*worker.status())
                self.stop.wait(health_period_s)
        for shell in self.shells:
            with contextlib.suppress(Exception):
                shell.publish_health("stopping", "stopped by signal")

    def close(self) -> None:
        for sub in self._subs:
            sub.close()
        for worker in self.workers:
            worker.close()
        for shell in reversed(self.shells):  # the first shell's bus (if it opened it) goes last
            shell.close()


def main(config: AxisConfig, bus: Bus | None = None) -> int:
    group = AxisGroup(config, bus)
    try:
        group.announce()
        group.run_until_stopped()
    finally:
        group.close()
    return 0
