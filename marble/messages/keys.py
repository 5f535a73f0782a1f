"""Zenoh key expressions: ``marble/<robot>/...``. The table below is rendered into ``schemas/keys.md``."""

from __future__ import annotations

from dataclasses import dataclass

from marble.messages import types as T

ROOT = "marble"
DEFAULT_ROBOT = "arm1"


def impedance(robot: str) -> str:
    return f"{ROOT}/{robot}/command/impedance"


def task(robot: str) -> str:
    return f"{ROOT}/{robot}/command/task"


def state(robot: str) -> str:
    return f"{ROOT}/{robot}/state"


def observe(robot: str) -> str:
    """A decimated copy of the state stream (~100 Hz) for observers, so only the axes wake at the axis rate."""
    return f"{ROOT}/{robot}/observe"


def effort(robot: str, axis: int | str) -> str:
    return f"{ROOT}/{robot}/effort/{axis}"


def invaders(robot: str) -> str:
    return f"{ROOT}/{robot}/invaders"


def deadline(robot: str) -> str:
    return f"{ROOT}/{robot}/deadline"


def health(robot: str, service: str) -> str:
    return f"{ROOT}/{robot}/health/{service}"


def error(robot: str) -> str:
    return f"{ROOT}/{robot}/error"


def alive(robot: str, service: str) -> str:
    """Liveliness token of one service (present while the process is alive)."""
    return f"{ROOT}/{robot}/alive/{service}"


@dataclass(frozen=True)
class KeyInfo:
    pattern: str
    message: type | None
    publisher: str
    subscribers: str
    rate: str


TABLE: tuple[KeyInfo, ...] = (
    KeyInfo(impedance("<robot>"), T.ImpedanceCommand, "supervisor (or any client)", "axis workers, dashboard",
            ">= 50 Hz, time-to-live ttl_s"),
    KeyInfo(task("<robot>"), T.TaskCommand, "any client (`marble send task`)", "supervisor, dashboard",
            "on demand"),
    KeyInfo(state("<robot>"), T.PlantState, "plant", "axis workers", "axis rate (1 kHz)"),
    KeyInfo(observe("<robot>"), T.PlantState, "plant", "supervisor, perception, dashboard, tools",
            "every 10th state at 1 kHz (~100 Hz)"),
    KeyInfo(effort("<robot>", "<axis>"), T.AxisEffort, "axis worker <axis> (0, 1, 2)",
            "plant (dashboard with --efforts)",
            "axis rate, one per state"),
    KeyInfo(invaders("<robot>"), T.Invaders, "perception", "supervisor, dashboard", "~30 Hz"),
    KeyInfo(deadline("<robot>"), T.DeadlineReport, "plant", "supervisor, dashboard, `marble status`", "~10 Hz"),
    KeyInfo(health("<robot>", "<service>"), T.Health, "every service", "supervisor, `marble status`", "~2 Hz"),
    KeyInfo(error("<robot>"), T.ErrorReport, "any service that rejects a message", "dashboard, clients",
            "per rejected message"),
    KeyInfo(alive("<robot>", "<service>"), None, "every service (liveliness token)", "supervisor",
            "token while alive"),
)
