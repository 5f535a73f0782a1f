"""The client side of the wire (marble.client, under `marble send` / `marble echo`) against real services' shells
on an in-memory bus."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator

import msgspec
import pytest

from marble.client import Ack, Refused, Robot
from marble.client import protocol as wire
from marble.client.describe import describe, message_type
from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import JSON, encode
from marble.runtime import BoundedQueue, MemoryNetwork, Sample
from marble.runtime.service import CommonConfig, ServiceShell
from marble.services.axis import AxisConfig, AxisWorker
from marble.tools.wire.command import echo

ROBOT = keys.DEFAULT_ROBOT
GOOD = {"ttl_s": 0.5, "x0": [0.6, 0, 0.7], "stiffness": [[300, 0, 0], [0, 300, 0], [0, 0, 300]],
        "damping": [[30, 0, 0], [0, 30, 0], [0, 0, 30]]}
NOT_SYMMETRIC = {**GOOD, "stiffness": [[300, 5, 0], [0, 300, 0], [0, 0, 300]]}


def cmd(**over: object) -> str:
    return json.dumps({**GOOD, **over})


class Axis:
    """A real axis worker (its shell, boundary and health) on the memory network, health every 20 ms."""

    def __init__(self, net: MemoryNetwork, axis: int = 0) -> None:
        self.shell = ServiceShell(CommonConfig(), f"axis{axis}", net.bus())
        self.worker = AxisWorker(AxisConfig(axis=axis), self.shell)
        self.shell.announce()
        self._thread = threading.Thread(target=self.shell.run_until_stopped, args=(self.worker.status, 0.02))
        self._thread.start()

    def close(self) -> None:
        self.shell.stop.set()
        self._thread.join(2.0)
        self.worker.close()
        self.shell.bus.close()


@pytest.fixture
def net() -> MemoryNetwork:
    return MemoryNetwork()


@pytest.fixture
def axis(net: MemoryNetwork) -> Iterator[Axis]:
    a = Axis(net)
    yield a
    a.close()


def test_prepare_fills_seq_and_stamp_and_keeps_given_ones() -> None:
    p = wire.prepare(wire.KINDS["impedance"], cmd(), now_s=1765600000.25)
    assert p.seq == 1765600000250000 and p.message is not None, "seq defaults to microseconds since the epoch"
    assert p.message.stamp_s == 1765600000.25, "stamp_s defaults to now"
    assert p.seq < 2**53, "a default seq is exact in a float64 / JavaScript number"
    given = wire.prepare(wire.KINDS["impedance"], cmd(seq=5, stamp_s=1765600000.0), now_s=1765600000.25)
    assert (given.seq, given.message.stamp_s) == (5, 1765600000.0)  # type: ignore[union-attr]


@pytest.mark.parametrize("text,reason", [
    (cmd(stiffness=[[300, 0, 0], [0, -1, 0], [0, 0, 300]]), "positive semi-definite"),
    (json.dumps(NOT_SYMMETRIC), "symmetric"),
    (cmd(stamp_s=1.0), "stale"),
    (cmd(x0=[0.6, 0.7]), "x0"),
    (cmd(version=2), "unsupported version 2"),
    ("{not json", "not valid JSON"),
    ("[1, 2]", "JSON object"),
])
def test_prepare_refuses_what_the_axis_would_refuse(text: str, reason: str) -> None:
    with pytest.raises(Refused, match=reason):
        wire.prepare(wire.KINDS["impedance"], text, now_s=time.time())


def test_task_kind_runs_the_supervisors_checks() -> None:
    with pytest.raises(Refused, match="needs force_tol_n"):
        wire.prepare(wire.KINDS["task"], '{"kind": "hold", "target": [0.6, 0, 0.7]}', now_s=time.time())
    with pytest.raises(Refused, match="from the shoulder"):
        wire.prepare(wire.KINDS["task"], '{"kind": "reach", "target": [3, 0, 0.7]}', now_s=time.time())


def test_payload_is_the_checked_message_in_msgpack_or_json() -> None:
    p = wire.prepare(wire.KINDS["impedance"], cmd(), now_s=time.time())
    assert msgspec.msgpack.decode(p.payload(), type=T.ImpedanceCommand) == p.message
    assert msgspec.json.decode(p.payload(JSON), type=T.ImpedanceCommand) == p.message


def send(net: MemoryNetwork, p: wire.Prepared, timeout_s: float = 2.0, settle_s: float = 1.0) -> object:
    """``Robot.send``'s answer: the Ack, or the Refused / TimeoutError raised."""
    with Robot(bus=net.bus(), robot=ROBOT, settle_s=settle_s) as robot:
        try:
            return robot.send(p, timeout=timeout_s)
        except (Refused, TimeoutError) as exc:
            return exc


def test_send_is_accepted_when_the_axis_echoes_the_seq_in_its_health(net: MemoryNetwork, axis: Axis) -> None:
    p = wire.prepare(wire.KINDS["impedance"], cmd(), now_s=time.time())
    ack = send(net, p)
    assert isinstance(ack, Ack), ack
    assert ack.by == ("axis0",) and str(p.seq) in ack.detail and "health" in ack.detail, ack
    assert axis.shell.cmd_seq == p.seq, "the axis holds the command"


