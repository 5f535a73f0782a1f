"""`Bus` over an eclipse-zenoh 1.10 session: the only module of marble that imports zenoh.

Callbacks: zenoh hands each subscription's samples to a Python thread of its own (`handlers.Callback` with
`indirect=True`, zenoh's default), so a slow callback delays only its own subscription, never the network
thread. (Running them on the network thread, `indirect=False`, measured no faster: RTT p50 230 vs 233 us.)
`Subscription.close()` undeclares, then waits (up to 1 s) for zenoh's drop notification, which comes after
the samples already queued for that callback; they are skipped, not delivered. So when close() returns the
callback is not running and will not run again.

Samples: payload via `ZBytes.to_bytes()`; encoding is `str(zenoh.Encoding)`, which gives back exactly the
string the publisher passed ("application/msgpack" is not a zenoh-predefined encoding: it travels as a
custom string, which costs a few bytes per message). DELETE samples are ignored.
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import json
import logging
import os
import re
import sys
import threading
from collections.abc import Callable
from typing import Any, TypeVar

import zenoh

from marble.runtime.bus import (
    MSGPACK,
    BusClosedError,
    LivelinessCallback,
    Sample,
    SampleCallback,
)
from marble.runtime.config import BusConfig

log = logging.getLogger(__name__)

_DROP_WAIT_S = 1.0
# zenoh's runtimes (ZENOH_RUNTIME, read once per process) handed over to one thread: a sample costs one wake-up, not
# three or four (figures: docs/performance.md, "Why the code is as it is"); a ZENOH_RUNTIME set by the user wins.
RUNTIME_DEFAULT = ("(rx: (handover: net), acc: (handover: net), tx: (handover: net), app: (handover: net), "
                   "net: (worker_threads: 1))")
# zenoh's low-latency transport reads its links in blocking tasks; on that single runtime thread a peer link then
# sometimes carried no data at all (tests/runtime, about half the runs), so with --lowlatency only the receive
# runtime is narrowed to one worker
RUNTIME_LOWLATENCY = "(rx: (worker_threads: 1))"
# A router forwards: on one thread, the task that reads a link is also the one that must drain the transmit queue it
# fills, so a message of more than two batches (~128 KiB, fragmented) was dropped on the way through (a 180 KB
# command reached no axis). It carries none of the loop's traffic (that flows peer to peer): zenoh's own runtimes.
RUNTIME_ROUTER = "()"
_T = TypeVar("_T", bound="_Declared")


def validate_key_expr(key_expr: str, *, concrete: bool = False) -> str:
    """Return `key_expr` if zenoh accepts it (canon form), else raise ValueError."""
    try:
        zenoh.KeyExpr(key_expr)
    except zenoh.ZError as exc:
        raise ValueError(f"invalid key expression {key_expr!r}: {exc}") from None
    if concrete and "*" in key_expr:
        raise ValueError(f"key {key_expr!r} must be concrete (no wildcards)")
    return key_expr


def key_expr_intersects(a: str, b: str) -> bool:
    """zenoh's own answer to "do these key expressions share a key?" (a reference for tests)."""
    return bool(zenoh.KeyExpr(a).intersects(b))


class _Declared:
    """Something undeclarable, tracked by its bus so `ZenohBus.close()` can undeclare it first."""

    def __init__(self, bus: ZenohBus) -> None:
        self._bus = bus
        self.closed = False

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        with contextlib.suppress(zenoh.ZError):  # session already closed: zenoh undeclared it
            self._undeclare()
        self._bus._forget(self)

    def _undeclare(self) -> None:
        raise NotImplementedError


