"""The one bridge from bus threads into asyncio.

A bus callback runs on a bus thread; it hands the sample to the event loop with `loop.call_soon_threadsafe`,
into a bounded `asyncio.Queue` that drops its OLDEST item when full (counts it, and hands it to `on_drop`, on
the event loop, so the owner can report it). Use it as an async
context manager so the subscription is undeclared before the loop goes away:

    async with AsyncSubscription(bus, "marble/cmd/**", maxsize=64) as sub:
        async for sample in sub:
            ...

On exit the subscription is closed first (after which no callback runs, see `Subscription.close`), so no
callback can touch a closed loop ("Event loop is closed" on a zenoh thread).

`Wake` is the keep-latest twin: no samples, only "something new arrived", coalesced until the loop takes it.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from types import TracebackType

from marble.runtime.bus import Bus, Sample, Subscription


class AsyncSubscription:
    """Samples of `key_expr` as an async iterator, at most `maxsize` of them buffered."""

    def __init__(self, bus: Bus, key_expr: str, *, maxsize: int = 64,
                 on_drop: Callable[[Sample], None] | None = None) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self._bus = bus
        self.key_expr = key_expr
        self.maxsize = maxsize
        self.dropped = 0
        self.received = 0
        self._on_drop = on_drop
        self._queue: asyncio.Queue[Sample | None] = asyncio.Queue(maxsize)  # None: closed
        self._loop: asyncio.AbstractEventLoop | None = None
        self._sub: Subscription | None = None
        self._closed = False

    async def __aenter__(self) -> AsyncSubscription:
        self.open()
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def open(self) -> None:
        """Subscribe (must run on the event loop that will consume the samples)."""
        if self._sub is not None or self._closed:
            raise RuntimeError("AsyncSubscription can be opened once")
        self._loop = asyncio.get_running_loop()
        self._sub = self._bus.subscribe(self.key_expr, self._on_sample)

    def close(self) -> None:
        """Undeclare; iteration ends once the samples already buffered are consumed. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._sub is not None:
            self._sub.close()
        loop = self._loop
        if loop is None:
            return
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is loop:
            self._push(None)
        else:
            with contextlib.suppress(RuntimeError):  # loop already closed: nobody left to tell
                loop.call_soon_threadsafe(self._push, None)

    def _on_sample(self, sample: Sample) -> None:  # bus thread
        loop = self._loop
        if self._closed or loop is None:
            return
        try:
            loop.call_soon_threadsafe(self._push, sample)
        except RuntimeError:  # loop closed under our feet: nothing left to deliver to
            self._closed = True

    def _push(self, sample: Sample | None) -> None:  # event loop
        if sample is not None:
            self.received += 1
        if self._queue.full():
            oldest = self._queue.get_nowait()
            self.dropped += 1
            if oldest is not None and self._on_drop is not None:
                self._on_drop(oldest)
        self._queue.put_nowait(sample)

    async def get(self) -> Sample:
        """The oldest buffered sample, waiting for one; raises EOFError once closed and drained."""
        item = await self._queue.get()
        if item is None:
            self._queue.put_nowait(None)  # keep the end marker for any other waiter
            raise EOFError(f"subscription to {self.key_expr!r} is closed")
        return item

    def get_nowait(self) -> Sample | None:
        """The oldest buffered sample, or None when there is none (or the subscription is closed)."""
        try:
            item = self._queue.get_nowait()
        except asyncio.QueueEmpty:
            return None
        if item is None:
            self._queue.put_nowait(None)
        return item

    def __aiter__(self) -> AsyncSubscription:
        return self

    async def __anext__(self) -> Sample:
        try:
            return await self.get()
        except EOFError:
            raise StopAsyncIteration from None


async def wait_liveliness(bus: Bus, key_expr: str, *, alive: bool = True, timeout_s: float) -> str:
    """Wait until a token matching `key_expr` appears (`alive=True`; one already there counts) or goes
    (`alive=False`), and return its key. Raises TimeoutError after `timeout_s`."""
    loop = asyncio.get_running_loop()
    found: asyncio.Future[str] = loop.create_future()

    def settle(key: str) -> None:
        if not found.done():
            found.set_result(key)

    def on_change(key: str, is_alive: bool) -> None:  # bus thread
        if is_alive == alive:
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(settle, key)

    watch = bus.watch_liveliness(key_expr, on_change)
    try:
        async with asyncio.timeout(timeout_s):
            return await found
    finally:
        watch.close()


class Wake:
    """A keep-latest wake-up from bus threads into asyncio: ``set()`` from any thread (a zenoh thread, or the event
    loop's own when the in-memory bus delivers synchronously), ``await wait()`` on the loop.

    For inputs whose newest value is all that matters (the supervisor's observed states): several sets before the
    loop runs are one wake-up (one ``call_soon_threadsafe``, not one per sample)."""

    def __init__(self) -> None:
        self._loop: asyncio.AbstractEventLoop | None = None
        self._event: asyncio.Event | None = None
        self._pending = False  # a wake-up is on its way to the loop

    def open(self, loop: asyncio.AbstractEventLoop) -> None:
        self._event = asyncio.Event()
        self._pending = False
        self._loop = loop

    def close(self) -> None:
        self._loop = None

    def set(self) -> None:  # any thread
        loop = self._loop
        if loop is None or self._pending:
            return
        self._pending = True
        try:
            loop.call_soon_threadsafe(self._fire)
        except RuntimeError:  # the loop closed under our feet: nobody left to wake
            self._loop = None

    def _fire(self) -> None:  # event loop
        if self._event is not None:
            self._event.set()

    async def wait(self) -> None:
        assert self._event is not None, "Wake.open() first"
        await self._event.wait()
        self._event.clear()
        self._pending = False  # before the caller reads the monitor: a state stored after this wakes again
