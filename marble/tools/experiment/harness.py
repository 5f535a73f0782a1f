"""The loop harness: the router and three axis workers as processes, a plant per run, and this process on the
bus recording the states at the full rate."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import IO, Any

import msgspec
import numpy as np
from numpy.typing import NDArray

from marble.core import arm as arm_model
from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import encode
from marble.runtime.config import free_port

Arr = NDArray[np.float64]
ROOT = Path(__file__).resolve().parents[2]


# --- traces from the loop -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Trace:
    """What the plant published, one row per period, ordered by ``seq`` (duplicates of warm-up removed)."""

    seq: NDArray[np.int64]
    t_s: Arr
    x: Arr  # (n, 3) m
    v: Arr  # (n, 3) m/s
    f_contact: Arr  # (n, 3) N
    f_ext: Arr  # (n, 3) N, applied over the period before this state
    cmd_seq: NDArray[np.int64]
    missing: int  # periods between the first and the last received state that never arrived here

    def window(self, t0: float, t1: float = math.inf) -> Trace:
        m = (self.t_s >= t0) & (self.t_s < t1)
        return replace(self, seq=self.seq[m], t_s=self.t_s[m], x=self.x[m], v=self.v[m],
                       f_contact=self.f_contact[m], f_ext=self.f_ext[m], cmd_seq=self.cmd_seq[m])


_STATE = msgspec.msgpack.Decoder(T.PlantState)


class StateRecorder:
    """Subscription callback for ``marble/<robot>/state``: keeps the raw payloads (cheap on the bus thread) and
    turns them into arrays when :meth:`drain` is called from the owner's thread."""

    def __init__(self) -> None:
        self._raw: deque[bytes] = deque()  # append / popleft are atomic: no lock on the hot path
        self._chunks: list[Arr] = []
        self._last: bytes | None = None

    def __call__(self, sample: Any) -> None:
        self._raw.append(sample.payload)
        self._last = sample.payload

    def drain(self) -> None:
        rows = []
        raw = self._raw
        while raw:
            s = _STATE.decode(raw.popleft())
            rows.append((s.seq, s.t_s, *s.x, *s.v, *s.f_contact, *s.f_ext, s.cmd_seq))
        if rows:
            self._chunks.append(np.array(rows, dtype=float))

    def latest(self) -> T.PlantState | None:
        last = self._last
        return None if last is None else _STATE.decode(last)

    def reset(self) -> None:
        self._raw.clear()
        self._chunks, self._last = [], None

    def trace(self) -> Trace:
        self.drain()
        if not self._chunks:
            raise RuntimeError("no plant state was received")
        a = np.concatenate(self._chunks)
        _, last = np.unique(a[::-1, 0], return_index=True)  # keep the last copy of each seq (warm-up repeats 0)
        a = a[::-1][last]
        seq = a[:, 0].astype(np.int64)
        return Trace(seq=seq, t_s=a[:, 1], x=a[:, 2:5], v=a[:, 5:8], f_contact=a[:, 8:11], f_ext=a[:, 11:14],
                     cmd_seq=a[:, 14].astype(np.int64), missing=int(seq[-1] - seq[0] + 1 - len(seq)))


# --- the loop harness ---------------------------------------------------------------------------------------


def _mat(a: Arr) -> T.Mat3:
    return tuple(tuple(float(v) for v in row) for row in a)  # type: ignore[return-value]


def spring_damper(axis: Sequence[float] | Arr, k: float, b: float, k_other: float, b_other: float) -> tuple[Arr, Arr]:
    """``K = k e e' + k_other (I - e e')`` and the same for ``B``: soft along ``e``, stiff across it."""
    e = np.asarray(axis, dtype=float)
    e = e / np.linalg.norm(e)
    along = np.outer(e, e)
    across = np.eye(3) - along
    return k * along + k_other * across, b * along + b_other * across


