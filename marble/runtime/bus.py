"""The transport seam: what every service sees of the bus, and buffers that work over any bus.

Nothing here imports zenoh. `marble.runtime.zenoh_bus` implements `Bus` over zenoh sessions and
`marble.runtime.memory` implements it in-process for tests; services only ever see this interface.

Threading: a `Bus` calls subscription callbacks on its own thread(s) (zenoh: one Python thread per
subscription; memory: the publisher's thread). Callbacks must be short and must not block. Hand data to the
service's own thread with a keep-latest slot (`Latest`, for control inputs: the newest value wins) or a
bounded queue (`BoundedQueue`, for commands: every command counts, but memory stays bounded), or to asyncio
with `marble.runtime.bridge.AsyncSubscription`.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from typing import Generic, NamedTuple, Protocol, TypeVar

from marble.messages.codec import MSGPACK

Item = TypeVar("Item")

SampleCallback = Callable[["Sample"], None]
LivelinessCallback = Callable[[str, bool], None]


class BusClosedError(RuntimeError):
    """Raised when a publisher, or the bus it belongs to, is used after `close()`."""


class Sample(NamedTuple):
    """One received message (immutable; a named tuple: built for every sample a bus delivers, where a frozen
    dataclass cost 1.2 us and this 0.5).

    `key` is the concrete key it was published on (never a wildcard). `encoding` is the string the
    publisher gave, unchanged, parameters included (e.g. "application/json;utf-8"); `media_type` drops the
    parameters. A zenoh publisher outside marble that gives no encoding shows up as "zenoh/bytes".
    """

    key: str
    payload: bytes
    encoding: str = MSGPACK
    attachment: bytes | None = None

    @property
    def media_type(self) -> str:
        """The encoding without its ";..." parameters/schema, e.g. "application/json"."""
        return self.encoding.partition(";")[0]


class Publisher(Protocol):
    """A declared publisher on one concrete key."""

    @property
    def key(self) -> str: ...

    def put(self, payload: bytes, *, encoding: str = MSGPACK, attachment: bytes | None = None) -> None:
        """Send without blocking (congestion drops rather than waits); raises BusClosedError after close."""
        ...

    def close(self) -> None:
        """Undeclare; idempotent."""
        ...


class Subscription(Protocol):
    """Anything declared on the bus that `close()` undeclares (subscriber, token, liveliness watch)."""

    def close(self) -> None:
        """Undeclare; idempotent. When it returns the callback is not running and is not called again
        (unless close() is called from inside that same callback)."""
        ...


class Bus(Protocol):
    """Publish/subscribe, liveliness tokens and liveliness watches on key expressions.

    Key expressions follow zenoh: chunks separated by "/", `*` matches exactly one chunk, `**` matches zero
    or more chunks. Publisher and token keys must be concrete (no wildcards).
    """

    def publisher(self, key: str, *, realtime: bool = False) -> Publisher:
        """Declare a publisher. `realtime=True` is for control-loop traffic: sent at once (express, no
        batching), highest priority, dropped rather than queued under congestion."""
        ...

    def subscribe(self, key_expr: str, callback: SampleCallback, *, realtime: bool = False) -> Subscription:
        """Call `callback(sample)` on the bus's thread for each sample whose key matches `key_expr`.
        An exception in the callback is logged and counted, never propagated to the bus.
        `realtime=True`: run the callback on the network thread itself (no hand-over to a callback thread:
        one thread wake less per message); only for callbacks that take microseconds."""
        ...

    def declare_token(self, key: str) -> Subscription:
        """Declare a liveliness token: watchers see `key` alive until `close()`, the bus closes, or the
        process dies (detected within about the lease)."""
        ...

    def watch_liveliness(self, key_expr: str, callback: LivelinessCallback) -> Subscription:
        """Call `callback(key, alive)` when a token matching `key_expr` appears (True) or goes (False).
        Tokens that already exist are reported as alive first. Several tokens on one key count as one:
        alive when the first appears, gone when the last goes."""
        ...

    def close(self) -> None:
        """Undeclare everything declared through this bus and leave the network; idempotent."""
        ...


class Latest(Generic[Item]):
    """Keep-latest slot: a writer (usually a bus callback) overwrites, a reader takes the newest.

    Use it as the callback itself: ``latest = Latest[Sample](); bus.subscribe(key, latest)``.

    - `get()` peeks at the newest value ever received (None before the first); it does not take.
    - `take()` returns the newest value that arrived since the previous take/wait, else None (non-blocking).
    - `wait(timeout_s)` blocks until such a value is there, takes it and returns it; None on timeout.
    - `received` counts writes; `overwritten` counts values replaced before anyone took them (for control
      inputs that is the expected "skipped stale value", not an error).

    Reads of `get()` take no lock (one attribute read is atomic in CPython); writes and take/wait share
    one `threading.Condition`, held for a few attribute assignments only.
    """

    __slots__ = ("_cond", "_pending", "_value", "overwritten", "received")

    def __init__(self) -> None:
        self._cond = threading.Condition(threading.Lock())
        self._value: Item | None = None
        self._pending = False
        self.received = 0
        self.overwritten = 0

    def __call__(self, value: Item) -> None:
        self.put(value)

    def put(self, value: Item) -> None:
        with self._cond:
            if self._pending:
                self.overwritten += 1
            self._value = value
            self._pending = True
            self.received += 1
            self._cond.notify_all()

    def get(self) -> Item | None:
        return self._value

    def take(self) -> Item | None:
        with self._cond:
            return self._take_locked()

    def wait(self, timeout_s: float) -> Item | None:
        with self._cond:
            if not self._pending:
                self._cond.wait_for(lambda: self._pending, timeout_s)
            return self._take_locked()

    def _take_locked(self) -> Item | None:
        if not self._pending:
            return None
        self._pending = False
        return self._value


class BoundedQueue(Generic[Item]):
    """Thread-safe FIFO of at most `maxsize` items that never blocks the writer: when full, the OLDEST item
    is dropped (and counted in `dropped`) to make room. For commands, where each one matters but a stuck
    consumer must not grow memory without bound.

    Use it as a bus callback directly: ``q = BoundedQueue[Sample](16); bus.subscribe(key, q)``.
    """

    __slots__ = ("_cond", "_items", "dropped", "maxsize")

    def __init__(self, maxsize: int) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self.maxsize = maxsize
        self._items: deque[Item] = deque()
        self._cond = threading.Condition(threading.Lock())
        self.dropped = 0

    def __call__(self, item: Item) -> None:
        self.put(item)

    def __len__(self) -> int:
        return len(self._items)

    def put(self, item: Item) -> bool:
        """Append; returns False when the oldest item had to be dropped to make room."""
        with self._cond:
            kept_all = len(self._items) < self.maxsize
            if not kept_all:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self._cond.notify()
            return kept_all

    def get_nowait(self) -> Item | None:
        with self._cond:
            return self._items.popleft() if self._items else None

    def get(self, timeout_s: float | None = None) -> Item | None:
        """Oldest item; blocks up to `timeout_s` (None: forever) and returns None on timeout."""
        with self._cond:
            if not self._items:
                self._cond.wait_for(lambda: bool(self._items), timeout_s)
            return self._items.popleft() if self._items else None

    def drain(self) -> list[Item]:
        """Everything queued, oldest first, leaving the queue empty."""
        with self._cond:
            items = list(self._items)
            self._items.clear()
            return items
