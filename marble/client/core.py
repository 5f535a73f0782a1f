"""What :class:`~marble.client.Robot` and :class:`~marble.client.AsyncRobot` share, pure: the view of the robot,
the sequence numbers, building each task, callbacks, and the state of a kept-alive command. The two fronts differ
only in how they are fed (bus threads / the asyncio bridge) and how they wait (a condition / an event)."""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any, Generic, TypeVar

from marble.client.answers import Ack, AckWatch, View, no_ack
from marble.client.protocol import Command, Prepared, Refused, Vec3Like, next_seq, prepare_message, task_command
from marble.messages import types as T
from marble.messages.validate import Envelope

log = logging.getLogger("marble.client")
Item = TypeVar("Item")

DEFAULT_TIMEOUT_S = 3.0  # for an acknowledgement: health comes at ~2 Hz, an acceptance at once
SETTLE_TIMEOUT_S = 30.0  # the supervisor's own time limit for a target


class Core:
    """One client's view of one robot and its counter of sequence numbers (not thread-safe: see :class:`View`)."""

    def __init__(self, robot: str, envelope: Envelope, clock: Callable[[], float], where: str) -> None:
        self.robot = robot
        self.envelope = envelope
        self.clock = clock
        self.where = where  # the router's endpoints, for the messages
        self.view = View(robot)
        self.last_seq = -1

    def next_seq(self) -> int:
        self.last_seq = next_seq(self.last_seq, self.clock())
        return self.last_seq

    def prepare(self, command: Command | Prepared) -> Prepared:
        """A :class:`Prepared` command passes as it is; a message gets the next seq, a fresh stamp and the checks."""
        if isinstance(command, Prepared):
            return command
        if not isinstance(command, T.ImpedanceCommand | T.TaskCommand):
            raise TypeError(f"expected an ImpedanceCommand or a TaskCommand, got {type(command).__name__}")
        return prepare_message(command, self.next_seq(), self.clock(), self.envelope)

    def task(self, kind: T.TaskKind, target: Vec3Like, **params: float | None) -> Prepared:
        return task_command(kind, target, self.next_seq(), self.clock(), self.envelope, **params)

    def impedance(self, command: T.ImpedanceCommand | Prepared) -> Prepared:
        prepared = self.prepare(command)
        if prepared.kind.name != "impedance":
            raise TypeError("impedance() takes an ImpedanceCommand; send a task with reach(), hold(), ... or send()")
        return prepared

    def verdict(self, watch: AckWatch, done: bool, timeout_s: float) -> Ack:
        """The answer once a wait for ``watch`` ended: its :class:`Ack`, or :class:`Refused`, or ``TimeoutError``
        saying what was and was not heard."""
        if not done:
            raise TimeoutError(no_ack(watch, self.view, timeout_s, self.where))
        return watch.result()


class Registration:
    """What ``on_state`` returns: ``close()`` unsubscribes (idempotent)."""

    def __init__(self, owner: Callbacks[Any], callback: Callable[[Any], None]) -> None:
        self._owner, self.callback = owner, callback

    def close(self) -> None:
        self._owner.remove(self)

    def __enter__(self) -> Registration:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


class Callbacks(Generic[Item]):
    """Callbacks of one kind; adding and removing replace a tuple, so calling them needs no lock."""

    def __init__(self) -> None:
        self.registered: tuple[Registration, ...] = ()

    def add(self, callback: Callable[[Item], None]) -> Registration:
        reg = Registration(self, callback)
        self.registered = (*self.registered, reg)
        return reg

    def remove(self, reg: Registration) -> None:
        self.registered = tuple(r for r in self.registered if r is not reg)

    def call(self, item: Item) -> None:
        for reg in self.registered:
            try:
                reg.callback(item)
            except Exception:  # a caller's bug must not stop the client's feed
                log.exception("marble.client callback %r failed", reg.callback)


class HandleState:
    """A command sent: ``seq``, ``command`` (the checked message), ``ack`` (what the robot said; ``Ack.by`` is empty
    when the call did not wait). Kept alive (``period_s`` not ``None``), it is re-sent, same seq and a fresh
    ``stamp_s``, every ``period_s`` until ``close()``, until the client closes, or until the robot refuses a copy
    (``refused`` then says why); ``sent`` counts the copies."""

    def __init__(self, prepared: Prepared, watch: AckWatch, period_s: float | None) -> None:
        self.prepared = prepared
        self.seq = prepared.seq
        self.command = prepared.message
        self.period_s = period_s
        self.watch = watch
        self.ack = Ack(prepared.seq, prepared.message)
        self.sent = 1
        self.refused: Refused | None = None

    def refusal(self) -> Refused | None:
        """The robot's refusal of a copy, once one came (the re-sending then stops)."""
        r = self.watch.refusal
        if r is not None and self.refused is None:
            self.refused = Refused(r.reason, service=r.service, seq=self.seq, key=r.key)
        return self.refused
