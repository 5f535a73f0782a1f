"""Helpers of the fault tests: services as processes on a private router port, and a tap on the bus.

* :class:`Services` starts services one by one (as docker-compose would: the test is what restarts them);
* :class:`MarbleUp` runs the embedded system (``marble up``: its supervisor restarts what it spawned) in the
  background and finds its children;
* :class:`Tap` is a peer on the bus that records decoded messages with their arrival time. Samples that carry
  the attachment :data:`MARK` (the test's own publications) are ignored, so a test can publish garbage on a key
  and still record what the services publish there.
"""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import psutil

from marble.messages import keys
from marble.messages import types as T
from marble.runtime.bus import Sample
from marble.runtime.config import BusConfig, free_port
from marble.runtime.zenoh_bus import ZenohBus, open_bus

ROOT = Path(__file__).resolve().parents[2]
ROBOT = "arm1"
MARK = b"fault-test"
RT = ("--rt-priority", "50")
# The fault tests run the loop at 500 Hz: on a 2-core machine shared with other work, 1 kHz deadlines are missed
# often enough to keep the supervisor in its safe stop, which would hide the behaviour under test.
RATE_HZ = 500


def eventually(pred: Callable[[], bool], timeout_s: float, period_s: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(period_s)
    return pred()


class Proc:
    """One service process, its output in ``log``."""

    def __init__(self, name: str, argv: list[str], log: Path) -> None:
        self.name = name
        self.argv = argv
        self.log = log
        with open(log, "ab") as out:
            self.proc = subprocess.Popen(argv, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=out,
                                         stderr=subprocess.STDOUT, start_new_session=True)

    def output(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""

    def wait_ready(self, timeout_s: float = 60.0, nth: int = 1) -> None:
        if not eventually(lambda: self.output().count(" ready") >= nth or self.proc.poll() is not None, timeout_s,
                          0.05):
            raise AssertionError(f"{self.name} not ready in {timeout_s} s:\n{self.output()[-2000:]}")
        if self.output().count(" ready") < nth:
            raise AssertionError(f"{self.name} exited ({self.proc.returncode}):\n{self.output()[-2000:]}")

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)

    def stop(self, timeout_s: float = 10.0) -> int:
        self.signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()


def module_argv(module: str, *args: str) -> list[str]:
    return [sys.executable, "-u", "-m", module, *args]


class Services:
    """Services started one by one on a private router port (the test restarts what dies)."""

    def __init__(self, tmp: Path, robot: str = ROBOT, rate_hz: float = RATE_HZ) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.robot = robot
        self.rate_hz = rate_hz
        self.logs = tmp / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, Proc] = {}
        self.exited: list[tuple[str, int]] = []  # (name, code) of every process stopped or replaced

    def start(self, name: str, module: str, *args: str, ready: bool = True) -> Proc:
        bus = ["--listen", self.endpoint] if module == "marble.services.router" else ["--connect", self.endpoint,
                                                                                 "--robot", self.robot]
        old = self.procs.get(name)
        if old is not None and old.proc.poll() is not None:
            self.exited.append((name, old.proc.returncode))
        p = Proc(name, module_argv(module, *args, *bus), self.logs / f"{name}.log")
        self.procs[name] = p
        if ready:
            p.wait_ready(nth=old.output().count(" ready") + 1 if old is not None else 1)
        return p

    def loop(self, *, axis_args: dict[int, tuple[str, ...]] | None = None, plant_args: tuple[str, ...] = (),
             perception: bool = True, supervisor_args: tuple[str, ...] | None = ("--scenario", "soak")) -> None:
        """The whole loop in marble up's order: router, supervisor, axes, perception, plant. The plant and the
        axes ask for SCHED_FIFO as marble up does (they fall back to normal scheduling without the right)."""
        self.start("router", "marble.services.router")
        started = []
        if supervisor_args is not None:
            started.append(self.start("supervisor", "marble.services.supervisor", *supervisor_args, "--quiet",
                                      ready=False))
        for i in range(3):
            started.append(self.start(f"axis{i}", "marble.services.axis", "--axis", str(i), *RT,
                                      *(axis_args or {}).get(i, ()), ready=False))
        if perception:
            started.append(self.start("perception", "marble.services.perception", "--scenario", "soak", ready=False))
        for p in started:  # started together (each takes seconds to import on a busy machine), ready before the plant
            p.wait_ready()
        self.start("plant", "marble.services.plant", "--rate", str(self.rate_hz), *RT, *plant_args)

    def kill(self, name: str, sig: int = signal.SIGKILL) -> float:
        p = self.procs[name]
        p.signal(sig)
        t = time.monotonic()
        p.proc.wait(10.0)
        return t

    def stop_all(self) -> dict[str, int]:
        codes = {}
        for name in reversed(list(self.procs)):
            codes[name] = self.procs[name].stop()
        return codes

    def __enter__(self) -> Services:
        return self

    def __exit__(self, *_: object) -> None:
        self.stop_all()


