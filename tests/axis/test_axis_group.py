"""Several axes in one process (``--axes G``): each axis keeps its own worker, name, token, health and effort key,
and answers a state exactly as a process of its own would; only the bus is shared."""

from __future__ import annotations

import queue
import threading
import time

import msgspec
import numpy as np
from testkit import arm_state, eventually

from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import Decoder, encode
from marble.runtime.bus import Sample
from marble.runtime.memory import MemoryNetwork
from marble.runtime.service import CommonConfig, ServiceShell
from marble.services.axis import ALIGN_WAIT_S, AxisConfig, AxisGroup, AxisWorker
from marble.services.supervisor.policy import PolicyParams, reach_command

ROBOT = keys.DEFAULT_ROBOT
Q, QD = (0.2, 0.35, 0.65), (0.1, -0.2, 0.05)


class Plant:
    """The plant's side of the bus: sends a command and a state, collects the efforts and health by key."""

    def __init__(self, net: MemoryNetwork) -> None:
        self.bus = net.bus()
        self.efforts: dict[str, T.AxisEffort] = {}
        self.health: dict[str, T.Health] = {}
        self._efforts, self._health = Decoder(T.AxisEffort), Decoder(T.Health)
        self.bus.subscribe(keys.effort(ROBOT, "*"), self._on_effort)
        self.bus.subscribe(keys.health(ROBOT, "*"), self._on_health)

    def _on_effort(self, s: Sample) -> None:
        self.efforts[s.key] = self._efforts.decode(s.payload)

    def _on_health(self, s: Sample) -> None:
        self.health[s.key] = self._health.decode(s.payload)

    def drive(self) -> None:
        inv = [T.Invader(id=1, position=(0.45, 0.1, 0.7), radius=0.05)]
        cmd, _ = reach_command(7, time.time(), (0.6, 0.0, 0.7), inv, np.array(Q), np.array(QD), PolicyParams())
        self.bus.publisher(keys.impedance(ROBOT)).put(encode(cmd))
        self.bus.publisher(keys.state(ROBOT)).put(encode(arm_state(42, Q, QD)))


def separate_workers(net: MemoryNetwork) -> list[tuple[AxisWorker, ServiceShell]]:
    """Today's topology: one shell (one bus) and one worker per axis."""
    out = []
    for axis in range(3):
        shell = ServiceShell(CommonConfig(), f"axis{axis}", net.bus())
        out.append((AxisWorker(AxisConfig(axis=axis), shell), shell))
    return out


def test_one_process_of_three_axes_answers_a_state_with_each_axis_effort_on_its_own_key_as_separate_workers_do():
    net = MemoryNetwork()
    group = AxisGroup(AxisConfig(axis=0, group=3), net.bus())
    plant = Plant(net)
    plant.drive()

    ref_net = MemoryNetwork()
    workers = separate_workers(ref_net)
    ref = Plant(ref_net)
    ref.drive()

    assert sorted(plant.efforts) == [keys.effort(ROBOT, i) for i in range(3)], "3 efforts on the 3 axes' keys"
    for i in range(3):
        key = keys.effort(ROBOT, i)
        got, want = plant.efforts[key], ref.efforts[key]
        assert (got.axis, got.seq, got.cmd_seq, got.holding) == (i, 42, 7, False), f"axis {i} answers state 42"
        assert got.tau == want.tau, f"axis {i}: {got.tau} N(m) from the group, {want.tau} from its own process"
    taus = [plant.efforts[keys.effort(ROBOT, i)].tau for i in range(3)]
    assert len(set(taus)) == 3, f"each axis computes its own effort from its own kinematics: {taus}"
    for i in range(3):
        h = plant.health[keys.health(ROBOT, f"axis{i}")]
        assert h.service == f"axis{i}" and h.cmd_seq == 7, f"axis {i} acknowledges the command on its own key"
        assert (h.model, h.axes) == ("rrp", 3)
    group.close()
    for worker, shell in workers:
        worker.close()
        shell.close()


def test_every_axis_of_the_process_has_its_own_token_and_health_and_one_stop_ends_them_all():
    net = MemoryNetwork()
    bus = net.bus()
    group = AxisGroup(AxisConfig(axis=1, group=2), bus)
    plant = Plant(net)
    group.announce()
    assert net.alive_keys() >= {keys.alive(ROBOT, "axis1"), keys.alive(ROBOT, "axis2")}
    assert all(s.stop is group.stop for s in group.shells), "one stop for every axis of the process"
    runner = threading.Thread(target=group.run_until_stopped, kwargs={"health_period_s": 0.01})
    runner.start()
    deadline = time.monotonic() + 5.0
    while len(plant.health) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    group.stop.set()
    runner.join(5.0)
    assert not runner.is_alive(), "setting the one stop ends the health loop of every axis"
    assert {k: h.service for k, h in plant.health.items()} == {
        keys.health(ROBOT, "axis1"): "axis1", keys.health(ROBOT, "axis2"): "axis2"}, "each axis's health on its key"
    assert all(h.status == "stopping" for h in plant.health.values()), "every axis says it is stopping"
    group.close()
    assert not any("/alive/axis" in k for k in net.alive_keys()), "every axis's token is withdrawn"
    plant.bus.publisher(keys.state(ROBOT)).put(encode(arm_state(1, Q, QD)))
    assert keys.effort(ROBOT, 1) not in plant.efforts, "a closed group answers no state"
    assert not bus.closed, "a bus handed in is left open for its owner"


