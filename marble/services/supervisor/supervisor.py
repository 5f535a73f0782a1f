"""The supervisor's own logic: tasks -> impedance commands, safe mode, the first line of the envelope, the
monitor of the run (the asyncio shell that runs it is :mod:`marble.services.supervisor`)."""

from __future__ import annotations

import asyncio
import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import msgspec
import numpy as np

from marble import scenarios
from marble.messages import keys
from marble.messages import types as T
from marble.messages.boundary import peek_seq
from marble.messages.codec import Decoder, encode
from marble.messages.validate import (
    Envelope,
    Rejected,
    check_impedance,
    check_speed_bound,
    check_task,
)
from marble.runtime.bus import Sample
from marble.runtime.service import CommonConfig, ServiceShell
from marble.services.supervisor import policy
from marble.services.supervisor.monitor import Monitor

TASK_QUEUE = 64  # task commands waiting for the supervisor; beyond this the oldest is dropped and reported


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


class Supervisor:
    def __init__(self, config: SupervisorConfig, shell: ServiceShell) -> None:
        self.config = config
        self.shell = shell
        self.scenario = scenarios.SCENARIOS[config.scenario]
        self.monitor = Monitor(shell.boundary, config.envelope)
        robot = shell.robot
        bus = shell.bus
        self._cmd_pub = bus.publisher(keys.impedance(robot))
        self._subs = [
            bus.subscribe(keys.observe(robot), self.monitor.on_state),
            bus.subscribe(keys.invaders(robot), self.monitor.on_invaders),
            bus.subscribe(keys.deadline(robot), self.monitor.on_deadline),
            bus.subscribe(keys.error(robot), self.monitor.on_error),
            bus.watch_liveliness(keys.alive(robot, "*"), self.monitor.on_liveliness),
        ]
        self._task_decoder = Decoder(
            T.TaskCommand, lambda t: check_task(t, config.envelope, time.time(), config.policy.arm)
        )
        self.envelope_refusals = 0  # own commands replaced by a safe stop because they left the envelope
        self._refusing = False
        env = config.envelope  # the first line is a little stricter on speed: the axes bound from a newer state
        self._speed_envelope = dataclasses.replace(env, max_speed_mps=env.max_speed_mps * config.envelope_speed_margin)
        self.safe_stop_lowered = 0  # safe stops whose invader hills were lowered or dropped to stay in the envelope
        self._lowering = False
        self.seq = 0
        self.target_index = 0
        self.targets_reached = 0
        self.target_started_t = 0.0
        self.settled_since: float | None = None
        self.client_task: T.TaskCommand | None = None
        self.safe_mode = False
        self.safe_stops = 0
        self._last_brakes: tuple[int, int, int] | None = None
        self._healthy_since = 0.0
        self.last_cmd_t = -math.inf
        self.done = asyncio.Event()
        self.mode = "starting"
        self.choice: dict[str, float] = {}  # the impedance chosen for the current task (health figures)

    # --- the task -> impedance policy, every 20 ms of simulated time --------------------------------------

    def current_target(self) -> T.Vec3:
        if self.client_task is not None:
            return self.client_task.target
        targets = self.scenario.targets
        return targets[min(self.target_index, len(targets) - 1)]

    def _advance_targets(self, st: T.PlantState) -> None:
        if self.client_task is not None:
            return
        targets = self.scenario.targets
        if self.target_index >= len(targets):
            return
        target = targets[self.target_index]
        near = math.dist(st.x, target) < self.config.reach_tol_m
        slow = math.sqrt(sum(v * v for v in st.v)) < self.config.settle_speed_mps
        if near and slow:
            self.settled_since = st.t_s if self.settled_since is None else self.settled_since
            if st.t_s - self.settled_since >= self.config.settle_time_s:
                self.targets_reached += 1
                self._next_target(st.t_s)
        else:
            self.settled_since = None
            if st.t_s - self.target_started_t > self.config.target_timeout_s:
                print(
                    f"supervisor: target {self.target_index + 1} not reached in "
                    f"{self.config.target_timeout_s} s; moving on",
                    flush=True,
                )
                self._next_target(st.t_s)

    def _next_target(self, t_s: float) -> None:
        self.target_index += 1
        self.settled_since = None
        self.target_started_t = t_s
        if self.target_index >= len(self.scenario.targets):
            if self.scenario.loop_targets:
                self.target_index = 0
            elif self.config.until_done:
                self.done.set()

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

    def _check_interface_force(self, st: T.PlantState) -> None:
        """Measured interface force above the envelope's limit: safe stop (released like a deadline one)."""
        fc = st.f_contact
        force = math.sqrt(fc[0] ** 2 + fc[1] ** 2 + fc[2] ** 2)
        if force <= self.config.envelope.max_interface_force_n:
            return
        self._healthy_since = time.monotonic()
        if not self.safe_mode:
            self.safe_mode = True
            self.safe_stops += 1
            print(f"supervisor: interface force {force:.1f} N > {self.config.envelope.max_interface_force_n} N: "
                  "safe stop", flush=True)

    def _within_envelope(self, cmd: T.ImpedanceCommand, bound: float, now: float) -> bool:
        """First line of the safety envelope: what fails here the axis workers would refuse."""
        env = self.config.envelope
        try:
            check_impedance(cmd, env, now, self.config.policy.arm)
            check_speed_bound(cmd, bound, self._speed_envelope)
        except Rejected as exc:
            self.envelope_refusals += 1
            if not self._refusing:
                print(f"supervisor: own command outside the envelope, safe stop instead: {exc}", flush=True)
            self._refusing = True
            return False
        self._refusing = False
        return True

    def _check_deadlines(self) -> None:
        dl = self.monitor.deadline
        if dl is None:
            return
        now = time.monotonic()
        if self._last_brakes is not None:
            new_brakes = max(b - a for a, b in zip(self._last_brakes, dl.brake, strict=True))
            if new_brakes >= self.config.safe_stop_brakes and not self.safe_mode:
                self.safe_mode = True
                self.safe_stops += 1
                print(f"supervisor: repeated deadline misses ({new_brakes} braked periods): safe stop", flush=True)
            if new_brakes > 0:
                self._healthy_since = now
            elif self.safe_mode and now - self._healthy_since > self.config.safe_release_s:
                self.safe_mode = False
                print("supervisor: axes healthy again: resuming", flush=True)
        self._last_brakes = dl.brake

    def _safe_stop(self, st: T.PlantState, invaders: list[T.Invader], q: np.ndarray, qd: np.ndarray,
                   now: float) -> tuple[T.ImpedanceCommand, float]:
        """The safe stop and its energy bound, within the first line's speed limit like any own command: where
        the invaders' hills would allow too much, they are lowered (or dropped) and that is counted and said."""
        p = self.config.policy
        limit = self._speed_envelope.max_speed_mps
        cmd, bound, lowered = policy.bounded_safe_stop(self.seq, now, st.x, q, qd, p, invaders, limit)
        why = f"its hills would allow more than {limit:.3f} m/s"
        try:
            check_impedance(cmd, self.config.envelope, now, p.arm)
        except Rejected as exc:  # e.g. hills taller than the envelope allows: damping alone always passes
            cmd = msgspec.structs.replace(cmd, fields=[])
            bound, lowered, why = policy.command_bound(cmd, q, qd, p), True, str(exc)
        if lowered:
            self.safe_stop_lowered += 1
            if not self._lowering:
                kept = "hills lowered" if cmd.fields else "without hills"
                print(f"supervisor: safe stop {kept} ({why}); its bound is {bound:.3f} m/s", flush=True)
        self._lowering = lowered
        return cmd, bound

    def command(self) -> None:
        """Re-command when 20 ms of simulated time have passed since the last command."""
        st = self.monitor.state
        if st is not None and st.t_s < self.last_cmd_t:  # a restarted plant: its clock starts again
            self.last_cmd_t = -math.inf
            self.target_started_t = st.t_s
        if st is None or st.t_s - self.last_cmd_t < self.config.command_period_s:
            return
        self.last_cmd_t = st.t_s
        self._check_deadlines()
        self._check_interface_force(st)
        self._advance_targets(st)
        q, qd = np.asarray(st.q), np.asarray(st.qd)
        p = self.config.policy
        self.seq += 1
        now = time.time()
        inv = self.monitor.invaders
        invaders = list(inv.invaders) if inv is not None else []
        task = self.client_task
        if self.safe_mode:
            cmd, bound = self._safe_stop(st, invaders, q, qd, now)
            self.mode = "safe_stop"
        elif task is not None and task.kind == "hold":
            assert task.force_tol_n is not None and task.position_tol_m is not None
            cmd, bound = policy.hold_command(
                self.seq, now, task.target, q, qd, task.force_tol_n, task.position_tol_m, task.velocity_tol_mps, p
            )
            self.choice = policy.describe_choice(cmd, q, p)
            self.mode = "hold"
        else:
            damping = None
            if task is not None and task.kind in ("manipulate", "transport"):
                damping = policy.static_rule_damping(task)
            cmd, bound = policy.reach_command(
                self.seq,
                now,
                self.current_target(),
                invaders,
                q,
                qd,
                p,
                damping,
                label=f"reach target {self.target_index + 1}",
            )
            self.mode = "reach"
        if not self.safe_mode and not self._within_envelope(cmd, bound, now):
            cmd, bound = self._safe_stop(st, invaders, q, qd, now)
            self.mode = "safe_stop (envelope)"
        self.monitor.add_bound(cmd.seq, bound)
        self._cmd_pub.put(encode(cmd))
        self.shell.cmd_seq = cmd.seq

    def status(self) -> tuple[T.Status, str, dict[str, float]]:
        figures = {
            "targets_reached": float(self.targets_reached),
            "collisions": float(self.monitor.collisions),
            "max_speed_mps": self.monitor.max_speed,
            "speed_bound_mps": self.monitor.max_bound,
            "safe_stops": float(self.safe_stops),
            "envelope_refusals": float(self.envelope_refusals),
            "safe_stop_lowered": float(self.safe_stop_lowered),
        }
        if math.isfinite(self.monitor.min_clearance):
            figures["min_clearance_m"] = self.monitor.min_clearance
        figures.update(self.choice)
        status: T.Status = "safe_stop" if self.safe_mode else ("ok" if self.monitor.state else "starting")
        detail = f"{self.mode}, target {self.target_index + 1}/{len(self.scenario.targets)}"
        if self.mode == "hold" and self.choice:  # the impedance chosen for the task, per eigen-axis (dashboard log)
            detail += "; chosen " + ", ".join(
                f"m={self.choice[f'axis{i}_mass_kg']:.2f} kg: k={self.choice[f'axis{i}_k_n_per_m']:.0f} N/m "
                f"b={self.choice[f'axis{i}_b_ns_per_m']:.1f} N s/m zeta={self.choice[f'axis{i}_zeta']:.3f}"
                for i in range(3))
        return status, detail, figures

    def close(self) -> None:
        for s in self._subs:
            s.close()