class _CallbackDeclared(_Declared):
    """A subscriber or liveliness watch: undeclare, then wait for zenoh's drop (see module docstring)."""

    def __init__(self, bus: ZenohBus) -> None:
        super().__init__(bus)
        self.errors = 0
        self._dropped = threading.Event()
        self._thread_id: int | None = None
        self._handle: Any = None

    def _handler(self, on_item: Any, indirect: bool = True) -> zenoh.handlers.Callback[Any]:
        return zenoh.handlers.Callback(on_item, self._dropped.set, indirect=indirect)

    def _undeclare(self) -> None:
        self._handle.undeclare()
        if threading.get_ident() != self._thread_id and not self._dropped.wait(_DROP_WAIT_S):
            log.warning("callback still busy %.1f s after undeclare", _DROP_WAIT_S)


_thread_pinned = threading.local()
_PUT = zenoh.SampleKind.PUT


def _keep_thread_state() -> None:
    """Keep this zenoh thread's Python thread state for good (called inside a direct callback).

    pyo3 enters Python from a zenoh thread with ``PyGILState_Ensure`` and leaves with ``PyGILState_Release``; on a
    thread that Python did not create, the release destroys the thread state, so every callback built a new one:
    a ``gettid`` and an mmap/munmap of the frame stack per sample, and the munmap's TLB shootdown interrupts the
    other CPU. One extra, never-released ``PyGILState_Ensure`` keeps the count above zero, so the state lives as
    long as the thread. (The GIL is held here: the call only counts.)"""
    if not getattr(_thread_pinned, "done", False):
        ctypes.pythonapi.PyGILState_Ensure()
        _thread_pinned.done = True


class ZenohSubscription(_CallbackDeclared):
    def __init__(self, bus: ZenohBus, key_expr: str, callback: SampleCallback, realtime: bool = False) -> None:
        super().__init__(bus)
        self.key_expr = key_expr
        self._callback = callback
        self._handle = bus.session.declare_subscriber(key_expr, self._handler(self._on_sample, not realtime))

    def _on_sample(self, zs: zenoh.Sample) -> None:
        self._thread_id = threading.get_ident()
        _keep_thread_state()
        if self.closed or zs.kind != _PUT:
            return
        att = zs.attachment
        sample = Sample(
            str(zs.key_expr), zs.payload.to_bytes(), str(zs.encoding), None if att is None else att.to_bytes()
        )
        try:
            self._callback(sample)
        except Exception:
            self.errors += 1
            log.exception("subscription callback failed on %s", sample.key)


class ZenohLivelinessWatch(_CallbackDeclared):
    def __init__(self, bus: ZenohBus, key_expr: str, callback: LivelinessCallback) -> None:
        super().__init__(bus)
        self._callback = callback
        self._handle = bus.session.liveliness().declare_subscriber(
            key_expr, self._handler(self._on_sample), history=True
        )

    def _on_sample(self, zs: zenoh.Sample) -> None:
        self._thread_id = threading.get_ident()
        if self.closed:
            return
        key = str(zs.key_expr)
        try:
            self._callback(key, zs.kind == zenoh.SampleKind.PUT)
        except Exception:
            self.errors += 1
            log.exception("liveliness callback failed on %s", key)


class ZenohToken(_Declared):
    def __init__(self, bus: ZenohBus, key: str) -> None:
        super().__init__(bus)
        self.key = key
        self._token = bus.session.liveliness().declare_token(key)

    def _undeclare(self) -> None:
        self._token.undeclare()


class ZenohPublisher(_Declared):
    def __init__(self, bus: ZenohBus, key: str, realtime: bool) -> None:
        super().__init__(bus)
        self.key = key
        self.realtime = realtime
        # CongestionControl.DROP for every publisher: a put never waits for a slow link (the default; BLOCK
        # would let one stuck subscriber stall the control loop).
        if realtime:
            self._pub = bus.session.declare_publisher(
                key,
                encoding=MSGPACK,
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME,
                express=True,
            )
        else:
            self._pub = bus.session.declare_publisher(
                key, encoding=MSGPACK, congestion_control=zenoh.CongestionControl.DROP
            )
        self._encodings: dict[str, zenoh.Encoding] = {}

    def put(self, payload: bytes, *, encoding: str = MSGPACK, attachment: bytes | None = None) -> None:
        enc = self._encodings.get(encoding)
        if enc is None:
            enc = self._encodings[encoding] = zenoh.Encoding(encoding)
        try:
            self._pub.put(payload, encoding=enc, attachment=attachment)
        except zenoh.ZError as exc:
            raise BusClosedError(f"cannot publish on {self.key!r}: {exc}") from None

    def _undeclare(self) -> None:
        self._pub.undeclare()


