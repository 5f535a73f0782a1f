"""The generated parts of ``schemas/README.md`` (the wire contract): byte dumps, the key table, the limits.

The README is prose written by hand with generated blocks between markers::

    <!-- generated: hexdump impedance_command -->
    ...                                   (rewritten from the message definitions)
    <!-- end generated -->

Blocks: ``keys`` (the key table of ``keys.md``), ``envelope`` (the receivers' limits), ``hexdump NAME`` (an
annotated msgpack dump of a golden vector or of an example below), ``xxd NAME`` (a plain dump, as ``xxd FILE``
prints it), ``json NAME`` (the JSON form). ``render(text)`` refills every block; ``python -m
marble.messages.contract_doc [--check]`` rewrites (or checks) ``schemas/README.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import struct
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec

from marble.messages import golden
from marble.messages.codec import encode
from marble.messages.validate import Envelope

README = golden.REPO_SCHEMAS / "README.md"

# Examples that are not golden vectors: what a minimal client sends, packed by a generic msgpack encoder
# (whole numbers as integers, only the required keys, no "version": receivers default it to 1).
EXAMPLES: dict[str, dict[str, Any]] = {
    "minimal_impedance": {"seq": 7, "stamp_s": 1765600000.5, "ttl_s": 0.1, "x0": [0.6, 0, 0.7],
                          "stiffness": [[300, 0, 0], [0, 300, 0], [0, 0, 300]]},
    "minimal_task": {"seq": 8, "stamp_s": 1765600000.5, "kind": "reach", "target": [0.6, 0, 0.7]},
}

_BLOCK = re.compile(r"(<!-- generated: (?P<spec>[^>]*?) -->\n)(?P<body>.*?)(<!-- end generated -->)", re.S)


def example_bytes(name: str) -> bytes:
    if name in EXAMPLES:
        return msgspec.msgpack.encode(EXAMPLES[name])
    return encode(golden.golden_vectors()[name])


# --- an annotating msgpack reader (the subset marble uses: no bin, no ext) -----------------------------------

_FIXED = {0xC0: ("nil", None), 0xC2: ("false", False), 0xC3: ("true", True)}
_NUMS = {0xCA: ("float32", ">f"), 0xCB: ("float64", ">d"), 0xCC: ("uint8", ">B"), 0xCD: ("uint16", ">H"),
         0xCE: ("uint32", ">I"), 0xCF: ("uint64", ">Q"), 0xD0: ("int8", ">b"), 0xD1: ("int16", ">h"),
         0xD2: ("int32", ">i"), 0xD3: ("int64", ">q")}
_LONG_HEX = 24  # bytes of a string's payload shown before eliding


class _Reader:
    def __init__(self, data: bytes) -> None:
        self.data = data
        self.lines: list[tuple[int, int, str, str]] = []  # offset, depth, hex, meaning

    def scalar(self, pos: int) -> tuple[int, str, str, Any] | None:
        """(end, hex, meaning, value) of a scalar at ``pos``, or None for a map/array header."""
        b = self.data[pos]
        if b <= 0x7F or b >= 0xE0:
            value = b if b <= 0x7F else b - 0x100
            return pos + 1, f"{b:02x}", f"{value} ({'positive' if b <= 0x7F else 'negative'} fixint)", value
        if b in _FIXED:
            name, fixed = _FIXED[b]
            return pos + 1, f"{b:02x}", name, fixed
        if b in _NUMS:
            name, fmt = _NUMS[b]
            size = struct.calcsize(fmt)
            raw = self.data[pos + 1:pos + 1 + size]
            value = struct.unpack(fmt, raw)[0]
            return pos + 1 + size, f"{b:02x} {raw.hex()}", f"{value!r} ({name})", value
        if 0xA0 <= b <= 0xBF or b in (0xD9, 0xDA):
            head = 0 if b <= 0xBF else (1 if b == 0xD9 else 2)
            n = b & 0x1F if head == 0 else int.from_bytes(self.data[pos + 1:pos + 1 + head], "big")
            start = pos + 1 + head
            raw = self.data[start:start + n]
            text = raw.decode()
            shown = raw.hex() if n <= _LONG_HEX else raw[:_LONG_HEX].hex() + "…"
            kind = {0: "fixstr", 1: "str8", 2: "str16"}[head]
            quoted = repr(text if len(text) <= 48 else text[:45] + "...").replace("'", '"')
            header = self.data[pos:start].hex(" ")
            return start + n, f"{header} {shown}" if n else header, f"{quoted} ({kind}, {n} B)", text
        if 0x80 <= b <= 0x9F or b in (0xDC, 0xDD, 0xDE, 0xDF):
            return None
        raise ValueError(f"byte 0x{b:02x} at offset {pos}: not in marble's msgpack subset (bin/ext?)")

    def container(self, pos: int) -> tuple[int, str, int, int]:
        """(kind, n, header_len) of a map/array header at ``pos``."""
        b = self.data[pos]
        if 0x80 <= b <= 0x8F:
            return pos, "fixmap", b & 0x0F, 1
        if 0x90 <= b <= 0x9F:
            return pos, "fixarray", b & 0x0F, 1
        size = 2 if b in (0xDC, 0xDE) else 4
        kind = {0xDC: "array16", 0xDD: "array32", 0xDE: "map16", 0xDF: "map32"}[b]
        return pos, kind, int.from_bytes(self.data[pos + 1:pos + 1 + size], "big"), 1 + size

    def read(self, pos: int, depth: int, prefix: str = "") -> int:
        s = self.scalar(pos)
        if s is not None:
            end, hexs, meaning, _ = s
            self.lines.append((pos, depth, hexs, prefix + meaning))
            return end
        _, kind, n, hl = self.container(pos)
        start = pos + hl
        if "array" in kind:
            items, p = [], start
            for _ in range(n):  # an array of scalars (a vector) goes on one line
                item = self.scalar(p) if p < len(self.data) else None
                if item is None:
                    break
                items.append(item)
                p = item[0]
            if len(items) == n and n <= 4:
                hexs = " ".join([self.data[pos:start].hex(" "), *(i[1] for i in items)])
                types = sorted({i[2].rsplit("(", 1)[-1].rstrip(")") for i in items})
                values = ", ".join(repr(i[3]) for i in items)
                self.lines.append((pos, depth, hexs, f"{prefix}[{values}] ({kind} of {n}: {', '.join(types)})"))
                return p
            self.lines.append((pos, depth, self.data[pos:start].hex(" "), f"{prefix}{kind} of {n}"))
            p = start
            for i in range(n):
                p = self.read(p, depth + 1, f"[{i}] ")
            return p
        self.lines.append((pos, depth, self.data[pos:start].hex(" "), f"{prefix}{kind}, {n} entries"))
        p = start
        for _ in range(n):
            key = self.scalar(p)
            if key is None or not isinstance(key[3], str):
                raise ValueError(f"map key at offset {p} is not a string")
            self.lines.append((p, depth + 1, key[1], f"key {key[2].rsplit(' (', 1)[0]}"))
            p = self.read(key[0], depth + 2)
        return p


def hexdump(data: bytes) -> str:
    """An annotated dump: offset, the bytes of each item (type byte, then payload), what they mean."""
    reader = _Reader(data)
    end = reader.read(0, 0)
    if end != len(data):
        raise ValueError(f"{len(data) - end} trailing bytes after the message")
    rows = [(f"{off:04x}", "  " * depth + hexs, meaning) for off, depth, hexs, meaning in reader.lines]
    width = max(len(r[1]) for r in rows)
    lines = [f"{'off':<4}  {'bytes':<{width}}  meaning"]
    lines += [f"{o}  {h:<{width}}  {m}" for o, h, m in rows]
    lines.append(f"{len(data):04x}  (end: {len(data)} bytes)")
    return "\n".join(lines)


def xxd(data: bytes) -> str:
    """The layout of ``xxd FILE``: offset, 16 bytes in groups of two, the printable characters."""
    lines = []
    for off in range(0, len(data), 16):
        chunk = data[off:off + 16]
        groups = " ".join(chunk[i:i + 2].hex() for i in range(0, len(chunk), 2))
        text = "".join(chr(c) if 32 <= c < 127 else "." for c in chunk)
        lines.append(f"{off:08x}: {groups:<39}  {text}")
    return "\n".join(lines)


def envelope_table() -> str:
    lines = ["| limit | default |", "|---|---|"]
    for f in dataclasses.fields(Envelope):
        lines.append(f"| `{f.name}` | {f.default:g} |")
    return "\n".join(lines)


def keys_block() -> str:
    table = golden.keys_table().splitlines()
    return "\n".join(table[table.index(next(ln for ln in table if ln.startswith("| key"))):])


def _json(name: str) -> str:
    value = EXAMPLES[name] if name in EXAMPLES else msgspec.to_builtins(golden.golden_vectors()[name])
    return msgspec.json.encode(value).decode()


_RENDERERS: dict[str, Callable[..., str]] = {
    "keys": lambda: keys_block(),
    "envelope": lambda: envelope_table(),
    "hexdump": lambda name: "```text\n" + hexdump(example_bytes(name)) + "\n```",
    "xxd": lambda name: "```text\n" + xxd(example_bytes(name)) + "\n```",
    "json": lambda name: "```json\n" + _json(name) + "\n```",
}


def render_block(spec: str) -> str:
    name, *args = spec.split()
    if name not in _RENDERERS:
        raise ValueError(f"unknown generated block {spec!r} (known: {', '.join(_RENDERERS)})")
    return _RENDERERS[name](*args) + "\n"


def render(text: str) -> str:
    """``text`` with every generated block refilled."""
    return _BLOCK.sub(lambda m: m.group(1) + render_block(m.group("spec")) + m.group(4), text)


def stale(path: Path = README) -> bool:
    text = path.read_text()
    return render(text) != text


def update(path: Path = README) -> bool:
    """Refill the generated blocks of ``path``; True if it changed."""
    text = path.read_text()
    new = render(text)
    if new != text:
        path.write_text(new)
    return new != text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if a generated block is stale")
    parser.add_argument("path", nargs="?", type=Path, default=README)
    args = parser.parse_args(argv)
    if args.check:
        if stale(args.path):
            print(f"{args.path}: generated blocks are stale; run `python -m marble.messages.contract_doc`")
            return 1
        print(f"{args.path}: up to date")
        return 0
    print(f"{args.path}: {'updated' if update(args.path) else 'up to date'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
