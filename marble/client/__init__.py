"""Use marble from programs: a typed client of one robot, on marble's public wire contract (``schemas/``).

    from marble.client import Robot

    with Robot(connect="tcp/127.0.0.1:7447", robot="arm1") as robot:
        robot.wait_for_state()
        for target in [(0.55, -0.3, 0.7), (0.55, 0.3, 0.7), (0.4, 0.0, 0.95)]:
            ack = robot.reach(target, settle=True, tol_m=0.03)
            print(f"task {ack.seq} settled at {ack.state.x}")
        robot.hold((0.4, 0.0, 0.95), force_tol=10.0, position_tol=0.02)

:class:`Robot` joins the bus as a zenoh client of the router; :class:`AsyncRobot` is the same on asyncio
(``async with AsyncRobot(...) as robot: await robot.reach(...)``). What a call waits for:

* a **task** (``reach``, ``hold``, ``manipulate``, ``transport``) returns once the supervisor acknowledged it:
  its ``Health.task_seq`` is the task's seq, or a later one of this client (the supervisor takes tasks in order);
  ``reach(settle=True)`` then also waits until the end-point stayed within ``tol_m`` of the target, slowly, for
  0.2 s of simulated time;
* an **impedance command** returns once every axis worker alive when it was sent echoed its seq
  (``Health.cmd_seq``, or ``AxisEffort.cmd_seq``), as a handle that keeps re-sending it within its ``ttl_s``;
* the robot's refusal raises :class:`Refused` (its ``reason`` is the service's, from ``marble/<robot>/error``);
  no answer raises ``TimeoutError`` saying what was and was not heard. Every command is first checked with the
  robot's own checks, so what the robot would refuse raises ``Refused`` before anything is sent.
* ``wait=False`` returns as soon as the command is published.

**Sequence numbers.** Each command gets ``max(previous + 1, microseconds since the epoch)``: increasing within a
client, and above every seq an earlier run (or ``marble send``) used, so answers are never mistaken between runs.

Only the library floor is used: the message and key definitions (:mod:`marble.messages`) and the bus
(:mod:`marble.runtime`). The API in full: ``docs/client.md``.
"""

from __future__ import annotations

from marble.client.aio import AsyncCommandHandle, AsyncRobot
from marble.client.answers import Ack
from marble.client.core import Registration
from marble.client.protocol import Prepared, Refused, next_seq
from marble.client.robot import DEFAULT_CONNECT, CommandHandle, Robot
from marble.messages.types import (
    DeadlineReport,
    Health,
    Hill,
    ImpedanceCommand,
    PlantState,
    TaskCommand,
    Uniform,
    Valley,
    Wall,
)
from marble.messages.validate import Envelope

__all__ = [
    "DEFAULT_CONNECT",
    "Ack",
    "AsyncCommandHandle",
    "AsyncRobot",
    "CommandHandle",
    "DeadlineReport",
    "Envelope",
    "Health",
    "Hill",
    "ImpedanceCommand",
    "PlantState",
    "Prepared",
    "Refused",
    "Registration",
    "Robot",
    "TaskCommand",
    "Uniform",
    "Valley",
    "Wall",
    "next_seq",
]
