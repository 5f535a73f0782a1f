"""The plant loop on the in-memory bus: one step per state, fallbacks for silent axes, deterministic lockstep."""

import threading
from collections.abc import Callable

import msgspec
import numpy as np

from marble.core.arm import gravity_effort
from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import encode
from marble.runtime.memory import MemoryNetwork
from marble.runtime.service import CommonConfig, ServiceShell
from marble.services.plant.service import PlantConfig, PlantLoop


def run_plant(clock: str, answering_axes: tuple[int, ...], duration_s: float = 0.3, tau: float = 0.0,
              cmd_of: Callable[[int, int], int | None] = lambda axis, seq: 5):
    """The plant against axes that answer every state with ``tau`` plus gravity, applying the command
    ``cmd_of(axis, seq)``; an axis is silent for the states where it gives None."""
    net = MemoryNetwork()
    shell = ServiceShell(CommonConfig(), "plant", net.bus())
    loop = PlantLoop(PlantConfig(clock=clock, duration_s=duration_s, warmup_timeout_s=0.2,
                                 lockstep_timeout_s=0.05), shell)
    axes = net.bus()
    dec = msgspec.msgpack.Decoder(T.PlantState)
    pubs = {i: axes.publisher(keys.effort("arm1", i)) for i in answering_axes}
    states: list[T.PlantState] = []

    def answer(sample):
        st = dec.decode(sample.payload)
        states.append(st)
        g = gravity_effort(np.asarray(st.q))
        for i, pub in pubs.items():
            if (cmd := cmd_of(i, st.seq)) is not None:
                pub.put(encode(T.AxisEffort(axis=i, seq=st.seq, tau=tau + float(g[i]), cmd_seq=cmd)))

    axes.subscribe(keys.state("arm1"), answer)
    loop.run(threading.Event())
    shell.close()
    return loop, states


def test_lockstep_takes_exactly_one_step_per_state_and_acknowledges_the_command():
    loop, states = run_plant("lockstep", (0, 1, 2))
    m = loop.monitor
    assert m.cycles == 300 and loop.closed == 300, "0.3 s at 1 kHz is 300 steps"
    assert abs(loop.plant.t_s - 0.3) < 1e-9
    assert m.missed == [0, 0, 0] and m.brake == [0, 0, 0]
    running = [s for s in states if s.t_s > 0]
    assert [s.seq for s in running] == list(range(1, len(running) + 1)), "every state answered, in order"
    assert running[-1].cmd_seq == 5, "the state acknowledges the command the efforts applied"


def test_lockstep_is_deterministic():
    a = run_plant("lockstep", (0, 1, 2), tau=1.5)[1]
    b = run_plant("lockstep", (0, 1, 2), tau=1.5)[1]
    assert [s.q for s in a] == [s.q for s in b], "same efforts, same trajectory, bit for bit"


def test_a_silent_axis_gets_its_last_effort_once_then_the_brake():
    loop, _ = run_plant("realtime", (0, 1), duration_s=0.2)
    m = loop.monitor
    assert m.missed[2] == m.cycles, "axis 2 never answers"
    assert m.brake[2] == m.cycles - 1, "one reuse, then braked every period"
    assert m.missed[0] == 0 and m.missed[1] == 0
    assert np.abs(loop.plant.qd).max() < 1e-3, "the braked axis holds its weight; the others compensate theirs"


def test_a_period_with_a_fallback_effort_acknowledges_no_command():
    """Axis 2 dies after 50 periods while the others take up a new command. Its last command is not in force in
    the braked periods, and must not be echoed as if it were: the supervisor judges each state by the energy
    bound of the command it echoes."""

    def cmd_of(axis: int, seq: int) -> int | None:
        if seq < 50:
            return 5
        return None if axis == 2 else 6

    loop, states = run_plant("realtime", (0, 1, 2), duration_s=0.15, cmd_of=cmd_of)
    assert loop.monitor.missed[2] > 50, "axis 2 went silent"
    assert {s.cmd_seq for s in states if 5 < s.seq <= 50} == {5}, "while all three answered, command 5 was in force"
    assert {s.cmd_seq for s in states if s.seq > 51} == {-1}, "no command was in force with a braked axis"


