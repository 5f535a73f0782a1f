"""In-process `Bus` for tests: several `MemoryBus` instances on one `MemoryNetwork` behave like separate
zenoh sessions (a bus also receives its own publications, as a zenoh session does).

Delivery is synchronous: `Publisher.put` calls every matching callback on the publisher's own thread before
it returns. That makes tests deterministic (no sleeps), and a callback may itself publish (a pong inside the
ping's callback works, recursively). Unlike zenoh, a slow callback therefore slows the publisher, and
`Subscription.close()` does not wait for a callback running at that moment on another thread.

Key expressions follow zenoh's canon form and matching for `*` (one chunk) and `**` (zero or more chunks);
`$*` sub-chunk wildcards are not supported and are rejected.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from typing import TypeVar

from marble.runtime.bus import (
    MSGPACK,
    BusClosedError,
    LivelinessCallback,
    Sample,
    SampleCallback,
)

log = logging.getLogger(__name__)

_FORBIDDEN = frozenset("#?$")
_D = TypeVar("_D", bound="_MemSubscription | _MemWatch | _MemToken | MemoryPublisher")


def parse_key_expr(key_expr: str, *, concrete: bool = False) -> tuple[str, ...]:
    """Split a key expression into chunks, raising ValueError for what zenoh would reject.

    `concrete=True` also rejects wildcards (publisher and token keys)."""
    chunks = tuple(key_expr.split("/"))
    for i, chunk in enumerate(chunks):
        if not chunk:
            raise ValueError(f"invalid key expression {key_expr!r}: empty chunk (leading, trailing or '//')")
        if _FORBIDDEN.intersection(chunk):
            raise ValueError(f"invalid key expression {key_expr!r}: '#', '?' and '$' are not allowed here")
        if "*" in chunk:
            if chunk not in ("*", "**"):
                raise ValueError(f"invalid key expression {key_expr!r}: '*' must be a whole chunk")
            if concrete:
                raise ValueError(f"key {key_expr!r} must be concrete (no wildcards)")
            if chunk == "**" and i + 1 < len(chunks) and chunks[i + 1] in ("*", "**"):
                raise ValueError(f"key expression {key_expr!r} is not in canon form ('**/*' or '**/**')")
    return chunks


def key_expr_matches(key_expr: str, key: str) -> bool:
    """True when the concrete `key` is one of the keys that `key_expr` denotes."""
    return _chunks_match(parse_key_expr(key_expr), parse_key_expr(key, concrete=True))


def _chunks_match(pattern: tuple[str, ...], key: tuple[str, ...]) -> bool:
    # Glob matching over chunks: "*" is one chunk, "**" any run of chunks. Backtracking to the last "**"
    # is enough because it is the only variable-length wildcard.
    p = k = 0
    star_p, star_k = -1, 0
    while k < len(key):
        if p < len(pattern) and pattern[p] == "**":
            star_p, star_k = p, k
            p += 1
        elif p < len(pattern) and (pattern[p] == "*" or pattern[p] == key[k]):
            p += 1
            k += 1
        elif star_p >= 0:
            star_k += 1
            p, k = star_p + 1, star_k
        else:
            return False
    while p < len(pattern) and pattern[p] == "**":
        p += 1
    return p == len(pattern)


@dataclass(eq=False)
class _MemSubscription:
    network: MemoryNetwork
    bus: MemoryBus
    pattern: tuple[str, ...]
    callback: SampleCallback
    closed: bool = False
    errors: int = 0

    def deliver(self, sample: Sample) -> None:
        if self.closed:
            return
        try:
            self.callback(sample)
        except Exception:
            self.errors += 1
            log.exception("subscription callback failed on %s", sample.key)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.network._remove_subscription(self)
            self.bus._forget(self)


@dataclass(eq=False)
class _MemWatch:
    network: MemoryNetwork
    bus: MemoryBus
    pattern: tuple[str, ...]
    callback: LivelinessCallback
    closed: bool = False

    def notify(self, key: str, alive: bool) -> None:
        if self.closed:
            return
        try:
            self.callback(key, alive)
        except Exception:
            log.exception("liveliness callback failed on %s", key)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.network._remove_watch(self)
            self.bus._forget(self)


@dataclass(eq=False)
class _MemToken:
    network: MemoryNetwork
    bus: MemoryBus
    key: str
    closed: bool = False

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.network._token_down(self.key)
            self.bus._forget(self)


@dataclass(eq=False)
class MemoryPublisher:
    bus: MemoryBus
    key: str
    realtime: bool
    closed: bool = False
    sent: int = field(default=0)

    def put(self, payload: bytes, *, encoding: str = MSGPACK, attachment: bytes | None = None) -> None:
        if self.closed:
            raise BusClosedError(f"publisher on {self.key!r} is closed")
        self.sent += 1
        self.bus.network._deliver(Sample(self.key, bytes(payload), encoding, attachment))

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.bus._forget(self)


class MemoryNetwork:
    """The shared medium several `MemoryBus` instances talk over (one per test, usually)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subs: tuple[_MemSubscription, ...] = ()
        self._watches: tuple[_MemWatch, ...] = ()
        self._tokens: dict[str, int] = {}
        self._routes: dict[str, tuple[_MemSubscription, ...]] = {}

    def bus(self) -> MemoryBus:
        return MemoryBus(self)

    def alive_keys(self) -> set[str]:
        with self._lock:
            return set(self._tokens)

    def _deliver(self, sample: Sample) -> None:
        route = self._routes.get(sample.key)
        if route is None:
            key = parse_key_expr(sample.key, concrete=True)
            with self._lock:
                route = tuple(s for s in self._subs if _chunks_match(s.pattern, key))
                self._routes[sample.key] = route
        for sub in route:
            sub.deliver(sample)

    def _add_subscription(self, sub: _MemSubscription) -> None:
        with self._lock:
            self._subs = (*self._subs, sub)
            self._routes.clear()

    def _remove_subscription(self, sub: _MemSubscription) -> None:
        with self._lock:
            self._subs = tuple(s for s in self._subs if s is not sub)
            self._routes.clear()

    def _add_watch(self, watch: _MemWatch) -> list[str]:
        with self._lock:
            self._watches = (*self._watches, watch)
            return [k for k in self._tokens if _chunks_match(watch.pattern, parse_key_expr(k))]

    def _remove_watch(self, watch: _MemWatch) -> None:
        with self._lock:
            self._watches = tuple(w for w in self._watches if w is not watch)

    def _token_up(self, key: str) -> None:
        with self._lock:
            n = self._tokens.get(key, 0)
            self._tokens[key] = n + 1
            watches = self._watches if n == 0 else ()
        self._notify(watches, key, True)

    def _token_down(self, key: str) -> None:
        with self._lock:
            n = self._tokens.get(key, 0) - 1
            if n > 0:
                self._tokens[key] = n
                watches: tuple[_MemWatch, ...] = ()
            else:
                self._tokens.pop(key, None)
                watches = self._watches
        self._notify(watches, key, False)

    @staticmethod
    def _notify(watches: tuple[_MemWatch, ...], key: str, alive: bool) -> None:
        chunks = parse_key_expr(key, concrete=True)
        for w in watches:
            if _chunks_match(w.pattern, chunks):
                w.notify(key, alive)