class Loop:
    """Router + three axis workers as processes on a free port (a plant per run); this process on the bus.

    Use as a context manager: every process it started is terminated (then killed) on exit.
    """

    def __init__(self, log_dir: Path, slide_mass_kg: float = arm_model.ArmParams().slide_mass_kg,
                 robot: str | None = None, ttl_s: float = 5.0, ready_timeout_s: float = 60.0) -> None:
        self.log_dir = Path(log_dir)
        self.slide_mass_kg = slide_mass_kg
        self.robot = robot or f"exp{os.getpid()}"
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.ttl_s = ttl_s
        self.ready_timeout_s = ready_timeout_s
        self.recorder = StateRecorder()
        self.health: dict[str, T.Health] = {}
        self.deadline: T.DeadlineReport | None = None
        self.errors: list[T.ErrorReport] = []  # rejections reported by any service
        self._procs: dict[str, tuple[subprocess.Popen[bytes], IO[bytes], Path]] = {}
        self._cmd: T.ImpedanceCommand | None = None
        self._seq = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._bus: Any = None
        self._pub: Any = None

    # -- processes --
    def _spawn(self, name: str, module: str, *args: str) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        path = self.log_dir / f"{name}.log"
        log = open(path, "wb")  # noqa: SIM115 - closed in _reap
        proc = subprocess.Popen([sys.executable, "-u", "-m", module, *args], cwd=ROOT, stdout=log,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        self._procs[name] = (proc, log, path)

    def _wait_ready(self, names: Sequence[str]) -> None:
        deadline = time.monotonic() + self.ready_timeout_s
        pending = set(names)
        while pending and time.monotonic() < deadline:
            for name in list(pending):
                proc, _, path = self._procs[name]
                if b" ready" in path.read_bytes():
                    pending.discard(name)
                elif proc.poll() is not None:
                    raise RuntimeError(f"{name} exited with {proc.returncode}: {path.read_text()[-2000:]}")
            time.sleep(0.05)
        if pending:
            raise RuntimeError(f"not ready after {self.ready_timeout_s} s: {sorted(pending)} (logs in {self.log_dir})")

    def _reap(self, name: str, timeout_s: float = 10.0) -> int | None:
        entry = self._procs.pop(name, None)
        if entry is None:
            return None
        proc, log, _ = entry
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        log.close()
        return proc.returncode

    def __enter__(self) -> Loop:
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def start(self) -> None:
        from marble.runtime import open_bus
        from marble.runtime.config import BusConfig

        common = ["--connect", self.endpoint, "--robot", self.robot]
        self._spawn("router", "marble.services.router", "--listen", self.endpoint)
        self._wait_ready(["router"])
        for i in range(3):
            self._spawn(f"axis{i}", "marble.services.axis", "--axis", str(i), "--slide-mass", repr(self.slide_mass_kg),
                        *common)
        self._wait_ready([f"axis{i}" for i in range(3)])
        self._bus = open_bus(BusConfig(connect=(self.endpoint,)))
        # Not realtime: zenoh queues the samples for a Python thread of their own, so a busy moment here never
        # stalls the network thread that carries the plant's states (which would drop them).
        self._bus.subscribe(keys.state(self.robot), self.recorder)
        health = msgspec.msgpack.Decoder(T.Health)
        self._bus.subscribe(keys.health(self.robot, "*"), lambda s: self._on_health(health.decode(s.payload)))
        err = msgspec.msgpack.Decoder(T.ErrorReport)
        self._bus.subscribe(keys.error(self.robot), lambda s: self.errors.append(err.decode(s.payload)))
        dl = msgspec.msgpack.Decoder(T.DeadlineReport)
        self._bus.subscribe(keys.deadline(self.robot), lambda s: setattr(self, "deadline", dl.decode(s.payload)))
        self._pub = self._bus.publisher(keys.impedance(self.robot))
        threading.Thread(target=self._refresh, name="experiment-commands", daemon=True).start()

    def _on_health(self, h: T.Health) -> None:
        self.health[h.service] = h

    def start_service(self, name: str, module: str, *args: str) -> None:
        """Another service (e.g. ``marble.services.supervisor``) on this loop's bus and robot; waits for its
        readiness."""
        self._spawn(name, module, "--connect", self.endpoint, "--robot", self.robot, *args)
        self._wait_ready([name])

    @property
    def bus(self) -> Any:
        """This process's bus session (for extra subscriptions and publishers)."""
        return self._bus

    def close(self) -> None:
        self._stop.set()
        for name in [n for n in self._procs if n != "router"]:
            self._reap(name)
        if self._bus is not None:
            self._bus.close()
            self._bus = None
        self._reap("router")

    # -- commands --
    def command(self, x0: Sequence[float] | Arr, stiffness: Arr, damping: Arr, v0: Sequence[float] = (0.0, 0.0, 0.0),
                label: str = "experiment") -> int:
        """Put an impedance command in force (re-sent every 0.1 s with a fresh stamp, so that even a machine too
        busy to run this process for a few seconds keeps it within its time-to-live); returns its seq."""
        with self._lock:
            self._seq += 1
            self._cmd = T.ImpedanceCommand(seq=self._seq, stamp_s=time.time(), ttl_s=self.ttl_s,
                                           x0=tuple(float(c) for c in x0),  # type: ignore[arg-type]
                                           v0=tuple(float(c) for c in v0),  # type: ignore[arg-type]
                                           stiffness=_mat(stiffness), damping=_mat(damping), label=label)
            self._pub.put(encode(self._cmd))
            return self._seq

    def _refresh(self) -> None:
        while not self._stop.wait(0.1):
            with self._lock:
                if self._cmd is not None and self._pub is not None:
                    self._cmd = msgspec.structs.replace(self._cmd, stamp_s=time.time())
                    self._pub.put(encode(self._cmd))

    def wait_axes(self, seq: int, timeout_s: float = 60.0) -> None:
        """Until every axis worker's health acknowledges command ``seq`` (health comes every 0.5 s; a busy
        machine can delay it by seconds); a rejection of ``seq`` fails at once, with its reason."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all((h := self.health.get(f"axis{i}")) is not None and h.cmd_seq == seq for i in range(3)):
                return
            refused = [e for e in self.errors if e.seq == seq]
            if refused:
                raise RuntimeError(f"command {seq} refused by {refused[0].service}: {refused[0].reason}")
            time.sleep(0.05)
        acks = {f"axis{i}": getattr(self.health.get(f"axis{i}"), "cmd_seq", None) for i in range(3)}
        raise RuntimeError(f"the axis workers did not acknowledge command {seq} in {timeout_s} s: {acks}")

    # -- plant runs --
    def start_plant(self, *args: str) -> None:
        """A lockstep plant with ``args`` (e.g. ``--q0``, ``--noise``, ``--wall``, ``--duration``)."""
        self._reap("plant")
        self.recorder.reset()
        self.deadline = None
        self._spawn("plant", "marble.services.plant", "--clock", "lockstep", "--slide-mass", repr(self.slide_mass_kg),
                    "--connect", self.endpoint, "--robot", self.robot, *args)

    def wait_plant(self, timeout_s: float, poll: Callable[[], None] | None = None, interval_s: float = 0.2) -> Trace:
        """Until the plant exits by itself (``--duration``), calling ``poll`` every ``interval_s``; the states
        it published."""
        proc = self._procs["plant"][0]
        deadline = time.monotonic() + timeout_s
        while proc.poll() is None:
            if time.monotonic() > deadline:
                raise RuntimeError(f"the plant did not finish in {timeout_s:.0f} s")
            self.recorder.drain()
            if poll is not None:
                poll()
            time.sleep(interval_s)
        time.sleep(0.2)  # the last states in flight
        code = self._reap("plant")
        if code != 0:
            raise RuntimeError(f"the plant exited with {code} (log: {self.log_dir / 'plant.log'})")
        return self.recorder.trace()

    def stop_plant(self) -> Trace:
        self._reap("plant")
        return self.recorder.trace()

    def sim_time(self) -> float:
        s = self.recorder.latest()
        return -1.0 if s is None else s.t_s
