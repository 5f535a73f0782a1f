"""Where bytes enter a service: decode, and on failure count, report with a reason, and drop.

Every subscriber of every service decodes through its service's :class:`Boundary`. A rejected message is
counted (per key), reported on ``marble/<robot>/error`` as an :class:`~marble.messages.types.ErrorReport`, and
dropped: it never reaches the core and never replaces a good command.

Real-time inputs (states, efforts) use :class:`HotDecoder`: on success it costs what a bare typed msgspec
decode costs plus one version compare; the full :class:`~marble.messages.codec.Decoder` (payload limit, JSON,
the reason) runs only for a message that fails, which is rare.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any, Generic, TypeVar

import msgspec

from marble.messages import types as T
from marble.messages.codec import MAX_PAYLOAD_BYTES, SHAPE_CHECKS, Decoder, encode
from marble.messages.validate import Rejected

M = TypeVar("M", bound=msgspec.Struct)
_VERSION = T.VERSION


class Boundary:
    """One per service. ``decode`` returns the message, or ``None`` after reporting why it was dropped.

    Thread-safe: bus callbacks of several subscriptions may reject at once; each rejection is counted once and
    its report carries the service's running count.
    """

    def __init__(self, service: str, report: Callable[[bytes], None] | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        self.service = service
        self._report = report
        self._clock = clock
        self._lock = threading.RLock()  # held while reporting: a memory bus delivers within the put
        self.rejected = 0
        self.rejected_by_key: Counter[str] = Counter()
        self.last_reason = ""

    def counts(self) -> tuple[int, dict[str, int]]:
        """(rejected so far, per key), read consistently."""
        with self._lock:
            return self.rejected, dict(self.rejected_by_key)

    def decode(self, decoder: Decoder[M], key: str, payload: bytes, encoding: str) -> M | None:
        try:
            return decoder.decode(payload, encoding)
        except Rejected as exc:
            reason = str(exc)
        except Exception as exc:  # e.g. msgspec raises UnicodeDecodeError for invalid UTF-8
            reason = f"undecodable {decoder.type.__name__}: {type(exc).__name__}: {exc}"
        self.reject(key, reason, peek_seq(payload))
        return None

    def reject(self, key: str, reason: str, seq: int = -1) -> None:
        with self._lock:  # reports go out in the order of their counts (a receiver can see one that was lost)
            self.rejected += 1
            self.rejected_by_key[key] += 1
            self.last_reason = reason
            if self._report is not None:
                report = T.ErrorReport(stamp_s=self._clock(), service=self.service, key=key[:1024],
                                       reason=reason[:1024], count=self.rejected, seq=seq)
                self._report(encode(report))


class HotDecoder(Generic[M]):
    """Decoding for the real-time path: ``decode(key, payload, encoding)`` -> message or ``None`` (reported).

    The fast path is one typed msgpack decode (msgspec's constraints: finite floats, fixed lengths, axis range)
    and a version compare. Anything else (undecodable, invalid, JSON, too large) goes through the full
    :class:`Decoder` of the same type, which gives the reason; the message is then counted and reported by the
    boundary, or accepted (a valid JSON message).
    """

    __slots__ = ("_boundary", "_check", "_fast", "_full")

    def __init__(self, boundary: Boundary, message_type: type[M]) -> None:
        self._boundary = boundary
        self._fast: Callable[[bytes], Any] = msgspec.msgpack.Decoder(message_type).decode
        self._full = Decoder(message_type)
        self._check = SHAPE_CHECKS.get(message_type)  # e.g. one number per axis in each of a state's vectors

    def decode(self, key: str, payload: bytes, encoding: str) -> M | None:
        if len(payload) <= MAX_PAYLOAD_BYTES:
            try:
                msg = self._fast(payload)
                if msg.version == _VERSION:
                    if self._check is not None:
                        self._check(msg)
                    return msg
            except Exception:  # the full decoder says why
                pass
        return self._boundary.decode(self._full, key, payload, encoding)


class ErrorTally:
    """Counts the rejections of every service from the error reports on ``marble/<robot>/error`` (the run report).

    Per service it follows the running ``count`` of the reports, not their number: a report lost on the way
    (publishers drop rather than block) is still counted, and a count that starts again is a restarted process
    whose previous total is kept. Per key it counts the reports received. Own reports (``service == own``) are
    skipped: the owner adds its own boundary's count. Undecodable samples on the error key are rejected through
    the owner's boundary like any other input.
    """

    def __init__(self, boundary: Boundary, own: str) -> None:
        self._boundary = boundary
        self._own = own
        self._decoder = Decoder(T.ErrorReport)
        self._lock = threading.Lock()
        self._count: dict[str, int] = {}  # the running count of each service's current process
        self._banked: Counter[str] = Counter()  # the totals of its earlier processes
        self.by_key: Counter[str] = Counter()
        self.last_reason: dict[str, str] = {}

    def on_sample(self, key: str, payload: bytes, encoding: str) -> None:
        report = self._boundary.decode(self._decoder, key, payload, encoding)
        if report is None or report.service == self._own:
            return
        with self._lock:
            previous = self._count.get(report.service, 0)
            if report.count <= previous:  # counts only grow within one process: this is a new one
                self._banked[report.service] += previous
            self._count[report.service] = report.count
            self.by_key[report.key] += 1
            self.last_reason[report.service] = report.reason

    def last_reasons(self) -> dict[str, str]:
        """Per service, the reason of its last rejection (the owner's own boundary included)."""
        with self._lock:
            reasons = dict(self.last_reason)
        if self._boundary.last_reason:
            reasons[self._own] = self._boundary.last_reason
        return reasons

    def totals(self) -> tuple[dict[str, int], dict[str, int]]:
        """(rejected per service, rejected per key), the owner's own boundary included."""
        with self._lock:
            by_service = {s: c + self._banked[s] for s, c in self._count.items()}
            by_key = Counter(self.by_key)
        own, own_by_key = self._boundary.counts()
        if own:
            by_service[self._own] = own
            by_key.update(own_by_key)
        return by_service, dict(by_key)


class _SeqOnly(msgspec.Struct):
    seq: int = -1


_seq_decoder = msgspec.msgpack.Decoder(_SeqOnly)
_seq_json = msgspec.json.Decoder(_SeqOnly)


def peek_seq(payload: bytes) -> int:
    """Best effort: the ``seq`` of a rejected message, so a client can match the report to what it sent."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        return -1
    for dec in (_seq_decoder, _seq_json):
        try:
            return int(dec.decode(payload).seq)
        except Exception:  # best effort
            continue
    return -1
