"""schemas/README.md, the contract other languages read: its byte examples are the real bytes, and current."""

from __future__ import annotations

import re
import time
from pathlib import Path

import msgspec
import pytest

from marble.messages import contract_doc, golden
from marble.messages import types as T
from marble.messages.codec import JSON, Decoder
from marble.messages.validate import check_impedance, check_task

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "schemas" / "README.md"
VECTORS = ROOT / "schemas" / "vectors"
TYPES = {golden.snake(t.__name__): t for t in T.ALL_MESSAGES}


def blocks(kind: str) -> dict[str, str]:
    """The generated blocks of one kind in the README: name -> body."""
    found = re.findall(rf"<!-- generated: {kind} (\w+) -->\n```\w*\n(.*?)```\n<!-- end generated -->",
                       README.read_text(), re.S)
    return dict(found)


def test_generated_blocks_of_the_readme_are_current() -> None:
    assert not contract_doc.stale(README), "schemas/README.md is stale: run `python -m marble.messages.contract_doc`"


def test_annotated_dumps_in_the_readme_spell_out_the_golden_vector_files_byte_for_byte() -> None:
    dumps = blocks("hexdump")
    assert {"impedance_command", "task_command", "minimal_impedance"} <= dumps.keys(), sorted(dumps)
    for name, body in dumps.items():
        rows = [ln for ln in body.splitlines()[1:] if not ln.split()[1].startswith("(end")]
        hex_col = [ln[6:6 + body.splitlines()[0].index("meaning") - 6] for ln in rows]
        if any("…" in h for h in hex_col):
            continue  # long strings are elided (error_report): checked by the test below
        data = bytes.fromhex("".join(hex_col).replace(" ", ""))
        expected = contract_doc.example_bytes(name)
        if (VECTORS / f"{name}.msgpack").exists():
            assert expected == (VECTORS / f"{name}.msgpack").read_bytes()
        assert data == expected, f"the README's dump of {name} is not its bytes"
        offsets = [int(ln[:4], 16) for ln in rows]
        assert offsets == sorted(offsets) and int(body.splitlines()[-1][:4], 16) == len(data)


def test_every_dump_line_starts_at_its_offset_in_the_file() -> None:
    for name, body in blocks("hexdump").items():
        data = contract_doc.example_bytes(name)
        for ln in body.splitlines()[1:-1]:
            off, first = int(ln[:4], 16), ln.split()[1]
            assert data[off:off + 1].hex() == first, f"{name}: line at {off:04x} starts with {first}"


def test_xxd_block_is_the_file() -> None:
    for name, body in blocks("xxd").items():
        groups = [ln[10:49] for ln in body.splitlines()]
        assert bytes.fromhex("".join(groups).replace(" ", "")) == (VECTORS / f"{name}.msgpack").read_bytes()


def test_minimal_examples_are_accepted_by_the_receivers_checks() -> None:
    imp = contract_doc.example_bytes("minimal_impedance")
    cmd = Decoder(T.ImpedanceCommand, lambda c: check_impedance(c, now_s=c.stamp_s)).decode(imp)
    assert cmd.version == 1 and cmd.stiffness[1][1] == 300.0 and cmd.damping == T.ZERO33
    assert len(imp) == 90, "the README says 90 bytes"
    task = Decoder(T.TaskCommand, lambda t: check_task(t, now_s=t.stamp_s)).decode(
        contract_doc.example_bytes("minimal_task"))
    assert task.kind == "reach"
    with pytest.raises(ValueError, match="stale"):
        check_impedance(cmd, now_s=time.time())  # as the README warns: put the current time in stamp_s


def test_json_blocks_decode_to_the_same_message_as_the_bytes() -> None:
    for name, body in blocks("json").items():
        mtype = TYPES[name.replace("minimal_", "") + ("_command" if name.startswith("minimal_") else "")]
        from_json = Decoder(mtype).decode(body.strip().encode(), JSON)
        assert from_json == Decoder(mtype).decode(contract_doc.example_bytes(name)), name


def test_annotator_refuses_bytes_outside_marbles_subset() -> None:
    with pytest.raises(ValueError, match="bin/ext"):
        contract_doc.hexdump(msgspec.msgpack.encode({"a": msgspec.msgpack.Ext(1, b"x")}))
    with pytest.raises(ValueError, match="trailing"):
        contract_doc.hexdump(b"\x01\x02")


def test_render_fills_a_block_and_rejects_unknown_ones() -> None:
    text = "x\n<!-- generated: json minimal_task -->\nold\n<!-- end generated -->\n"
    assert '"kind":"reach"' in contract_doc.render(text)
    with pytest.raises(ValueError, match="unknown generated block"):
        contract_doc.render(text.replace("json minimal_task", "nonsense"))
