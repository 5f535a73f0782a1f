"""The wire seen from a client: build and check a command, publish it, hear the robot's answer; echo a key.

Everything here is what a client in any language does with a zenoh binding (see ``schemas/README.md``):

1. subscribe to ``marble/<robot>/error`` and the acknowledgements *before* publishing;
2. publish the command (msgpack, or JSON with the encoding ``application/json``) on its key;
3. the answer is the first of: an :class:`~marble.messages.types.ErrorReport` whose ``seq`` and ``key`` are the
   command's (rejected, with the reason), or an acknowledgement carrying the command's ``seq`` (accepted):
   ``AxisEffort.cmd_seq`` on ``marble/<robot>/effort/<axis>`` (the command is in force in the control loop) or
   ``Health.cmd_seq`` of an axis worker for an impedance command, ``Health.task_seq`` of the supervisor for a
   task. Health comes at ~2 Hz, so an answer takes up to ~0.5 s when the plant is not running.

Only the bus interface is used (no zenoh import), so all of it runs on a ``MemoryBus`` in tests.
"""

from __future__ import annotations

import base64
import json
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import msgspec

from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import JSON, MSGPACK, Decoder, encode, encode_json, is_json
from marble.messages.validate import Rejected, check_impedance, check_task
from marble.runtime.bus import BoundedQueue, Bus, Sample, Subscription
from marble.runtime.memory import key_expr_matches

Command = T.ImpedanceCommand | T.TaskCommand


@dataclass(frozen=True, slots=True)
class CommandKind:
    """A command a client may send: its message type, key, the receivers' checks and who acknowledges it."""

    name: str
    type: type[T.ImpedanceCommand] | type[T.TaskCommand]
    key: Callable[[str], str]
    check: Callable[[Any, float], None]  # (message, receiver's now_s): the same checks the receiver runs
    ack_field: Literal["cmd_seq", "task_seq"]  # the Health field that echoes the accepted seq
    ack_service: str  # prefix of the services whose Health acknowledges it


KINDS: dict[str, CommandKind] = {
    "impedance": CommandKind("impedance", T.ImpedanceCommand, keys.impedance,
                             lambda m, now: check_impedance(m, now_s=now), "cmd_seq", "axis"),
    "task": CommandKind("task", T.TaskCommand, keys.task, lambda m, now: check_task(m, now_s=now),
                        "task_seq", "supervisor"),
}


def default_seq(now_s: float) -> int:
    """Microseconds since the epoch: increases between commands and stays below 2**53 (exact in JavaScript)."""
    return int(now_s * 1e6)


@dataclass(frozen=True, slots=True)
class Prepared:
    kind: CommandKind
    seq: int
    data: dict[str, Any]  # the command as given, with seq and stamp_s filled in
    message: Command | None  # the decoded, checked message (None when local checks were skipped)

    def payload(self, encoding: str = MSGPACK) -> bytes:
        """The bytes to publish: the checked message (all fields), or the data as given when unchecked."""
        if self.message is not None:
            return encode_json(self.message) if is_json(encoding) else encode(self.message)
        return msgspec.json.encode(self.data) if is_json(encoding) else msgspec.msgpack.encode(self.data)

    def restamped(self, now_s: float) -> Prepared:
        """The same command (same seq: a receiver refreshes its time-to-live) with ``stamp_s = now_s``."""
        data = {**self.data, "stamp_s": now_s}
        msg = msgspec.structs.replace(self.message, stamp_s=now_s) if self.message is not None else None
        return Prepared(self.kind, self.seq, data, msg)


