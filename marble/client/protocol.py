"""The client's commands, pure: sequence numbers, building and checking a command, its bytes.

No bus, no threads, no clock (the time comes in as an argument): :class:`~marble.client.Robot`,
:class:`~marble.client.AsyncRobot` and ``marble send`` share this, and :mod:`marble.client.answers` matches the
robot's answers to what was sent.

A command is checked here with the receivers' own code (:mod:`marble.messages.validate` through the typed
decoder of :mod:`marble.messages.codec`), so a command the robot would refuse raises :class:`Refused`, with the
reason the robot would give, before anything is sent. What cannot be checked here: the axis workers' energy bound
(it needs the arm's state when the command arrives) and an envelope the robot was started with (``marble up
--envelope``) unless the same :class:`~marble.messages.validate.Envelope` is given to the client.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Literal, SupportsFloat

import msgspec

from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import JSON, MSGPACK, Decoder, encode, encode_json, is_json
from marble.messages.validate import Envelope, Rejected, check_impedance, check_task

Command = T.ImpedanceCommand | T.TaskCommand
Vec3Like = Iterable[SupportsFloat]


class Refused(ValueError):
    """A command refused, with ``reason``, the text a human can act on (also ``str(exc)``).

    ``service`` is who refused it (``"axis0"``, ``"supervisor"``, ...) or ``""`` when the client's own checks
    refused it and nothing was sent. ``seq`` is the command's sequence number, ``key`` where it was published."""

    def __init__(self, reason: str, *, service: str = "", seq: int = -1, key: str = "") -> None:
        super().__init__(reason)
        self.reason = reason
        self.service = service
        self.seq = seq
        self.key = key

    @property
    def sent(self) -> bool:
        """Was the command published (and refused by the robot), or refused before sending?"""
        return self.service != ""


@dataclass(frozen=True, slots=True)
class CommandKind:
    """A command a client may send: its message type, key, the receivers' checks and who acknowledges it."""

    name: Literal["impedance", "task"]
    type: type[T.ImpedanceCommand] | type[T.TaskCommand]
    key: Callable[[str], str]
    check: Callable[[Any, float, Envelope], None]  # (message, receiver's now_s, envelope): the receiver's checks
    ack_field: Literal["cmd_seq", "task_seq"]  # the Health field that echoes the accepted seq
    ack_service: str  # prefix of the services whose Health acknowledges it


KINDS: dict[str, CommandKind] = {
    "impedance": CommandKind("impedance", T.ImpedanceCommand, keys.impedance,
                             lambda m, now, env: check_impedance(m, env, now_s=now), "cmd_seq", "axis"),
    "task": CommandKind("task", T.TaskCommand, keys.task, lambda m, now, env: check_task(m, env, now_s=now),
                        "task_seq", "supervisor"),
}
IMPEDANCE, TASK = KINDS["impedance"], KINDS["task"]


def kind_of(message: Command) -> CommandKind:
    return IMPEDANCE if isinstance(message, T.ImpedanceCommand) else TASK


def time_seq(now_s: float) -> int:
    """Microseconds since the epoch: below 2**53 until the year 2255, so exact in JavaScript and in a float64."""
    return int(now_s * 1e6)


def next_seq(last: int, now_s: float) -> int:
    """The next sequence number after ``last``: ``max(last + 1, microseconds since the epoch)``.

    It increases with every command of one client, and a client started later (or ``marble send``, which uses the
    time alone) starts above every seq an earlier one sent, as long as it sent fewer than a million per second: so
    a later run's seqs never collide with an earlier one's, and a receiver's "newest seq" is the newest command."""
    return max(last + 1, time_seq(now_s))


def vec3(name: str, value: Vec3Like) -> T.Vec3:
    """``value`` as three floats (m, world frame), or :class:`Refused` saying what was wrong."""
    try:
        items = [float(v) for v in value]
    except (TypeError, ValueError):
        raise Refused(f"{name} must be 3 numbers (x, y, z), got {value!r}") from None
    if len(items) != 3:
        raise Refused(f"{name} must be 3 numbers (x, y, z) in metres, world frame; got {len(items)}: {items}")
    return (items[0], items[1], items[2])


