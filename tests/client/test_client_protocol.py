"""marble.client without a network: sequence numbers, checks before sending, matching the robot's answers, what a
timeout says, and Robot / AsyncRobot against a scripted robot on the in-memory bus."""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Iterator

import msgspec
import pytest

from marble.client import AsyncRobot, ImpedanceCommand, Refused, Robot, Valley
from marble.client.answers import AckWatch, Settle, View, no_ack
from marble.client.protocol import IMPEDANCE, TASK, next_seq, prepare, prepare_message, task_command
from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import Decoder, encode
from marble.messages.validate import Envelope, Rejected, check_impedance, check_task
from marble.runtime import BoundedQueue, MemoryNetwork, Sample

ROBOT = "arm1"
NOW = 1765600000.0
TARGET = (0.6, 0.0, 0.7)
K300 = ((300.0, 0.0, 0.0), (0.0, 300.0, 0.0), (0.0, 0.0, 300.0))
B30 = ((30.0, 0.0, 0.0), (0.0, 30.0, 0.0), (0.0, 0.0, 30.0))


def impedance(**over: object) -> ImpedanceCommand:
    fields: dict[str, object] = {"seq": 0, "stamp_s": 0.0, "ttl_s": 0.2, "x0": TARGET, "stiffness": K300,
                                 "damping": B30, **over}
    return ImpedanceCommand(**fields)  # type: ignore[arg-type]


def health(service: str, **over: object) -> T.Health:
    return T.Health(service=service, stamp_s=time.time(), status="ok", **over)  # type: ignore[arg-type]