def test_a_group_of_one_is_the_single_axis_worker_of_today():
    net = MemoryNetwork()
    group = AxisGroup(AxisConfig(axis=2), net.bus())
    assert [s.name for s in group.shells] == ["axis2"] and [w.params.axis for w in group.workers] == [2]
    group.close()


def test_a_process_of_several_axes_sends_its_efforts_batched_and_a_single_axis_express():
    """Several axes in one process send their efforts in one batch (express: more misses, measured in AxisGroup)."""
    net = MemoryNetwork()
    group, single = AxisGroup(AxisConfig(axis=0, group=3), net.bus()), AxisGroup(AxisConfig(axis=0), net.bus())
    assert [w._pub.realtime for w in group.workers] == [False] * 3, "several axes: ordinary batches"
    assert single.workers[0]._pub.realtime, "one axis per process: express, as it always was"
    group.close()
    single.close()


def _group_of_three() -> tuple[MemoryNetwork, AxisGroup, Plant, list[T.ErrorReport]]:
    """A process of axes 0-2, a plant, and the error reports it hears."""
    net = MemoryNetwork()
    group = AxisGroup(AxisConfig(axis=0, group=3), net.bus())
    plant = Plant(net)
    errors: list[T.ErrorReport] = []
    reports = Decoder(T.ErrorReport)
    plant.bus.subscribe(keys.error(ROBOT), lambda s: errors.append(reports.decode(s.payload)))
    return net, group, plant, errors


def _count_subs(net: MemoryNetwork, key: str) -> int:
    return sum(1 for s in net._subs if s.pattern == tuple(key.split("/")))


def test_a_process_of_several_axes_takes_each_state_once_and_reports_a_state_it_cannot_use_once():
    """One state subscription for the group (G would cost G deliveries and decodes of every state); a state of
    another arm's number of axes is reported once, on the first axis's error key, and no axis answers it."""
    net, group, plant, errors = _group_of_three()
    assert _count_subs(net, keys.state(ROBOT)) == 1, "one subscription to the states for 3 axes"
    plant.drive()
    assert len(plant.efforts) == 3, "and every axis answers from it"
    plant.efforts.clear()
    wrong = T.PlantState(seq=43, t_s=0.043, stamp_s=time.time(), q=(0.1,) * 7, qd=(0.0,) * 7, x=(0.5, 0.0, 0.7),
                         v=(0.0, 0.0, 0.0), tau=(0.0,) * 7)
    plant.bus.publisher(keys.state(ROBOT)).put(encode(wrong))
    assert plant.efforts == {}, "no axis answers a state of 7 axes for an arm of 3"
    assert [(e.service, e.seq) for e in errors] == [("axis0", 43)], f"reported once, by axis0: {errors}"
    assert "start it for the same model" in errors[0].reason
    group.close()


def test_a_process_of_several_axes_takes_each_command_once_every_axis_judges_it_and_a_bad_one_is_reported_once():
    """One command subscription for the group (G woke G threads per command, each with its own decode and
    validation); every axis still takes the command up and acknowledges it on its own key. A command the envelope
    refuses is reported once, on the first axis's error key, and the command in force stays on every axis."""
    net, group, plant, errors = _group_of_three()
    assert _count_subs(net, keys.impedance(ROBOT)) == 1, "one subscription to the commands for 3 axes"
    plant.drive()  # command 7, then a state
    assert [w.active.seq for w in group.workers if w.active is not None] == [7, 7, 7], "every axis took it up"
    assert {plant.health[keys.health(ROBOT, f"axis{i}")].cmd_seq for i in range(3)} == {7}, "each acknowledged it"
    inv = [T.Invader(id=1, position=(0.45, 0.1, 0.7), radius=0.05)]
    good, _ = reach_command(8, time.time(), (0.6, 0.0, 0.7), inv, np.array(Q), np.array(QD), PolicyParams())
    bad = msgspec.structs.replace(good, stiffness=((-100.0, 0.0, 0.0), (0.0, 100.0, 0.0), (0.0, 0.0, 100.0)))
    plant.bus.publisher(keys.impedance(ROBOT)).put(encode(bad))
    assert [w.active.seq for w in group.workers if w.active is not None] == [7, 7, 7], "the command in force stays"
    assert [(e.service, e.seq) for e in errors] == [("axis0", 8)], f"reported once, by axis0: {errors}"
    assert "stiffness K" in errors[0].reason
    plant.bus.publisher(keys.state(ROBOT)).put(encode(arm_state(43, Q, QD)))
    assert {plant.efforts[keys.effort(ROBOT, i)].cmd_seq for i in range(3)} == {7}, "and every axis applies it"
    group.close()


