"""What every service shell shares: its bus, liveliness token, error boundary, health and clean stop.

A service's ``main(config)`` does::

    with ServiceShell(config.common, "axis0") as shell:
        shell.bus.subscribe(...)
        shell.run_until_stopped(status=lambda: ("ok", "", {}))
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from types import FrameType

from marble.messages import keys
from marble.messages import types as T
from marble.messages.boundary import Boundary
from marble.messages.codec import encode
from marble.runtime.bus import Bus, Subscription
from marble.runtime.config import BusConfig, add_bus_arguments, bus_config_from_args
from marble.runtime.heartbeat import HEALTH_FILE_ENV, Heartbeat
from marble.runtime.logs import add_log_arguments

BEAT_MIN_S = 0.25  # the health file is rewritten at most this often, unless the verdict changed
# Each service's health message this often: the supervisor says a service that has sent none for 0.3 s (hung, or
# starved of CPU) within the 0.5 s a hang must be seen in, whatever the lease (marble.services.supervisor.monitor).
HEALTH_PERIOD_S = 0.1

StatusFn = Callable[[], tuple[T.Status, str, dict[str, float]]]


@dataclass(frozen=True, slots=True)
class CommonConfig:
    robot: str = keys.DEFAULT_ROBOT
    bus: BusConfig = field(default_factory=BusConfig)
    realtime_priority: int = 0  # SCHED_FIFO priority for real-time services (0: do not ask)
    cpus: tuple[int, ...] = ()  # pin the process (and the threads it starts) to these CPUs; () = no pinning
    fast_wake: bool = False  # hold the CPU wake-up latency at 0 us (always when realtime_priority > 0)
    health_file: str = ""  # write the service's verdict here with every health message (marble.runtime.heartbeat)


def add_common_arguments(parser: argparse.ArgumentParser, *, realtime: bool = False) -> None:
    parser.add_argument(
        "--robot",
        default=os.environ.get("MARBLE_ROBOT", keys.DEFAULT_ROBOT),
        help=f"robot name: the <robot> in marble/<robot>/... keys (default: $MARBLE_ROBOT or {keys.DEFAULT_ROBOT})",
    )
    if realtime:
        parser.add_argument(
            "--rt-priority",
            type=int,
            default=int(os.environ.get("MARBLE_RT_PRIORITY", "0")),
            help="ask for SCHED_FIFO at this priority (1-99; needs root or CAP_SYS_NICE; "
            "falls back to normal scheduling) (default: $MARBLE_RT_PRIORITY or 0)",
        )
        parser.add_argument("--cpus", default=os.environ.get("MARBLE_CPUS", ""), metavar="LIST",
                            help="pin to these CPUs, e.g. 1 or 0,1 (default: $MARBLE_CPUS or no pinning)")
        parser.add_argument("--fast-wake", action="store_true",
                            default=os.environ.get("MARBLE_FAST_WAKE", "") not in ("", "0"),
                            help="hold the CPU wake-up latency at 0 us (/dev/cpu_dma_latency; idle CPUs poll "
                            "instead of sleeping) also without --rt-priority, e.g. for a fast lockstep run "
                            "(default: $MARBLE_FAST_WAKE, else only with --rt-priority)")
    parser.add_argument("--health-file", default=os.environ.get(HEALTH_FILE_ENV, ""), metavar="PATH",
                        help="write whether this service does its job to PATH with every health message, for a "
                        f"container's healthcheck (deploy/healthcheck.sh) (default: ${HEALTH_FILE_ENV}, else none)")
    add_bus_arguments(parser)
    add_log_arguments(parser)  # applied by the service's __main__: marble.runtime.logs.setup_logging


def _cpu_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(c) for c in text.split(",") if c.strip())
    except ValueError:
        raise ValueError(f"--cpus takes a comma-separated list of CPU numbers, got {text!r}") from None


def common_config_from_args(args: argparse.Namespace) -> CommonConfig:
    return CommonConfig(
        robot=args.robot, bus=bus_config_from_args(args), realtime_priority=int(getattr(args, "rt_priority", 0)),
        cpus=_cpu_list(getattr(args, "cpus", "")), fast_wake=bool(getattr(args, "fast_wake", False)),
        health_file=getattr(args, "health_file", ""),
    )


def try_realtime(priority: int) -> str:
    """Ask for SCHED_FIFO for this thread (and threads it creates later); say what happened."""
    if priority <= 0:  # and drop a policy inherited from a real-time parent
        with contextlib.suppress(OSError, AttributeError):
            if os.sched_getscheduler(0) != os.SCHED_OTHER:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        return "normal scheduling"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(min(priority, 99)))
        return f"SCHED_FIFO priority {priority}"
    except (PermissionError, OSError, AttributeError) as exc:
        return f"normal scheduling (SCHED_FIFO refused: {exc})"


CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"
_held_latency: dict[str, int] = {}  # device -> the open file that holds the request


def steal_ticks(stat: str = "/proc/stat") -> int:
    """Clock ticks (``os.sysconf("SC_CLK_TCK")`` per second) that the hypervisor took from all CPUs since boot,
    0 where unknown. On a virtual machine a real-time loop misses whatever deadlines fall in that time."""
    try:
        with open(stat) as f:
            return int(f.readline().split()[8])
    except (OSError, IndexError, ValueError):
        return 0


def hold_cpu_wake_latency(device: str = CPU_LATENCY_DEVICE) -> str:
    """Ask the kernel (PM QoS) for a CPU wake-up latency of 0 us for as long as this process lives; say what
    happened.

    With the request held, an idle CPU polls instead of halting, so a woken thread runs without waiting for its CPU
    to leave an idle state (as cyclictest does); the cost is idle CPUs that spin (figures: docs/performance.md,
    "Why the code is as it is"). The kernel takes the smallest request; the process exiting withdraws it."""
    if device in _held_latency:
        return "CPU wake-up latency held at 0 us"
    try:
        fd = os.open(device, os.O_WRONLY)
    except OSError as exc:
        return f"CPU wake-up latency not held ({device}: {exc.strerror})"
    try:
        os.write(fd, (0).to_bytes(4, sys.byteorder, signed=True))
    except OSError as exc:
        os.close(fd)
        return f"CPU wake-up latency not held ({device}: {exc.strerror})"
    _held_latency[device] = fd
    return "CPU wake-up latency held at 0 us"


class ServiceShell:
    """Owns the bus of one service process and the things every service publishes."""

    def __init__(self, common: CommonConfig, name: str, bus: Bus | None = None) -> None:
        self.common = common
        self.name = name
        self.robot = common.robot
        self.scheduling = try_realtime(common.realtime_priority)  # before the bus: its threads inherit it
        if common.realtime_priority > 0 or common.fast_wake:
            self.scheduling += ", " + hold_cpu_wake_latency()
        if common.cpus:
            try:
                os.sched_setaffinity(0, common.cpus)
                self.scheduling += f", pinned to CPU {','.join(map(str, common.cpus))}"
            except OSError as exc:
                self.scheduling += f", not pinned ({exc})"
        self._owns_bus = bus is None
        if bus is None:
            from marble.runtime import open_bus  # zenoh, only when no bus is handed in

            bus = open_bus(common.bus)
        self.bus = bus
        error_pub = self.bus.publisher(keys.error(self.robot))
        self.boundary = Boundary(name, error_pub.put)
        self._health_pub = self.bus.publisher(keys.health(self.robot, name))
        self._token: Subscription | None = None
        self.stop = threading.Event()
        self.cmd_seq = -1  # acknowledgements: the last accepted command / task, echoed in every health message
        self.task_seq = -1
        self.model = ""  # the robot model a robot-specific service drives, and its axes (announced in its health)
        self.axes = 0
        self.heartbeat = Heartbeat(common.health_file) if common.health_file else None
        self._beat_at, self._beat_working = -1e9, True  # the last verdict written (an axis acknowledges ~50/s)

    def announce(self, detail: str = "") -> None:
        """Declare the liveliness token (after the service's subscriptions exist) and say it is ready."""
        self._token = self.bus.declare_token(keys.alive(self.robot, self.name))
        # what start-up built (modules, Exudyn's system, numpy) lives as long as the process: freeze it out of
        # the cyclic collector, whose full pass over it stalled the plant's loop thread for 10.6 ms
        gc.freeze()
        ready(f"{self.name} ready ({self.scheduling}){' ' + detail if detail else ''}")

    def __enter__(self) -> ServiceShell:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def publish_health(self, status: T.Status, detail: str = "", figures: dict[str, float] | None = None) -> None:
        msg = T.Health(
            service=self.name,
            stamp_s=time.time(),
            status=status,
            detail=detail[:1024],
            cmd_seq=self.cmd_seq,
            task_seq=self.task_seq,
            rejected=self.boundary.rejected,
            figures=dict(list((figures or {}).items())[:64]),
            model=self.model,
            axes=self.axes,
        )
        self._health_pub.put(encode(msg))
        working = status != "degraded"
        if self.heartbeat is not None and status != "stopping" and (
                msg.stamp_s - self._beat_at >= BEAT_MIN_S or working != self._beat_working):
            self._beat_at, self._beat_working = msg.stamp_s, working
            self.heartbeat.beat(working, f"{status}: {detail}")

    def run_until_stopped(self, status: StatusFn, health_period_s: float = HEALTH_PERIOD_S) -> None:
        """Publish health until SIGINT/SIGTERM (or ``self.stop``)."""
        with handle_stop_signals(self.stop):
            while not self.stop.is_set():
                s, detail, figures = status()
                self.publish_health(s, detail, figures)
                self.stop.wait(health_period_s)
        with contextlib.suppress(Exception):
            self.publish_health("stopping", "stopped by signal")

    def close(self) -> None:
        if self._token is not None:
            with contextlib.suppress(Exception):
                self._token.close()
        if self._owns_bus:
            self.bus.close()


@contextlib.contextmanager
def handle_stop_signals(stop: threading.Event) -> Iterator[None]:
    """SIGINT/SIGTERM set ``stop`` (only in the main thread; elsewhere this does nothing)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def ready(line: str) -> None:
    """The readiness line a parent process (or a human) waits for: ``<name> ready ...``, the only line a service
    writes to stdout (its logs go to stderr, marble.runtime.logs)."""
    sys.stdout.write(line + "\n")
    sys.stdout.flush()
