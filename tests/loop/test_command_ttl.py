"""Time-to-live: a command stops counting when it expires (the axes hold), and a new one resumes motion."""

import subprocess
import sys
import time
from pathlib import Path

import msgspec
import pytest

from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import encode
from marble.runtime import open_bus
from marble.runtime.config import BusConfig, free_port

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.integration


def start(module: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-u", "-m", module, *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def wait_ready(proc: subprocess.Popen, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if " ready" in line:
            return
        if proc.poll() is not None:
            raise AssertionError(f"{proc.args} exited: {proc.stdout.read()}")
    raise AssertionError(f"{proc.args} not ready")


def test_expired_command_makes_the_axes_hold_and_a_new_command_resumes_motion():
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    procs = [start("marble.services.router", "--listen", endpoint)]
    try:
        wait_ready(procs[0])
        for axis in range(3):
            procs.append(start("marble.services.axis", "--axis", str(axis), "--connect", endpoint))
        procs.append(start("marble.services.plant", "--connect", endpoint))
        for p in procs[1:]:
            wait_ready(p)
        bus = open_bus(BusConfig(connect=(endpoint,)))
        efforts: list[T.AxisEffort] = []
        dec = msgspec.msgpack.Decoder(T.AxisEffort)
        bus.subscribe(keys.effort("arm1", "*"), lambda s: efforts.append(dec.decode(s.payload)))
        pub = bus.publisher(keys.impedance("arm1"))

        def window(seconds: float) -> list[T.AxisEffort]:
            start_n = len(efforts)
            time.sleep(seconds)
            return efforts[start_n:]

        before = window(1.0)
        assert before and all(e.holding and e.cmd_seq == -1 for e in before), "no command yet: every axis holds"

        def command(seq: int) -> bytes:
            return encode(T.ImpedanceCommand(
                seq=seq, stamp_s=time.time(), ttl_s=0.5, x0=(0.5, 0.2, 0.8),
                stiffness=((200.0, 0, 0), (0, 200.0, 0), (0, 0, 200.0)),
                damping=((30.0, 0, 0), (0, 30.0, 0), (0, 0, 30.0))))

        pub.put(command(1))
        live = window(0.3)
        assert live and all(not e.holding and e.cmd_seq == 1 for e in live[-30:]), "command 1 is in force"
        expired = window(1.0)[-300:]
        assert all(e.holding and e.cmd_seq == -1 for e in expired), "after its ttl the axes fall back to holding"
        pub.put(command(2))
        resumed = window(0.3)
        assert all(not e.holding and e.cmd_seq == 2 for e in resumed[-30:]), "a new command resumes"
        bus.close()
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            p.stdout.close()
        codes = [p.returncode for p in procs]
        assert all(c == 0 for c in codes), f"every service exits cleanly on SIGTERM: {codes}"
