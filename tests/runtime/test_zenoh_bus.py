"""ZenohBus on real zenoh sessions over loopback: a router process (`python -m marble.services.router`), peers in
this process and in child processes, multicast scouting off everywhere."""

from __future__ import annotations

import asyncio
import itertools
import os
import pickle
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from testkit import eventually

from marble.runtime import JSON, MSGPACK, AsyncSubscription, BoundedQueue, BusConfig, Sample, key_expr_matches
from marble.runtime.config import free_port
from marble.runtime.zenoh_bus import ZenohBus, key_expr_intersects, open_bus

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]

PEER_SCRIPT = """
import sys
from marble.runtime import BusConfig, open_bus
bus = open_bus(BusConfig(connect=(sys.argv[1],)))
bus.declare_token(sys.argv[2])
print("peer ready", bus.zid, flush=True)
sys.stdin.read()
bus.close()
"""

BURST_SCRIPT = """
import sys
import marble.runtime.config as config
config.REALTIME_QUEUE = int(sys.argv[2])
from marble.runtime import BusConfig, open_bus
bus = open_bus(BusConfig(connect=(sys.argv[1],)))
pubs = [bus.publisher(f"test/burst/pong/{i}", realtime=True) for i in range(3)]
def answer(sample):
    for p in pubs:
        p.put(b"x" * 100)
bus.subscribe("test/burst/ping", answer, realtime=True)
print("burst ready", flush=True)
sys.stdin.read()
bus.close()
"""


class Child:
    """A child process whose stdout lines are collected by a thread (so waits can time out)."""

    def __init__(self, args: list[str]) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, *args],
            cwd=ROOT,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_line(self, prefix: str, timeout_s: float = 30.0) -> str:
        if not eventually(lambda: any(ln.startswith(prefix) for ln in self.lines), timeout_s):
            raise AssertionError(f"no line starting with {prefix!r} within {timeout_s} s; output: {self.lines}")
        return next(ln for ln in self.lines if ln.startswith(prefix))

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 5.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            rc = self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait()
        self._reader.join(2.0)
        for pipe in (self.proc.stdin, self.proc.stdout):
            if pipe is not None:
                pipe.close()
        return rc


def start_router(endpoint: str, lowlatency: bool = False) -> Child:
    router = Child(["-m", "marble.services.router", "--listen", endpoint, *(["--lowlatency"] if lowlatency else [])])
    router.wait_line(f"router ready on {endpoint}")
    return router


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def router(endpoint: str) -> Iterator[Child]:
    r = start_router(endpoint)
    yield r
    r.stop(signal.SIGKILL)


@pytest.fixture
def peers(endpoint: str, router: Child) -> Iterator[tuple[ZenohBus, ZenohBus]]:
    a = open_bus(BusConfig(connect=(endpoint,)))
    b = open_bus(BusConfig(connect=(endpoint,)))
    try:
        yield a, b
    finally:
        a.close()
        b.close()


def wait_until_routed(pub_bus: ZenohBus, key: str, q: BoundedQueue[Sample], timeout_s: float = 5.0) -> None:
    """Publish probes until the subscriber behind `q` receives one (declarations take a moment to spread)."""
    probe = pub_bus.publisher(key)

    def probe_arrived() -> bool:
        probe.put(b"probe")
        return q.get(timeout_s=0.02) is not None

    ok = eventually(probe_arrived, timeout_s)
    probe.close()
    assert ok, f"no probe on {key!r} arrived within {timeout_s} s"
    q.drain()


# --- key expressions: MemoryBus agrees with zenoh ------------------------------------------------------

_chunk = st.sampled_from(["a", "b", "c"])
_pattern_chunk = st.sampled_from(["a", "b", "*", "**"])


def _canon(chunks: list[str]) -> bool:
    return all(not (x == "**" and y in ("*", "**")) for x, y in itertools.pairwise(chunks))


@settings(max_examples=400, deadline=None)
@given(
    pattern=st.lists(_pattern_chunk, min_size=1, max_size=5).filter(_canon),
    key=st.lists(_chunk, min_size=1, max_size=5),
)
def test_memory_bus_key_matching_agrees_with_zenoh(pattern: list[str], key: list[str]) -> None:
    p, k = "/".join(pattern), "/".join(key)
    assert key_expr_matches(p, k) == key_expr_intersects(p, k), f"MemoryBus and zenoh disagree on {p!r} vs {k!r}"


# --- discovery and pub/sub ------------------------------------------------------------------------------


def test_two_peers_behind_a_router_open_a_direct_link(peers: tuple[ZenohBus, ZenohBus]) -> None:
    a, b = peers
    assert eventually(lambda: b.zid in a.peers() and a.zid in b.peers(), 5.0), (
        f"gossip through the router should link the peers directly: a.peers={a.peers()} b.peers={b.peers()}"
    )
    assert len(a.routers()) == 1 and a.routers() == b.routers(), "both peers are also linked to the router"