class ZenohBus:
    """A `Bus` on one zenoh session; `open_bus(config)` makes one. Also the router: `mode="router"`."""

    def __init__(self, session: zenoh.Session, config: BusConfig) -> None:
        self.session = session
        self.config = config
        self._declared: dict[int, _Declared] = {}
        self._lock = threading.Lock()
        self.closed = False

    def __enter__(self) -> ZenohBus:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # --- Bus ---
    def publisher(self, key: str, *, realtime: bool = False) -> ZenohPublisher:
        validate_key_expr(key, concrete=True)
        return self._track(lambda: ZenohPublisher(self, key, realtime))

    def subscribe(self, key_expr: str, callback: SampleCallback, *, realtime: bool = False) -> ZenohSubscription:
        validate_key_expr(key_expr)
        return self._track(lambda: ZenohSubscription(self, key_expr, callback, realtime))

    def declare_token(self, key: str) -> ZenohToken:
        validate_key_expr(key, concrete=True)
        return self._track(lambda: ZenohToken(self, key))

    def watch_liveliness(self, key_expr: str, callback: LivelinessCallback) -> ZenohLivelinessWatch:
        validate_key_expr(key_expr)
        return self._track(lambda: ZenohLivelinessWatch(self, key_expr, callback))

    def close(self) -> None:
        """Undeclare everything (subscribers first, so no callback runs during teardown), then close."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            declared = list(self._declared.values())
        declared.sort(key=lambda d: not isinstance(d, _CallbackDeclared))
        for d in declared:
            d.close()
        self.session.close()

    # --- zenoh-specific introspection (tests, diagnostics) ---
    @property
    def zid(self) -> str:
        return str(self.session.zid())

    def peers(self) -> list[str]:
        """Zenoh ids of the peers this session has a direct link to."""
        return [str(z) for z in self.session.info.peers_zid()]

    def routers(self) -> list[str]:
        """Zenoh ids of the routers this session has a direct link to."""
        return [str(z) for z in self.session.info.routers_zid()]

    # --- bookkeeping ---
    def _track(self, make: Callable[[], _T]) -> _T:
        with self._lock:
            if self.closed:
                raise BusClosedError("bus is closed")
            obj = make()
            self._declared[id(obj)] = obj
            return obj

    def _forget(self, obj: _Declared) -> None:
        with self._lock:
            self._declared.pop(id(obj), None)


def _lay_over(cfg: zenoh.Config, tree: dict[str, Any], prefix: str = "") -> None:
    """Insert `tree` into `cfg` leaf by leaf, so the file's other settings in the same sections survive.
    A section the configuration holds as null (e.g. `connect/retry` by default) is inserted whole: zenoh
    refuses a path below it ("unknown key")."""
    for key, value in tree.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict) and value and isinstance(json.loads(cfg.get_json(path)), dict):
            _lay_over(cfg, value, path + "/")
        else:
            cfg.insert_json5(path, json.dumps(value))


def zenoh_config(config: BusConfig) -> zenoh.Config:
    """The session's configuration: `config.to_zenoh_json()`, laid leaf by leaf over `config.config_file`
    (zenoh parses the json5 file; a setting the file has and marble does not generate, such as
    `access_control`, is kept)."""
    generated = config.to_zenoh_json()
    if config.config_file is None:
        return zenoh.Config.from_json5(json.dumps(generated))
    try:
        cfg = zenoh.Config.from_file(config.config_file)
        _lay_over(cfg, generated)
    except zenoh.ZError as exc:
        raise ConnectionError(f"bad zenoh configuration {config.config_file!r}: {exc}") from None
    return cfg


def open_bus(config: BusConfig) -> ZenohBus:
    """Open a zenoh session for `config`.

    A peer whose router is not up yet still opens (after ~0.5 s of scouting) and joins when the router
    appears; a client, or a router that cannot listen, raises ConnectionError."""
    # zenoh reads ZENOH_RUNTIME once, when this process's first session starts its runtimes. Ours is set only for
    # that moment, so child processes (marble up's services) choose for themselves instead of inheriting it.
    ours = "ZENOH_RUNTIME" not in os.environ
    if ours:
        os.environ["ZENOH_RUNTIME"] = (RUNTIME_ROUTER if config.mode == "router"
                                       else RUNTIME_LOWLATENCY if config.lowlatency else RUNTIME_DEFAULT)
    try:
        session = zenoh.open(zenoh_config(config))
    except zenoh.ZError as exc:
        raise ConnectionError(f"cannot open zenoh session ({config.mode}): {exc}") from None
    finally:
        if ours:
            del os.environ["ZENOH_RUNTIME"]
    return ZenohBus(session, config)


# --- zenoh's own log -------------------------------------------------------------------------------------------
# zenoh-python 1.10 writes its log (tracing's text lines, RUST_LOG-filtered) to the process's stdout, fd 1, from Rust;
# it has no hook into Python's logging. So fd 1 becomes a pipe read by a thread that turns each line into a record
# of logger ``zenoh.<module>``, and sys.stdout moves to the real stdout (a service's readiness line goes there).
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_TRACING_LINE = re.compile(r"^\S+\s+(TRACE|DEBUG|INFO|WARN|ERROR)\s+(?:ThreadId\(\d+\)\s+)?(?:\S+(?<!:)\s+)?"
                           r"([A-Za-z_][\w:]*?): (.*)$")
_TRACING_LEVELS = {"TRACE": 5, "DEBUG": logging.DEBUG, "INFO": logging.INFO, "WARN": logging.WARNING,
                   "ERROR": logging.ERROR}
_routed = False


def zenoh_log_record(line: str) -> tuple[int, str, str]:
    """(level, logger name, message) of one line of zenoh's log; a line that is not one (native code's own output
    on stdout) is INFO of ``marble.stdout``."""
    line = _ANSI.sub("", line).rstrip("\r\n")
    m = _TRACING_LINE.match(line)
    if m is None:
        return logging.INFO, "marble.stdout", line
    target = m.group(2).replace("::", ".")
    name = target if target.startswith("zenoh") else "zenoh.dependency." + target  # as zenoh-python names them
    return _TRACING_LEVELS[m.group(1)], name, m.group(3)


def route_zenoh_log() -> bool:
    """With ``RUST_LOG`` set, route zenoh's own log into Python logging (once per process); False if not set.

    RUST_LOG alone filters zenoh's records (logger ``zenoh`` passes all it gets). At debug or trace zenoh logs per
    message: the real-time loop will miss deadlines then."""
    global _routed
    if _routed or not os.environ.get("RUST_LOG"):
        return False
    _routed = True
    logging.addLevelName(5, "TRACE")
    logging.getLogger("zenoh").setLevel(1)
    sys.stdout.flush()
    real_stdout = os.dup(1)
    read_fd, write_fd = os.pipe()
    os.dup2(write_fd, 1)
    os.close(write_fd)
    sys.stdout = io.TextIOWrapper(io.FileIO(real_stdout, "w"), line_buffering=True, write_through=True)
    threading.Thread(target=_forward_log, args=(read_fd,), name="zenoh-log", daemon=True).start()
    zenoh.try_init_log_from_env()
    return True


def _forward_log(read_fd: int) -> None:
    with os.fdopen(read_fd, "rb") as lines:
        for raw in lines:
            level, name, message = zenoh_log_record(raw.decode(errors="replace"))
            logging.getLogger(name).log(level, "%s", message)
