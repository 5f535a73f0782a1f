"""Axis worker: one process per joint, like the paper's one Z-80 per axis.

Reads ``marble/<robot>/command/impedance`` (ImpedanceCommand) and ``marble/<robot>/state`` (PlantState);
writes ``marble/<robot>/effort/<axis>`` (AxisEffort, one per state, answered inside the state callback for
the lowest latency), ``marble/<robot>/health/axis<axis>``, ``marble/<robot>/error``; liveliness token
``marble/<robot>/alive/axis<axis>``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from marble.core.arm import ArmParams
from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import Decoder, encode
from marble.messages.validate import Envelope, check_impedance
from marble.runtime.bus import Bus, Sample
from marble.runtime.service import CommonConfig, ServiceShell
from services.axis.step import ActiveCommand, AxisParams, compile_command, step


@dataclass(frozen=True, slots=True)
class AxisConfig:
    axis: int
    common: CommonConfig = field(default_factory=CommonConfig)
    arm: ArmParams = field(default_factory=ArmParams)
    envelope: Envelope = field(default_factory=Envelope)


class AxisWorker:
    """The shell around :func:`services.axis.step.step`: holds the active command, answers states."""

    def __init__(self, config: AxisConfig, shell: ServiceShell) -> None:
        self.params = AxisParams(axis=config.axis, arm=config.arm)
        self.config = config
        self.shell = shell
        self.active: ActiveCommand | None = None
        self.answered = 0
        self.holding = True
        self._commands = Decoder(
            T.ImpedanceCommand, lambda c: check_impedance(c, config.envelope, time.time(), config.arm)
        )
        self._states = Decoder(T.PlantState)
        self._pub = shell.bus.publisher(keys.effort(shell.robot, config.axis), realtime=True)
        self._subs = [
            shell.bus.subscribe(keys.impedance(shell.robot), self.on_command),
            shell.bus.subscribe(keys.state(shell.robot), self.on_state, realtime=True),
        ]

    def on_command(self, sample: Sample) -> None:
        cmd = self.shell.boundary.decode(self._commands, sample.key, sample.payload, sample.encoding)
        if cmd is not None:  # a re-sent command (same seq) refreshes its time-to-live
            self.active = compile_command(cmd, time.monotonic(), self.params)
            self.shell.cmd_seq = cmd.seq

    def on_state(self, sample: Sample) -> None:
        t0 = time.perf_counter()
        state = self.shell.boundary.decode(self._states, sample.key, sample.payload, sample.encoding)
        if state is None:
            return
        out = step(self.active, state.q, state.qd, time.monotonic(), self.params)
        self.holding = out.holding
        compute_us = (time.perf_counter() - t0) * 1e6
        self._pub.put(
            encode(
                T.AxisEffort(
                    axis=self.params.axis,
                    seq=state.seq,
                    tau=out.tau,
                    compute_us=compute_us,
                    cmd_seq=out.cmd_seq,
                    holding=out.holding,
                )
            )
        )
        self.answered += 1

    def status(self) -> tuple[T.Status, str, dict[str, float]]:
        if self.active is None:
            return "holding", "no impedance command yet: holding (damping only)", {"answered": self.answered}
        if self.holding:
            return "holding", f"command {self.active.seq} expired: holding (damping only)", {"answered": self.answered}
        return "ok", f"command {self.active.seq} in force", {"answered": self.answered}

    def close(self) -> None:
        for s in self._subs:
            s.close()


def main(config: AxisConfig, bus: Bus | None = None) -> int:
    name = f"axis{config.axis}"
    with ServiceShell(config.common, name, bus) as shell:
        worker = AxisWorker(config, shell)
        shell.announce()
        try:
            shell.run_until_stopped(worker.status)
        finally:
            worker.close()
    return 0