_Declared = _MemSubscription | _MemWatch | _MemToken | MemoryPublisher


class MemoryBus:
    """A `Bus` on a `MemoryNetwork`; `MemoryBus()` gets a private network of its own."""

    def __init__(self, network: MemoryNetwork | None = None) -> None:
        self.network = network if network is not None else MemoryNetwork()
        self._declared: dict[int, _Declared] = {}
        self._lock = threading.Lock()
        self.closed = False

    def __enter__(self) -> MemoryBus:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def publisher(self, key: str, *, realtime: bool = False) -> MemoryPublisher:
        parse_key_expr(key, concrete=True)
        return self._track(MemoryPublisher(self, key, realtime))

    def subscribe(self, key_expr: str, callback: SampleCallback, *, realtime: bool = False) -> _MemSubscription:
        sub = self._track(_MemSubscription(self.network, self, parse_key_expr(key_expr), callback))
        self.network._add_subscription(sub)
        return sub

    def declare_token(self, key: str) -> _MemToken:
        parse_key_expr(key, concrete=True)
        token = self._track(_MemToken(self.network, self, key))
        self.network._token_up(key)
        return token

    def watch_liveliness(self, key_expr: str, callback: LivelinessCallback) -> _MemWatch:
        watch = self._track(_MemWatch(self.network, self, parse_key_expr(key_expr), callback))
        for key in self.network._add_watch(watch):
            watch.notify(key, True)
        return watch

    def close(self) -> None:
        with self._lock:
            if self.closed:
                return
            self.closed = True
            declared = list(self._declared.values())
        for d in declared:
            d.close()

    def _track(self, obj: _D) -> _D:
        with self._lock:
            if self.closed:
                raise BusClosedError("bus is closed")
            self._declared[id(obj)] = obj
        return obj

    def _forget(self, obj: _Declared) -> None:
        with self._lock:
            self._declared.pop(id(obj), None)
