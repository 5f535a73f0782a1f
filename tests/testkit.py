"""Small helpers shared by the process and loopback tests (on sys.path through pytest's ``pythonpath``)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from marble.core import arm
from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import Decoder
from marble.runtime.memory import MemoryNetwork
from marble.runtime.service import CommonConfig, ServiceShell
from marble.services.supervisor import Supervisor, SupervisorConfig


def eventually(condition: Callable[[], bool], timeout_s: float, step_s: float = 0.02) -> bool:
    """Poll ``condition`` until it holds or ``timeout_s`` passes; the last answer decides."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(step_s)
    return condition()


def arm_state(seq: int, q: tuple[float, float, float] = (0.0, 0.3, 0.6),
              qd: tuple[float, float, float] = (0.0, 0.0, 0.0), t_s: float | None = None,
              f_contact: tuple[float, float, float] = (0.0, 0.0, 0.0), stamp_s: float | None = None) -> T.PlantState:
    """A consistent plant state (end-point from the joints), at ``seq`` ms unless ``t_s`` is given, stamped now
    unless ``stamp_s`` is given (the supervisor commands from no state that comes late)."""
    x = tuple(arm.forward_kinematics(np.asarray(q)).tolist())
    v = tuple(arm.end_point_velocity(np.asarray(q), np.asarray(qd)).tolist())
    return T.PlantState(seq=seq, t_s=seq * 1e-3 if t_s is None else t_s,
                        stamp_s=time.time() if stamp_s is None else stamp_s, q=q, qd=qd, x=x, v=v,
                        f_contact=f_contact)  # type: ignore[arg-type]


class WatchedLiveness:
    """What the watchdog reads of a supervisor (``sup.monitor.alive``: service name -> its token is declared), for
    driving ``marble.services.supervisor._watchdog`` without a bus."""

    def __init__(self) -> None:
        self.monitor = self
        self.alive: dict[str, bool] = {}


class SupervisorOnBus:
    """A supervisor (compose mode: it spawns nothing) on an in-memory bus, its commands and error reports captured;
    ``peer`` publishes what the test feeds it (``observe``, ``task``, ...)."""

    def __init__(self, config: SupervisorConfig | None = None, **over: Any) -> None:
        config = config if config is not None else SupervisorConfig(scenario="free", spawn=False, **over)
        self.net = MemoryNetwork()
        self.shell = ServiceShell(CommonConfig(), "supervisor", self.net.bus())
        self.sup = Supervisor(config, self.shell)
        self.peer = self.net.bus()
        self.commands: list[T.ImpedanceCommand] = []
        self.errors: list[T.ErrorReport] = []
        cmd, err = Decoder(T.ImpedanceCommand), Decoder(T.ErrorReport)
        robot = self.shell.robot
        self.peer.subscribe(keys.impedance(robot), lambda s: self.commands.append(cmd.decode(s.payload)))
        self.peer.subscribe(keys.error(robot), lambda s: self.errors.append(err.decode(s.payload)))
        self.observe = self.peer.publisher(keys.observe(robot))

    def close(self) -> None:
        self.sup.close()
        self.shell.close()


_MACHINE: dict[tuple[float, ...], tuple[float | None, str]] = {}


def machine_rate(candidates: tuple[float, ...], max_shape_miss: float = 0.02) -> tuple[float | None, str]:
    """The highest of ``candidates`` (Hz) at which this machine now holds the loop's bare shape (marble doctor's
    measurement: 1 ping, 3 pongs over marble's bus) and its cyclic floor within ``max_shape_miss``; None when it
    holds none. Measured once per session and set of candidates (~10 s); also the figures, for a message."""
    if candidates not in _MACHINE:
        from marble.tools.doctor.command import diagnose
        from marble.tools.doctor.verdict import best_rate

        floors = diagnose(candidates, 1.0)
        best = best_rate(floors, max_miss=max_shape_miss)
        said = ", ".join(f"{f.rate_hz:g} Hz: shape {100 * f.shape_miss:.1f} %, cyclic {100 * f.cyclic_miss:.1f} %"
                         for f in floors)
        _MACHINE[candidates] = (None if best is None else best.rate_hz, said)
    return _MACHINE[candidates]
