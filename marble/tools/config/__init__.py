"""The settings of ``marble up`` as a TOML file (``marble up --config FILE``): the schema, decoded and checked once.

:class:`MarbleConfig` is the whole file: msgspec Structs, unknown keys refused, every constraint in the types. A file
that does not decode raises :class:`ConfigError` naming the file, the line, the key and what is allowed, before
anything starts. ``marble.example.toml`` (top of the repository) is every key with its default; a test keeps it so.
Which ``marble up`` option each key stands for is :data:`SETTINGS` (and ``envelope.NAME`` is ``--envelope
NAME=VALUE``); the command line wins over the file: ``marble.tools.config.command``.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import msgspec.inspect as mi

from marble.messages.keys import DEFAULT_ROBOT
from marble.messages.types import Finite, Positive
from marble.messages.validate import Envelope
from marble.runtime.config import DEFAULT_LEASE_MS
from marble.tools.config.tomltext import line_of

RobotName = Annotated[str, msgspec.Meta(
    pattern=r"^[A-Za-z0-9_-]{1,64}$",
    description='a robot name of 1 to 64 letters, digits, "_" or "-" (the <robot> in marble/<robot>/... keys)')]
Scenario = Literal["crowd", "free", "invaders", "soak"]  # marble.scenarios.SCENARIOS (a test keeps them equal)
Clock = Literal["realtime", "lockstep"]
Rate = Annotated[float, msgspec.Meta(gt=0.0, le=100_000.0)] | Literal["auto"]
Seconds = Annotated[float, msgspec.Meta(gt=0.0, le=1e300, description="a finite number of seconds > 0")]
PathText = Annotated[str, msgspec.Meta(
    min_length=1, description="a path, relative to the directory marble runs in (as on the command line)")]
ModelText = Annotated[str, msgspec.Meta(
    min_length=1, description="rrp, panda, ur5 or the path of a URDF file of one serial chain")]
Endpoint = Annotated[str, msgspec.Meta(
    pattern=r"^[a-z][a-z0-9-]*/\S+$", description='a zenoh endpoint such as "tcp/127.0.0.1:7447"')]

_ENVELOPE = Envelope()


class EnvelopeTable(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """``[envelope]``: the safety envelope (:class:`marble.messages.validate.Envelope`: its names, defaults and
    ranges; ``marble up --envelope NAME=VALUE``)."""

    max_stiffness_n_per_m: Positive = _ENVELOPE.max_stiffness_n_per_m
    max_damping_ns_per_m: Positive = _ENVELOPE.max_damping_ns_per_m
    max_valley_force_n: Positive = _ENVELOPE.max_valley_force_n
    max_valley_stiffness_n_per_m: Positive = _ENVELOPE.max_valley_stiffness_n_per_m
    max_hill_height_j: Positive = _ENVELOPE.max_hill_height_j
    min_hill_range_m: Positive = _ENVELOPE.min_hill_range_m
    max_wall_stiffness_n_per_m: Positive = _ENVELOPE.max_wall_stiffness_n_per_m
    max_uniform_force_n: Positive = _ENVELOPE.max_uniform_force_n
    max_components: Annotated[int, msgspec.Meta(ge=1)] = _ENVELOPE.max_components
    max_ttl_s: Positive = _ENVELOPE.max_ttl_s
    max_clock_skew_s: Positive = _ENVELOPE.max_clock_skew_s
    max_speed_mps: Positive = _ENVELOPE.max_speed_mps
    max_coordinate_m: Positive = _ENVELOPE.max_coordinate_m
    workspace_radius_m: Positive = _ENVELOPE.workspace_radius_m
    workspace_floor_m: Finite = _ENVELOPE.workspace_floor_m
    effort_fraction: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = _ENVELOPE.effort_fraction
    max_effort_rate: Positive = _ENVELOPE.max_effort_rate
    max_interface_force_n: Positive = _ENVELOPE.max_interface_force_n
    max_rot_stiffness_nm_per_rad: Positive = _ENVELOPE.max_rot_stiffness_nm_per_rad
    max_rot_damping_nms_per_rad: Positive = _ENVELOPE.max_rot_damping_nms_per_rad


class BusTable(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """``[bus]``: the zenoh network of the system (``--router``, ``--lowlatency``, ``--lease-ms``, ``--tls-dir``)."""

    router: Endpoint | None = None  # None: tcp/127.0.0.1:7447, or tls/127.0.0.1:7447 with tls_dir
    lowlatency: bool = False
    lease_ms: Annotated[int, msgspec.Meta(ge=100)] = DEFAULT_LEASE_MS
    tls_dir: PathText | None = None


class DashboardTable(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """``[dashboard]``: the Rerun dashboard (``--no-dashboard``). Its ports are not options of marble up (the
    dashboard takes $MARBLE_WEB_PORT and $MARBLE_GRPC_PORT); they would go here."""

    enabled: bool = True


class MarbleConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """A ``marble up`` run. A key left out keeps its default (or its ``$MARBLE_*`` variable); TOML has no null, so
    an optional key (``duration_s``, ``log_dir``, ``report``, ``bus.router``, ``bus.tls_dir``) is unset by leaving it
    out.
    New keys get defaults and go at the end."""

    robot: RobotName = DEFAULT_ROBOT
    scenario: Scenario = "invaders"
    clock: Clock = "realtime"
    rate_hz: Rate = 1000.0  # "auto": marble up measures the machine first (marble doctor) and picks
    duration_s: Seconds | None = None  # simulated seconds; None: until Ctrl-C
    log_dir: PathText | None = None  # None: out/logs, or out/logs-<robot> for another robot than the default
    report: PathText | None = None
    model: ModelText = "rrp"  # the robot: a shipped model or a URDF file (marble up --model; checked when it starts)
    axes_per_worker: Annotated[int, msgspec.Meta(ge=1, le=16, description="a whole number of axes, 1 to 16")] = 1
    envelope: EnvelopeTable = msgspec.field(default_factory=EnvelopeTable)
    bus: BusTable = msgspec.field(default_factory=BusTable)
    dashboard: DashboardTable = msgspec.field(default_factory=DashboardTable)


RESERVED: dict[str, str] = {}  # top-level names kept for keys to come, with the reason a person reads


@dataclasses.dataclass(frozen=True, slots=True)
class Setting:
    """One key of the file and the ``marble up`` option it stands for."""

    key: str  # dotted, e.g. "bus.lease_ms"
    dest: str  # the option's argparse destination
    flag: str  # the option
    env: str = ""  # the environment variable behind the option's default, if any


SETTINGS = (
    Setting("robot", "robot", "--robot", "MARBLE_ROBOT"),
    Setting("scenario", "scenario", "--scenario"),
    Setting("clock", "clock", "--clock"),
    Setting("rate_hz", "rate", "--rate"),
    Setting("duration_s", "duration", "--duration"),
    Setting("log_dir", "log_dir", "--log-dir"),
    Setting("report", "report", "--report"),
    Setting("model", "model", "--model", "MARBLE_MODEL"),
    Setting("axes_per_worker", "axes_per_worker", "--axes-per-worker"),
    Setting("bus.router", "router", "--router"),
    Setting("bus.lowlatency", "lowlatency", "--lowlatency", "MARBLE_LOWLATENCY"),
    Setting("bus.lease_ms", "lease_ms", "--lease-ms"),
    Setting("bus.tls_dir", "tls_dir", "--tls-dir", "MARBLE_TLS_DIR"),
    Setting("dashboard.enabled", "no_dashboard", "--no-dashboard"),  # the one that is inverted
)


class ConfigError(ValueError):
    """A configuration file that cannot be used; ``str(exc)`` says where (file:line), which key and what is
    allowed."""


def flatten(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"bus": {"lease_ms": 500}}`` -> ``{"bus.lease_ms": 500}``."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        if isinstance(value, Mapping):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def decode(text: str, name: str = "<config>") -> tuple[MarbleConfig, frozenset[str]]:
    """The configuration in ``text`` and the dotted keys it sets (the others keep their defaults)."""
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        at = re.search(r"at line (\d+)", str(exc))
        line = at.group(1) if at else str(max(1, len(text.splitlines())))  # "at end of document"
        raise ConfigError(f"{name}:{line}: not valid TOML: {exc}") from None
    try:
        config = msgspec.toml.decode(text, type=MarbleConfig)
    except msgspec.ValidationError as exc:
        raise ConfigError(explain(str(exc), text, name)) from None
    return config, frozenset(flatten(table))


def load(path: Path) -> tuple[MarbleConfig, frozenset[str]]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read it ({getattr(exc, 'strerror', None) or exc})") from None
    return decode(text, str(path))


def explain(message: str, text: str, name: str) -> str:
    """msgspec's ``Expected `float` > 0.0 - at `$.envelope.max_speed_mps``` as ``FILE:LINE: KEY: what is wrong;
    allowed: ...``."""
    what, sep, where = message.rpartition(" - at `")
    if not sep:
        what, where = message, "$`"
    path = tuple(p for p in re.split(r"\.|\[\d+\]", where.rstrip("`").removeprefix("$")) if p)
    unknown = re.fullmatch(r"Object contains unknown field `(.+)`", what)
    if unknown:
        parent, path = path, (*path, unknown.group(1))
        table = f"in [{'.'.join(parent)}]" if parent else "at the top level"
        hint = f" ({RESERVED[path[0]]})" if len(path) == 1 and path[0] in RESERVED else ""
        detail = f"unknown key{hint}; allowed {table}: {', '.join(_fields(parent))}"
    else:
        detail = f"{what.replace('`object`', 'a table')}; allowed: {allowed(path)}"
    line = line_of(text, path)
    return f"{name}:{line if line is not None else '?'}: {'.'.join(path) or '(top level)'}: {detail}"


def _type_at(path: Sequence[str]) -> mi.Type:
    t: mi.Type = mi.type_info(MarbleConfig)
    for part in path:
        struct = _unwrap(t)
        field = next((f for f in struct.fields if f.name == part), None) if isinstance(struct, mi.StructType) else None
        if field is None:
            break
        t = field.type
    return t


def _fields(path: Sequence[str]) -> Iterator[str]:
    struct = _unwrap(_type_at(path))
    return (f.name for f in struct.fields) if isinstance(struct, mi.StructType) else iter(())


def _unwrap(t: mi.Type) -> mi.Type:
    return t.type if isinstance(t, mi.Metadata) else t


def allowed(path: Sequence[str]) -> str:
    """What the key at ``path`` takes, in words, from its type (its description, else its bounds)."""
    return _describe(_type_at(path))


def _describe(t: mi.Type) -> str:
    if isinstance(t, mi.Metadata):
        description = (t.extra_json_schema or {}).get("description")
        return str(description) if description else _describe(t.type)
    if isinstance(t, mi.UnionType):
        words = " or ".join(_describe(u) for u in t.types if not isinstance(u, mi.NoneType))
        return words + (" (or leave the key out)" if any(isinstance(u, mi.NoneType) for u in t.types) else "")
    if isinstance(t, mi.LiteralType):
        values = [f'"{v}"' if isinstance(v, str) else str(v) for v in t.values]
        return values[0] if len(values) == 1 else "one of " + ", ".join(values)
    if isinstance(t, mi.BoolType):
        return "true or false"
    if isinstance(t, mi.FloatType | mi.IntType):
        noun = "a number" if isinstance(t, mi.FloatType) else "an integer"
        finite = isinstance(t, mi.FloatType) and (t.le == 1e300 or t.ge == -1e300)
        bounds = [f"{op} {v:g}" for op, v in ((">", t.gt), (">=", t.ge), ("<", t.lt), ("<=", t.le))
                  if v is not None and abs(v) != 1e300]
        return f"{'a finite number' if finite else noun}{' ' if bounds else ''}{' and '.join(bounds)}"
    if isinstance(t, mi.StrType):
        return "a string"
    if isinstance(t, mi.StructType):
        return "a table with the keys " + ", ".join(f.name for f in t.fields)
    return str(t)
