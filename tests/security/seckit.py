"""Shared by the access-control tests: the deploy files, service processes, a watch on axis 0, TLS sessions."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
from testkit import eventually

from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import encode
from marble.runtime.config import BusConfig, Mode
from marble.runtime.zenoh_bus import ZenohBus

ROOT = Path(__file__).resolve().parents[2]
ACL = ROOT / "deploy" / "zenoh" / "acl" / "acl.json5"
MAKE_CERTS = ROOT / "deploy" / "zenoh" / "tls" / "make-certs.sh"
ROBOT = "arm1"
ROLES = ("router", "plant", "axis0", "axis1", "axis2", "perception", "supervisor", "dashboard", "operator", "observer")
ATTACK_S = 1.5  # how long each attacker keeps publishing (the axis would answer a command within ~10 ms)


def impedance(seq: int) -> bytes:
    """A command the axis accepts whenever it arrives (the same for attackers and the authorised client)."""
    return encode(T.ImpedanceCommand(
        seq=seq, stamp_s=time.time(), ttl_s=1.0, x0=(0.5, 0.2, 0.8),
        stiffness=((200.0, 0, 0), (0, 200.0, 0), (0, 0, 200.0)),
        damping=((30.0, 0, 0), (0, 30.0, 0), (0, 0, 30.0)), label="acl-test"))


class Service:
    """A service process whose output lines are collected by a thread (so waits can time out)."""

    def __init__(self, module: str, *args: str) -> None:
        self.module = module
        self.proc = subprocess.Popen([sys.executable, "-u", "-m", module, *args], cwd=ROOT,
                                     stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_ready(self, timeout_s: float = 30.0) -> None:
        ok = eventually(lambda: any(" ready" in ln for ln in self.lines) or self.proc.poll() is not None, timeout_s)
        assert ok and self.proc.poll() is None, f"{self.module} not ready: {self.lines}"

    def stop(self) -> int:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout=2)
        assert self.proc.stdout is not None
        self.proc.stdout.close()
        return self.proc.returncode


@dataclass
class AxisWatch:
    """What axis worker 0 tells an observer: its efforts, its health, the plant's deadline counts."""

    efforts: list[T.AxisEffort] = field(default_factory=list)
    health: list[T.Health] = field(default_factory=list)
    deadlines: list[T.DeadlineReport] = field(default_factory=list)

    def attach(self, bus: ZenohBus) -> None:
        def into(box: list[Any], kind: type) -> Callable[[Any], None]:
            dec: msgspec.msgpack.Decoder[Any] = msgspec.msgpack.Decoder(kind)
            return lambda s: box.append(dec.decode(s.payload))

        bus.subscribe(keys.effort(ROBOT, 0), into(self.efforts, T.AxisEffort))
        bus.subscribe(keys.health(ROBOT, "axis0"), into(self.health, T.Health))
        bus.subscribe(keys.deadline(ROBOT), into(self.deadlines, T.DeadlineReport))

    def window(
        self, seconds: float, during: Callable[[], None] | None = None, min_efforts: int = 0
    ) -> tuple[list[T.AxisEffort], list[T.Health]]:
        """Efforts and health messages that arrive within `seconds`, or longer (up to 15 s) until at least
        `min_efforts` efforts and a health message came; calls `during` every 50 ms throughout."""
        n_e, n_h = len(self.efforts), len(self.health)
        start = time.monotonic()
        while True:
            elapsed = time.monotonic() - start
            enough = len(self.efforts) - n_e >= min_efforts and len(self.health) > n_h
            if elapsed >= 15.0 or (elapsed >= seconds and enough):
                break
            if during is not None:
                during()
            time.sleep(0.05)
        return self.efforts[n_e:], self.health[n_h:]


def publish_repeatedly(bus: ZenohBus, key: str, first_seq: int) -> Callable[[], None]:
    pub = bus.publisher(key)
    seq = iter(range(first_seq, first_seq + 10_000))
    return lambda: pub.put(impedance(next(seq)))


def make_pki(good: Path, rogue: Path) -> None:
    """A CA with a certificate per role in ``good``; another CA in ``rogue`` whose certificate claims "supervisor"."""
    subprocess.run(["sh", str(MAKE_CERTS), str(good), *ROLES], check=True, capture_output=True, timeout=60)
    subprocess.run(["sh", str(MAKE_CERTS), str(rogue), "supervisor"], check=True, capture_output=True, timeout=60)


def tls_files(pki_dir: Path, role: str) -> tuple[str, str, str]:
    return str(pki_dir / "ca.pem"), str(pki_dir / f"{role}.pem"), str(pki_dir / f"{role}.key")


def tls_session(pki_dir: Path, role: str, router: str, mode: Mode = "peer", acl: bool = True) -> BusConfig:
    """A session with `role`'s certificate (an attacker's own node would not load the ACL)."""
    ca, cert, key = tls_files(pki_dir, role)
    return BusConfig(mode=mode, connect=(router,), config_file=str(ACL) if acl else None,
                     tls_ca=ca, tls_cert=cert, tls_key=key)
