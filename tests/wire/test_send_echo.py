"""`marble send` and `marble echo` as processes against a real router and a real axis worker on loopback."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import msgspec
import pytest
from testkit import eventually

from marble.messages import keys
from marble.messages import types as T
from marble.runtime import JSON, BoundedQueue, BusConfig, Sample
from marble.runtime.config import free_port
from marble.runtime.zenoh_bus import ZenohBus, open_bus

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
ROBOT = "arm1"
GOOD = {"ttl_s": 0.5, "x0": [0.6, 0, 0.7], "stiffness": [[300, 0, 0], [0, 300, 0], [0, 0, 300]],
        "damping": [[30, 0, 0], [0, 30, 0], [0, 0, 30]]}


class Child:
    """A child process; a thread collects each output stream's lines (waits can time out)."""

    def __init__(self, args: list[str]) -> None:
        self.proc = subprocess.Popen([sys.executable, *args], cwd=ROOT, stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.out: list[str] = []
        self.err: list[str] = []
        self._readers = [threading.Thread(target=self._read, args=(s, lines), daemon=True)
                         for s, lines in ((self.proc.stdout, self.out), (self.proc.stderr, self.err))]
        for r in self._readers:
            r.start()

    @staticmethod
    def _read(stream, lines: list[str]) -> None:  # type: ignore[no-untyped-def]
        for line in stream:
            lines.append(line.rstrip("\n"))

    def wait_line(self, lines: list[str], prefix: str, timeout_s: float = 10.0) -> None:
        if not eventually(lambda: any(ln.startswith(prefix) for ln in lines), timeout_s):
            raise AssertionError(f"no line starting with {prefix!r} in {timeout_s} s: {self.out} {self.err}")

    def stop(self, timeout_s: float = 5.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            rc = self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait()
        for r in self._readers:
            r.join(2.0)
        for pipe in (self.proc.stdout, self.proc.stderr):
            if pipe is not None:
                pipe.close()
        return rc


@pytest.fixture(scope="module")
def robot() -> Iterator[str]:
    """A router and the axis-0 worker of robot arm1; yields the router's endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = Child(["-m", "marble.services.router", "--listen", endpoint])
    router.wait_line(router.out, f"router ready on {endpoint}")
    axis = Child(["-m", "marble.services.axis", "--axis", "0", "--robot", ROBOT, "--connect", endpoint])
    try:
        axis.wait_line(axis.out, "axis0 ready")
        yield endpoint
    finally:
        assert axis.stop() == 0, f"axis0 did not stop cleanly: {axis.out} {axis.err}"
        router.stop()


@pytest.fixture
def bus(robot: str) -> Iterator[ZenohBus]:
    b = open_bus(BusConfig(mode="client", connect=(robot,)))
    try:
        yield b
    finally:
        b.close()


def marble(endpoint: str, *args: str, timeout_s: float = 20.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "marble.tools.cli", *args, "--connect", endpoint], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout_s)


def health_of(bus: ZenohBus, service: str) -> BoundedQueue[Sample]:
    q: BoundedQueue[Sample] = BoundedQueue(100)
    bus.subscribe(keys.health(ROBOT, service), q)
    return q


def wait_for_ack(q: BoundedQueue[Sample], seq: int, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        s = q.get(left)
        if s is not None and msgspec.msgpack.decode(s.payload, type=T.Health).cmd_seq == seq:
            return True
    return False


def test_a_valid_impedance_command_is_accepted_and_acknowledged(robot: str, bus: ZenohBus) -> None:
    health = health_of(bus, "axis0")
    t0 = time.monotonic()
    r = marble(robot, "send", "impedance", "--json", json.dumps({**GOOD, "seq": 4242}))
    took = time.monotonic() - t0
    assert r.returncode == 0, f"exit {r.returncode}: {r.stdout} {r.stderr}"
    assert "accepted by axis0" in r.stdout and "4242" in r.stdout, r.stdout
    assert wait_for_ack(health, 4242), "axis0's own health echoes cmd_seq 4242"
    assert took < 10.0, f"send took {took:.1f} s"


def test_an_invalid_command_exits_2_with_the_reason_and_nothing_is_sent(robot: str, bus: ZenohBus) -> None:
    seen: BoundedQueue[Sample] = BoundedQueue(100)
    bus.subscribe(keys.impedance(ROBOT), seen)
    time.sleep(0.3)  # let the subscription reach the router
    bad = {**GOOD, "seq": 555, "stiffness": [[300, 0, 0], [0, -50, 0], [0, 0, 300]]}
    r = marble(robot, "send", "impedance", "--json", json.dumps(bad))
    assert r.returncode == 2, f"exit {r.returncode}: {r.stdout} {r.stderr}"
    assert "nothing sent" in r.stderr and "positive semi-definite" in r.stderr, r.stderr
    ok = marble(robot, "send", "impedance", "--json", json.dumps({**GOOD, "seq": 556}))
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert eventually(lambda: len(seen) > 0, 3.0), "the listener hears commands (else 'nothing sent' is vacuous)"
    sent = [msgspec.msgpack.decode(s.payload, type=T.ImpedanceCommand).seq for s in seen.drain()]
    assert 555 not in sent and 556 in sent, f"published seqs: {sent}"


def test_a_command_the_robot_refuses_exits_1_with_the_robots_reason(robot: str) -> None:
    not_symmetric = {**GOOD, "seq": 777, "stiffness": [[300, 5, 0], [0, 300, 0], [0, 0, 300]]}
    r = marble(robot, "send", "impedance", "--no-check", "--json", json.dumps(not_symmetric))
    assert r.returncode == 1, f"exit {r.returncode}: {r.stdout} {r.stderr}"
    assert "rejected by axis0" in r.stdout and "symmetric" in r.stdout, r.stdout


def test_bad_bytes_on_the_bus_yield_an_error_report_that_echo_prints_as_json(robot: str, bus: ZenohBus) -> None:
    echo = Child(["-m", "marble.tools.cli", "echo", keys.error(ROBOT), "--count", "1", "--duration", "15",
                  "--connect", robot])
    try:
        echo.wait_line(echo.err, "marble echo: listening on marble/arm1/error")
        pub = bus.publisher(keys.impedance(ROBOT))
        # Repeat until echo has one: its subscription takes a moment to reach the axis through the router.
        assert eventually(lambda: pub.put(b"\xc1 not msgpack") or echo.proc.poll() is not None, 10.0, 0.2), (
            f"echo printed nothing: {echo.out} {echo.err}")
    finally:
        rc = echo.stop()
    assert rc == 0, f"echo exit {rc}: {echo.err}"
    assert len(echo.out) == 1, echo.out
    line = json.loads(echo.out[0])
    assert line["key"] == "marble/arm1/error" and line["type"] == "ErrorReport", line
    report = line["message"]
    assert report["service"] == "axis0" and report["key"] == keys.impedance(ROBOT), report
    assert "undecodable ImpedanceCommand (msgpack" in report["reason"] and report["seq"] == -1, report


def test_a_json_encoded_command_is_accepted_by_the_axis(robot: str, bus: ZenohBus) -> None:
    health = health_of(bus, "axis0")
    pub = bus.publisher(keys.impedance(ROBOT))
    time.sleep(0.3)
    command = {**GOOD, "seq": 9090, "stamp_s": time.time()}
    pub.put(json.dumps(command).encode(), encoding=JSON)  # what a client with no msgpack library sends
    assert wait_for_ack(health, 9090), "axis0 did not acknowledge the JSON command in its health"


def test_marble_send_publishes_json_when_asked_and_the_axis_accepts_it(robot: str) -> None:
    r = marble(robot, "send", "impedance", "--encoding", "json", "--json", json.dumps({**GOOD, "seq": 9191}))
    assert r.returncode == 0 and "B json" in r.stdout and "accepted by axis0" in r.stdout, r.stdout + r.stderr


def test_a_task_with_no_supervisor_gets_no_answer_and_exits_3(robot: str) -> None:
    r = marble(robot, "send", "task", "--timeout", "1", "--json", '{"kind": "reach", "target": [0.6, 0, 0.7]}')
    assert r.returncode == 3, f"exit {r.returncode}: {r.stdout} {r.stderr}"
    assert "no answer" in r.stdout and "axis0" in r.stdout, "says who is alive: " + r.stdout


def test_send_without_a_router_exits_3_at_once() -> None:
    t0 = time.monotonic()
    r = marble(f"tcp/127.0.0.1:{free_port()}", "send", "impedance", "--json", json.dumps(GOOD))
    assert r.returncode == 3 and "is marble running?" in r.stderr, r.stdout + r.stderr
    assert time.monotonic() - t0 < 10.0