def test_while_states_flow_a_process_of_several_axes_takes_a_command_up_after_its_last_effort_of_a_state():
    """The group's command waits for the slack after the efforts of all its axes (not after the first axis's, when
    the others still have theirs to compute), as a single axis waits for its own."""
    net = MemoryNetwork()
    group = AxisGroup(AxisConfig(axis=0, group=3), net.bus())
    plant = Plant(net)
    taken: list[tuple[float, int]] = []  # (when, efforts sent by then)
    answer = group.workers[2].answer

    def last_answer(state: T.PlantState, t0: float) -> None:
        time.sleep(ALIGN_WAIT_S / 4)  # the last axis of the group is slow: a command must not come in before it
        answer(state, t0)

    group.workers[2].answer = last_answer  # type: ignore[method-assign]
    inv = [T.Invader(id=1, position=(0.45, 0.1, 0.7), radius=0.05)]
    cmd, _ = reach_command(9, time.time(), (0.6, 0.0, 0.7), inv, np.array(Q), np.array(QD), PolicyParams())
    sample = Sample(keys.impedance(ROBOT), encode(cmd), "application/msgpack", None)
    states: queue.Queue[int | None] = queue.Queue()

    def state_thread() -> None:  # one long-lived thread, like zenoh's network thread
        while (seq := states.get()) is not None:
            group.on_state(Sample(keys.state(ROBOT), encode(arm_state(seq, Q, QD)), "application/msgpack", None))

    t = threading.Thread(target=state_thread, daemon=True)
    t.start()
    states.put(1)
    assert eventually(lambda: len(plant.efforts) == 3, 1.0), "states are flowing"
    plant.efforts.clear()

    def command() -> None:
        group.on_command(sample)
        taken.append((time.monotonic(), len(plant.efforts)))

    c = threading.Thread(target=command)
    c.start()
    time.sleep(ALIGN_WAIT_S / 8)
    states.put(2)
    c.join(1.0)
    states.put(None)
    t.join(1.0)
    assert taken and taken[0][1] == 3, f"taken up once all 3 efforts for state 2 went out, not before: {taken}"
    assert [w.active.seq for w in group.workers if w.active is not None] == [9, 9, 9]
    group.close()


def test_the_axes_of_a_process_work_out_a_commands_energy_bound_and_effort_change_once_and_judge_it_alike(
        monkeypatch):
    """Axes that judge a command from the same state share its figures (its energy bound, how far it steps the
    efforts): the group works each out once, where processes of their own work it out once each. Every axis still
    takes it up or refuses it itself, with its own acknowledgement."""
    import marble.services.axis as axis_service

    calls = {"bound": 0, "change": 0}

    def counted(name, f):
        def wrapper(*args, **kwargs):
            calls[name] += 1
            return f(*args, **kwargs)
        return wrapper

    monkeypatch.setattr(axis_service, "speed_bound", counted("bound", axis_service.speed_bound))
    monkeypatch.setattr(axis_service, "effort_change", counted("change", axis_service.effort_change))
    inv = [T.Invader(id=1, position=(0.45, 0.1, 0.7), radius=0.05)]

    def commands(bus) -> None:  # a state; command 7 taken while holding, a state, then command 8 re-aims the reach
        pub = bus.publisher(keys.impedance(ROBOT))
        bus.publisher(keys.state(ROBOT)).put(encode(arm_state(40, Q, QD)))
        for seq, target in ((7, (0.6, 0.0, 0.7)), (8, (0.5, 0.2, 0.75))):
            cmd, _ = reach_command(seq, time.time(), target, inv, np.array(Q), np.array(QD), PolicyParams())
            pub.put(encode(cmd))
            bus.publisher(keys.state(ROBOT)).put(encode(arm_state(40 + seq, Q, QD)))

    _, group, plant, _ = _group_of_three()
    commands(plant.bus)
    assert calls == {"bound": 2, "change": 1}, f"each figure once per command for the 3 axes: {calls}"
    assert [w.active.seq for w in group.workers if w.active is not None] == [8, 8, 8]
    assert {plant.health[keys.health(ROBOT, f"axis{i}")].cmd_seq for i in range(3)} == {8}, "each acknowledged it"
    fades = {w.active.previous is not None for w in group.workers}  # type: ignore[union-attr]
    assert len(fades) == 1, "and every axis made the same choice between fading it in and taking it at once"
    group.close()
    calls.update(bound=0, change=0)
    ref_net = MemoryNetwork()
    workers = separate_workers(ref_net)
    commands(Plant(ref_net).bus)
    assert calls == {"bound": 6, "change": 3}, f"processes of their own: each axis its own: {calls}"
    for worker, shell in workers:
        worker.close()
        shell.close()
