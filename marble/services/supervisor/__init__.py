"""Supervisor (asyncio, one task group): tasks -> impedance commands, process supervision, safe mode, report.

Reads ``marble/<robot>/observe``, ``.../invaders``, ``.../deadline``, ``.../command/task`` (TaskCommand from any
client), ``.../error`` (every service's rejections, for the report), liveliness ``marble/<robot>/alive/*``;
writes ``marble/<robot>/command/impedance`` (ImpedanceCommand, re-published every 20 ms of simulated time with
a time-to-live), ``.../health/supervisor``, ``.../error``.

Embedded (``marble up``): it also starts the router (not with ``--no-router``: then the services join a router
someone else runs) and every service as child processes, and restarts the ones that die. In compose mode
(``spawn=False``) the containers are the processes: it supervises, never spawns.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import math
import signal
import time
from collections.abc import Callable

from marble.messages import keys
from marble.runtime.bridge import AsyncSubscription, Wake
from marble.runtime.logs import StatusLine
from marble.runtime.service import ServiceShell
from marble.services.supervisor.children import Child, Children
from marble.services.supervisor.embedded import (
    axis_child_name,
    axis_groups,
    child_bus_args,
    report,
    router_child,
    service_children,
    summary_text,
)
from marble.services.supervisor.monitor import SILENT_S
from marble.services.supervisor.supervisor import TASK_QUEUE, Supervisor, SupervisorConfig

__all__ = ["TASK_QUEUE", "Supervisor", "SupervisorConfig", "child_bus_args", "main", "report", "router_child", "run",
           "service_children", "summary_text"]

log = logging.getLogger(__name__)


def progress_fields(sup: Supervisor) -> list[str] | None:
    """The progress line's fields, the most important first (a narrow terminal shows the first few); None before
    the first state and deadline report."""
    m, dl, st = sup.monitor, sup.monitor.deadline, sup.monitor.state
    if st is None or dl is None:
        return None
    targets = len(sup.scenario.targets)
    clearance = f"{1000 * m.min_clearance:.0f}mm" if math.isfinite(m.min_clearance) else "-"
    return [f"t {st.t_s:.1f}s", sup.mode, f"target {min(sup.target_index + 1, targets)}/{targets}",
            f"miss {100 * dl.cycles_missed / max(1, dl.cycles):.2f}%", f"collisions {m.collisions}",
            f"clear {clearance}", f"link collisions {m.link_collisions}", f"p99 {dl.latency_us.p99:.0f}us",
            f"speed {m.max_speed:.2f}/{m.max_bound:.2f}m/s", f"reached {sup.targets_reached}"]


async def progress(sup: Supervisor, stop: asyncio.Event) -> None:
    """On a terminal, a line redrawn in place that fits its width; elsewhere, a log line every 5 s."""
    line = StatusLine(every_s=5.0, plain=log.info)
    try:
        while not stop.is_set():
            await asyncio.sleep(0.5)
            if (fields := progress_fields(sup)) is not None:
                line.show(fields)
    finally:
        line.close()


async def run(config: SupervisorConfig) -> dict[str, object]:
    children = Children(log_dir=config.log_dir)
    if config.log_dir is not None:
        config.log_dir.mkdir(parents=True, exist_ok=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    started = time.monotonic()
    axes = [axis_child_name(a) for a in axis_groups(config.policy.kin.n, config.axes_per_worker)]
    order = ["dashboard", "plant", "perception", *axes, "router"]
    try:
        if config.spawn and config.start_router:
            await children.start(router_child(config))
        # the supervisor itself runs at normal priority (its children would inherit SCHED_FIFO)
        own = dataclasses.replace(config.common, realtime_priority=0, cpus=(), fast_wake=False)
        with ServiceShell(own, "supervisor") as shell:
            sup = Supervisor(config, shell)
            try:
                if config.spawn:
                    for child in service_children(config):
                        await children.start(child)
                        if child.name == "dashboard" and " open " in child.ready_line:
                            log.info("dashboard: open %s", child.ready_line.split(" open ", 1)[1])
                shell.announce(f"scenario {config.scenario}")
                started = time.monotonic()
                async with asyncio.TaskGroup() as tg:
                    tg.create_task(_policy_loop(sup, stop))
                    tg.create_task(_health_loop(shell, sup, stop))
                    if config.progress:
                        tg.create_task(progress(sup, stop))
                    tg.create_task(_end_watch(sup, children, stop))
                    tg.create_task(_task_loop(sup, stop))
                    tg.create_task(_say_silences(sup, stop))
                    if not config.until_done and not sup.scenario.loop_targets:
                        tg.create_task(_say_done(sup, stop))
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
    """One policy step per new observed state (~100 Hz): the monitor wakes this loop from the bus thread, and the
    step decides whether a command is due. No polling: without states it sleeps until the stop wakes it."""
    wake = sup.wake
    wake.open(asyncio.get_running_loop())
    wake.set()  # a state that came before the loop did
    stopping = asyncio.create_task(_wake_on(stop, wake))
    try:
        while True:
            await wake.wait()
            if stop.is_set():
                return
            sup.command()
    finally:
        stopping.cancel()
        wake.close()


async def _wake_on(stop: asyncio.Event, wake: Wake) -> None:
    await stop.wait()
    wake.set()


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


async def _watchdog(sup: Supervisor, children: Children, stop: asyncio.Event, grace_s: float = 1.5,
                    period_s: float = 0.05) -> None:
    """A child whose liveliness token vanished while its process lives is hung (its lease expired): kill it, and
    the restart follows from its exit like any crash. A child of several axes is hung when one of their tokens is.

    Only a process that reported ready is judged, and no earlier than ``grace_s`` after that: a restarted child
    declares its token just before it says it is ready, and until then the token's absence is the old process's
    (a restart that took longer than the grace on a slow machine was killed as hung, and the restart failed).
    The loss is said when it is seen (within ``period_s``), the kill follows ``grace_s`` later unless the token came
    back: a supervisor that was itself stopped (SIGSTOP 5 s) saw the plant's token go as its expired links closed,
    and come back 0.05 s later."""
    gone_since: dict[str, float] = {}
    said: set[str] = set()  # losses said (of a child ready for longer than the grace), until it is back or killed
    while not stop.is_set():
        await asyncio.sleep(period_s)
        now = time.monotonic()
        for name, child in children.children.items():
            lost = any(sup.monitor.alive.get(token) is False for token in child.tokens)
            running = child.proc is not None and child.proc.returncode is None
            ready_at = child.ready_at
            if lost and running and ready_at is not None and child.restart and not children.stopping:
                if name not in gone_since and now - ready_at > grace_s and not _finishing(sup, child):
                    said.add(name)
                    log.warning("%s lost its liveliness token but still runs: hung? killing it in %g s unless it "
                                "comes back", name, grace_s)
                since = max(gone_since.setdefault(name, now), ready_at)
                if now - since > grace_s:
                    log.warning("%s lost its liveliness token %g s ago but still runs: hung; killing it", name,
                                grace_s)
                    children.kill(name)
                    gone_since.pop(name)
                    said.discard(name)
                    for token in child.tokens:
                        sup.monitor.alive.pop(token, None)
            else:
                gone_since.pop(name, None)
                if name in said and (not lost or not running):
                    said.discard(name)
                    if running:
                        log.info("%s has its liveliness token again: not killed", name)


async def _say_silences(sup: Supervisor, stop: asyncio.Event, period_s: float = 0.05) -> None:
    """Each service that went silent, when it is seen (within ``period_s``), and each that speaks again. A gap in
    this loop itself longer than the silence (the supervisor was stopped or starved) is its own: the others are
    judged from its end (a supervisor SIGSTOPped for 5 s said every service silent for 5 s when it resumed)."""
    last = awake = time.monotonic()
    while not stop.is_set():
        await asyncio.sleep(period_s)
        now = time.monotonic()
        if now - last > SILENT_S:
            awake = now
        last = now
        sup.monitor.say_silences(now, awake_since=awake)


def _finishing(sup: Supervisor, child: Child) -> bool:
    """The plant closes its token as it ends its ``--duration``: that loss is its clean exit on the way, not a hang."""
    if not child.finishes:
        return False
    duration_s, state = sup.config.duration_s, sup.monitor.state
    return duration_s is not None and state is not None and state.t_s >= duration_s - 0.1


async def _say_done(sup: Supervisor, stop: asyncio.Event) -> None:
    """A run that does not end with its targets (a service under compose, marble up without --until-done) says once
    when the last target is done, with the run's figures, and goes on holding it."""
    n = len(sup.scenario.targets)
    while not stop.is_set():
        await asyncio.sleep(0.5)
        if sup.target_index >= n and (fields := progress_fields(sup)) is not None:
            log.info("all %d targets done (%d reached): %s; holding the last one (stop it: Ctrl-C, or docker-compose "
                     "down)", n, sup.targets_reached, "  ".join(fields))
            return


