"""Where bytes enter a service: decode, and on failure count, report with a reason, and drop."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from typing import TypeVar

import msgspec

from marble.messages import types as T
from marble.messages.codec import Decoder, encode
from marble.messages.validate import Rejected

M = TypeVar("M", bound=msgspec.Struct)


class Boundary:
    """One per service. ``decode`` returns the message, or ``None`` after reporting why it was dropped."""

    def __init__(self, service: str, report: Callable[[bytes], None] | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        self.service = service
        self._report = report
        self._clock = clock
        self.rejected = 0
        self.rejected_by_key: Counter[str] = Counter()
        self.last_reason = ""

    def decode(self, decoder: Decoder[M], key: str, payload: bytes, encoding: str) -> M | None:
        try:
            return decoder.decode(payload, encoding)
        except Rejected as exc:
            self.reject(key, str(exc), _peek_seq(payload))
            return None

    def reject(self, key: str, reason: str, seq: int = -1) -> None:
        self.rejected += 1
        self.rejected_by_key[key] += 1
        self.last_reason = reason
        if self._report is not None:
            report = T.ErrorReport(stamp_s=self._clock(), service=self.service, key=key[:1024],
                                   reason=reason[:1024], count=self.rejected, seq=seq)
            self._report(encode(report))


class _SeqOnly(msgspec.Struct):
    seq: int = -1


_seq_decoder = msgspec.msgpack.Decoder(_SeqOnly)
_seq_json = msgspec.json.Decoder(_SeqOnly)


def _peek_seq(payload: bytes) -> int:
    """Best effort: the ``seq`` of a rejected message, so a client can match the report to what it sent."""
    for dec in (_seq_decoder, _seq_json):
        try:
            return int(dec.decode(payload).seq)
        except (msgspec.DecodeError, ValueError, OverflowError):
            continue
    return -1
