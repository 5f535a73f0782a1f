"""The supervisor's policy loop wakes on each new observed state, from the bus thread or the event loop's own, and
otherwise sleeps: no polling."""

from __future__ import annotations

import asyncio
import threading

import pytest
from testkit import SupervisorOnBus, arm_state

from marble.messages.codec import encode
from marble.services.supervisor import _policy_loop


async def until(condition, timeout_s: float = 5.0) -> None:  # type: ignore[no-untyped-def]
    async with asyncio.timeout(timeout_s):
        while not condition():
            await asyncio.sleep(0.005)


@pytest.mark.asyncio
async def test_a_state_observed_on_any_thread_wakes_the_policy_loop_and_nothing_else_does():
    s = SupervisorOnBus()
    steps = 0
    command = s.sup.command

    def counted() -> None:
        nonlocal steps
        steps += 1
        command()

    s.sup.command = counted  # type: ignore[method-assign]
    stop = asyncio.Event()
    loop_task = asyncio.create_task(_policy_loop(s.sup, stop))
    try:
        await asyncio.sleep(0.05)
        idle = steps
        await asyncio.sleep(0.2)
        assert steps == idle, f"no state, no step: {steps - idle} steps in 0.2 s (a 2 ms poll would make ~100)"

        s.observe.put(encode(arm_state(0)))  # the in-memory bus calls the monitor here, on the loop's own thread
        await until(lambda: len(s.commands) == 1)
        assert s.commands[0].seq == 1, "the first state is commanded without anyone calling command()"

        # zenoh's way: the callback on another thread; 25 ms of simulated time later, so a command is due
        feeder = threading.Thread(target=lambda: s.observe.put(encode(arm_state(25))))
        feeder.start()
        feeder.join()
        await until(lambda: len(s.commands) == 2)
        assert s.commands[1].seq == 2, "a state from a bus thread wakes the loop too"

        before = steps
        for seq in range(26, 36):  # ten states within one command period, before the loop gets to run
            s.observe.put(encode(arm_state(seq)))
        await asyncio.sleep(0.05)
        assert steps - before == 1, f"a burst of states is one step, on the latest: {steps - before} steps"
        assert len(s.commands) == 2, "and commands nothing before 20 ms of simulated time have passed"
    finally:
        stop.set()
        async with asyncio.timeout(1.0):
            await loop_task  # the stop wakes it: it does not wait for another state
        s.close()
