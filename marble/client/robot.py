"""``Robot``: one marble robot from a Python program, on threads (the asyncio twin: :mod:`marble.client.aio`).

Bus callbacks run on the bus's threads; each hands its sample to the shared :class:`~marble.client.core.Core`
under one condition, which the calling thread waits on. ``on_state`` callbacks run on a bus thread, after the
view is updated, and must be short.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from marble.client.answers import Ack, AckWatch, NextHealth, NextState, Probe, Settle, no_health, no_state, not_settled
from marble.client.core import DEFAULT_TIMEOUT_S, SETTLE_TIMEOUT_S, Callbacks, Core, HandleState, Registration
from marble.client.protocol import KINDS, Command, Prepared, Vec3Like, keep_alive_period
from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import MSGPACK
from marble.messages.validate import Envelope
from marble.runtime.bus import Bus, BusClosedError, Sample, Subscription
from marble.runtime.config import DEFAULT_ROUTER_ENDPOINT, BusConfig

DEFAULT_CONNECT = DEFAULT_ROUTER_ENDPOINT


def client_config(connect: str | Sequence[str], bus_config: BusConfig | None) -> BusConfig:
    """A zenoh client of the router at ``connect`` (``bus_config`` instead, when given: TLS, logins, ...)."""
    if bus_config is not None:
        return bus_config
    endpoints = (connect,) if isinstance(connect, str) else tuple(connect)
    return BusConfig(mode="client", connect=endpoints)


def open_client_bus(config: BusConfig) -> Bus:
    from marble.runtime import open_bus

    try:
        return open_bus(config)
    except ConnectionError as exc:
        raise ConnectionError(f"cannot join the bus at {', '.join(config.connect)}: {exc}; is marble up running "
                              "and is connect its router's endpoint?") from None


class CommandHandle(HandleState):
    """A command sent (see :class:`~marble.client.core.HandleState`), kept alive from a thread of its own when
    ``period_s`` is set. ``close()`` (or leaving ``with``) stops re-sending, after which the axes hold once its
    ``ttl_s`` has passed, unless another command came."""

    def __init__(self, robot: Robot, prepared: Prepared, watch: AckWatch, period_s: float | None,
                 encoding: str) -> None:
        super().__init__(prepared, watch, period_s)
        self._robot, self._encoding = robot, encoding
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if period_s is not None:
            self._thread = threading.Thread(target=self._run, args=(period_s,), name=f"marble-keep-alive-{self.seq}",
                                            daemon=True)
            self._thread.start()

    @property
    def active(self) -> bool:
        """Is it being re-sent?"""
        return self._thread is not None and self._thread.is_alive() and not self._stop.is_set()

    def _run(self, period_s: float) -> None:
        next_t = time.monotonic() + period_s
        while not self._stop.wait(max(0.0, next_t - time.monotonic())):
            if self.refusal() is not None:
                return
            try:
                self._robot._publish(self.prepared.restamped(self._robot._core.clock()), self._encoding)
            except BusClosedError:
                return
            self.sent += 1
            next_t = max(next_t + period_s, time.monotonic())  # late: no burst to catch up

    def close(self) -> None:
        """Stop re-sending (idempotent)."""
        self._stop.set()
        if self._thread is not None and threading.current_thread() is not self._thread:
            self._thread.join()
        self._robot._release(self)

    def __enter__(self) -> CommandHandle:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


class Robot:
    """A marble robot: its observed state and health, and tasks and impedance commands that return once the robot
    acknowledged them (see :mod:`marble.client` for an example and what each call waits for).

    ``connect``: the router's endpoint(s); the client joins as a zenoh client with multicast scouting off
    (``bus_config`` replaces that: TLS, logins). ``robot``: the ``<robot>`` of ``marble/<robot>/...``. ``bus``: an
    open bus to use instead (e.g. a ``MemoryBus`` in tests; the robot does not close it). ``envelope``: the limits
    the client checks commands against (the robot's, if it was started with ``--envelope``). ``settle_s``: before
    its first command the client waits this long at most for a first sign of the robot, so that its subscriptions
    are in place when the answer comes. ``clock``: the wall clock of the stamps.

    Raises ``ConnectionError`` when the router cannot be reached.
    """

    def __init__(self, connect: str | Sequence[str] = DEFAULT_CONNECT, robot: str = keys.DEFAULT_ROBOT, *,
                 bus: Bus | None = None, bus_config: BusConfig | None = None, envelope: Envelope = Envelope(),
                 settle_s: float = 1.0, clock: Callable[[], float] = time.time) -> None:
        config = client_config(connect, bus_config)
        self._core = Core(robot, envelope, clock, ", ".join(config.connect) if bus is None else "the given bus")
        self._cond = threading.Condition()
        self._on_state: Callbacks[T.PlantState] = Callbacks()
        self._keepers: set[CommandHandle] = set()
        self._subs: list[Subscription] = []
        self._settle_s, self._ready, self._closed = settle_s, False, False
        self._own_bus = bus is None
        self._bus = bus if bus is not None else open_client_bus(config)
        try:
            self._pubs = {name: self._bus.publisher(kind.key(robot)) for name, kind in KINDS.items()}
            self._subs += [self._bus.subscribe(k, self._on_sample) for k in self._core.view.standing_keys()]
            self._subs.append(self._bus.watch_liveliness(keys.alive(robot, "*"), self._on_alive))
        except BaseException:
            self.close()
            raise

    @property
    def robot(self) -> str:
        return self._core.robot

    # --- what the robot says ------------------------------------------------------------------------------

    def state(self) -> T.PlantState | None:
        """The latest observed state (``marble/<robot>/observe``, ~100 Hz), ``None`` before the first."""
        return self._core.view.state

    def on_state(self, callback: Callable[[T.PlantState], None]) -> Registration:
        """Call ``callback(state)`` for each observed state, on a bus thread; ``.close()`` the result to stop."""
        return self._on_state.add(callback)

    def status(self) -> dict[str, Any]:
        """``robot``, ``alive`` (services with a liveliness token), ``health`` (latest ``Health`` per service),
        ``deadline`` (latest ``DeadlineReport``) and ``state`` (latest ``PlantState``), each ``None`` until heard."""
        with self._cond:
            return self._core.view.status()

    def wait_for_state(self, timeout: float = DEFAULT_TIMEOUT_S) -> T.PlantState:
        """The next observed state; ``TimeoutError`` saying what was heard when none comes within ``timeout`` s."""
        probe = NextState()
        if not self._wait(probe, timeout):
            raise TimeoutError(no_state(self._core.view, timeout, self._core.where))
        assert probe.state is not None
        return probe.state

    def wait_for_health(self, service: str = "supervisor", condition: Callable[[T.Health], bool] | None = None,
                        timeout: float = DEFAULT_TIMEOUT_S) -> T.Health:
        """The next health message of ``service`` for which ``condition`` holds (e.g. the hold task's chosen
        impedance: ``lambda h: "axis0_k_n_per_m" in h.figures``)."""
        probe = NextHealth(service, condition)
        if not self._wait(probe, timeout):
            raise TimeoutError(no_health(self._core.view, service, timeout, self._core.where, bool(condition)))
        assert probe.health is not None
        return probe.health

    # --- tasks ----------------------------------------------------------------------------------------------

    def reach(self, target: Vec3Like, *, wait: bool = True, timeout: float = DEFAULT_TIMEOUT_S, settle: bool = False,
              tol_m: float = 0.03, speed_mps: float = 0.05, settle_timeout: float = SETTLE_TIMEOUT_S,
              speed_limit_mps: float | None = None) -> Ack:
        """Acquire ``target`` (m, world frame): the supervisor puts a valley there, hills around the invaders.

        Returns once the supervisor acknowledged the task (``wait``); with ``settle`` also once the end-point stayed
        within ``tol_m`` of the target, slower than ``speed_mps``, for 0.2 s of simulated time (``Ack.state``),
        else ``TimeoutError`` after ``settle_timeout`` s."""
        with self._cond:
            prepared = self._core.task("reach", target, speed_limit_mps=speed_limit_mps)
        ack = self._issue(prepared, wait=wait, timeout=timeout).ack
        if not settle:
            return ack
        assert isinstance(prepared.message, T.TaskCommand)
        probe = Settle(prepared.message.target, tol_m, speed_mps)
        if not self._wait(probe, settle_timeout):
            raise TimeoutError(not_settled(probe, ack.seq, self._core.view, settle_timeout, self._core.where))
        return dataclasses.replace(ack, state=probe.state)

    def hold(self, target: Vec3Like, force_tol: float, position_tol: float, velocity_tol: float | None = None, *,
             wait: bool = True, timeout: float = DEFAULT_TIMEOUT_S, speed_limit_mps: float | None = None) -> Ack:
        """Hold ``target`` against unpredictable forces: ``K = force_tol / position_tol`` (N, m; and
        ``velocity_tol``, m/s), ``B`` optimal, per eigen-axis of the end-point inertia. The supervisor's health
        then carries the choice (``axis<i>_k_n_per_m``, ``_b_ns_per_m``, ``_zeta``, ``_mass_kg``)."""
        with self._cond:
            prepared = self._core.task("hold", target, force_tol_n=force_tol, position_tol_m=position_tol,
                                       velocity_tol_mps=velocity_tol, speed_limit_mps=speed_limit_mps)
        return self._issue(prepared, wait=wait, timeout=timeout).ack

    def manipulate(self, target: Vec3Like, admittance: float, weight: float, *, wait: bool = True,
                   timeout: float = DEFAULT_TIMEOUT_S, speed_limit_mps: float | None = None) -> Ack:
        """Reach ``target`` with the end-point damping ``Z = weight * admittance`` (admittance Y in m/(N s))."""
        with self._cond:
            prepared = self._core.task("manipulate", target, admittance=admittance, weight=weight,
                                       speed_limit_mps=speed_limit_mps)
        return self._issue(prepared, wait=wait, timeout=timeout).ack

    def transport(self, target: Vec3Like, admittance: float, *, wait: bool = True,
                  timeout: float = DEFAULT_TIMEOUT_S, speed_limit_mps: float | None = None) -> Ack:
        """Reach ``target`` with the end-point damping ``Z = 1 / admittance`` (power transfer, Z Y = 1)."""
        with self._cond:
            prepared = self._core.task("transport", target, admittance=admittance, speed_limit_mps=speed_limit_mps)
        return self._issue(prepared, wait=wait, timeout=timeout).ack

    # --- commands -------------------------------------------------------------------------------------------

    def impedance(self, command: T.ImpedanceCommand | Prepared, keep_alive: bool = True, *,
                  period_s: float | None = None, wait: bool = True, timeout: float = DEFAULT_TIMEOUT_S,
                  encoding: str = MSGPACK) -> CommandHandle:
        """Publish an impedance command (checked first; its ``seq`` and ``stamp_s`` are the client's) and return,
        once every axis worker alive acknowledged it (``wait``), a handle that re-sends it every ``period_s``
        (default ``ttl_s / 2``) until closed (``keep_alive``). While the supervisor runs, its own command (every
        20 ms) replaces this one: command the impedance directly where no supervisor does."""
        with self._cond:
            prepared = self._core.impedance(command)
        period = keep_alive_period(prepared.message, period_s) if keep_alive else None
        return self._issue(prepared, wait=wait, timeout=timeout, encoding=encoding, period_s=period)

    def send(self, command: Command | Prepared, *, wait: bool = True, timeout: float = DEFAULT_TIMEOUT_S,
             encoding: str = MSGPACK) -> Ack:
        """Publish any command once and return its :class:`Ack` (``Refused``, ``TimeoutError`` otherwise). A
        message gets the client's seq and stamp and is checked; a :class:`Prepared` one goes as it is."""
        with self._cond:
            prepared = self._core.prepare(command)
        return self._issue(prepared, wait=wait, timeout=timeout, encoding=encoding).ack

    def keep_sending(self, command: Command | Prepared, *, period_s: float | None = None, wait: bool = True,
                     timeout: float = DEFAULT_TIMEOUT_S, encoding: str = MSGPACK) -> CommandHandle:
        """:meth:`send`, then re-send every ``period_s`` (default: an impedance command's ``ttl_s / 2``) until the
        returned handle is closed."""
        with self._cond:
            prepared = self._core.prepare(command)
        period = keep_alive_period(prepared.message, period_s)
        return self._issue(prepared, wait=wait, timeout=timeout, encoding=encoding, period_s=period)

    def close(self) -> None:
        """Stop every keep-alive, unsubscribe, and leave the bus (if the robot opened it); idempotent."""
        if self._closed:
            return
        self._closed = True
        for keeper in list(self._keepers):
            keeper.close()
        for sub in self._subs:
            sub.close()
        for pub in getattr(self, "_pubs", {}).values():
            pub.close()
        if self._own_bus and hasattr(self, "_bus"):
            self._bus.close()

    def __enter__(self) -> Robot:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    # --- plumbing -------------------------------------------------------------------------------------------

    def _on_sample(self, sample: Sample) -> None:  # bus thread
        with self._cond:
            msg = self._core.view.on_sample(sample)
            if msg is not None:
                self._cond.notify_all()
        if isinstance(msg, T.PlantState):
            self._on_state.call(msg)

    def _on_alive(self, key: str, alive: bool) -> None:  # bus thread
        with self._cond:
            self._core.view.on_alive(key, alive)
            self._cond.notify_all()

    def _wait(self, probe: Probe, timeout_s: float) -> bool:
        with self._cond:
            self._core.view.probes.append(probe)
            try:
                return self._cond.wait_for(lambda: probe.done, timeout_s)
            finally:
                self._core.view.probes.remove(probe)

    def _publish(self, prepared: Prepared, encoding: str) -> None:
        self._pubs[prepared.kind.name].put(prepared.payload(encoding), encoding=encoding)

    def _get_ready(self) -> None:
        """Before the first command: a first sign of the robot, so the answer's subscriptions have spread."""
        if self._ready:
            return
        with self._cond:
            heard = self._cond.wait_for(lambda: self._core.view.heard, self._settle_s)
        if heard:
            time.sleep(0.05)
        self._ready = True

    def _issue(self, prepared: Prepared, *, wait: bool, timeout: float, encoding: str = MSGPACK,
               period_s: float | None = None) -> CommandHandle:
        """Publish ``prepared`` (kept alive every ``period_s``), then wait for the robot's answer."""
        if self._closed:
            raise BusClosedError("the robot client is closed")
        self._get_ready()
        view = self._core.view
        with self._cond:
            watch = view.ack_watch(prepared)
            view.probes.append(watch)
        efforts = None
        if wait and prepared.kind.name == "impedance":  # 3 kHz: only while waiting
            efforts = self._bus.subscribe(view.efforts_key(), self._on_sample)
        handle: CommandHandle | None = None
        try:
            self._publish(prepared, encoding)
            handle = CommandHandle(self, prepared, watch, period_s, encoding)
            if period_s is not None:
                self._keepers.add(handle)
            if wait:
                with self._cond:
                    handle.ack = self._core.verdict(watch, self._cond.wait_for(lambda: watch.done, timeout), timeout)
            return handle
        except BaseException:
            if handle is not None:
                handle.close()
            raise
        finally:
            if efforts is not None:
                efforts.close()
            if period_s is None:
                self._forget(watch)

    def _forget(self, watch: AckWatch) -> None:
        with self._cond:
            if watch in self._core.view.probes:
                self._core.view.probes.remove(watch)

    def _release(self, keeper: CommandHandle) -> None:
        self._keepers.discard(keeper)
        self._forget(keeper.watch)
