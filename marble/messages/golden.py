"""What ``schemas/`` holds, generated from the message definitions: the JSON Schemas, one golden instance of every
message (JSON and msgpack) and the table of key expressions (``keys.md``)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import msgspec

from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import encode

REPO_SCHEMAS = Path(__file__).resolve().parents[2] / "schemas"


def snake(name: str) -> str:
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).lower()


def golden_vectors() -> dict[str, msgspec.Struct]:
    """One representative, valid instance of every message (fixed values: the files must be reproducible)."""
    return {
        "impedance_command": T.ImpedanceCommand(
            seq=42, stamp_s=1765600000.25, ttl_s=0.1, x0=(0.6, 0.0, 0.7), v0=(0.0, 0.0, 0.0),
            stiffness=((0.0, 0.0, 0.0),) * 3, damping=((20.0, 0.0, 0.0), (0.0, 20.0, 0.0), (0.0, 0.0, 20.0)),
            fields=[T.Valley(centre=(0.6, 0.0, 0.7), k=300.0, fmax=25.0),
                    T.Hill(centre=(0.45, 0.05, 0.65), height=6.0, range=0.18, id=7),
                    T.Wall(normal=(0.0, 0.0, 1.0), offset=0.05, k=20000.0),
                    T.Uniform(force=(0.0, 0.0, 0.0))],
            effort_limit=(40.0, 80.0, 100.0), speed_limit_mps=1.5, label="reach target 3"),
        "task_command": T.TaskCommand(seq=3, stamp_s=1765600000.5, kind="hold", target=(0.6, 0.0, 0.7),
                                      force_tol_n=10.0, position_tol_m=0.01, velocity_tol_mps=None),
        "plant_state": T.PlantState(seq=123456, t_s=123.456, stamp_s=1765600123.456, q=(0.1, 0.3, 0.6),
                                    qd=(0.0, -0.01, 0.02), x=(0.5703, 0.0572, 0.6773), v=(0.0, 0.001, -0.002),
                                    f_contact=(0.0, 0.0, 0.0), f_ext=(0.0, 0.0, 0.0), cmd_seq=42),
        "axis_effort": T.AxisEffort(axis=1, seq=123456, tau=31.25, compute_us=12.5, cmd_seq=42, holding=False),
        "invaders": T.Invaders(seq=9, stamp_s=1765600000.75, invaders=[
            T.Invader(id=7, position=(0.45, 0.05, 0.65), velocity=(0.0, -0.2, 0.0), radius=0.06)]),
        "deadline_report": T.DeadlineReport(
            stamp_s=1765600001.0, t_s=1.0, rate_hz=1000.0, clock="realtime", cycles=1000,
            on_time=(998, 999, 1000), late=(2, 1, 0), missing=(0, 0, 0), brake=(0, 0, 0), overruns=0,
            latency_us=T.Latency(p50=310.0, p99=560.0, p999=800.0, max=950.0), window_cycles=100),
        "health": T.Health(service="supervisor", stamp_s=1765600001.0, status="ok", detail="running",
                           cmd_seq=42, task_seq=3, rejected=0, figures={"speed_bound_mps": 1.2}),
        "error_report": T.ErrorReport(stamp_s=1765600001.0, service="axis0", key="marble/arm1/command/impedance",
                                      reason="invalid ImpedanceCommand (msgpack): Expected `float` > 0.0 - at "
                                             "`$.fields[1].range`", count=1, seq=43),
    }


def schema_files() -> dict[str, str]:
    out = {}
    for message in T.ALL_MESSAGES:
        schema = msgspec.json.schema(message)
        schema["$id"] = f"marble/{snake(message.__name__)}.schema.json"
        schema["description"] = (message.__doc__ or "").strip().splitlines()[0] if message.__doc__ else ""
        out[f"{snake(message.__name__)}.schema.json"] = json.dumps(schema, indent=2, sort_keys=True) + "\n"
    return out


def vector_files() -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    for name, msg in golden_vectors().items():
        out[f"vectors/{name}.json"] = (json.dumps(msgspec.to_builtins(msg), indent=2) + "\n").encode()
        out[f"vectors/{name}.msgpack"] = encode(msg)
    return out


def keys_table() -> str:
    lines = [
        "# Zenoh key expressions",
        "",
        "Generated from `marble/messages/keys.py` by `marble schemas generate`: do not edit by hand.",
        "",
        "| key expression | message (schema) | published by | subscribed by | rate |",
        "|---|---|---|---|---|",
    ]
    for k in keys.TABLE:
        msg = f"`{k.message.__name__}` ([schema]({snake(k.message.__name__)}.schema.json))" if k.message else "—"
        lines.append(f"| `{k.pattern}` | {msg} | {k.publisher} | {k.subscribers} | {k.rate} |")
    return "\n".join(lines) + "\n"


def all_files() -> dict[str, bytes]:
    files = {name: text.encode() for name, text in schema_files().items()}
    files.update(vector_files())
    files["keys.md"] = keys_table().encode()
    return files