def observed(seq: int, x: tuple[float, float, float], v: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> T.PlantState:
    return T.PlantState(seq=seq, t_s=seq * 0.01, stamp_s=time.time(), q=(0.0, 0.3, 0.6), qd=(0.0, 0.0, 0.0), x=x, v=v)


class ScriptedRobot:
    """The robot's side on a memory network: a supervisor that acknowledges (or refuses) tasks, axis workers that
    acknowledge (or refuse) impedance commands, each with its liveliness token; states published on demand."""

    def __init__(self, net: MemoryNetwork, *, supervisor: bool = True, axes: int = 3, refuse: str = "",
                 ack_tasks: bool = True) -> None:
        self.bus = net.bus()
        self.refuse, self.ack_tasks = refuse, ack_tasks
        self.tasks: list[T.TaskCommand] = []
        self.commands: list[T.ImpedanceCommand] = []
        self._err = self.bus.publisher(keys.error(ROBOT))
        self._observe = self.bus.publisher(keys.observe(ROBOT))
        self._health = {name: self.bus.publisher(keys.health(ROBOT, name))
                        for name in (["supervisor"] if supervisor else []) + [f"axis{i}" for i in range(axes)]}
        for name in self._health:
            self.bus.declare_token(keys.alive(ROBOT, name))
        if supervisor:
            self.bus.subscribe(keys.task(ROBOT), self._on_task)
        if axes:
            self.bus.subscribe(keys.impedance(ROBOT), self._on_impedance)

    def _error(self, service: str, key: str, seq: int) -> None:
        self._err.put(encode(T.ErrorReport(stamp_s=time.time(), service=service, key=key, reason=self.refuse,
                                           count=1, seq=seq)))

    def _on_task(self, s: Sample) -> None:
        task = Decoder(T.TaskCommand).decode(s.payload, s.encoding)
        self.tasks.append(task)
        if self.refuse:
            self._error("supervisor", s.key, task.seq)
        elif self.ack_tasks:
            self._health["supervisor"].put(encode(health("supervisor", task_seq=task.seq)))

    def _on_impedance(self, s: Sample) -> None:
        cmd = Decoder(T.ImpedanceCommand).decode(s.payload, s.encoding)
        self.commands.append(cmd)
        for name, pub in self._health.items():
            if name.startswith("axis"):
                if self.refuse:
                    self._error(name, s.key, cmd.seq)
                else:
                    pub.put(encode(health(name, cmd_seq=cmd.seq)))

    def state(self, seq: int, x: tuple[float, float, float], v: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self._observe.put(encode(observed(seq, x, v)))


@pytest.fixture
def net() -> MemoryNetwork:
    return MemoryNetwork()


@pytest.fixture
def listener(net: MemoryNetwork) -> BoundedQueue[Sample]:
    """Everything published on the command keys."""
    q: BoundedQueue[Sample] = BoundedQueue(1000)
    net.bus().subscribe(f"{keys.ROOT}/{ROBOT}/command/*", q)
    return q


@pytest.fixture
def robot(net: MemoryNetwork) -> Iterator[Robot]:
    with Robot(bus=net.bus(), robot=ROBOT, settle_s=0.0) as r:
        yield r


# --- sequence numbers ------------------------------------------------------------------------------------


def test_seqs_increase_even_when_the_clock_goes_back_and_a_later_run_starts_above() -> None:
    seqs = [next_seq(-1, NOW)]
    for now in (NOW, NOW - 10.0, NOW + 1e-7):
        seqs.append(next_seq(seqs[-1], now))
    assert seqs == sorted(set(seqs)), f"every seq is above the one before: {seqs}"
    assert seqs[0] == int(NOW * 1e6) < 2**53, "time-based (microseconds), exact in a float64"
    assert next_seq(-1, NOW + 1.0) > seqs[-1], "a client started a second later starts above this one's seqs"


# --- checks before sending -----------------------------------------------------------------------------------


@pytest.mark.parametrize("kind,target,params,reason", [
    ("reach", (3.0, 0.0, 0.7), {}, "from the shoulder"),
    ("reach", (0.6, 0.0), {}, "3 numbers"),
    ("reach", (math.nan, 0.0, 0.7), {}, "invalid TaskCommand"),
    ("hold", TARGET, {"force_tol_n": 100.0, "position_tol_m": 0.001}, "exceeds the envelope's stiffness"),
    ("hold", TARGET, {"force_tol_n": -1.0, "position_tol_m": 0.01}, "force_tol_n"),
    ("hold", TARGET, {"force_tol_n": 10.0}, "needs force_tol_n and position_tol_m"),
    ("manipulate", TARGET, {"admittance": 0.01}, "needs admittance and weight"),
])
def test_a_task_the_supervisor_would_refuse_raises_refused_with_its_reason(
        kind: T.TaskKind, target: tuple[float, ...], params: dict[str, float], reason: str) -> None:
    with pytest.raises(Refused, match=reason) as exc:
        task_command(kind, target, 7, NOW, **params)
    assert not exc.value.sent, "refused by the client: nothing was sent"
    if len(target) == 3 and all(math.isfinite(v) for v in target):  # the supervisor's own decoder says the same
        bytes_ = encode(T.TaskCommand(seq=7, stamp_s=NOW, kind=kind, target=target, **params))  # type: ignore[arg-type]
        with pytest.raises(Rejected) as robots:
            Decoder(T.TaskCommand, lambda t: check_task(t, now_s=NOW)).decode(bytes_)
        assert str(exc.value) == str(robots.value), "the client's reason is the supervisor's"


def test_an_impedance_command_the_axes_would_refuse_raises_refused_with_their_reason() -> None:
    bad = impedance(stiffness=((300.0, 5.0, 0.0), (0.0, 300.0, 0.0), (0.0, 0.0, 300.0)))
    with pytest.raises(Refused, match="symmetric") as exc:
        prepare_message(bad, 9, NOW)
    with pytest.raises(Rejected) as axis:
        check_impedance(msgspec.structs.replace(bad, seq=9, stamp_s=NOW), now_s=NOW)
    assert str(exc.value) == str(axis.value)
    with pytest.raises(Refused, match="ttl_s"):
        prepare_message(impedance(ttl_s=-1.0), 9, NOW)  # a Struct built in Python is not validated: decode is
    with pytest.raises(Refused, match="fmax"):
        prepare_message(impedance(fields=[Valley(centre=TARGET, k=300.0, fmax=400.0)]), 9, NOW)


def test_a_tighter_envelope_given_to_the_client_is_checked() -> None:
    env = Envelope(max_speed_mps=1.0)
    with pytest.raises(Refused, match=r"speed_limit_mps 2\.0 exceeds the envelope 1\.0"):
        task_command("reach", TARGET, 1, NOW, env, speed_limit_mps=2.0)


def test_nothing_is_published_when_the_client_refuses(robot: Robot, net: MemoryNetwork,
                                                      listener: BoundedQueue[Sample]) -> None:
    ScriptedRobot(net)
    with pytest.raises(Refused):
        robot.reach((3.0, 0.0, 0.7))
    with pytest.raises(Refused):
        robot.impedance(impedance(damping=((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))))
    assert len(listener) == 0, "a refused command never reaches the bus"
    robot.reach(TARGET)
    assert len(listener) == 1, "(and the listener does hear commands)"


def test_prepare_from_json_fills_seq_and_stamp_and_keeps_given_ones() -> None:
    p = prepare(IMPEDANCE, '{"ttl_s": 0.5, "x0": [0.6, 0, 0.7]}', now_s=NOW + 0.25)
    assert p.seq == int((NOW + 0.25) * 1e6) and p.own_seq and p.message is not None and p.message.stamp_s == NOW + 0.25
    given = prepare(IMPEDANCE, f'{{"seq": 5, "stamp_s": {NOW}, "ttl_s": 0.5, "x0": [0.6, 0, 0.7]}}', now_s=NOW + 1)
    assert (given.seq, given.own_seq) == (5, False)
    with pytest.raises(Refused, match="not valid JSON"):
        prepare(TASK, "{nope", now_s=NOW)


# --- matching the answers -----------------------------------------------------------------------------------


def test_a_refusal_is_the_error_report_with_the_commands_seq_and_key() -> None:
    p = task_command("reach", TARGET, 100, NOW)
    watch = AckWatch(p, ROBOT)

    def report(seq: int, key: str) -> T.ErrorReport:
        return T.ErrorReport(stamp_s=NOW, service="supervisor", key=key, reason="no", count=1, seq=seq)

    watch.feed(report(101, keys.task(ROBOT)))
    watch.feed(report(100, keys.impedance(ROBOT)))
    assert not watch.done, "a report about another seq or another key is not the answer"
    watch.feed(report(100, keys.task(ROBOT)))
    with pytest.raises(Refused, match="no") as exc:
        watch.result()
    assert exc.value.service == "supervisor" and exc.value.sent


def test_a_task_is_acknowledged_by_the_supervisors_task_seq_or_a_later_one_of_ours() -> None:
    ours = AckWatch(task_command("reach", TARGET, 100, NOW), ROBOT)
    ours.feed(health("axis0", task_seq=100))
    ours.feed(health("supervisor", task_seq=99))
    assert not ours.done, "an earlier task, or another service's health, is no acknowledgement"
    ours.feed(health("supervisor", task_seq=101))
    assert ours.done and ours.result().by == ("supervisor",), "a later task of ours: the supervisor took this one"
    theirs = AckWatch(prepare(TASK, '{"seq": 100, "kind": "reach", "target": [0.6, 0, 0.7]}', now_s=NOW), ROBOT)
    theirs.feed(health("supervisor", task_seq=2**60))
    assert not theirs.done, "a seq the user chose is acknowledged only by itself (a larger one may be anybody's)"


def test_an_impedance_command_needs_every_axis_alive_when_it_was_sent() -> None:
    view = View(ROBOT)
    for name in ("axis0", "axis1", "axis2", "supervisor"):
        view.on_alive(keys.alive(ROBOT, name), True)
    watch = view.ack_watch(prepare_message(impedance(), 50, NOW))
    watch.feed(health("axis0", cmd_seq=50))
    watch.feed(T.AxisEffort(axis=1, seq=3, tau=0.0, cmd_seq=50))
    watch.feed(health("axis2", cmd_seq=49))
    assert not watch.done, "axis2 has not acknowledged"
    watch.feed(health("axis2", cmd_seq=50))
    ack = watch.result()
    assert ack.by == ("axis0", "axis1", "axis2") and "cmd_seq 50 in axis0's health" in ack.detail, ack


def test_the_end_point_settles_only_when_near_and_slow_for_long_enough() -> None:
    settle = Settle(TARGET, 0.03, 0.05, settle_time_s=0.2)
    settle.feed(observed(0, (0.61, 0.0, 0.7), (0.3, 0.0, 0.0)))  # near, but fast: passing through
    for k in range(1, 20):
        settle.feed(observed(k, (0.61, 0.0, 0.7)))
    assert not settle.done, "0.18 s near and slow is not yet settled"
    settle.feed(observed(22, (0.61, 0.0, 0.7)))
    assert settle.done and settle.state is not None and settle.state.seq == 22, "0.21 s near and slow: settled"


# --- what a timeout says ---------------------------------------------------------------------------------


def test_a_task_timeout_tells_no_supervisor_from_a_silent_one() -> None:
    view = View(ROBOT)
    view.on_alive(keys.alive(ROBOT, "axis0"), True)
    watch = AckWatch(task_command("reach", TARGET, 7, NOW), ROBOT)
    text = no_ack(watch, view, 2.0, "tcp/127.0.0.1:7447")
    assert text.startswith("no health from the supervisor at all") and "--robot arm1" in text, text
    assert "tcp/127.0.0.1:7447" in text and "services alive on arm1: axis0" in text, text
    view.on_alive(keys.alive(ROBOT, "supervisor"), True)
    text = no_ack(watch, view, 2.0, "tcp/127.0.0.1:7447")
    assert text.startswith("the supervisor is alive but did not acknowledge task 7 within 2 s"), text


def test_an_impedance_timeout_names_the_axes_that_did_not_acknowledge() -> None:
    view = View(ROBOT)
    assert no_ack(view.ack_watch(prepare_message(impedance(), 8, NOW)), view, 1.0, "x").startswith(
        "no health from any axis worker at all")
    for name in ("axis0", "axis1"):
        view.on_alive(keys.alive(ROBOT, name), True)
    watch = view.ack_watch(prepare_message(impedance(), 8, NOW))
    watch.feed(health("axis0", cmd_seq=8))
    text = no_ack(watch, view, 1.0, "x")
    assert text.startswith("axis1 did not acknowledge impedance command 8 within 1 s (acknowledged by axis0"), text


# --- Robot on the memory bus ---------------------------------------------------------------------------------


def test_reach_returns_once_the_supervisor_acknowledged(robot: Robot, net: MemoryNetwork) -> None:
    scripted = ScriptedRobot(net)
    first = robot.reach(TARGET)
    second = robot.reach((0.55, 0.3, 0.7))
    assert [t.seq for t in scripted.tasks] == [first.seq, second.seq] and second.seq > first.seq
    assert first.by == ("supervisor",) and first.health is not None and first.health.task_seq == first.seq


def test_reach_raises_the_supervisors_refusal(robot: Robot, net: MemoryNetwork) -> None:
    ScriptedRobot(net, refuse="target is inside an invader")
    with pytest.raises(Refused, match="inside an invader") as exc:
        robot.reach(TARGET)
    assert exc.value.service == "supervisor" and exc.value.sent


def test_reach_times_out_saying_the_supervisor_is_alive_but_silent(robot: Robot, net: MemoryNetwork) -> None:
    ScriptedRobot(net, ack_tasks=False)
    t0 = time.monotonic()
    with pytest.raises(TimeoutError, match="the supervisor is alive but did not acknowledge task"):
        robot.reach(TARGET, timeout=0.2)
    assert 0.15 < time.monotonic() - t0 < 1.0, "waits for the timeout, not longer"


def test_reach_with_settle_returns_the_state_in_which_it_settled(robot: Robot, net: MemoryNetwork) -> None:
    scripted = ScriptedRobot(net)
    states: list[T.PlantState] = []
    robot.on_state(states.append)
    stop = threading.Event()

    def arrive() -> None:  # the end-point converges on the target, one observed state per 10 ms of simulated time
        k = 0
        while not stop.wait(0.002) and k < 1000:
            scripted.state(k, (0.6 - 0.2 / (k + 1), 0.0, 0.7))
            k += 1

    t = threading.Thread(target=arrive)
    t.start()
    try:
        ack = robot.reach(TARGET, settle=True, tol_m=0.03, settle_timeout=5.0)
    finally:
        stop.set()
        t.join()
    assert ack.state is not None and math.dist(ack.state.x, TARGET) < 0.03, ack.state
    assert ack.state.seq >= 26, "settled only after 0.2 s within the tolerance (from k = 6 on)"
    assert [s.seq for s in states] == list(range(len(states))), "on_state saw every state, in order"


def test_an_impedance_command_is_kept_alive_within_its_ttl_until_closed(
        robot: Robot, net: MemoryNetwork, listener: BoundedQueue[Sample]) -> None:
    scripted = ScriptedRobot(net)
    with robot.impedance(impedance(ttl_s=0.1)) as handle:
        assert handle.ack.by == ("axis0", "axis1", "axis2"), handle.ack
        time.sleep(0.32)
    time.sleep(0.15)
    sent = [msgspec.msgpack.decode(s.payload, type=T.ImpedanceCommand) for s in listener.drain()]
    assert 5 <= len(sent) <= 8, f"re-sent every ttl/2 = 50 ms for 0.32 s (~7 copies): {len(sent)} copies"
    assert {c.seq for c in sent} == {handle.seq} and handle.sent == len(sent)
    stamps = [c.stamp_s for c in sent]
    assert stamps == sorted(stamps) and stamps[-1] - stamps[0] > 0.2, "each copy is stamped anew"
    assert len(scripted.commands) == len(sent) and not handle.active, "nothing is sent after close()"


def test_a_refused_copy_stops_the_keep_alive(robot: Robot, net: MemoryNetwork) -> None:
    scripted = ScriptedRobot(net)
    handle = robot.impedance(impedance(ttl_s=0.05))
    scripted.refuse = "command would allow 4 m/s"
    time.sleep(0.2)
    assert not handle.active and handle.refused is not None and "4 m/s" in handle.refused.reason
    handle.close()


def test_wait_for_state_says_when_nothing_is_heard(robot: Robot) -> None:
    with pytest.raises(TimeoutError, match="nothing heard from robot arm1 at all"):
        robot.wait_for_state(0.1)


def test_status_shows_alive_services_and_their_latest_health(robot: Robot, net: MemoryNetwork) -> None:
    ScriptedRobot(net)
    robot.reach(TARGET)
    st = robot.status()
    assert st["alive"] == ["axis0", "axis1", "axis2", "supervisor"] and st["health"]["supervisor"].task_seq > 0, st


# --- AsyncRobot: the same core on asyncio -------------------------------------------------------------------


@pytest.mark.asyncio
async def test_async_robot_acknowledges_refuses_and_keeps_alive(net: MemoryNetwork,
                                                                listener: BoundedQueue[Sample]) -> None:
    scripted = ScriptedRobot(net)
    async with AsyncRobot(bus=net.bus(), robot=ROBOT, settle_s=0.5) as robot:
        ack = await robot.hold(TARGET, force_tol=10.0, position_tol=0.02)
        assert ack.by == ("supervisor",) and scripted.tasks[-1].kind == "hold"
        assert robot.status()["alive"] == ["axis0", "axis1", "axis2", "supervisor"]
        handle = await robot.impedance(impedance(ttl_s=0.1))
        assert handle.ack.by == ("axis0", "axis1", "axis2")
        await asyncio.sleep(0.28)
        handle.close()
        assert 4 <= len(listener) - 1 <= 7, f"the task and ~6 impedance copies, got {len(listener)}"
        scripted.refuse = "no"
        with pytest.raises(Refused, match="no"):
            await robot.transport(TARGET, admittance=0.02)
        with pytest.raises(TimeoutError, match="no observed state"):
            await robot.wait_for_state(0.1)
