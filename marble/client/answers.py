"""The robot's answers, pure: what a client knows of one robot (:class:`View`) and the probes that wait on it.

The fronts (:class:`~marble.client.Robot` on threads, :class:`~marble.client.AsyncRobot` on asyncio) hand every
sample of the robot's keys to :meth:`View.on_sample`, which decodes it, keeps the latest of each kind, and feeds
it to every registered probe:

* :class:`AckWatch`: one command's answer. Refused: an ``ErrorReport`` on ``marble/<robot>/error`` whose ``seq``
  and ``key`` are the command's. Accepted, for a task: the supervisor's ``Health.task_seq`` is its seq (or a later
  seq of the same client: the supervisor takes tasks in order); for an impedance command: every axis worker alive
  when it was sent echoed its seq (``Health.cmd_seq``, which an axis publishes at once when it accepts a command,
  or ``AxisEffort.cmd_seq``);
* :class:`Settle`: the end-point near a target and slow, without a break, for a while of simulated time;
* :class:`NextState`, :class:`NextHealth`: the next observed state, the next health of a service.

A front waits until the probe is done, in its own way, and asks the functions at the end what to say when the
time runs out. Nothing here touches a bus, a thread or a clock.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from marble.client.protocol import Command, Prepared, Refused
from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import Decoder
from marble.messages.validate import Rejected
from marble.runtime.bus import Sample


@dataclass(frozen=True, slots=True)
class Ack:
    """A command sent, and what the robot said: ``by`` the services that acknowledged it (sorted; empty when the
    call did not wait), ``detail`` how the first of them did, ``health`` the acknowledging health message (a task:
    the supervisor's), ``state`` the observed state in which ``reach(settle=True)`` settled."""

    seq: int
    command: Command | None
    by: tuple[str, ...] = ()
    detail: str = ""
    health: T.Health | None = None
    state: T.PlantState | None = None


class Probe(Protocol):
    @property
    def done(self) -> bool: ...

    def feed(self, message: Any) -> None: ...


class AckWatch:
    """Waits for the robot's word on one command; register it before publishing (a refusal follows within ms).

    ``need``: the services that must acknowledge an impedance command (``None``: any one axis worker); a task
    needs the supervisor. The first verdict stands; a refusal that comes later (a re-sent command the axes now
    refuse) is still kept in ``refusal`` for a keep-alive to see."""

    def __init__(self, prepared: Prepared, robot: str, need: frozenset[str] | None = None) -> None:
        self.prepared = prepared
        self.seq = prepared.seq
        self.key = prepared.key(robot)
        self.is_task = prepared.kind.name == "task"
        self.need = frozenset({"supervisor"}) if self.is_task else need
        self.acked: dict[str, str] = {}  # service -> how it acknowledged, in arrival order
        self.health: T.Health | None = None
        self.refusal: T.ErrorReport | None = None
        self.verdict: str | None = None  # "accepted" or "refused", the first that came

    @property
    def done(self) -> bool:
        return self.verdict is not None

    def feed(self, message: Any) -> None:
        if isinstance(message, T.ErrorReport):
            if message.seq == self.seq and message.key == self.key:
                self.refusal = message
                self.verdict = self.verdict or "refused"
        elif isinstance(message, T.Health):
            self._on_health(message)
        elif isinstance(message, T.AxisEffort) and not self.is_task and message.cmd_seq == self.seq:
            self._ack(f"axis{message.axis}", f"in force: axis{message.axis}'s effort for state {message.seq} used it")

    def _on_health(self, h: T.Health) -> None:
        if self.is_task:
            later = self.prepared.own_seq and h.task_seq > self.seq  # ours came before it: it was taken
            if h.service == "supervisor" and (h.task_seq == self.seq or later):
                self.health = h
                self._ack(h.service, f"task_seq {h.task_seq} in the supervisor's health ({h.status}: {h.detail})")
        elif h.service.startswith("axis") and h.cmd_seq == self.seq:
            self.health = self.health or h
            self._ack(h.service, f"cmd_seq {self.seq} in {h.service}'s health ({h.status}: {h.detail})")

    def _ack(self, service: str, detail: str) -> None:
        self.acked.setdefault(service, detail)
        complete = bool(self.acked) if self.need is None else self.need <= self.acked.keys()
        if complete:
            self.verdict = self.verdict or "accepted"

    def result(self) -> Ack:
        """The :class:`Ack` once accepted; raises :class:`Refused` (with the service's reason) once refused."""
        if self.verdict == "refused" and self.refusal is not None:
            r = self.refusal
            raise Refused(r.reason, service=r.service, seq=self.seq, key=self.key)
        first = next(iter(self.acked.values()), "")
        return Ack(self.seq, self.prepared.message, tuple(sorted(self.acked)), first, self.health)


class Settle:
    """Done when the observed end-point stayed within ``tol_m`` of ``target`` and slower than ``speed_mps`` for
    ``settle_time_s`` of the plant's simulated time (the supervisor's own test for a reached target)."""

    def __init__(self, target: T.Vec3, tol_m: float, speed_mps: float, settle_time_s: float = 0.2) -> None:
        self.target, self.tol_m, self.speed_mps, self.settle_time_s = target, tol_m, speed_mps, settle_time_s
        self.last: T.PlantState | None = None
        self.state: T.PlantState | None = None  # the state in which it settled
        self._since: float | None = None

    @property
    def done(self) -> bool:
        return self.state is not None

    def feed(self, message: Any) -> None:
        if not isinstance(message, T.PlantState) or self.done:
            return
        self.last = message
        if settled(message, self.target, self.tol_m, self.speed_mps):
            if self._since is None or message.t_s < self._since:  # (a restarted plant's clock starts again)
                self._since = message.t_s
            if message.t_s - self._since >= self.settle_time_s:
                self.state = message
        else:
            self._since = None


def distance_m(state: T.PlantState, target: T.Vec3) -> float:
    return math.dist(state.x, target)


def speed_mps(state: T.PlantState) -> float:
    return math.hypot(*state.v)


def settled(state: T.PlantState, target: T.Vec3, tol_m: float, max_speed_mps: float) -> bool:
    return distance_m(state, target) < tol_m and speed_mps(state) < max_speed_mps


class NextState:
    def __init__(self) -> None:
        self.state: T.PlantState | None = None

    @property
    def done(self) -> bool:
        return self.state is not None

    def feed(self, message: Any) -> None:
        if isinstance(message, T.PlantState) and self.state is None:
            self.state = message


class NextHealth:
    """The next health message of ``service`` for which ``condition`` holds (any, without one)."""

    def __init__(self, service: str, condition: Callable[[T.Health], bool] | None = None) -> None:
        self.service, self.condition = service, condition
        self.health: T.Health | None = None

    @property
    def done(self) -> bool:
        return self.health is not None

    def feed(self, message: Any) -> None:
        if (isinstance(message, T.Health) and self.health is None and message.service == self.service
                and (self.condition is None or self.condition(message))):
            self.health = message


class View:
    """What a client knows of one robot: the latest observed state, each service's latest health, who is alive,
    the latest deadline report; and the probes waiting on what comes next. Not thread-safe: a front feeds it from
    one thread at a time (the sync :class:`~marble.client.Robot` under its lock, the async one on its loop)."""

    def __init__(self, robot: str) -> None:
        self.robot = robot
        self.state: T.PlantState | None = None
        self.health: dict[str, T.Health] = {}
        self.alive: dict[str, bool] = {}
        self.deadline: T.DeadlineReport | None = None
        self.heard = False  # something of this robot arrived: the way back to the client works
        self.ignored = 0  # samples that did not decode
        self.probes: list[Probe] = []
        self._decoders: dict[str, Decoder[Any]] = {
            keys.observe(robot): Decoder(T.PlantState),
            keys.error(robot): Decoder(T.ErrorReport),
            keys.deadline(robot): Decoder(T.DeadlineReport),
        }
        self._health = Decoder(T.Health)
        self._effort = Decoder(T.AxisEffort)
        self._health_prefix, self._effort_prefix = keys.health(robot, ""), keys.effort(robot, "")

    def standing_keys(self) -> tuple[str, ...]:
        """What a client subscribes to for as long as it is open (``effort/*``, 3 kHz, only while it waits)."""
        return (keys.observe(self.robot), keys.health(self.robot, "*"), keys.error(self.robot),
                keys.deadline(self.robot))

    def efforts_key(self) -> str:
        return keys.effort(self.robot, "*")

    def on_sample(self, sample: Sample) -> Any:
        """Decode, remember and feed the probes; returns the message (``None`` if it did not decode)."""
        key = sample.key
        decoder = self._decoders.get(key)
        if decoder is None:
            if key.startswith(self._health_prefix):
                decoder = self._health
            elif key.startswith(self._effort_prefix):
                decoder = self._effort
            else:
                return None
        try:
            msg = decoder.decode(sample.payload, sample.encoding)
        except Rejected:
            self.ignored += 1
            return None
        self.heard = True
        if isinstance(msg, T.PlantState):
            self.state = msg
        elif isinstance(msg, T.Health):
            self.health[msg.service] = msg
        elif isinstance(msg, T.DeadlineReport):
            self.deadline = msg
        for probe in self.probes:
            probe.feed(msg)
        return msg

    def on_alive(self, key: str, alive: bool) -> None:
        self.heard = True
        self.alive[key.rsplit("/", 1)[-1]] = alive

    def alive_services(self) -> list[str]:
        return sorted(name for name, alive in self.alive.items() if alive)

    def ack_watch(self, prepared: Prepared) -> AckWatch:
        """A watch for ``prepared``'s answer; an impedance command needs every axis worker alive now."""
        axes = frozenset(n for n in self.alive_services() if n.startswith("axis"))
        return AckWatch(prepared, self.robot, axes or None)

    def status(self) -> dict[str, Any]:
        return {"robot": self.robot, "alive": self.alive_services(), "health": dict(sorted(self.health.items())),
                "deadline": self.deadline, "state": self.state}


# --- what to say when the time runs out -------------------------------------------------------------------


def _alive(view: View) -> str:
    return f"services alive on {view.robot}: {', '.join(view.alive_services()) or 'none'}"


def _is_it_up(view: View, where: str) -> str:
    return f"is marble up running with --robot {view.robot} and is --connect its router ({where})?"


def no_ack(watch: AckWatch, view: View, timeout_s: float, where: str) -> str:
    """What was and was not heard while waiting for ``watch``'s answer."""
    if watch.is_task:
        sup = view.health.get("supervisor")
        if sup is None and not view.alive.get("supervisor"):
            return (f"no health from the supervisor at all within {timeout_s:g} s: {_is_it_up(view, where)} "
                    f"({_alive(view)})")
        last = f"; its last health: {sup.status}, {sup.detail!r}, task_seq {sup.task_seq}" if sup else ""
        return (f"the supervisor is alive but did not acknowledge task {watch.seq} within {timeout_s:g} s"
                f"{last} ({_alive(view)})")
    axes = sorted(n for n in {*view.health, *view.alive_services()} if n.startswith("axis"))
    if not axes:
        return (f"no health from any axis worker at all within {timeout_s:g} s: {_is_it_up(view, where)} "
                f"({_alive(view)})")
    missing = sorted(watch.need - watch.acked.keys()) if watch.need is not None else axes
    return (f"{', '.join(missing)} did not acknowledge impedance command {watch.seq} within {timeout_s:g} s "
            f"(acknowledged by {', '.join(sorted(watch.acked)) or 'none'}; {_alive(view)})")


def no_state(view: View, timeout_s: float, where: str) -> str:
    if not view.heard:
        return f"nothing heard from robot {view.robot} at all within {timeout_s:g} s: {_is_it_up(view, where)}"
    return (f"no observed state on {keys.observe(view.robot)} within {timeout_s:g} s: is the plant running? "
            f"({_alive(view)})")


def no_health(view: View, service: str, timeout_s: float, where: str, conditional: bool) -> str:
    if not view.heard:
        return f"nothing heard from robot {view.robot} at all within {timeout_s:g} s: {_is_it_up(view, where)}"
    what = "no health that met the condition" if conditional and service in view.health else "no health"
    return f"{what} from {service} within {timeout_s:g} s ({_alive(view)})"


def not_settled(settle: Settle, seq: int, view: View, timeout_s: float, where: str) -> str:
    st = settle.last
    if st is None:
        return f"task {seq} sent, but {no_state(view, timeout_s, where)}"
    return (f"task {seq} acknowledged, but the end-point did not settle within {settle.tol_m:g} m of "
            f"{tuple(settle.target)} (slower than {settle.speed_mps:g} m/s) in {timeout_s:g} s: it is "
            f"{distance_m(st, settle.target):.3f} m away at {speed_mps(st):.3f} m/s (simulated t = {st.t_s:.2f} s)")
