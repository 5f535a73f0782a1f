"""Supervisor (asyncio, one task group): tasks -> impedance commands, process supervision, safe mode, report.

Reads ``marble/<robot>/observe``, ``.../invaders``, ``.../deadline``, ``.../command/task`` (TaskCommand from any
client), ``.../error`` (every service's rejections, for the report), liveliness ``marble/<robot>/alive/*``;
writes ``marble/<robot>/command/impedance`` (ImpedanceCommand, re-published every 20 ms of simulated time with
a time-to-live), ``.../health/supervisor``, ``.../error``.

Embedded (``marble up``): it also starts the router and every service as child processes and restarts the ones
that die. In compose mode (``spawn=False``) the containers are the processes: it supervises, never spawns.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import math
import signal
import sys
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
    envelope_arguments,
)
from marble.runtime.bridge import AsyncSubscription
from marble.runtime.bus import Sample
from marble.runtime.service import CommonConfig, ServiceShell
from services.supervisor import identity, policy
from services.supervisor.children import Child, Children, python_module
from services.supervisor.monitor import Monitor

TASK_QUEUE = 64  # task commands waiting for the supervisor; beyond this the oldest is dropped and reported


@dataclass(frozen=True, slots=True)
class SupervisorConfig:
    common: CommonConfig = field(default_factory=CommonConfig)
    scenario: str = "invaders"
    spawn: bool = True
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


# --- the embedded system ------------------------------------------------------------------------------------


def child_bus_args(config: SupervisorConfig, role: str) -> list[str]:
    """A child's own security options: its role's certificate (``--tls-dir``) and the zenoh file (the ACL)."""
    return identity.child_bus_args(role, config.tls_dir, config.common.bus.config_file)


def router_child(config: SupervisorConfig) -> Child:
    lowlatency = ["--lowlatency"] if config.common.bus.lowlatency else []
    return Child("router", python_module("services.router", "--listen", config.router_endpoint, *lowlatency,
                                         *child_bus_args(config, "router")))


def service_children(config: SupervisorConfig) -> list[Child]:
    common = ["--robot", config.common.robot, "--connect", config.router_endpoint]
    if config.common.bus.lowlatency:
        common.append("--lowlatency")
    common += list(config.extra_service_args)
    plant = ["--rate", str(config.rate_hz), "--clock", config.clock]
    if config.duration_s is not None:
        plant += ["--duration", str(config.duration_s)]
    perception = ["--scenario", config.scenario]
    if config.invaders is not None:
        perception += ["--invaders", str(config.invaders)]
    # SCHED_FIFO only when paced by the wall clock: a lockstep loop runs flat out and at real-time priority it
    # would starve everything else on the machine
    fifo = config.common.realtime_priority > 0 and config.clock == "realtime"
    rt = ["--rt-priority", str(config.common.realtime_priority)] if fifo else []
    # a lockstep loop gains from fast wake-ups too (1.8x -> 2.9x real time measured): the CPUs idle between hops
    fast = ["--fast-wake"] if config.clock == "lockstep" and config.common.realtime_priority > 0 else []
    # the plant is the loop's clock: one level above the axes, so its tick preempts an axis that is mid-answer
    # instead of waiting for it (equal SCHED_FIFO priorities never preempt each other)
    rt_plant = ["--rt-priority", str(min(99, config.common.realtime_priority + 1))] if fifo else list(fast)
    rt = rt or list(fast)
    if config.rt_cpus:
        rt += ["--cpus", config.rt_cpus]
        rt_plant += ["--cpus", config.rt_cpus]
    env = [a for item in envelope_arguments(config.envelope) for a in ("--envelope", item)]
    children = [Child(f"axis{i}", python_module("services.axis", "--axis", str(i), *rt, *env, *common,
                                                *child_bus_args(config, f"axis{i}")))
                for i in range(3)]
    children.append(Child("perception", python_module("services.perception", *perception, *common,
                                                      *child_bus_args(config, "perception"))))
    if config.dashboard:
        dash = ["--rrd", str(config.rrd_path)] if config.rrd_path else []
        children.append(Child("dashboard", python_module("services.dashboard", *dash, *common,
                                                         *child_bus_args(config, "dashboard"))))
    children.append(Child("plant", python_module("services.plant", *plant, *rt_plant, *common,
                                                 *child_bus_args(config, "plant")), finishes=True))
    return children


def report(sup: Supervisor, children: Children, wall_s: float) -> dict[str, object]:
    m = sup.monitor
    dl = m.deadline
    cycles = dl.cycles if dl else 0
    misses = [a - b for a, b in zip((cycles,) * 3, dl.on_time, strict=True)] if dl else [0, 0, 0]
    lat = dl.latency_total_us if dl else T.Latency()
    restarts = {c.name: c.restarts for c in children.children.values() if c.restarts}
    recovery = [r for c in children.children.values() for r in c.recovery_s]
    # rejected messages of every service: the error reports seen on the error key (exact, immediate, and they
    # survive a restart of the reporting service, unlike its Health.rejected), plus this service's own count
    rejected_by_service, rejected_by_key = m.errors.totals()
    return {
        "scenario": sup.config.scenario,
        "clock": sup.config.clock,
        "duration_s": dl.t_s if dl else 0.0,
        "wall_s": wall_s,
        "rate_hz": sup.config.rate_hz,
        "cycles": cycles,
        "deadline_misses": {f"axis{i}": misses[i] for i in range(3)},
        "late": {f"axis{i}": dl.late[i] for i in range(3)} if dl else {},
        "braked_periods": {f"axis{i}": dl.brake[i] for i in range(3)} if dl else {},
        "cycles_missed": dl.cycles_missed if dl else 0,
        "miss_rate": (dl.cycles_missed / cycles) if dl and cycles else 0.0,
        "overruns": dl.overruns if dl else 0,
        "cycle_latency_us": {"p50": lat.p50, "p99": lat.p99, "p999": lat.p999, "max": lat.max},
        "min_clearance_m": m.min_clearance if math.isfinite(m.min_clearance) else None,
        "collisions": m.collisions,
        "targets_reached": sup.targets_reached,
        "targets_total": len(sup.scenario.targets),
        "max_speed_mps": m.max_speed,
        "speed_bound_mps": m.max_bound,
        "speed_bound_violations": m.bound_violations,
        "min_speed_margin_mps": m.min_bound_margin if math.isfinite(m.min_bound_margin) else None,
        "safe_stops": sup.safe_stops,
        "restarts": sum(restarts.values()),
        "restarts_by_service": restarts,
        "recovery_s": recovery,
        "rejected_messages": sum(rejected_by_service.values()),
        "rejected_by_service": rejected_by_service,
        "rejected_by_key": rejected_by_key,
        "envelope_refusals": sup.envelope_refusals,
        "safe_stop_lowered": sup.safe_stop_lowered,
        "max_interface_force_n": m.max_interface_force,
        "commands_sent": sup.seq,
        "realtime_factor": (dl.t_s / wall_s) if dl and wall_s > 0 else 0.0,
    }


def summary_text(r: dict[str, object]) -> str:
    lat = r["cycle_latency_us"]
    assert isinstance(lat, dict)
    clearance = r["min_clearance_m"]
    assert clearance is None or isinstance(clearance, float)
    return "\n".join(
        [
            f"marble: {r['scenario']} scenario, {r['clock']} clock at {r['rate_hz']:g} Hz",
            f"  simulated {r['duration_s']:.2f} s in {r['wall_s']:.2f} s wall ({r['realtime_factor']:.2f}x real time), "
            f"{r['cycles']} cycles",
            f"  targets reached     {r['targets_reached']} of {r['targets_total']}",
            f"  collisions          {r['collisions']}   (min clearance "
            f"{'n/a' if clearance is None else f'{clearance * 1000:.0f} mm'})",
            f"  top speed           {r['max_speed_mps']:.3f} m/s  (energy bound {r['speed_bound_mps']:.3f} m/s, "
            f"{r['speed_bound_violations']} violations)",
            f"  deadline misses     {r['cycles_missed']} cycles ({100 * float(r['miss_rate']):.3f} %), per axis "  # type: ignore[arg-type]
            f"{list(r['deadline_misses'].values())}",  # type: ignore[attr-defined]
            f"  cycle latency       p50 {lat['p50']:.0f} us, p99 {lat['p99']:.0f} us, p99.9 {lat['p999']:.0f} us, "
            f"max {lat['max']:.0f} us",
            f"  safe stops {r['safe_stops']}, restarts {r['restarts']}, rejected messages {r['rejected_messages']}",
        ]
    )


async def progress(sup: Supervisor, stop: asyncio.Event) -> None:
    tty = sys.stdout.isatty()
    last_print = 0.0
    while not stop.is_set():
        await asyncio.sleep(0.5)
        m, dl, st = sup.monitor, sup.monitor.deadline, sup.monitor.state
        if st is None or dl is None:
            continue
        line = (
            f"t={st.t_s:6.1f} s  target {min(sup.target_index + 1, len(sup.scenario.targets))}/"
            f"{len(sup.scenario.targets)}  reached {sup.targets_reached}  "
            f"miss {100 * dl.cycles_missed / max(1, dl.cycles):.2f} %  "
            f"p99 {dl.latency_us.p99:4.0f} us  speed {m.max_speed:.2f}/{m.max_bound:.2f} m/s  "
            f"clearance {m.min_clearance * 1000 if math.isfinite(m.min_clearance) else float('nan'):.0f} mm  "
            f"collisions {m.collisions}  {sup.mode}"
        )
        if tty:
            print("\r" + line[:200], end="", flush=True)
        elif time.monotonic() - last_print > 5.0:
            print(line, flush=True)
            last_print = time.monotonic()
    if tty:
        print()


async def run(config: SupervisorConfig) -> dict[str, object]:
    children = Children(log_dir=config.log_dir)
    if config.log_dir is not None:
        config.log_dir.mkdir(parents=True, exist_ok=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    started = time.monotonic()
    order = ["dashboard", "plant", "perception", "axis0", "axis1", "axis2", "router"]
    try:
        if config.spawn:
            await children.start(router_child(config))
        # the supervisor itself runs at normal priority (its children would inherit SCHED_FIFO)
        own = dataclasses.replace(config.common, realtime_priority=0, cpus=())
        with ServiceShell(own, "supervisor") as shell:
            sup = Supervisor(config, shell)
            try:
                if config.spawn:
                    for child in service_children(config):
                        await children.start(child)
                        if child.name == "dashboard" and " open " in child.ready_line:
                            print(f"dashboard: open {child.ready_line.split(' open ', 1)[1]}", flush=True)
                shell.announce(f"scenario {config.scenario}")
                started = time.monotonic()
                async with asyncio.TaskGroup() as tg:
                    tg.create_task(_policy_loop(sup, stop))
                    tg.create_task(_health_loop(shell, sup, stop))
                    if config.progress:
                        tg.create_task(progress(sup, stop))
                    tg.create_task(_end_watch(sup, children, stop))
                    tg.create_task(_task_loop(sup, stop))
                    if config.spawn:
                        tg.create_task(_watchdog(sup, children, stop))
                wall = time.monotonic() - started
                result = report(sup, children, wall)
            finally:
                await children.stop_all([n for n in order if n != "router"])
                sup.close()
    finally:
        await children.stop_all(order)
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    return result


async def _policy_loop(sup: Supervisor, stop: asyncio.Event) -> None:
    while not stop.is_set():
        sup.command()
        await asyncio.sleep(0.002)


async def _health_loop(shell: ServiceShell, sup: Supervisor, stop: asyncio.Event) -> None:
    while not stop.is_set():
        s, detail, figures = sup.status()
        shell.publish_health(s, detail, figures)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), 0.5)


async def _task_loop(sup: Supervisor, stop: asyncio.Event) -> None:
    """Task commands from any client, through the one zenoh -> asyncio bridge (bounded: the oldest waiting task
    is dropped, counted and reported like any other rejection)."""
    async with AsyncSubscription(sup.shell.bus, keys.task(sup.shell.robot), maxsize=TASK_QUEUE,
                                 on_drop=sup.task_dropped) as tasks:
        while not stop.is_set():
            with contextlib.suppress(TimeoutError):
                sup.take_task(await asyncio.wait_for(tasks.get(), 0.25))


async def _watchdog(sup: Supervisor, children: Children, stop: asyncio.Event, grace_s: float = 1.5) -> None:
    """A child whose liveliness token vanished while its process lives is hung (its lease expired): kill it, and
    the restart follows from its exit like any crash."""
    gone_since: dict[str, float] = {}
    while not stop.is_set():
        await asyncio.sleep(0.25)
        now = time.monotonic()
        for name, child in children.children.items():
            alive = sup.monitor.alive.get(name)
            running = child.proc is not None and child.proc.returncode is None
            if alive is False and running and child.restart and not children.stopping:
                gone_since.setdefault(name, now)
                if now - gone_since[name] > grace_s:
                    print(f"supervisor: {name} lost its liveliness token {grace_s} s ago but still runs: "
                          "hung; killing it", flush=True)
                    children.kill(name)
                    gone_since.pop(name)
                    sup.monitor.alive.pop(name, None)
            else:
                gone_since.pop(name, None)


async def _end_watch(sup: Supervisor, children: Children, stop: asyncio.Event) -> None:
    """The run ends on a signal, when the plant finished its duration, or when every target is reached."""
    while not stop.is_set():
        plant = children.children.get("plant")
        if sup.done.is_set() or (plant is not None and plant.finished):
            await asyncio.sleep(0.3)  # the last deadline report
            stop.set()
        await asyncio.sleep(0.05)


def main(config: SupervisorConfig) -> int:
    result = asyncio.run(run(config))
    text = summary_text(result)
    print(text, flush=True)
    if config.report_path is not None:
        config.report_path.parent.mkdir(parents=True, exist_ok=True)
        config.report_path.write_text(json.dumps(result, indent=2) + "\n")
        print(f"report written to {config.report_path}", flush=True)
    return 0
