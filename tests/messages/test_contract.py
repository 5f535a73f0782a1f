"""The wire contract: generated files are current, generic encoders interoperate, bad input is refused."""

import json
import math
from pathlib import Path

import msgpack
import msgspec
import pytest

from marble.messages import generate, golden
from marble.messages import types as T
from marble.messages import validate as V
from marble.messages.boundary import Boundary
from marble.messages.codec import JSON, Decoder, encode

SCHEMAS = Path(__file__).resolve().parents[2] / "schemas"
TYPES = {golden.snake(t.__name__): t for t in T.ALL_MESSAGES}


def test_generated_schema_files_are_up_to_date():
    assert generate.stale(SCHEMAS) == [], "schemas/ is stale: run `marble schemas generate` and commit"


@pytest.mark.parametrize("name", sorted(golden.golden_vectors()))
def test_golden_vector_bytes_from_a_generic_msgpack_encoder_decode_to_the_same_message(name):
    as_json = json.loads((SCHEMAS / "vectors" / f"{name}.json").read_text())
    generic_bytes = msgpack.packb(as_json, use_bin_type=True)  # what any language's msgpack library makes
    ours = (SCHEMAS / "vectors" / f"{name}.msgpack").read_bytes()
    decoder = Decoder(TYPES[name])
    assert decoder.decode(generic_bytes) == decoder.decode(ours) == golden.golden_vectors()[name]
    assert decoder.decode(json.dumps(as_json).encode(), JSON) == decoder.decode(ours), "JSON decodes the same"
    assert msgpack.unpackb(ours, raw=False) == as_json, "our bytes are plain msgpack a generic decoder reads"


def test_other_encoders_choices_are_accepted_float32_ints_and_key_order():
    vec = json.loads((SCHEMAS / "vectors" / "plant_state.json").read_text())
    reordered = dict(reversed(list(vec.items())))
    reordered["t_s"] = 123  # an int where a float is expected
    packer = msgpack.Packer(use_single_float=True)  # float32 everywhere
    msg = Decoder(T.PlantState).decode(packer.pack(reordered))
    assert msg.t_s == 123.0
    assert math.isclose(msg.q[1], 0.3, rel_tol=1e-6), "float32 value accepted"


def cmd_dict(**overrides):
    d = msgspec.to_builtins(golden.golden_vectors()["impedance_command"])
    d.update(overrides)
    return d


@pytest.mark.parametrize(
    "overrides,reason",
    [
        ({"ttl_s": float("nan")}, "ttl_s"),
        ({"x0": [0.0, float("inf"), 0.0]}, "x0"),
        ({"x0": [0.0, 0.0]}, "x0"),
        ({"seq": "seven"}, "seq"),
        ({"version": 2}, "unsupported version 2"),
        ({"stiffness": [[100.0, 5.0, 0.0], [0.0, 100.0, 0.0], [0.0, 0.0, 100.0]]}, "symmetric"),
        ({"damping": [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}, "positive semi-definite"),
        ({"stiffness": [[1e6, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}, "envelope"),
        ({"fields": [{"kind": "hill", "centre": [0, 0, 0], "height": 1.0, "range": 0.0}]}, "range"),
        ({"fields": [{"kind": "vortex", "centre": [0, 0, 0]}]}, "vortex"),
        ({"fields": [{"kind": "hill", "centre": [0, 0, 0], "height": 1.0, "range": 0.1}] * 1025}, "length"),
        ({"ttl_s": 600.0}, "ttl_s"),
        ({"stamp_s": 1.0}, "old"),
        ({"stamp_s": 1765600000.25 + 3600}, "future"),
    ],
)
def test_bad_impedance_commands_are_rejected_with_a_reason(overrides, reason):
    decoder = Decoder(T.ImpedanceCommand, lambda c: V.check_impedance(c, now_s=1765600000.25))
    with pytest.raises(V.Rejected, match=reason):
        decoder.decode(msgpack.packb(cmd_dict(**overrides)))


@pytest.mark.parametrize("payload", [b"", b"\xc1", encode(golden.golden_vectors()["plant_state"])[:-3],
                                     b"\x93\x01\x02\x03", b"{not json"])
def test_undecodable_bytes_are_rejected_not_raised(payload):
    with pytest.raises(V.Rejected, match="PlantState"):
        Decoder(T.PlantState).decode(payload)


def test_boundary_counts_reports_and_drops_bad_messages():
    reports = []
    b = Boundary("axis0", reports.append, clock=lambda: 5.0)
    dec = Decoder(T.ImpedanceCommand)
    good = encode(golden.golden_vectors()["impedance_command"])
    assert b.decode(dec, "k", good, "application/msgpack") is not None
    assert b.decode(dec, "k", msgpack.packb(cmd_dict(ttl_s=-1.0)), "application/msgpack") is None
    assert b.decode(dec, "k", b"garbage", "application/msgpack") is None
    assert b.rejected == 2 and len(reports) == 2, "each rejected message is counted and reported once"
    first = Decoder(T.ErrorReport).decode(reports[0])
    assert first.seq == 42 and "ttl_s" in first.reason and first.count == 1, first
    assert Decoder(T.ErrorReport).decode(reports[1]).seq == -1


def test_task_semantics_need_the_tolerances_of_their_kind():
    base = msgspec.to_builtins(golden.golden_vectors()["task_command"])
    dec = Decoder(T.TaskCommand, V.check_task)
    assert dec.decode(msgpack.packb(base)).kind == "hold"
    with pytest.raises(V.Rejected, match="force_tol_n"):
        dec.decode(msgpack.packb({**base, "force_tol_n": None}))
    with pytest.raises(V.Rejected, match="admittance"):
        dec.decode(msgpack.packb({**base, "kind": "manipulate"}))
    with pytest.raises(V.Rejected, match="from the shoulder"):
        dec.decode(msgpack.packb({**base, "target": [3.0, 0.0, 0.5]}))