class MarbleUp:
    """``marble up`` in the background on a private router port; ``stop()`` returns (report, output)."""

    def __init__(self, tmp: Path, *args: str) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.report_path = tmp / "report.json"
        self.out_path = tmp / "marble-up.out"
        argv = [sys.executable, "-u", "-m", "marble", "up", "--quiet", "--no-dashboard", "--report",
                str(self.report_path), "--router", self.endpoint, "--log-dir", str(tmp / "logs"), *args]
        with open(self.out_path, "wb") as out:
            self.proc = subprocess.Popen(argv, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=out,
                                         stderr=subprocess.STDOUT)

    def output(self) -> str:
        return self.out_path.read_text(errors="replace")

    def wait_ready(self, timeout_s: float = 90.0) -> None:
        if not eventually(lambda: "supervisor ready" in self.output() or self.proc.poll() is not None, timeout_s,
                          0.1):
            raise AssertionError(f"marble up not ready in {timeout_s} s:\n{self.output()[-3000:]}")
        if self.proc.poll() is not None:
            raise AssertionError(f"marble up exited {self.proc.returncode}:\n{self.output()[-3000:]}")

    def child(self, name: str) -> psutil.Process:
        """The live child process serving ``name`` (router, plant, perception, axis0..2)."""
        module = "marble.services.axis" if name.startswith("axis") else f"marble.services.{name}"
        for p in psutil.Process(self.proc.pid).children(recursive=True):
            with contextlib.suppress(psutil.Error):
                cmd = p.cmdline()
                if module in cmd and (not name.startswith("axis") or cmd[cmd.index("--axis") + 1] == name[4:]):
                    return p
        raise LookupError(f"no live {name} child of marble up")

    def kill(self, name: str) -> tuple[float, int]:
        """SIGKILL ``name``; returns (when, its pid)."""
        p = self.child(name)
        p.send_signal(signal.SIGKILL)
        return time.monotonic(), p.pid

    def stop(self, timeout_s: float = 60.0) -> tuple[dict[str, Any], str]:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout_s)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
        out = self.output()
        assert self.proc.returncode == 0, f"marble up exited {self.proc.returncode}:\n{out[-3000:]}"
        return json.loads(self.report_path.read_text()), out

    def close(self) -> None:
        """Make sure nothing is left behind (children included) whatever happened."""
        kids = []
        with contextlib.suppress(psutil.Error):
            kids = psutil.Process(self.proc.pid).children(recursive=True)
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(30.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for k in kids:
            with contextlib.suppress(psutil.Error):
                k.kill()


@dataclass
class Recording:
    """Messages seen on one key expression: (arrival time, key, message); undecodable ones in ``bad``."""

    items: list[tuple[float, str, Any]] = field(default_factory=list)
    bad: list[tuple[float, str, bytes]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def since(self, t: float) -> list[Any]:
        with self.lock:
            return [m for (ti, _, m) in self.items if ti >= t]

    def between(self, t0: float, t1: float) -> list[Any]:
        with self.lock:
            return [m for (ti, _, m) in self.items if t0 <= ti < t1]

    def timed(self) -> list[tuple[float, Any]]:
        with self.lock:
            return [(t, m) for (t, _, m) in self.items]

    def last(self) -> Any:
        with self.lock:
            return self.items[-1][2] if self.items else None

    def messages(self) -> list[Any]:
        with self.lock:
            return [m for (_, _, m) in self.items]

    def first_stamped_after(self, wall_s: float, pred: Callable[[Any], bool] = lambda _: True) -> Any:
        """The first message stamped (``stamp_s``, the sender's wall clock) after ``wall_s`` that satisfies ``pred``:
        arrival times in a busy test process lag behind, publication stamps do not."""
        return next((m for m in self.messages() if m.stamp_s > wall_s and pred(m)), None)

    def first_after(self, t: float, pred: Callable[[Any], bool] = lambda _: True) -> float | None:
        """Arrival time of the first message after ``t`` that satisfies ``pred``."""
        with self.lock:
            for ti, _, m in self.items:
                if ti > t and pred(m):
                    return ti
        return None


class Tap:
    """A peer on the bus that records what the services publish (the test's own publications are skipped)."""

    def __init__(self, endpoint: str, robot: str = ROBOT) -> None:
        self.robot = robot
        self.bus: ZenohBus = open_bus(BusConfig(connect=(endpoint,)))
        self.alive: dict[str, bool] = {}
        self.alive_changes: list[tuple[float, str, bool]] = []  # (when, service, alive): links lost and regained
        self.bus.watch_liveliness(keys.alive(robot, "*"), self._on_alive)

    def _on_alive(self, key: str, alive: bool) -> None:
        name = key.rsplit("/")[-1]
        self.alive[name] = alive
        self.alive_changes.append((time.monotonic(), name, alive))

    def record(self, key_expr: str, message_type: type[msgspec.Struct]) -> Recording:
        rec = Recording()
        dec = msgspec.msgpack.Decoder(message_type)

        def on_sample(s: Sample) -> None:
            if s.attachment == MARK:
                return
            now = time.monotonic()
            try:
                msg = dec.decode(s.payload)
            except msgspec.MsgspecError:
                with rec.lock:
                    rec.bad.append((now, s.key, s.payload))
                return
            with rec.lock:
                rec.items.append((now, s.key, msg))

        self.bus.subscribe(key_expr, on_sample)
        return rec

    def publisher(self, key: str):  # type: ignore[no-untyped-def]
        return self.bus.publisher(key)

    def close(self) -> None:
        self.bus.close()


class LooseState(msgspec.Struct):
    """A PlantState with plain floats, to check finiteness of what the plant publishes (the typed decoder would
    refuse a non-finite state instead of showing it)."""

    seq: int
    t_s: float
    stamp_s: float  # the plant's wall clock at publication: timings free of the tap's own delays
    q: tuple[float, float, float]
    qd: tuple[float, float, float]
    x: tuple[float, float, float]
    v: tuple[float, float, float]
    cmd_seq: int = -1


@contextlib.contextmanager
def tap(endpoint: str, robot: str = ROBOT) -> Iterator[Tap]:
    t = Tap(endpoint, robot)
    try:
        yield t
    finally:
        t.close()


def speed(v: tuple[float, float, float]) -> float:
    return float((v[0] ** 2 + v[1] ** 2 + v[2] ** 2) ** 0.5)


DEADLINE = T.DeadlineReport