@dataclass(frozen=True, slots=True)
class Prepared:
    """A command ready to publish: its kind, ``seq`` and the checked message (``None`` when sent unchecked, as
    ``marble send --no-check`` does: then ``data`` is what goes out). ``own_seq``: the client chose the seq (a later
    acknowledgement of a task then also counts, see :class:`marble.client.answers.AckWatch`)."""

    kind: CommandKind
    seq: int
    message: Command | None
    data: dict[str, Any] | None = None
    own_seq: bool = True

    def key(self, robot: str) -> str:
        return self.kind.key(robot)

    def payload(self, encoding: str = MSGPACK) -> bytes:
        """The bytes to publish: the checked message (all fields), or the data as given when unchecked."""
        if self.message is not None:
            return encode_json(self.message) if is_json(encoding) else encode(self.message)
        return msgspec.json.encode(self.data) if is_json(encoding) else msgspec.msgpack.encode(self.data)

    def restamped(self, now_s: float) -> Prepared:
        """The same command, same seq (a receiver refreshes its time to live), with ``stamp_s = now_s``."""
        data = None if self.data is None else {**self.data, "stamp_s": now_s}
        msg = None if self.message is None else msgspec.structs.replace(self.message, stamp_s=now_s)
        return Prepared(self.kind, self.seq, msg, data, self.own_seq)


def checked(message: Command, now_s: float, envelope: Envelope = Envelope()) -> Command:
    """``message`` as a receiver decodes it (types, bounds, finiteness: a Struct built in Python is not validated)
    and checks it (:mod:`marble.messages.validate`); :class:`Refused` with the receiver's reason otherwise."""
    kind = kind_of(message)
    decoder: Decoder[Any] = Decoder(kind.type, lambda m: kind.check(m, now_s, envelope))
    try:
        return decoder.decode(encode(message))
    except Rejected as exc:
        raise Refused(str(exc), seq=message.seq) from None
    except (TypeError, ValueError) as exc:  # not encodable at all (e.g. a numpy array in a field)
        raise Refused(f"{type(message).__name__} cannot be encoded: {exc}", seq=message.seq) from None


def prepare_message(message: Command, seq: int, now_s: float, envelope: Envelope = Envelope()) -> Prepared:
    """``message`` with the client's ``seq`` and ``stamp_s = now_s``, checked."""
    msg = checked(msgspec.structs.replace(message, seq=seq, stamp_s=now_s), now_s, envelope)
    return Prepared(kind_of(msg), seq, msg)


TASK_PARAMETERS = frozenset({"force_tol_n", "position_tol_m", "velocity_tol_mps", "admittance", "weight",
                             "speed_limit_mps"})


def task_command(kind: T.TaskKind, target: Vec3Like, seq: int, now_s: float, envelope: Envelope = Envelope(),
                 **params: float | None) -> Prepared:
    """A checked :class:`~marble.messages.types.TaskCommand` (``params``: ``force_tol_n``, ``position_tol_m``,
    ``velocity_tol_mps``, ``admittance``, ``weight``, ``speed_limit_mps``)."""
    unknown = set(params) - TASK_PARAMETERS
    if unknown:
        raise TypeError(f"{kind}: unknown parameter(s) {sorted(unknown)}; a task takes {sorted(TASK_PARAMETERS)}")
    task = T.TaskCommand(seq=seq, stamp_s=now_s, kind=kind, target=vec3("target", target))
    task = msgspec.structs.replace(task, **{n: None if v is None else float(v) for n, v in params.items()})
    return Prepared(TASK, seq, checked(task, now_s, envelope))


def prepare(kind: CommandKind, text: str | bytes, now_s: float, *, check: bool = True,
            envelope: Envelope = Envelope()) -> Prepared:
    """A command from JSON text (``marble send``): ``seq`` (microseconds since the epoch) and ``stamp_s`` (now) are
    filled in when absent, then the receivers' checks run (``check=False``: sent as given).

    Raises :class:`Refused` with the reason a receiver would give (nothing may then be sent)."""
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise Refused(f"the {kind.name} command is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise Refused(f"a {kind.name} command is a JSON object {{...}}, got {type(data).__name__}")
    own_seq = "seq" not in data
    data.setdefault("seq", time_seq(now_s))
    data.setdefault("stamp_s", now_s)
    seq = data["seq"] if isinstance(data["seq"], int) and not isinstance(data["seq"], bool) else -1
    if not check:
        return Prepared(kind, seq, None, data, own_seq)
    decoder: Decoder[Any] = Decoder(kind.type, lambda m: kind.check(m, now_s, envelope))
    try:
        message = decoder.decode(msgspec.json.encode(data), JSON)
    except Rejected as exc:
        raise Refused(str(exc), seq=seq) from None
    return Prepared(kind, message.seq, message, data, own_seq)


def keep_alive_period(message: Command | None, period_s: float | None) -> float:
    """How often to re-send: ``period_s``, else half the command's ``ttl_s`` (a task: every second)."""
    if period_s is not None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be a finite number > 0, got {period_s}")
        return period_s
    if isinstance(message, T.ImpedanceCommand):
        return message.ttl_s / 2.0
    return 1.0
