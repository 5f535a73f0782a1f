"""A second language proves the contract: Node.js with a generic npm msgpack library, no marble code.

`tests/wire/node/roundtrip.mjs` encodes each golden vector's JSON with @msgpack/msgpack (defaults, sorted keys,
float32) and decodes marble's .msgpack bytes; here marble decodes node's bytes with the services' Decoder.
Skipped only where node is absent, and never on CI (CI=true): there it must run.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import msgspec
import pytest

from marble.messages import golden
from marble.messages import types as T
from marble.messages.codec import JSON, Decoder
from marble.messages.validate import Rejected, check_impedance, check_task

ROOT = Path(__file__).resolve().parents[2]
VECTORS = ROOT / "schemas" / "vectors"
NODE_DIR = ROOT / "tests" / "wire" / "node"
TYPES = {golden.snake(t.__name__): t for t in T.ALL_MESSAGES}
NAMES = sorted(golden.golden_vectors())


@pytest.fixture(scope="module")
def node_out(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    node = shutil.which("node")
    if node is None:
        if os.environ.get("CI"):
            pytest.fail("node is not installed on CI: the Node.js interop test must run there")
        pytest.skip("node is not installed (apt-get install nodejs npm): the Node.js interop test cannot run")
    setup = subprocess.run([str(ROOT / "scripts" / "setup-node")], capture_output=True, text=True, timeout=300)
    assert setup.returncode == 0, f"scripts/setup-node failed:\n{setup.stdout}\n{setup.stderr}"
    out = tmp_path_factory.mktemp("node")
    run = subprocess.run([node, str(NODE_DIR / "roundtrip.mjs"), str(VECTORS), str(out)],
                         capture_output=True, text=True, timeout=60, cwd=NODE_DIR)
    assert run.returncode == 0, f"roundtrip.mjs failed:\n{run.stdout}\n{run.stderr}"
    report = json.loads(run.stdout)
    assert sorted(report["vectors"]) == NAMES, "node saw every golden vector"
    return out, report


def vector_json(name: str) -> Any:
    return json.loads((VECTORS / f"{name}.json").read_text())


def close(a: Any, b: Any, rel: float) -> bool:
    """Structural equality with a relative tolerance on numbers (float32 keeps ~7 significant digits)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(close(a[k], b[k], rel) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(close(x, y, rel) for x, y in zip(a, b, strict=True))
    if isinstance(a, float | int) and isinstance(b, float | int) and not isinstance(a, bool):
        return math.isclose(a, b, rel_tol=rel, abs_tol=1e-30)
    return bool(a == b)


@pytest.mark.parametrize("variant", ["default", "sorted_keys"])
@pytest.mark.parametrize("name", NAMES)
def test_bytes_from_node_decode_in_marble_to_the_golden_message(node_out, name: str, variant: str) -> None:
    out, _ = node_out
    data = (out / f"{name}.{variant}.msgpack").read_bytes()
    msg = Decoder(TYPES[name]).decode(data)
    assert msg == golden.golden_vectors()[name], f"node's {variant} bytes of {name} decode to another message"


def test_node_writes_whole_floats_as_integers_and_marble_still_accepts_them(node_out) -> None:
    out, _ = node_out
    ours = (VECTORS / "impedance_command.msgpack").read_bytes()
    theirs = (out / "impedance_command.default.msgpack").read_bytes()
    assert len(theirs) < len(ours), (
        f"node's encoding ({len(theirs)} B) should differ from marble's float64-everywhere ({len(ours)} B): "
        "otherwise this test proves nothing about tolerance")
    assert b"\xcb\x00\x00\x00\x00\x00\x00\x00\x00" not in theirs, "node writes 0.0 as the integer 0"
    cmd = Decoder(T.ImpedanceCommand, lambda c: check_impedance(c, now_s=c.stamp_s)).decode(theirs)
    assert cmd.damping[0][0] == 20.0 and isinstance(cmd.damping[0][0], float), "integer 20 read as 20.0 N s/m"
    task = (out / "task_command.default.msgpack").read_bytes()
    assert Decoder(T.TaskCommand, lambda t: check_task(t, now_s=t.stamp_s)).decode(task).kind == "hold"


@pytest.mark.parametrize("name", NAMES)
def test_float32_bytes_from_node_decode_within_float32_precision(node_out, name: str) -> None:
    out, _ = node_out
    data = (out / f"{name}.float32.msgpack").read_bytes()
    msg = Decoder(TYPES[name]).decode(data)
    expected = msgspec.to_builtins(golden.golden_vectors()[name])
    assert close(msgspec.to_builtins(msg), expected, rel=1e-6), f"{name} from float32 bytes: {msg}"


def test_float32_variant_really_contains_float32(node_out) -> None:
    out, _ = node_out
    data = (out / "plant_state.float32.msgpack").read_bytes()
    assert b"\xca" in data, "node's forceFloat32 should have written float32 (0xca) numbers"
    assert Decoder(T.PlantState).decode(data).q[1] == pytest.approx(0.3, rel=1e-7)


@pytest.mark.parametrize("name", NAMES)
def test_integers_written_as_floats_are_refused_with_a_reason(node_out, name: str) -> None:
    out, _ = node_out
    data = (out / f"{name}.ints_as_floats.msgpack").read_bytes()
    with pytest.raises(Rejected, match=r"Expected `int`, got `float`"):
        Decoder(TYPES[name]).decode(data)


@pytest.mark.parametrize("name", NAMES)
def test_json_text_from_node_decodes_in_marble_to_the_golden_message(node_out, name: str) -> None:
    out, _ = node_out
    text = (out / f"{name}.node.json").read_bytes()
    assert Decoder(TYPES[name]).decode(text, JSON) == golden.golden_vectors()[name]


@pytest.mark.parametrize("name", NAMES)
def test_node_decodes_marble_bytes_to_the_golden_values(node_out, name: str) -> None:
    out, report = node_out
    decoded = json.loads((out / f"{name}.decoded.json").read_text())
    assert decoded == vector_json(name), f"node read {name}.msgpack as {decoded}"
    assert report["vectors"][name]["decoded_equal"], "node's own deep-equality check against the JSON vector"