def _exchange(endpoint: str, lowlatency: bool) -> list[Sample | None]:
    """Two peers behind a router: the three samples one publishes, as the other receives them."""
    router = start_router(endpoint, lowlatency=lowlatency)
    cfg = BusConfig(connect=(endpoint,), lowlatency=lowlatency)
    try:
        with open_bus(cfg) as a, open_bus(cfg) as b:
            # the peers link directly first: a probe that went through the router while they did tells nothing
            # (on a loaded machine the route changed after it, and all three samples were lost)
            assert eventually(lambda: b.zid in a.peers() and a.zid in b.peers(), 10.0), "the peers link directly"
            q: BoundedQueue[Sample] = BoundedQueue(16)
            b.subscribe("test/data/**", q)
            wait_until_routed(a, "test/data/probe", q)
            rt = a.publisher("test/data/state", realtime=True)
            rt.put(b"\x82\xa1q\x01\xa1v\xcb?\xf0\x00\x00\x00\x00\x00\x00")
            rt.put(b'{"q": 1}', encoding=JSON, attachment=b"seq=2")
            a.publisher("test/data/cmd").put(b"{}", encoding="application/json;utf-8")
            return [q.get(timeout_s=2.0) for _ in range(3)]
    finally:
        router.stop()


@pytest.mark.parametrize("lowlatency", [False, True], ids=["default", "lowlatency"])
def test_pubsub_between_peers_preserves_payload_encoding_and_attachment(endpoint: str, lowlatency: bool) -> None:
    if lowlatency:  # in a fresh process: zenoh's runtime is chosen once per process, by its first session
        # (marble.runtime.zenoh_bus.RUNTIME_LOWLATENCY), and this one has opened plain sessions already
        code = ("import pickle, sys; sys.path[:0] = ['tests', 'tests/runtime']; from test_zenoh_bus import _exchange; "
                f"sys.stdout.buffer.write(pickle.dumps(_exchange({endpoint!r}, True)))")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60, check=True,
                             cwd=Path(__file__).resolve().parents[2])
        got = pickle.loads(out.stdout)
    else:
        got = _exchange(endpoint, False)
    assert got[0] == Sample("test/data/state", b"\x82\xa1q\x01\xa1v\xcb?\xf0\x00\x00\x00\x00\x00\x00", MSGPACK), (
        f"msgpack sample: {got[0]}"
    )
    assert got[1] == Sample("test/data/state", b'{"q": 1}', JSON, b"seq=2"), f"json sample: {got[1]}"
    assert got[2] is not None and got[2].encoding == "application/json;utf-8", f"schema suffix kept: {got[2]}"


def test_peer_traffic_survives_router_death_and_peers_rejoin_a_restarted_router(endpoint: str) -> None:
    router = start_router(endpoint)
    try:
        with open_bus(BusConfig(connect=(endpoint,))) as a, open_bus(BusConfig(connect=(endpoint,))) as b:
            q: BoundedQueue[Sample] = BoundedQueue(256)
            b.subscribe("test/rt", q)
            assert eventually(lambda: b.zid in a.peers(), 5.0), "peers must link directly first"
            wait_until_routed(a, "test/rt", q)
            router.stop(signal.SIGKILL)
            assert eventually(lambda: not a.routers() and not b.routers(), 3.0), "router link should be gone"
            pub = a.publisher("test/rt", realtime=True)
            for i in range(50):
                pub.put(i.to_bytes(2, "big"))
                time.sleep(0.002)
            got = [q.get(timeout_s=1.0) for _ in range(50)]
            seqs = [int.from_bytes(s.payload, "big") if s else None for s in got]
            assert seqs == list(range(50)), f"without a router the direct link must carry everything: {seqs}"

            t0 = time.monotonic()
            router = start_router(endpoint)
            assert eventually(lambda: bool(a.routers()) and bool(b.routers()), 5.0), "peers rejoin the router"
            rejoin_s = time.monotonic() - t0
            with open_bus(BusConfig(mode="client", connect=(endpoint,))) as client:
                cq: BoundedQueue[Sample] = BoundedQueue(4)
                client.subscribe("test/rt", cq)
                wait_until_routed(a, "test/rt", cq)  # peer -> restarted router -> client
            with open_bus(BusConfig(connect=(endpoint,))) as late:
                assert eventually(lambda: a.zid in late.peers(), 5.0), "a late peer still finds the others"
        print(f"router restart: peers rejoined {rejoin_s:.2f} s after the router was started again")
        assert rejoin_s < 4.0, f"rejoining took {rejoin_s:.2f} s; the retry period is bounded at 1 s"
    finally:
        router.stop()


# --- liveliness -----------------------------------------------------------------------------------------


