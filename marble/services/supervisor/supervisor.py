"""The supervisor's shell: it holds the policy step's state (:mod:`.step`: tasks -> impedance commands, safe mode,
the first line of the envelope), feeds it from the monitor of the run, publishes what it decides and wakes when a
new state is observed (the asyncio tasks that run it are in :mod:`marble.services.supervisor`)."""

from __future__ import annotations

import asyncio
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from marble import scenarios
from marble.messages import keys
from marble.messages import types as T
from marble.messages.boundary import peek_seq
from marble.messages.codec import Decoder, encode
from marble.messages.validate import Envelope, check_task
from marble.runtime.bridge import Wake
from marble.runtime.bus import Sample
from marble.runtime.service import CommonConfig, ServiceShell
from marble.services.supervisor import policy, step
from marble.services.supervisor.monitor import Monitor

log = logging.getLogger(__name__)

TASK_QUEUE = 64  # task commands waiting for the supervisor; beyond this the oldest is dropped and reported
STUCK_S = 1.0  # states that came within this long, and no command for longer: the supervisor says it is degraded


@dataclass(frozen=True, slots=True)
class SupervisorConfig:
    common: CommonConfig = field(default_factory=CommonConfig)
    scenario: str = "invaders"
    spawn: bool = True
    start_router: bool = True  # marble up --no-router: the services connect to a router someone else runs
    rate_hz: float = 1000.0
    clock: Literal["realtime", "lockstep"] = "realtime"
    duration_s: float | None = None  # simulated seconds
    until_done: bool = False  # stop once every target of the scenario is reached
    dashboard: bool = False
    rrd_path: Path | None = None
    report_path: Path | None = None
    router_endpoint: str = "tcp/127.0.0.1:7447"
    invaders: int | None = None
    command_period_s: float = 0.02  # simulated time between re-commands
    reach_tol_m: float = 0.03
    settle_speed_mps: float = 0.05
    settle_time_s: float = 0.2
    target_timeout_s: float = 30.0
    safe_stop_brakes: int = 20  # brake periods within one deadline report that trigger the safe stop
    safe_release_s: float = 1.0  # healthy this long (wall) before leaving the safe stop
    progress: bool = True
    log_dir: Path | None = None
    policy: policy.PolicyParams = field(default_factory=policy.PolicyParams)
    extra_service_args: tuple[str, ...] = ()
    envelope: Envelope = field(default_factory=Envelope)  # checked here first, handed to the axis workers
    envelope_speed_margin: float = 0.95  # refuse own commands above this fraction of the speed limit
    rt_cpus: str = ""  # pin the plant and the axes to these CPUs (e.g. "1")
    tls_dir: Path | None = None  # one certificate per role: each child connects as its role (identity.py)
    floor_miss: float | None = None  # the machine's floor at rate_hz, measured by marble up --rate auto
    axes_per_worker: int = 1  # axes served by one axis process (1: the paper's processor per joint)


def placed_scenario(config: SupervisorConfig) -> scenarios.Scenario:
    """The configured scenario where this robot's end-point works (the R-R-P arm's own numbers, or moved to
    another arm's shoulder and scaled to its reach)."""
    kin = config.policy.kin
    return scenarios.SCENARIOS[config.scenario].placed_for(kin.shoulder, kin.workspace_m())


def step_params(config: SupervisorConfig) -> step.StepParams:
    scenario = placed_scenario(config)
    return step.StepParams(
        targets=scenario.targets,
        loop_targets=scenario.loop_targets,
        until_done=config.until_done,
        command_period_s=config.command_period_s,
        reach_tol_m=config.reach_tol_m,
        settle_speed_mps=config.settle_speed_mps,
        settle_time_s=config.settle_time_s,
        target_timeout_s=config.target_timeout_s,
        safe_stop_brakes=config.safe_stop_brakes,
        safe_release_s=config.safe_release_s,
        policy=config.policy,
        envelope=config.envelope,
        envelope_speed_margin=config.envelope_speed_margin,
        floor_miss=config.floor_miss,
        crowded=step.crowded_hint(config.policy.kin.n, config.axes_per_worker, len(os.sched_getaffinity(0)))
        if config.spawn else "",  # (the axes run here: marble up spawns them)
    )


