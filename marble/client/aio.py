"""``AsyncRobot``: :class:`~marble.client.Robot` on asyncio, the same methods as coroutines.

Samples come through marble's one bridge from bus threads into asyncio (:mod:`marble.runtime.bridge`): an
``AsyncSubscription`` per key, pumped into the shared :class:`~marble.client.core.Core` on the loop, and the
liveliness changes through a bounded queue and a ``Wake``. So the view is only ever touched on the loop, and a
wait is a wait for the next change. ``on_state`` callbacks run on the loop. ``state()``, ``status()`` and
``on_state()`` return at once, so they are plain methods.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import time
from collections.abc import Callable, Sequence
from typing import Any

from marble.client.answers import Ack, AckWatch, NextHealth, NextState, Probe, Settle, no_health, no_state, not_settled
from marble.client.core import DEFAULT_TIMEOUT_S, SETTLE_TIMEOUT_S, Callbacks, Core, HandleState, Registration
from marble.client.protocol import KINDS, Command, Prepared, Vec3Like, keep_alive_period
from marble.client.robot import DEFAULT_CONNECT, client_config, open_client_bus
from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import MSGPACK
from marble.messages.validate import Envelope
from marble.runtime.bridge import AsyncSubscription, Wake
from marble.runtime.bus import BoundedQueue, Bus, BusClosedError, Publisher, Subscription
from marble.runtime.config import BusConfig


class AsyncCommandHandle(HandleState):
    """A command sent (see :class:`~marble.client.core.HandleState`), kept alive by a task on the loop when
    ``period_s`` is set; ``close()`` (or leaving ``with`` / ``async with``) stops re-sending."""

    def __init__(self, robot: AsyncRobot, prepared: Prepared, watch: AckWatch, period_s: float | None,
                 encoding: str) -> None:
        super().__init__(prepared, watch, period_s)
        self._robot, self._encoding = robot, encoding
        self._task = None if period_s is None else asyncio.create_task(self._run(period_s))

    @property
    def active(self) -> bool:
        return self._task is not None and not self._task.done()

    async def _run(self, period_s: float) -> None:
        loop = asyncio.get_running_loop()
        next_t = loop.time() + period_s
        while True:
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            if self.refusal() is not None:
                return
            try:
                self._robot._publish(self.prepared.restamped(self._robot._core.clock()), self._encoding)
            except BusClosedError:
                return
            self.sent += 1
            next_t = max(next_t + period_s, loop.time())

    def close(self) -> None:
        """Stop re-sending (idempotent)."""
        if self._task is not None:
            self._task.cancel()
        self._robot._release(self)

    def __enter__(self) -> AsyncCommandHandle:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    async def __aenter__(self) -> AsyncCommandHandle:
        return self

    async def __aexit__(self, *_: object) -> None:
        self.close()


class AsyncRobot:
    """:class:`~marble.client.Robot` on asyncio: ``async with AsyncRobot(connect, robot) as robot: ...`` (or
    ``await robot.open()`` ... ``await robot.aclose()``). The arguments are :class:`~marble.client.Robot`'s."""

    def __init__(self, connect: str | Sequence[str] = DEFAULT_CONNECT, robot: str = keys.DEFAULT_ROBOT, *,
                 bus: Bus | None = None, bus_config: BusConfig | None = None, envelope: Envelope = Envelope(),
                 settle_s: float = 1.0, clock: Callable[[], float] = time.time) -> None:
        self._config = client_config(connect, bus_config)
        self._core = Core(robot, envelope, clock, ", ".join(self._config.connect) if bus is None else "the given bus")
        self._given_bus = bus
        self._bus: Bus | None = None
        self._on_state: Callbacks[T.PlantState] = Callbacks()
        self._keepers: set[AsyncCommandHandle] = set()
        self._feeds: list[AsyncSubscription] = []
        self._tasks: list[asyncio.Task[None]] = []
        self._pubs: dict[str, Publisher] = {}
        self._alive_changes: BoundedQueue[tuple[str, bool]] = BoundedQueue(1024)
        self._alive_wake = Wake()
        self._alive_watch: Subscription | None = None
        self._tick = asyncio.Event()
        self._settle_s, self._ready, self._closed = settle_s, False, False

    @property
    def robot(self) -> str:
        return self._core.robot

    async def open(self) -> AsyncRobot:
        """Join the bus (a zenoh session opens in a worker thread) and subscribe; ``ConnectionError`` if it cannot."""
        if self._bus is not None:
            return self
        bus = self._given_bus if self._given_bus is not None else await asyncio.to_thread(open_client_bus, self._config)
        self._bus = bus
        try:
            self._pubs = {name: bus.publisher(kind.key(self.robot)) for name, kind in KINDS.items()}
            for key in self._core.view.standing_keys():
                self._feed(key, 256)
            self._alive_wake.open(asyncio.get_running_loop())
            self._tasks.append(asyncio.create_task(self._pump_alive()))
            self._alive_watch = bus.watch_liveliness(keys.alive(self.robot, "*"), self._on_alive)
        except BaseException:
            await self.aclose()
            raise
        return self

    async def __aenter__(self) -> AsyncRobot:
        return await self.open()

    async def __aexit__(self, *_: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        """Stop every keep-alive, unsubscribe, and leave the bus (if the robot opened it); idempotent."""
        if self._closed:
            return
        self._closed = True
        for keeper in list(self._keepers):
            keeper.close()
        if self._alive_watch is not None:
            self._alive_watch.close()
        self._alive_wake.close()
        for feed in self._feeds:
            feed.close()
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        for pub in self._pubs.values():
            pub.close()
        if self._bus is not None and self._given_bus is None:
            await asyncio.to_thread(self._bus.close)

    # --- what the robot says ------------------------------------------------------------------------------

    def state(self) -> T.PlantState | None:
        """The latest observed state, ``None`` before the first."""
        return self._core.view.state

    def on_state(self, callback: Callable[[T.PlantState], None]) -> Registration:
        """Call ``callback(state)`` on the loop for each observed state; ``.close()`` the result to stop."""
        return self._on_state.add(callback)

    def status(self) -> dict[str, Any]:
        """As :meth:`marble.client.Robot.status`."""
        return self._core.view.status()

    async def wait_for_state(self, timeout: float = DEFAULT_TIMEOUT_S) -> T.PlantState:
        probe = NextState()
        if not await self._wait(probe, timeout):
            raise TimeoutError(no_state(self._core.view, timeout, self._core.where))
        assert probe.state is not None
        return probe.state

    async def wait_for_health(self, service: str = "supervisor", condition: Callable[[T.Health], bool] | None = None,
                              timeout: float = DEFAULT_TIMEOUT_S) -> T.Health:
        probe = NextHealth(service, condition)
        if not await self._wait(probe, timeout):
            raise TimeoutError(no_health(self._core.view, service, timeout, self._core.where, bool(condition)))
        assert probe.health is not None
        return probe.health

    # --- tasks and commands: as Robot's -----------------------------------------------------------------------

    async def reach(self, target: Vec3Like, *, wait: bool = True, timeout: float = DEFAULT_TIMEOUT_S,
                    settle: bool = False, tol_m: float = 0.03, speed_mps: float = 0.05,
                    settle_timeout: float = SETTLE_TIMEOUT_S, speed_limit_mps: float | None = None) -> Ack:
        prepared = self._core.task("reach", target, speed_limit_mps=speed_limit_mps)
        ack = (await self._issue(prepared, wait=wait, timeout=timeout)).ack
        if not settle:
            return ack
        assert isinstance(prepared.message, T.TaskCommand)
        probe = Settle(prepared.message.target, tol_m, speed_mps)
        if not await self._wait(probe, settle_timeout):
            raise TimeoutError(not_settled(probe, ack.seq, self._core.view, settle_timeout, self._core.where))
        return dataclasses.replace(ack, state=probe.state)

    async def hold(self, target: Vec3Like, force_tol: float, position_tol: float, velocity_tol: float | None = None,
                   *, wait: bool = True, timeout: float = DEFAULT_TIMEOUT_S,
                   speed_limit_mps: float | None = None) -> Ack:
        prepared = self._core.task("hold", target, force_tol_n=force_tol, position_tol_m=position_tol,
                                   velocity_tol_mps=velocity_tol, speed_limit_mps=speed_limit_mps)
        return (await self._issue(prepared, wait=wait, timeout=timeout)).ack

    async def manipulate(self, target: Vec3Like, admittance: float, weight: float, *, wait: bool = True,
                         timeout: float = DEFAULT_TIMEOUT_S, speed_limit_mps: float | None = None) -> Ack:
        prepared = self._core.task("manipulate", target, admittance=admittance, weight=weight,
                                   speed_limit_mps=speed_limit_mps)
        return (await self._issue(prepared, wait=wait, timeout=timeout)).ack

    async def transport(self, target: Vec3Like, admittance: float, *, wait: bool = True,
                        timeout: float = DEFAULT_TIMEOUT_S, speed_limit_mps: float | None = None) -> Ack:
        prepared = self._core.task("transport", target, admittance=admittance, speed_limit_mps=speed_limit_mps)
        return (await self._issue(prepared, wait=wait, timeout=timeout)).ack

    async def impedance(self, command: T.ImpedanceCommand | Prepared, keep_alive: bool = True, *,
                        period_s: float | None = None, wait: bool = True, timeout: float = DEFAULT_TIMEOUT_S,
                        encoding: str = MSGPACK) -> AsyncCommandHandle:
        prepared = self._core.impedance(command)
        period = keep_alive_period(prepared.message, period_s) if keep_alive else None
        return await self._issue(prepared, wait=wait, timeout=timeout, encoding=encoding, period_s=period)

    async def send(self, command: Command | Prepared, *, wait: bool = True, timeout: float = DEFAULT_TIMEOUT_S,
                   encoding: str = MSGPACK) -> Ack:
        prepared = self._core.prepare(command)
        return (await self._issue(prepared, wait=wait, timeout=timeout, encoding=encoding)).ack

    async def keep_sending(self, command: Command | Prepared, *, period_s: float | None = None, wait: bool = True,
                           timeout: float = DEFAULT_TIMEOUT_S, encoding: str = MSGPACK) -> AsyncCommandHandle:
        prepared = self._core.prepare(command)
        period = keep_alive_period(prepared.message, period_s)
        return await self._issue(prepared, wait=wait, timeout=timeout, encoding=encoding, period_s=period)

    # --- plumbing ---------------------------------------------------------------------------------------------

    def _feed(self, key: str, maxsize: int) -> AsyncSubscription:
        assert self._bus is not None, "await open() first"
        feed = AsyncSubscription(self._bus, key, maxsize=maxsize)
        feed.open()
        self._feeds.append(feed)
        self._tasks = [t for t in self._tasks if not t.done()]
        self._tasks.append(asyncio.create_task(self._pump(feed)))
        return feed

    async def _pump(self, feed: AsyncSubscription) -> None:
        async for sample in feed:
            msg = self._core.view.on_sample(sample)
            if msg is None:
                continue
            self._changed()
            if isinstance(msg, T.PlantState):
                self._on_state.call(msg)

    def _on_alive(self, key: str, alive: bool) -> None:  # bus thread
        self._alive_changes.put((key, alive))
        self._alive_wake.set()

    async def _pump_alive(self) -> None:
        while True:
            await self._alive_wake.wait()
            for key, alive in self._alive_changes.drain():
                self._core.view.on_alive(key, alive)
            self._changed()

    def _changed(self) -> None:
        self._tick.set()
        self._tick = asyncio.Event()

    async def _until(self, condition: Callable[[], bool], timeout_s: float) -> bool:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while not condition():
            left = deadline - loop.time()
            if left <= 0:
                return False
            tick = self._tick
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(left):
                    await tick.wait()
        return True

    async def _wait(self, probe: Probe, timeout_s: float) -> bool:
        self._core.view.probes.append(probe)
        try:
            return await self._until(lambda: probe.done, timeout_s)
        finally:
            self._core.view.probes.remove(probe)

    def _publish(self, prepared: Prepared, encoding: str) -> None:
        self._pubs[prepared.kind.name].put(prepared.payload(encoding), encoding=encoding)

    async def _issue(self, prepared: Prepared, *, wait: bool, timeout: float, encoding: str = MSGPACK,
                     period_s: float | None = None) -> AsyncCommandHandle:
        if self._closed or self._bus is None:
            raise BusClosedError("the robot client is not open (async with AsyncRobot(...) as robot: ...)")
        if not self._ready:
            if await self._until(lambda: self._core.view.heard, self._settle_s):
                await asyncio.sleep(0.05)  # the answer's subscriptions were declared with the rest: let them spread
            self._ready = True
        view = self._core.view
        watch = view.ack_watch(prepared)
        view.probes.append(watch)
        efforts = self._feed(view.efforts_key(), 1024) if wait and prepared.kind.name == "impedance" else None
        handle: AsyncCommandHandle | None = None
        try:
            self._publish(prepared, encoding)
            handle = AsyncCommandHandle(self, prepared, watch, period_s, encoding)
            if period_s is not None:
                self._keepers.add(handle)
            if wait:
                handle.ack = self._core.verdict(watch, await self._until(lambda: watch.done, timeout), timeout)
            return handle
        except BaseException:
            if handle is not None:
                handle.close()
            raise
        finally:
            if efforts is not None:
                efforts.close()
                self._feeds.remove(efforts)
            if period_s is None and watch in view.probes:
                view.probes.remove(watch)

    def _release(self, keeper: AsyncCommandHandle) -> None:
        self._keepers.discard(keeper)
        if keeper.watch in self._core.view.probes:
            self._core.view.probes.remove(keeper.watch)
