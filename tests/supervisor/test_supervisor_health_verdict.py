"""The supervisor's own verdict (its health status, which the container's healthcheck reads): degraded when the
plant's states come and no command goes out; never because another service died. In compose mode it says every
service it loses and gets back (no watchdog there to say it)."""

from __future__ import annotations

import logging
import time

import msgspec
from testkit import SupervisorOnBus, arm_state

from marble.messages import keys
from marble.messages.codec import encode
from marble.services.supervisor.supervisor import STUCK_S


def test_states_that_come_with_no_command_going_out_make_the_supervisor_degraded() -> None:
    bus = SupervisorOnBus()
    try:
        sup = bus.sup
        bus.observe.put(encode(arm_state(1)))
        assert sup.monitor.state is not None
        assert sup.status()[0] == "ok"
        sup._commanded_at = time.monotonic() - 2 * STUCK_S  # a policy loop that stopped commanding
        status, detail, _ = sup.status()
        assert status == "degraded" and "not commanding" in detail, detail
        sup.command()  # the step commands again: fine at once
        assert bus.commands and sup.status()[0] == "ok"
    finally:
        bus.close()


def test_states_that_come_late_and_so_no_command_is_not_the_supervisors_fault() -> None:
    """A link that holds the states (or a clock behind): the step sends no command from them and says why; the
    healthcheck must not end the supervisor for it."""
    import dataclasses

    bus = SupervisorOnBus()
    try:
        sup = bus.sup
        bus.observe.put(encode(arm_state(1)))
        sup._commanded_at = time.monotonic() - 2 * STUCK_S
        sup.state = dataclasses.replace(sup.state, stale=True)
        assert sup.status()[0] == "ok"
    finally:
        bus.close()


def test_no_states_and_no_commands_is_not_the_supervisors_fault() -> None:
    bus = SupervisorOnBus()
    try:
        sup = bus.sup
        bus.observe.put(encode(arm_state(1)))
        sup.monitor.state_at = time.monotonic() - 2 * STUCK_S  # the plant went silent (dead or hung)
        sup._commanded_at = time.monotonic() - 2 * STUCK_S
        assert sup.status()[0] == "ok"
    finally:
        bus.close()


def test_in_compose_mode_each_lost_and_returned_service_is_said(caplog) -> None:
    bus = SupervisorOnBus()
    try:
        m = bus.sup.monitor
        robot = bus.shell.robot
        with caplog.at_level(logging.INFO):
            m.on_liveliness(keys.alive(robot, "plant"), True)  # first seen: nothing to say
            m.on_liveliness(keys.alive(robot, "plant"), False)
            m.on_liveliness(keys.alive(robot, "plant"), True)
        said = [r.getMessage() for r in caplog.records if r.name.endswith("monitor")]
        assert len(said) == 2 and "plant lost its liveliness token" in said[0] and "plant is back" in said[1], said
    finally:
        bus.close()


def test_a_run_that_goes_on_after_its_last_target_says_once_that_every_target_is_done(caplog) -> None:
    """Under compose the supervisor is a service: it keeps holding the last target, and says with the run's figures
    when the demo is done (it used to run on with no word)."""
    import asyncio
    import dataclasses

    from marble.messages import types as T
    from marble.services.supervisor import _say_done

    bus = SupervisorOnBus()
    try:
        sup = bus.sup
        n = len(sup.scenario.targets)
        bus.observe.put(encode(arm_state(1)))
        sup.monitor.deadline = T.DeadlineReport(stamp_s=time.time(), t_s=1.0, rate_hz=1000.0, clock="realtime",
                                                cycles=1000, on_time=(1000,) * 3, late=(0,) * 3, missing=(0,) * 3,
                                                brake=(0,) * 3, overruns=0)
        sup.state = dataclasses.replace(sup.state, target_index=n, targets_reached=n)

        async def run() -> None:
            stop = asyncio.Event()
            await asyncio.wait_for(_say_done(sup, stop), 5.0)

        with caplog.at_level(logging.INFO):
            asyncio.run(run())
        said = [r.getMessage() for r in caplog.records if "targets done" in r.getMessage()]
        assert len(said) == 1 and f"all {n} targets done ({n} reached)" in said[0] and "collisions 0" in said[0], said
    finally:
        bus.close()


def test_the_supervisors_health_counts_the_states_that_beat_their_energy_bound() -> None:
    bus = SupervisorOnBus()
    try:
        sup = bus.sup
        sup.monitor.add_bound(5, 0.05)  # command 5 allows 5 cm/s
        fast = msgspec.structs.replace(arm_state(1, qd=(0.0, 0.0, 0.5)), cmd_seq=5)  # the prismatic axis at 0.5 m/s
        bus.observe.put(encode(msgspec.structs.replace(fast, qd=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0))))
        assert sup.status()[2]["speed_bound_violations"] == 0.0
        bus.observe.put(encode(msgspec.structs.replace(fast, seq=2, t_s=2e-3)))
        bus.observe.put(encode(msgspec.structs.replace(fast, seq=3, t_s=3e-3)))
        assert sup.status()[2]["speed_bound_violations"] == 2.0, "marble status and a healthcheck can see them"
    finally:
        bus.close()