class Supervisor:
    """The shell around :func:`step.step`: holds its state, reads the monitor, publishes, prints the events.

    :meth:`command` is one step; the policy loop runs it each time :attr:`wake` fires (a new observed state)."""

    def __init__(self, config: SupervisorConfig, shell: ServiceShell) -> None:
        self.config = config
        self.shell = shell
        self.scenario = placed_scenario(config)
        self.params = step_params(config)
        self.state = step.SupervisorState()
        self.wake = Wake()
        self.monitor = Monitor(shell.boundary, config.envelope, on_state=self.wake.set, arm=config.policy.kin)
        self.monitor.say_liveliness = not config.spawn  # spawning, the watchdog says it (and acts)
        robot = shell.robot
        bus = shell.bus
        self._cmd_pub = bus.publisher(keys.impedance(robot))
        self._commanded_at = time.monotonic()  # the last command sent (status(): states come, commands go?)
        self._subs = [
            bus.subscribe(keys.observe(robot), self.monitor.on_state),
            bus.subscribe(keys.invaders(robot), self.monitor.on_invaders),
            bus.subscribe(keys.deadline(robot), self.monitor.on_deadline),
            bus.subscribe(keys.error(robot), self.monitor.on_error),
            bus.watch_liveliness(keys.alive(robot, "*"), self.monitor.on_liveliness),
            bus.subscribe(keys.health(robot, "*"), self.monitor.on_health),
        ]
        self._task_decoder = Decoder(
            T.TaskCommand, lambda t: check_task(t, config.envelope, time.time(), config.policy.kin)
        )
        self.client_task: T.TaskCommand | None = None
        self.done = asyncio.Event()

    # the step's figures, read by the health message, the progress line and the report
    @property
    def seq(self) -> int:
        return self.state.seq

    @property
    def target_index(self) -> int:
        return self.state.target_index

    @property
    def targets_reached(self) -> int:
        return self.state.targets_reached

    @property
    def safe_mode(self) -> bool:
        return self.state.safe_mode

    @property
    def safe_stops(self) -> int:
        return self.state.safe_stops

    @property
    def envelope_refusals(self) -> int:
        return self.state.envelope_refusals

    @property
    def safe_stop_lowered(self) -> int:
        return self.state.safe_stop_lowered

    @property
    def mode(self) -> str:
        return self.state.mode

    def command(self) -> None:
        """One policy step on the latest observations; publishes the command when one is due (every 20 ms of
        simulated time)."""
        m = self.monitor
        inputs = step.StepInputs(m.state, m.invaders, m.deadline, self.client_task, time.time(), time.monotonic())
        self.state, out = step.step(self.state, inputs, self.params)
        for event in out.events:
            log.info("%s", event)
        if self.state.done:
            self.done.set()
        cmd = out.command
        if cmd is None:
            return
        m.add_bound(cmd.seq, out.bound_mps, policy.command_bound_from(cmd, self.params.policy))
        self._cmd_pub.put(encode(cmd))
        self._commanded_at = time.monotonic()
        self.shell.cmd_seq = cmd.seq

    def take_task(self, sample: Sample) -> None:
        task = self.shell.boundary.decode(self._task_decoder, sample.key, sample.payload, sample.encoding)
        if task is not None:
            self.client_task = task
            self.shell.task_seq = task.seq
            self.shell.publish_health(*self.status())  # the acknowledgement goes out at once

    def task_dropped(self, sample: Sample) -> None:
        """The task queue was full: its oldest task goes unprocessed (reported with its seq, if readable)."""
        self.shell.boundary.reject(
            sample.key,
            f"task queue full ({TASK_QUEUE} tasks waiting): this task was dropped unprocessed for a newer one; "
            "send tasks no faster than the supervisor acknowledges them (Health.task_seq on "
            f"{keys.health(self.shell.robot, 'supervisor')})",
            peek_seq(sample.payload),
        )

    def status(self) -> tuple[T.Status, str, dict[str, float]]:
        figures = {
            "targets_reached": float(self.targets_reached),
            "collisions": float(self.monitor.collisions),
            "collisions_by_invader": float(self.monitor.collisions_by_invader),
            "max_speed_mps": self.monitor.max_speed,
            "speed_bound_mps": self.monitor.max_bound,
            "speed_bound_violations": float(self.monitor.bound_violations),  # states faster than their bound
            "safe_stops": float(self.safe_stops),
            "envelope_refusals": float(self.envelope_refusals),
            "safe_stop_lowered": float(self.safe_stop_lowered),
        }
        if math.isfinite(self.monitor.min_clearance):
            figures["min_clearance_m"] = self.monitor.min_clearance
        choice = self.state.choice
        figures.update(choice)
        status: T.Status = "safe_stop" if self.safe_mode else ("ok" if self.monitor.state else "starting")
        n = len(self.scenario.targets)
        detail = (f"{self.mode}, target {self.target_index + 1}/{n}" if self.target_index < n
                  else f"{self.mode}, all {n} targets done")
        now = time.monotonic()
        silent_s = now - self._commanded_at
        if now - self.monitor.state_at < STUCK_S and silent_s > STUCK_S and not self.state.done \
                and not self.state.stale:  # (states that come late are a link's or a clock's doing: said by the step)
            status = "degraded"  # the plant's states come, but no command goes (not because another service died)
            detail = f"not commanding: states come but no command for {silent_s:.1f} s; {detail}"
        if self.mode == "hold" and choice:  # the impedance chosen for the task, per eigen-axis (dashboard log)
            detail += "; chosen " + ", ".join(
                f"m={choice[f'axis{i}_mass_kg']:.2f} kg: k={choice[f'axis{i}_k_n_per_m']:.0f} N/m "
                f"b={choice[f'axis{i}_b_ns_per_m']:.1f} N s/m zeta={choice[f'axis{i}_zeta']:.3f}"
                for i in range(3))
        return status, detail, figures

    def close(self) -> None:
        for s in self._subs:
            s.close()
