"""Any sample of marble's keys as JSON-able data (``marble echo``), pure."""

from __future__ import annotations

import base64
import re
from typing import Any

import msgspec

from marble.messages import keys
from marble.messages.codec import Decoder, is_json
from marble.messages.validate import Rejected
from marble.runtime.bus import Sample
from marble.runtime.memory import key_expr_matches

_PATTERNS = tuple((re.sub(r"<[^>]+>", "*", k.pattern), k.message) for k in keys.TABLE if k.message is not None)
_DECODERS: dict[type, Decoder[Any]] = {}


def message_type(key: str) -> type[msgspec.Struct] | None:
    """The message type published on the concrete ``key``, if it is one of marble's keys."""
    for pattern, message in _PATTERNS:
        if key_expr_matches(pattern, key):
            return message
    return None


def describe(sample: Sample) -> dict[str, Any]:
    """A JSON-able view of one sample: ``key``, ``encoding``, ``bytes``, and the typed message (``type``,
    ``message``) if the key is marble's and it decodes, else (with ``error``, why not) the generic msgpack/JSON
    value (``data``), else the raw bytes (``raw_base64``)."""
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