def _watch(bus: ZenohBus, key_expr: str) -> tuple[dict[str, float], dict[str, float]]:
    appeared: dict[str, float] = {}
    gone: dict[str, float] = {}

    def on_change(key: str, alive: bool) -> None:
        (appeared if alive else gone)[key] = time.monotonic()

    bus.watch_liveliness(key_expr, on_change)
    return appeared, gone


@pytest.mark.parametrize(("queue", "all_arrive"), [(None, True), (2, False)], ids=["marble", "zenoh-default-2"])
def test_a_burst_of_realtime_messages_from_one_callback_reaches_every_subscriber(
    endpoint: str, router: Child, queue: int | None, all_arrive: bool
) -> None:
    """An axis process of several axes (or one effort to the plant and to a recorder) sends several express
    messages from one callback. zenoh queues at most `transport.link.tx.queue.size.real_time` of them per link
    and drops the rest; marble raises it from zenoh's 2 (the second case shows what 2 did)."""
    from marble.runtime.config import REALTIME_QUEUE

    responder = Child(["-c", BURST_SCRIPT, endpoint, str(queue or REALTIME_QUEUE)])
    try:
        responder.wait_line("burst ready")
        with open_bus(BusConfig(connect=(endpoint,))) as a, open_bus(BusConfig(connect=(endpoint,))) as c:
            counts = [0, 0]
            a.subscribe("test/burst/pong/**", lambda s: counts.__setitem__(0, counts[0] + 1), realtime=True)
            c.subscribe("test/burst/pong/**", lambda s: counts.__setitem__(1, counts[1] + 1), realtime=True)
            ping = a.publisher("test/burst/ping", realtime=True)
            assert eventually(lambda: (ping.put(b"p"), time.sleep(0.02), min(counts) >= 3)[-1], 10.0), counts
            time.sleep(0.2)
            counts[:] = [0, 0]
            pings = 500
            for _ in range(pings):
                ping.put(b"p")
                time.sleep(0.002)
            assert eventually(lambda: min(counts) >= 3 * pings, 2.0) == all_arrive, (
                f"{counts} of {3 * pings} per subscriber arrived (queue {queue or REALTIME_QUEUE})"
            )
    finally:
        responder.stop()


@pytest.mark.parametrize(
    ("sig", "limit_s"),
    [(signal.SIGKILL, 0.5), (signal.SIGSTOP, 3.0)],
    ids=["killed-socket-closes", "hung-lease-expires"],
)
def test_token_of_a_dead_or_hung_process_vanishes(
    endpoint: str, router: Child, sig: int, limit_s: float, record_property: Callable[[str, object], None]
) -> None:
    key = "test/alive/child"
    with open_bus(BusConfig(connect=(endpoint,))) as watcher:
        appeared, gone = _watch(watcher, "test/alive/**")
        child = Child(["-c", PEER_SCRIPT, endpoint, key])
        try:
            child.wait_line("peer ready")
            assert eventually(lambda: key in appeared, 5.0), "the child's token should be seen alive"
            t_signal = time.monotonic()
            os.kill(child.proc.pid, sig)
            assert eventually(lambda: key in gone, limit_s + 2.0), f"token still alive after {limit_s + 2} s"
        finally:
            child.stop(signal.SIGKILL)
    detect_s = gone[key] - t_signal
    record_property("token_gone_after_s", round(detect_s, 4))
    print(f"{signal.Signals(sig).name}: token gone after {detect_s * 1000:.1f} ms")
    assert detect_s < limit_s, f"{signal.Signals(sig).name}: token gone only after {detect_s:.3f} s"
    if sig == signal.SIGSTOP:
        assert detect_s > 0.3, f"a hung process is caught by the 1 s lease, not sooner ({detect_s:.3f} s)"


def test_liveliness_watch_reports_tokens_declared_before_it(peers: tuple[ZenohBus, ZenohBus]) -> None:
    a, b = peers
    a.declare_token("test/ready/a")
    assert eventually(lambda: b.zid in a.peers(), 5.0)
    appeared, _ = _watch(b, "test/ready/*")
    assert eventually(lambda: "test/ready/a" in appeared, 3.0), "history=True reports existing tokens"


# --- process lifecycle ----------------------------------------------------------------------------------


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_router_exits_0_promptly_on_a_stop_signal(endpoint: str, sig: int) -> None:
    router = start_router(endpoint)
    with open_bus(BusConfig(connect=(endpoint,))) as peer:
        assert eventually(lambda: bool(peer.routers()), 5.0), "a peer is connected when the router stops"
        t0 = time.monotonic()
        rc = router.stop(sig, timeout_s=5.0)
        took = time.monotonic() - t0
    assert rc == 0, f"router exit code {rc}; output: {router.lines}"
    assert took < 2.0, f"router took {took:.2f} s to stop"


