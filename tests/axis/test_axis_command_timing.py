"""When an axis takes up a command: in the slack right after it answered a state, never while one is due.

A command holds the axis's GIL for ~40-140 us; taken up when it arrives, it delayed the state that came in
meanwhile (most of the loop's slow cycles). While states flow it waits for the next effort to go out.
"""

import queue
import threading
import time

import numpy as np

from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import Decoder, encode
from marble.runtime.bus import Sample
from marble.runtime.memory import MemoryNetwork
from marble.runtime.service import CommonConfig, ServiceShell
from marble.services.axis import ALIGN_FLOWING_S, ALIGN_WAIT_S, AxisConfig, AxisWorker
from marble.services.supervisor.policy import PolicyParams, reach_command

Q, QD = (0.2, 0.35, 0.65), (0.0, 0.0, 0.0)
MSGPACK = "application/msgpack"


def _worker() -> tuple[AxisWorker, ServiceShell]:
    shell = ServiceShell(CommonConfig(), "axis1", MemoryNetwork().bus())
    return AxisWorker(AxisConfig(axis=1), shell), shell


def _state(seq: int, robot: str) -> Sample:
    st = T.PlantState(seq=seq, t_s=seq * 1e-3, stamp_s=time.time(), q=Q, qd=QD, x=(0.5, 0.1, 0.8), v=(0, 0, 0),
                      f_contact=(0, 0, 0), f_ext=(0, 0, 0), cmd_seq=-1, tau=(0, 0, 0))
    return Sample(keys.state(robot), encode(st), MSGPACK, None)


def _command(seq: int, robot: str) -> Sample:
    inv = [T.Invader(id=1, position=(0.45, 0.1, 0.7), radius=0.05)]
    cmd, _ = reach_command(seq, time.time(), (0.6, 0.0, 0.7), inv, np.array(Q), np.array(QD), PolicyParams())
    return Sample(keys.impedance(robot), encode(cmd), MSGPACK, None)


class _StateThread:
    """One long-lived thread answering states, like zenoh's network thread (thread idents are reused once a
    thread ends, so every state must come from the same live thread)."""

    def __init__(self, worker: AxisWorker) -> None:
        self._q: queue.Queue[Sample | None] = queue.Queue()
        self._answered = threading.Semaphore(0)
        self._t = threading.Thread(target=self._run, args=(worker,), daemon=True)
        self._t.start()

    def _run(self, worker: AxisWorker) -> None:
        while (s := self._q.get()) is not None:
            worker.on_state(s)
            self._answered.release()

    def answer(self, sample: Sample) -> None:
        self._q.put(sample)
        assert self._answered.acquire(timeout=1.0)

    def stop(self) -> None:
        self._q.put(None)


def _send_command_on_its_own_thread(worker: AxisWorker, sample: Sample) -> tuple[threading.Thread, list[float]]:
    done: list[float] = []

    def run() -> None:
        worker.on_command(sample)
        done.append(time.monotonic())

    t = threading.Thread(target=run)
    t.start()
    return t, done


def test_while_states_flow_a_command_is_taken_up_right_after_the_next_effort_not_when_it_arrives():
    worker, shell = _worker()
    states = _StateThread(worker)
    states.answer(_state(1, shell.robot))  # states are flowing
    t, done = _send_command_on_its_own_thread(worker, _command(5, shell.robot))
    time.sleep(ALIGN_WAIT_S / 4)
    assert worker.active is None and not done, "the command waits for the slack after the next effort"
    answered = time.monotonic()
    states.answer(_state(2, shell.robot))
    t.join(1.0)
    states.stop()
    assert worker.active is not None and worker.active.seq == 5
    assert done and done[0] - answered < ALIGN_WAIT_S / 4, "taken up as soon as the effort went out"


def test_with_no_states_flowing_a_command_is_taken_up_at_once_and_a_waiting_one_within_the_wait_limit():
    worker, shell = _worker()
    t0 = time.monotonic()
    worker.on_command(_command(3, shell.robot))  # no state ever: at once
    assert worker.active is not None and worker.active.seq == 3
    assert time.monotonic() - t0 < ALIGN_WAIT_S / 2

    states = _StateThread(worker)
    states.answer(_state(1, shell.robot))  # one state, then the plant falls silent
    t0 = time.monotonic()
    t, done = _send_command_on_its_own_thread(worker, _command(4, shell.robot))
    t.join(1.0)
    states.stop()
    assert worker.active.seq == 4
    assert ALIGN_WAIT_S * 0.9 <= done[0] - t0 < ALIGN_FLOWING_S, "waited for a slack that never came, then took it"


def _late_command(seq: int, robot: str, age_s: float) -> Sample:
    inv = [T.Invader(id=1, position=(0.45, 0.1, 0.7), radius=0.05)]
    cmd, _ = reach_command(seq, time.time() - age_s, (0.6, 0.0, 0.7), inv, np.array(Q), np.array(QD), PolicyParams())
    return Sample(keys.impedance(robot), encode(cmd), MSGPACK, None)


def test_a_command_that_comes_after_its_time_to_live_is_dropped_reported_and_the_one_in_force_stays():
    """A healed partition delivers the commands a link held all at once: applying them one per period replayed a
    stale plan, and the arm beat the energy bounds computed for it (tests/netns). One past its ttl is dropped."""
    worker, shell = _worker()
    errors: list[T.ErrorReport] = []
    decoder = Decoder(T.ErrorReport)
    shell.bus.subscribe(keys.error(shell.robot), lambda s: errors.append(decoder.decode(s.payload)))
    worker.take_command(_command(5, shell.robot))
    assert worker.active is not None and worker.active.seq == 5
    worker.take_command(_late_command(6, shell.robot, age_s=2.0))
    assert worker.active.seq == 5, "the command in force stays"
    assert worker.stale == 1 and worker.status()[2]["stale_dropped"] == 1.0
    assert len(errors) == 1 and errors[0].seq == 6 and "past its time to live" in errors[0].reason, errors
    worker.take_command(_late_command(7, shell.robot, age_s=0.3))  # late, but within ttl + STALE_AFTER_TTL_S
    assert worker.active.seq == 7 and worker.stale == 1
