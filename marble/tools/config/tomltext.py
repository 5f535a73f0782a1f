"""TOML as text: the line a key is set on (for error messages) and a small writer (tomllib only reads).

Both know the TOML that configuration files use: ``[table]`` headers, ``key = value`` and dotted keys, bare or
quoted, with comments and multi-line strings. A key set inside an inline table (``bus = { lease_ms = 500 }``) is
on its table's line.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

_PART = r"""(?:[A-Za-z0-9_-]+|"(?:[^"\\]|\\.)*"|'[^']*')"""
_DOTTED = rf"{_PART}(?:\s*\.\s*{_PART})*"
_HEADER = re.compile(rf"\s*\[\[?\s*({_DOTTED})\s*\]\]?\s*(?:#.*)?$")
_ASSIGN = re.compile(rf"\s*({_DOTTED})\s*=")
_BARE = re.compile(r"[A-Za-z0-9_-]+")


def split_key(dotted: str) -> tuple[str, ...]:
    """``a."b.c".d`` -> ``("a", "b.c", "d")``."""
    parts = []
    for m in re.finditer(_PART, dotted):
        part = m.group(0)
        if part.startswith('"'):
            part = json.loads(part)  # TOML's basic-string escapes are JSON's, for what keys use
        elif part.startswith("'"):
            part = part[1:-1]
        parts.append(part)
    return tuple(parts)


def line_of(text: str, path: str | Sequence[str]) -> int | None:
    """The line (from 1) where the key at ``path`` (``"envelope.max_speed_mps"`` or its parts) is set; if that key
    is not in the text, the line of its nearest enclosing table or key that is; None when neither is."""
    want = split_key(path) if isinstance(path, str) else tuple(path)
    table: tuple[str, ...] = ()
    best: tuple[int, int] | None = None  # (length of the prefix matched, line)
    in_string: str | None = None  # the delimiter of the multi-line string we are in
    for number, line in enumerate(text.splitlines(), start=1):
        if in_string is not None:
            if line.count(in_string) % 2:
                in_string = None
            continue
        if header := _HEADER.match(line):
            table = split_key(header.group(1))
            found = table
        elif assign := _ASSIGN.match(line):
            found = (*table, *split_key(assign.group(1)))
            rest = line[assign.end():]
            for delimiter in ('"""', "'''"):
                if rest.count(delimiter) % 2:
                    in_string = delimiter
        else:
            continue
        if found == want:
            return number
        if want[: len(found)] == found and (best is None or len(found) > best[0]):
            best = (len(found), number)
    return best[1] if best else None


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    raise TypeError(f"no TOML for {type(v).__name__} {v!r}")


def _key(k: str) -> str:
    return k if _BARE.fullmatch(k) else _value(k)


def dumps(table: Mapping[str, Any], notes: Mapping[str, str] | None = None, prefix: str = "") -> str:
    """``table`` as TOML: scalars first, then each sub-table as a ``[header]``. A None value (TOML has no null)
    is written as a comment. ``notes`` (by dotted key) go after a value as a comment."""
    notes = notes or {}
    lines = []
    for k, v in table.items():
        if isinstance(v, Mapping):
            continue
        note = notes.get(prefix + k)
        if v is None:
            lines.append(f"# {_key(k)}: not set{f' ({note})' if note else ''}")
        else:
            lines.append(f"{_key(k)} = {_value(v)}{f'  # {note}' if note else ''}")
    for k, v in table.items():
        if isinstance(v, Mapping):
            name = prefix + _key(k)
            lines.append(f"\n[{name}]")
            lines.append(dumps(v, notes, f"{name}.").rstrip("\n"))
    return "\n".join(line for line in lines if line) + "\n"