def test_send_is_accepted_from_the_effort_when_the_plant_runs(net: MemoryNetwork, axis: Axis) -> None:
    axis.shell.stop.set()  # no more health messages: only the efforts can acknowledge
    time.sleep(0.05)
    plant = net.bus()
    state_pub = plant.publisher(keys.state(ROBOT))
    stop = threading.Event()

    def run_plant() -> None:
        k = 0
        while not stop.wait(0.005):
            state_pub.put(encode(T.PlantState(seq=k, t_s=k * 0.001, stamp_s=time.time(), q=(0.0, 0.3, 0.6),
                                              qd=(0.0, 0.0, 0.0), x=(0.6, 0.0, 0.7), v=(0.0, 0.0, 0.0))))
            k += 1

    t = threading.Thread(target=run_plant)
    t.start()
    try:
        p = wire.prepare(wire.KINDS["impedance"], cmd(), now_s=time.time())
        ack = send(net, p)
    finally:
        stop.set()
        t.join()
    assert isinstance(ack, Ack) and "in force" in ack.detail, ack


def test_send_reports_the_axis_reason_when_it_refuses(net: MemoryNetwork, axis: Axis) -> None:
    p = wire.prepare(wire.KINDS["impedance"], json.dumps(NOT_SYMMETRIC), now_s=time.time(), check=False)
    refused = send(net, p)
    assert isinstance(refused, Refused) and refused.service == "axis0", refused
    assert "symmetric" in refused.reason
    assert axis.shell.cmd_seq == -1, "a refused command is never put in force"


def test_error_reports_about_other_messages_are_not_the_answer(net: MemoryNetwork) -> None:
    other = net.bus()
    err = other.publisher(keys.error(ROBOT))
    p = wire.prepare(wire.KINDS["impedance"], cmd(), now_s=time.time())

    def report(seq: int, key: str) -> None:
        err.put(encode(T.ErrorReport(stamp_s=time.time(), service="axis0", key=key, reason="x", count=1, seq=seq)))

    sub = other.subscribe(keys.impedance(ROBOT), lambda s: (report(p.seq + 1, keys.impedance(ROBOT)),
                                                            report(p.seq, keys.task(ROBOT))))
    answer = send(net, p, timeout_s=0.3, settle_s=0.0)
    sub.close()
    assert isinstance(answer, TimeoutError), f"reports for another seq or key were taken as the answer: {answer}"


def test_send_without_a_robot_times_out_saying_nothing_is_alive(net: MemoryNetwork) -> None:
    p = wire.prepare(wire.KINDS["task"], '{"kind": "reach", "target": [0.6, 0, 0.7]}', now_s=time.time())
    t0 = time.monotonic()
    answer = send(net, p, timeout_s=0.3, settle_s=0.0)
    assert isinstance(answer, TimeoutError) and "services alive on arm1: none" in str(answer), answer
    assert 0.25 < time.monotonic() - t0 < 1.0, "waits for the timeout, not longer"


def test_repeat_resends_the_same_seq_at_the_rate_with_fresh_stamps(net: MemoryNetwork, axis: Axis) -> None:
    got: BoundedQueue[Sample] = BoundedQueue(1000)
    listener = net.bus()
    listener.subscribe(keys.impedance(ROBOT), got)
    p = wire.prepare(wire.KINDS["impedance"], cmd(), now_s=time.time())
    with Robot(bus=net.bus(), robot=ROBOT) as robot, robot.keep_sending(p, period_s=1 / 50, timeout=2.0) as handle:
        time.sleep(0.4)
    sent = [msgspec.msgpack.decode(s.payload, type=T.ImpedanceCommand) for s in got.drain()]
    assert handle.ack.by == ("axis0",), handle.ack
    assert 16 <= len(sent) <= 23, f"0.4 s at 50 Hz is ~21 sends, got {len(sent)}"
    assert {c.seq for c in sent} == {p.seq}, "a re-send keeps the seq (the axis refreshes its time to live)"
    stamps = [c.stamp_s for c in sent]
    assert stamps == sorted(stamps) and stamps[-1] - stamps[0] > 0.3, "each re-send is stamped anew"


# --- echo --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("key,message", [
    ("marble/arm1/command/impedance", T.ImpedanceCommand), ("marble/arm1/effort/2", T.AxisEffort),
    ("marble/x/health/plant", T.Health), ("marble/arm1/error", T.ErrorReport),
    ("marble/arm1/alive/axis0", None), ("other/key", None),
])
def test_echo_knows_the_message_type_of_each_marble_key(key: str, message: type | None) -> None:
    assert message_type(key) is message


def test_describe_decodes_known_keys_and_shows_the_rest_generically() -> None:
    report = T.ErrorReport(stamp_s=1.0, service="axis0", key="k", reason="why", count=1, seq=3)
    typed = describe(Sample("marble/arm1/error", encode(report)))
    assert typed["type"] == "ErrorReport" and typed["message"]["reason"] == "why"
    bad = describe(Sample("marble/arm1/state", msgspec.msgpack.encode({"seq": "x"})))
    assert "invalid PlantState" in bad["error"] and bad["data"] == {"seq": "x"}, bad
    raw = describe(Sample("marble/arm1/state", b"\xc1\xff"))
    assert raw["raw_base64"] == "wf8=", raw
    js = describe(Sample("some/json", b'{"a": [1, 2]}', encoding="application/json"))
    assert js["data"] == {"a": [1, 2]}, js


def test_echo_prints_count_samples_as_json_lines(net: MemoryNetwork) -> None:
    lines: list[str] = []
    pub = net.bus().publisher("marble/arm1/health/axis1")
    health = T.Health(service="axis1", stamp_s=1.0, status="ok", cmd_seq=9)

    def publish() -> None:
        time.sleep(0.05)
        for _ in range(3):
            pub.put(encode(health))

    t = threading.Thread(target=publish)
    t.start()
    printed, dropped = echo(net.bus(), "marble/arm1/health/*", lines.append, count=2, duration_s=2.0)
    t.join()
    assert (printed, dropped) == (2, 0) and len(lines) == 2
    assert json.loads(lines[0])["message"]["cmd_seq"] == 9
