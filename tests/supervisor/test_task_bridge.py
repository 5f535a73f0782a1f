"""Task commands from outside reach the supervisor through a bounded bridge: what it drops is reported."""

from __future__ import annotations

import asyncio
import time

import pytest
from testkit import SupervisorOnBus

from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import Decoder, encode
from marble.services.supervisor import TASK_QUEUE, _task_loop


def task(seq: int) -> bytes:
    return encode(T.TaskCommand(seq=seq, stamp_s=time.time(), kind="reach", target=(0.5, 0.2, 0.8)))


@pytest.mark.asyncio
async def test_each_task_dropped_from_a_full_queue_is_reported_on_the_error_key_and_the_rest_are_taken():
    s = SupervisorOnBus()
    acks: list[int] = []
    health = Decoder(T.Health)
    s.peer.subscribe(keys.health("arm1", "supervisor"), lambda m: acks.append(health.decode(m.payload).task_seq))
    stop = asyncio.Event()
    bridge = asyncio.create_task(_task_loop(s.sup, stop))
    try:
        await asyncio.sleep(0.05)  # subscribed
        pub = s.peer.publisher(keys.task("arm1"))
        burst = TASK_QUEUE + 36
        for seq in range(burst):  # all of them arrive before the supervisor takes the first one
            pub.put(task(seq))
        async with asyncio.timeout(10.0):
            while s.sup.shell.task_seq != burst - 1:
                await asyncio.sleep(0.01)
    finally:
        stop.set()
        await bridge
        s.close()
    dropped = [e for e in s.errors if e.key == keys.task("arm1")]
    assert [e.seq for e in dropped] == list(range(36)), f"the 36 oldest tasks are reported, each once: {dropped}"
    assert [e.count for e in dropped] == list(range(1, 37)), "each report carries the supervisor's running count"
    assert all(e.service == "supervisor" and "task queue full (64 tasks waiting)" in e.reason
               and "Health.task_seq" in e.reason for e in dropped), dropped[0].reason
    assert s.sup.shell.boundary.rejected == 36, "dropped tasks count as rejected messages (run report, health)"
    assert acks == list(range(36, burst)), "every task that was not dropped is taken and acknowledged, in order"