def realtime_plant(duration_s: float):
    """A real-time plant on the in-memory bus, and the axes' side of that bus: its publishers of the efforts."""
    net = MemoryNetwork()
    shell = ServiceShell(CommonConfig(), "plant", net.bus())
    loop = PlantLoop(PlantConfig(clock="realtime", duration_s=duration_s, warmup_timeout_s=0.2), shell)
    axes = net.bus()
    pubs = {i: axes.publisher(keys.effort("arm1", i)) for i in range(3)}
    return shell, loop, axes, msgspec.msgpack.Decoder(T.PlantState), pubs


def test_cycles_completed_after_their_deadline_count_in_the_latency_figures():
    """Axis 2 answers every state 1.5 periods late: every cycle is a miss, and the latency says how late."""
    shell, loop, axes, dec, pubs = realtime_plant(0.2)

    def answer(sample):
        st = dec.decode(sample.payload)
        g = gravity_effort(np.asarray(st.q))
        efforts = {i: encode(T.AxisEffort(axis=i, seq=st.seq, tau=float(g[i]))) for i in range(3)}
        pubs[0].put(efforts[0])
        pubs[1].put(efforts[1])
        if st.t_s == 0.0 and st.seq == 0:  # warm-up: answer at once
            pubs[2].put(efforts[2])
        else:
            threading.Timer(0.0015, pubs[2].put, (efforts[2],)).start()

    axes.subscribe(keys.state("arm1"), answer)
    loop.run(threading.Event())
    shell.close()
    m = loop.monitor
    # a period whose tick the plant itself overran (a stalled test machine) gives the late effort time to make it
    assert m.missed[2] >= m.cycles - 2 - m.overruns and m.late[2] > 0.8 * m.cycles, "axis 2 is late every period"
    total = m.total_latency()
    assert 1000.0 <= total.p50 <= 5000.0, f"the late cycles are counted, with their real latency: {total}"
    assert m.window_latency().p50 >= 1000.0


def _run_with_axes_answering(stall_at: int | None):  # type: ignore[no-untyped-def]
    """A 400-period real-time run whose axes answer from another thread ~0.1 ms after each state, as over a real
    bus; with ``stall_at``, that plant step takes 100 ms longer. Returns the loop."""
    import queue
    import time

    shell, loop, axes, dec, pubs = realtime_plant(0.4)
    inbox: queue.Queue = queue.Queue()

    def worker():
        while (st := inbox.get()) is not None:
            time.sleep(1e-4)
            g = gravity_effort(np.asarray(st.q))
            for i, pub in pubs.items():
                pub.put(encode(T.AxisEffort(axis=i, seq=st.seq, tau=float(g[i]), cmd_seq=5)))

    axes.subscribe(keys.state("arm1"), lambda sample: inbox.put(dec.decode(sample.payload)))
    step, steps = loop.plant.step, []

    def stalling_step(*args):
        steps.append(None)
        if len(steps) == stall_at:
            time.sleep(0.1)
        return step(*args)

    loop.plant.step = stalling_step
    answering = threading.Thread(target=worker, daemon=True)
    answering.start()
    try:
        loop.run(threading.Event())
    finally:
        inbox.put(None)
        answering.join(5.0)
        shell.close()
    return loop


def test_after_a_stall_of_the_plant_it_catches_up_without_failing_the_axes():
    """The plant process stalls for 100 ms (one step takes that long). It then runs behind its ticks and catches
    up; the axes still answer every state within a fraction of a period, so the stall must read as the plant's
    late ticks (overruns), not as ~100 missed cycles of every axis with the arm braked through them. The same run
    without the stall, just before, is this machine's floor: the stall may add at most 10 missed cycles to it."""
    floor = _run_with_axes_answering(stall_at=None).monitor
    loop = _run_with_axes_answering(stall_at=150)
    m = loop.monitor
    assert loop.closed == 400, "the run is 400 periods long"
    assert m.overruns >= 50, f"the plant ran behind its ticks after the stall ({m.overruns} late ticks)"
    assert m.cycles_missed <= floor.cycles_missed + 10, (
        f"{m.cycles_missed} missed cycles with the stall, {floor.cycles_missed} without: the catch-up failed the axes")
    assert max(m.brake) <= max(floor.brake) + 10, f"braked periods {m.brake} vs {floor.brake} without the stall"