async def _end_watch(sup: Supervisor, children: Children, stop: asyncio.Event) -> None:
    """The run ends on a signal, when the plant finished its duration, when every target is reached, or when a child
    could not be brought back (the run would go on without it: marble up then exits 1)."""
    while not stop.is_set():
        plant = children.children.get("plant")
        if sup.done.is_set() or (plant is not None and plant.finished):
            await asyncio.sleep(0.3)  # the last deadline report
            stop.set()
        if any(c.failed for c in children.children.values()):
            stop.set()
        await asyncio.sleep(0.05)


def main(config: SupervisorConfig, show: Callable[[str], object] | None = None) -> int:
    """Run, write the report; ``show`` gets the summary (``marble up`` prints it: a tool's output), else it is logged,
    one line an event."""
    result = asyncio.run(run(config))
    text = summary_text(result)
    if show is not None:
        show(text)
    else:
        for line in text.splitlines():
            log.info("%s", line)
    if config.report_path is not None:
        config.report_path.parent.mkdir(parents=True, exist_ok=True)
        config.report_path.write_text(json.dumps(result, indent=2) + "\n")
        log.info("report written to %s", config.report_path)
    if result.get("failed_services"):
        log.error("ended because %s could not be restarted (see its log in --log-dir)",
                  ", ".join(result["failed_services"]))  # type: ignore[arg-type]
        return 1
    return 0