def prepare(kind: CommandKind, text: str | bytes, now_s: float, *, check: bool = True) -> Prepared:
    """Parse a command from JSON, fill ``seq`` and ``stamp_s`` if absent, and run the receivers' checks.

    Raises :class:`Rejected` with the reason a receiver would give (nothing may then be sent)."""
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise Rejected(f"the {kind.name} command is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise Rejected(f"a {kind.name} command is a JSON object {{...}}, got {type(data).__name__}")
    data.setdefault("seq", default_seq(now_s))
    data.setdefault("stamp_s", now_s)
    seq = data["seq"] if isinstance(data["seq"], int) and not isinstance(data["seq"], bool) else -1
    if not check:
        return Prepared(kind, seq, data, None)
    decoder = Decoder(kind.type, lambda m: kind.check(m, now_s))
    message = decoder.decode(msgspec.json.encode(data), JSON)
    return Prepared(kind, message.seq, data, message)


@dataclass(frozen=True, slots=True)
class Answer:
    result: Literal["accepted", "rejected", "timeout"]
    detail: str
    service: str = ""


class AnswerWatch:
    """Listens for the robot's first word on one command: its ErrorReport or its acknowledgement.

    Create it before publishing (the error report follows the command within milliseconds)."""

    def __init__(self, bus: Bus, robot: str, kind: CommandKind, seq: int) -> None:
        self.kind, self.seq = kind, seq
        self.command_key = kind.key(robot)
        self.alive: set[str] = set()
        self.heard = threading.Event()  # some message of this robot arrived: the path back to us works
        self._answer: Answer | None = None
        self._answered = threading.Event()
        self._lock = threading.Lock()
        self._errors = Decoder(T.ErrorReport)
        self._health = Decoder(T.Health)
        self._efforts = Decoder(T.AxisEffort)
        self._subs: list[Subscription] = [
            bus.subscribe(keys.error(robot), self._on_error),
            bus.subscribe(keys.health(robot, "*"), self._on_health),
            bus.watch_liveliness(keys.alive(robot, "*"), self._on_alive),
        ]
        if kind.name == "impedance":
            self._subs.append(bus.subscribe(keys.effort(robot, "*"), self._on_effort))

    def _answer_once(self, answer: Answer) -> None:
        with self._lock:
            if self._answer is None:
                self._answer = answer
                self._answered.set()

    def _decode(self, decoder: Decoder[Any], s: Sample) -> Any:
        self.heard.set()
        try:
            return decoder.decode(s.payload, s.encoding)
        except Rejected:
            return None

    def _on_error(self, s: Sample) -> None:
        report = self._decode(self._errors, s)
        if report is not None and report.seq == self.seq and report.key == self.command_key:
            self._answer_once(Answer("rejected", report.reason, report.service))

    def _on_health(self, s: Sample) -> None:
        h = self._decode(self._health, s)
        if h is None or not h.service.startswith(self.kind.ack_service):
            return
        if getattr(h, self.kind.ack_field) == self.seq:
            self._answer_once(Answer("accepted", f"{self.kind.ack_field} {self.seq} in {h.service}'s health "
                                                 f"({h.status}: {h.detail})", h.service))

    def _on_effort(self, s: Sample) -> None:
        e = self._decode(self._efforts, s)
        if e is not None and e.cmd_seq == self.seq:
            self._answer_once(Answer("accepted", f"in force: axis{e.axis}'s effort for state {e.seq} used it",
                                     f"axis{e.axis}"))

    def _on_alive(self, key: str, alive: bool) -> None:
        self.heard.set()
        name = key.rsplit("/", 1)[-1]
        with self._lock:
            (self.alive.add if alive else self.alive.discard)(name)

    def wait(self, timeout_s: float) -> Answer | None:
        self._answered.wait(max(0.0, timeout_s))
        return self._answer

    @property
    def answer(self) -> Answer | None:
        return self._answer

    def close(self) -> None:
        subs, self._subs = self._subs, []
        for s in subs:
            s.close()


def send(bus: Bus, robot: str, prepared: Prepared, *, encoding: str = MSGPACK, timeout_s: float = 3.0,
         settle_s: float = 1.0, repeat_for_s: float = 0.0, rate_hz: float = 50.0,
         clock: Callable[[], float] = time.time) -> Answer:
    """Publish ``prepared`` on its key and return the robot's answer (or a timeout).

    ``settle_s``: wait up to this long for the first sign of the robot (a liveliness token or a message) before
    publishing, so the subscriptions are in place when the answer comes. ``repeat_for_s``: keep re-sending the
    command (same seq, fresh stamp_s) at ``rate_hz`` for that long, to keep it within its time-to-live."""
    watch = AnswerWatch(bus, robot, prepared.kind, prepared.seq)
    try:
        if watch.heard.wait(settle_s):
            time.sleep(0.05)  # the subscriptions above were declared with the liveliness watch: let them spread
        pub = bus.publisher(watch.command_key)
        try:
            start = time.monotonic()
            pub.put(prepared.payload(encoding), encoding=encoding)
            period = 1.0 / rate_hz
            next_send = start + period
            while (now := time.monotonic()) - start < repeat_for_s:
                if watch.answer is not None:
                    if watch.answer.result == "rejected":
                        break
                    watch.close()  # answered: stop listening (effort/* alone is 3 kHz) while re-sending
                if next_send > now:
                    if watch.answer is None:
                        watch.wait(next_send - now)
                    else:
                        time.sleep(next_send - now)
                    continue
                pub.put(prepared.restamped(clock()).payload(encoding), encoding=encoding)
                next_send += period
            answer = watch.wait(timeout_s - (time.monotonic() - start))  # timeout_s counts from the first put
        finally:
            pub.close()
        if answer is not None:
            return answer
        seen = ", ".join(sorted(watch.alive)) or "none"
        return Answer("timeout", f"no answer within {timeout_s:g} s (services alive on {robot}: {seen}); "
                                 "is marble running? marble status")
    finally:
        watch.close()


# --- marble echo ------------------------------------------------------------------------------------------

_PATTERNS = tuple((re.sub(r"<[^>]+>", "*", k.pattern), k.message) for k in keys.TABLE if k.message is not None)
_DECODERS: dict[type, Decoder[Any]] = {}


def message_type(key: str) -> type[msgspec.Struct] | None:
    """The message type published on the concrete ``key``, if it is one of marble's keys."""
    for pattern, message in _PATTERNS:
        if key_expr_matches(pattern, key):
            return message
    return None


def describe(sample: Sample) -> dict[str, Any]:
    """A JSON-able view of one sample: the typed message if the key is known and it decodes, else the generic
    msgpack/JSON value, else the raw bytes in base64."""
    out: dict[str, Any] = {"key": sample.key, "encoding": sample.encoding, "bytes": len(sample.payload)}
    mtype = message_type(sample.key)
    if mtype is not None:
        decoder = _DECODERS.setdefault(mtype, Decoder(mtype))
        try:
            out["type"] = mtype.__name__
            out["message"] = msgspec.to_builtins(decoder.decode(sample.payload, sample.encoding))
            return out
        except Rejected as exc:
            out["error"] = str(exc)
    try:
        value = (msgspec.json.decode if is_json(sample.encoding) else msgspec.msgpack.decode)(sample.payload)
        out["data"] = msgspec.to_builtins(value)
    except (msgspec.MsgspecError, TypeError, ValueError):
        out["raw_base64"] = base64.b64encode(sample.payload).decode()
    if sample.attachment is not None:
        out["attachment_base64"] = base64.b64encode(sample.attachment).decode()
    return out


def echo(bus: Bus, key_expr: str, out: Callable[[str], None], *, count: int | None = None,
         duration_s: float | None = None) -> tuple[int, int]:
    """Print each sample on ``key_expr`` as one JSON line until ``count`` samples or ``duration_s`` seconds.

    Returns (printed, dropped): a bounded buffer drops the oldest samples when printing falls behind."""
    queue: BoundedQueue[Sample] = BoundedQueue(4096)
    sub = bus.subscribe(key_expr, queue)
    printed = 0
    end = None if duration_s is None else time.monotonic() + duration_s
    try:
        while count is None or printed < count:
            left = 0.5 if end is None else end - time.monotonic()
            if left <= 0:
                break
            sample = queue.get(min(left, 0.5))
            if sample is not None:
                out(msgspec.json.encode(describe(sample)).decode())
                printed += 1
    finally:
        sub.close()
    return printed, queue.dropped