def test_client_without_a_router_fails_to_open_at_once(endpoint: str) -> None:
    t0 = time.monotonic()
    with pytest.raises(ConnectionError):
        open_bus(BusConfig(mode="client", connect=(endpoint,)))
    assert time.monotonic() - t0 < 2.0, "a client must not hang when the router is down"


# --- callbacks and the asyncio bridge -------------------------------------------------------------------


def test_subscription_close_returns_only_when_its_callback_is_done(peers: tuple[ZenohBus, ZenohBus]) -> None:
    a, b = peers
    calls: list[float] = []
    started = threading.Event()

    def slow(_s: Sample) -> None:
        calls.append(time.monotonic())
        started.set()
        time.sleep(0.05)

    sub = b.subscribe("test/slow", slow)
    q: BoundedQueue[Sample] = BoundedQueue(1)
    b.subscribe("test/slow", q)
    wait_until_routed(a, "test/slow", q)
    started.wait(2.0)
    pub = a.publisher("test/slow")
    for _ in range(10):
        pub.put(b"x")
    q.get(timeout_s=1.0)
    t0 = time.monotonic()
    sub.close()
    closed_at = time.monotonic()
    n_at_close = len(calls)
    time.sleep(0.2)
    assert len(calls) == n_at_close, f"{len(calls) - n_at_close} callbacks ran after close() returned"
    assert closed_at - t0 < 1.1, f"close waited {closed_at - t0:.2f} s; queued samples should be skipped"
    assert n_at_close < 11, "queued samples are skipped rather than delivered after close"


def test_bridge_leaves_no_callback_on_a_closed_event_loop(
    peers: tuple[ZenohBus, ZenohBus], capfd: pytest.CaptureFixture[str]
) -> None:
    a, b = peers
    pub = a.publisher("test/stream", realtime=True)
    stop = threading.Event()

    def flood() -> None:
        while not stop.is_set():
            pub.put(b"x")
            time.sleep(0.0005)

    flooder = threading.Thread(target=flood)
    flooder.start()
    try:

        async def consume() -> int:
            async with AsyncSubscription(b, "test/stream", maxsize=8) as sub:
                for _ in range(20):
                    await asyncio.wait_for(sub.get(), 5.0)
                return sub.received

        received = asyncio.run(consume())
        time.sleep(0.2)  # the flood goes on after the loop is closed
    finally:
        stop.set()
        flooder.join()
    err = capfd.readouterr().err
    assert received >= 20, "the bridge delivered the stream"
    assert "Event loop is closed" not in err and "callback error" not in err, f"zenoh thread errors: {err}"


def test_a_realtime_callback_thread_keeps_its_python_thread_state_between_samples(
    peers: tuple[ZenohBus, ZenohBus],
) -> None:
    """A direct callback runs on a zenoh thread; its Python thread state (and so its thread-locals) must live as
    long as the thread, not be rebuilt for every sample (a gettid and a frame-stack mmap/munmap each time)."""
    a, b = peers
    local = threading.local()
    seen: list[tuple[int, int]] = []  # (thread, samples this thread-local has counted)
    got = threading.Event()

    def on_sample(_s: Sample) -> None:
        local.n = getattr(local, "n", 0) + 1
        seen.append((threading.get_ident(), local.n))
        if len(seen) >= 50:
            got.set()

    sub = b.subscribe("test/tstate", on_sample, realtime=True)
    pub = a.publisher("test/tstate", realtime=True)
    assert eventually(lambda: (pub.put(b"x"), got.wait(0.005))[1], 10.0), f"only {len(seen)} samples arrived"
    sub.close()
    per_thread: dict[int, list[int]] = {}
    for tid, n in seen:
        per_thread.setdefault(tid, []).append(n)
    for tid, counts in per_thread.items():
        assert counts == list(range(1, len(counts) + 1)), f"thread {tid}: thread-local reset between samples"
    assert max(len(c) for c in per_thread.values()) >= 25, per_thread.keys()


def test_the_runtime_choice_is_this_processs_own_and_does_not_leak_to_children(monkeypatch) -> None:
    """marble sets ZENOH_RUNTIME only while zenoh reads it, so a child process (a service of marble up, maybe with
    --lowlatency) makes its own choice; a ZENOH_RUNTIME the user set is left alone."""
    monkeypatch.delenv("ZENOH_RUNTIME", raising=False)
    with open_bus(BusConfig(listen=(f"tcp/127.0.0.1:{free_port()}",))):
        assert "ZENOH_RUNTIME" not in os.environ
    monkeypatch.setenv("ZENOH_RUNTIME", "()")
    with open_bus(BusConfig(listen=(f"tcp/127.0.0.1:{free_port()}",))):
        assert os.environ["ZENOH_RUNTIME"] == "()", "the user's setting wins and stays"
