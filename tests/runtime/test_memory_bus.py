"""The bus seam without a network: key expressions, buffers, liveliness and the asyncio bridge on MemoryBus."""

from __future__ import annotations

import asyncio
import logging
import threading
import time

import pytest

from marble.runtime import (
    JSON,
    MSGPACK,
    AsyncSubscription,
    BoundedQueue,
    BusClosedError,
    Latest,
    MemoryBus,
    MemoryNetwork,
    Sample,
    key_expr_matches,
    wait_liveliness,
)
from marble.runtime.memory import parse_key_expr

# (key expression, concrete key, matches?) - zenoh semantics: `*` one chunk, `**` zero or more chunks.
KEY_EXPR_CASES = [
    ("a/b", "a/b", True),
    ("a/b", "a/bc", False),
    ("a/*", "a/b", True),
    ("a/*", "a", False),
    ("a/*", "a/b/c", False),
    ("*", "a/b", False),
    ("*/b", "a/b", True),
    ("a/**", "a", True),
    ("a/**", "a/b/c", True),
    ("a/**", "ab", False),
    ("**", "x", True),
    ("**", "x/y/z", True),
    ("**/c", "c", True),
    ("**/c", "a/b/c", True),
    ("**/c", "a/b/c/d", False),
    ("a/**/c", "a/c", True),
    ("a/**/c", "a/b/x/c", True),
    ("a/**/c", "a/b/c/d", False),
    ("a/*/c/**", "a/b/c", True),
    ("a/*/c/**", "a/c", False),
    ("a/**/b/**/c", "a/x/b/y/z/c", True),
    ("a/**/b/**/c", "a/b/c", True),
    ("a/**/b/**/c", "a/x/y/c", False),
    ("*/**", "a", True),
    ("*/**", "a/b/c", True),
    ("marble/*/state", "marble/arm1/state", True),
    ("marble/*/state", "marble/arm1/axis0/state", False),
]


@pytest.mark.parametrize(("key_expr", "key", "expected"), KEY_EXPR_CASES)
def test_key_expr_matching_follows_zenoh_chunk_semantics(key_expr: str, key: str, expected: bool) -> None:
    assert key_expr_matches(key_expr, key) is expected, (
        f"{key_expr!r} vs {key!r}: expected {'match' if expected else 'no match'}"
    )


@pytest.mark.parametrize("bad", ["", "a//b", "/a", "a/", "a*", "a/b*", "a/**/**", "**/*", "a#", "a?b", "a/$*b"])
def test_invalid_key_expressions_are_rejected(bad: str) -> None:
    with pytest.raises(ValueError):
        parse_key_expr(bad)


def test_subscription_receives_exactly_the_matching_keys() -> None:
    net = MemoryNetwork()
    with net.bus() as pub_bus, net.bus() as sub_bus:
        got: list[str] = []
        sub_bus.subscribe("marble/*/state/**", lambda s: got.append(s.key))
        for key in ["marble/a/state", "marble/a/state/x/y", "marble/a/b/state", "other/a/state", "marble/b/state"]:
            pub_bus.publisher(key).put(b"x")
        assert got == ["marble/a/state", "marble/a/state/x/y", "marble/b/state"], f"delivered: {got}"


def test_publisher_keys_must_be_concrete() -> None:
    with MemoryBus() as bus:
        with pytest.raises(ValueError):
            bus.publisher("a/*")
        with pytest.raises(ValueError):
            bus.declare_token("a/**")


def test_payload_encoding_and_attachment_arrive_unchanged() -> None:
    net = MemoryNetwork()
    with net.bus() as a, net.bus() as b:
        q: BoundedQueue[Sample] = BoundedQueue(8)
        b.subscribe("k", q)
        pub = a.publisher("k", realtime=True)
        pub.put(b"\x81\xa1x\x01")
        pub.put(b'{"x": 1}', encoding=JSON, attachment=b"meta")
        pub.put(b"{}", encoding="application/json;utf-8")
        first, second, third = q.drain()
        assert first == Sample("k", b"\x81\xa1x\x01", MSGPACK, None), f"default sample: {first}"
        assert (second.encoding, second.attachment) == (JSON, b"meta"), f"json sample: {second}"
        assert third.media_type == JSON, f"media_type should drop ';utf-8': {third.media_type!r}"


def test_a_bus_receives_its_own_publications_like_a_zenoh_session() -> None:
    with MemoryBus() as bus:
        got: list[bytes] = []
        bus.subscribe("k", lambda s: got.append(s.payload))
        bus.publisher("k").put(b"1")
        assert got == [b"1"], "a session's own subscriber sees its publications"


def test_closed_subscription_gets_nothing_more() -> None:
    with MemoryBus() as bus:
        got: list[bytes] = []
        sub = bus.subscribe("k", lambda s: got.append(s.payload))
        pub = bus.publisher("k")
        pub.put(b"1")
        sub.close()
        sub.close()  # idempotent
        pub.put(b"2")
        assert got == [b"1"], f"after close nothing may arrive, got {got}"


def test_failing_callback_is_logged_and_does_not_stop_other_subscribers(caplog: pytest.LogCaptureFixture) -> None:
    with MemoryBus() as bus:
        got: list[bytes] = []

        def boom(_s: Sample) -> None:
            raise ValueError("bad message")

        bad = bus.subscribe("k", boom)
        bus.subscribe("k", lambda s: got.append(s.payload))
        with caplog.at_level(logging.ERROR):
            bus.publisher("k").put(b"1")
        assert got == [b"1"], "the healthy subscriber still gets the sample"
        assert bad.errors == 1, "the failure is counted on its subscription"
        assert "bad message" in caplog.text, "the failure is logged with its traceback"


def test_closed_bus_refuses_to_publish_or_declare() -> None:
    bus = MemoryBus()
    pub = bus.publisher("k")
    bus.close()
    bus.close()  # idempotent
    with pytest.raises(BusClosedError):
        pub.put(b"x")
    with pytest.raises(BusClosedError):
        bus.subscribe("k", lambda s: None)


# --- Latest -------------------------------------------------------------------------------------------


def test_latest_keeps_only_the_newest_value_and_counts_the_overwritten() -> None:
    latest: Latest[int] = Latest()
    assert latest.get() is None and latest.take() is None, "empty before the first value"
    for v in (1, 2, 3):
        latest(v)
    assert latest.get() == 3, "get peeks at the newest"
    assert latest.take() == 3, "take returns the newest"
    assert latest.take() is None, "nothing new since the last take"
    assert latest.get() == 3, "get still shows the last value after it was taken"
    assert (latest.received, latest.overwritten) == (3, 2), "1 and 2 were replaced before anyone took them"


def test_latest_wait_times_out_without_a_new_value() -> None:
    latest: Latest[int] = Latest()
    latest(1)
    assert latest.take() == 1
    t0 = time.monotonic()
    assert latest.wait(0.05) is None, "no value arrived since the last take"
    assert time.monotonic() - t0 >= 0.04, "wait must actually wait for its timeout"


def test_latest_wait_wakes_up_when_a_writer_thread_puts() -> None:
    latest: Latest[int] = Latest()
    writer = threading.Timer(0.02, latest.put, args=(7,))
    writer.start()
    t0 = time.monotonic()
    got = latest.wait(2.0)
    writer.join()
    assert got == 7, "wait returns the value the writer put"
    assert time.monotonic() - t0 < 1.0, "and returns soon after, not at the timeout"


def test_latest_as_bus_callback_feeds_the_newest_sample() -> None:
    with MemoryBus() as bus:
        latest: Latest[Sample] = Latest()
        bus.subscribe("state", latest)
        pub = bus.publisher("state", realtime=True)
        for i in range(5):
            pub.put(bytes([i]))
        got = latest.wait(0.1)
        assert got is not None and got.payload == b"\x04", f"expected the 5th sample, got {got}"


# --- BoundedQueue -------------------------------------------------------------------------------------


def test_bounded_queue_drops_the_oldest_when_full_and_counts_drops() -> None:
    q: BoundedQueue[int] = BoundedQueue(3)
    kept = [q.put(i) for i in range(5)]
    assert kept == [True, True, True, False, False], "put reports when it had to drop"
    assert q.dropped == 2, "0 and 1 were dropped"
    assert q.drain() == [2, 3, 4], "the newest three remain, oldest first"
    assert len(q) == 0 and q.get_nowait() is None, "drain empties the queue"


def test_bounded_queue_get_times_out_then_returns_what_another_thread_put() -> None:
    q: BoundedQueue[str] = BoundedQueue(2)
    assert q.get(timeout_s=0.02) is None, "empty queue: None after the timeout"
    threading.Timer(0.02, q.put, args=("cmd",)).start()
    assert q.get(timeout_s=2.0) == "cmd", "a blocked get wakes up for a new item"


def test_bounded_queue_loses_nothing_uncounted_under_concurrent_producers() -> None:
    q: BoundedQueue[int] = BoundedQueue(16)
    n_threads, n_each = 4, 2000
    consumed: list[int] = []
    done = threading.Event()

    def consume() -> None:
        while not done.is_set() or len(q):
            item = q.get(timeout_s=0.01)
            if item is not None:
                consumed.append(item)

    consumer = threading.Thread(target=consume)
    consumer.start()
    producers = [
        threading.Thread(target=lambda base=t: [q.put(base * n_each + i) for i in range(n_each)])
        for t in range(n_threads)
    ]
    for p in producers:
        p.start()
    for p in producers:
        p.join()
    done.set()
    consumer.join()
    total = n_threads * n_each
    assert len(consumed) + q.dropped == total, (
        f"consumed {len(consumed)} + dropped {q.dropped} must account for all {total} puts"
    )
    assert len(set(consumed)) == len(consumed), "no item is delivered twice"


def test_bounded_queue_rejects_a_zero_size() -> None:
    with pytest.raises(ValueError):
        BoundedQueue(0)


# --- liveliness ---------------------------------------------------------------------------------------


def test_liveliness_reports_appear_and_disappear() -> None:
    net = MemoryNetwork()
    with net.bus() as watcher, net.bus() as service:
        events: list[tuple[str, bool]] = []
        watcher.watch_liveliness("marble/*/alive/**", lambda k, a: events.append((k, a)))
        token = service.declare_token("marble/arm/alive/axis0")
        service.declare_token("marble/arm/other")  # does not match
        token.close()
        assert events == [("marble/arm/alive/axis0", True), ("marble/arm/alive/axis0", False)], f"{events}"


def test_liveliness_watch_reports_tokens_that_already_exist() -> None:
    net = MemoryNetwork()
    with net.bus() as watcher, net.bus() as service:
        service.declare_token("svc/a")
        service.declare_token("svc/b")
        events: list[tuple[str, bool]] = []
        watcher.watch_liveliness("svc/*", lambda k, a: events.append((k, a)))
        assert sorted(events) == [("svc/a", True), ("svc/b", True)], f"history missing: {events}"


def test_several_tokens_on_one_key_count_as_one_like_zenoh() -> None:
    net = MemoryNetwork()
    with net.bus() as watcher, net.bus() as a, net.bus() as b:
        events: list[tuple[str, bool]] = []
        watcher.watch_liveliness("svc/x", lambda k, al: events.append((k, al)))
        ta = a.declare_token("svc/x")
        tb = b.declare_token("svc/x")
        ta.close()
        assert events == [("svc/x", True)], f"still alive while b holds a token: {events}"
        tb.close()
        assert events == [("svc/x", True), ("svc/x", False)], f"gone with the last token: {events}"


def test_closing_a_bus_removes_its_tokens_and_tells_the_watchers() -> None:
    net = MemoryNetwork()
    with net.bus() as watcher:
        events: list[tuple[str, bool]] = []
        watcher.watch_liveliness("svc/**", lambda k, a: events.append((k, a)))
        service = net.bus()
        service.declare_token("svc/plant")
        service.subscribe("x", lambda s: None)
        service.close()
        assert events == [("svc/plant", True), ("svc/plant", False)], f"close must undeclare: {events}"
        assert net.alive_keys() == set(), "no token may survive its bus"


# --- asyncio bridge -----------------------------------------------------------------------------------


@pytest.mark.asyncio
async def test_bridge_delivers_samples_from_another_thread_in_order() -> None:
    net = MemoryNetwork()
    with net.bus() as a, net.bus() as b:
        pub = a.publisher("cmd")
        async with AsyncSubscription(b, "cmd", maxsize=64) as sub:

            def produce() -> None:
                for i in range(10):
                    pub.put(bytes([i]))

            producer = threading.Thread(target=produce)
            producer.start()
            got = [(await asyncio.wait_for(sub.get(), 2.0)).payload[0] for _ in range(10)]
            producer.join()
        assert got == list(range(10)), f"order must be kept: {got}"
        assert sub.dropped == 0, "nothing dropped below maxsize"


@pytest.mark.asyncio
async def test_bridge_drops_the_oldest_when_the_consumer_lags_and_counts_it() -> None:
    with MemoryBus() as bus:
        pub = bus.publisher("cmd")
        async with AsyncSubscription(bus, "cmd", maxsize=4) as sub:
            for i in range(10):
                pub.put(bytes([i]))
            await asyncio.sleep(0)  # let the call_soon_threadsafe callbacks run
            await asyncio.sleep(0)
            got = []
            while (s := sub.get_nowait()) is not None:
                got.append(s.payload[0])
        assert got == [6, 7, 8, 9], f"the newest 4 survive: {got}"
        assert (sub.received, sub.dropped) == (10, 6), f"received {sub.received}, dropped {sub.dropped}"


@pytest.mark.asyncio
async def test_bridge_iteration_ends_when_closed_and_unsubscribes() -> None:
    with MemoryBus() as bus:
        pub = bus.publisher("evt")
        sub = AsyncSubscription(bus, "evt")
        got: list[bytes] = []

        async def consume() -> None:
            async with sub:
                async for s in sub:
                    got.append(s.payload)

        task = asyncio.create_task(consume())
        await asyncio.sleep(0)
        pub.put(b"1")
        await asyncio.sleep(0.01)
        sub.close()
        await asyncio.wait_for(task, 2.0)
        pub.put(b"2")  # after close: must not be delivered, must not fail
        await asyncio.sleep(0.01)
        assert got == [b"1"], f"iteration ends at close and nothing arrives after: {got}"


@pytest.mark.asyncio
async def test_wait_liveliness_returns_the_key_or_times_out() -> None:
    net = MemoryNetwork()
    with net.bus() as watcher, net.bus() as service:
        service.declare_token("svc/ready/plant")
        key = await wait_liveliness(watcher, "svc/ready/*", timeout_s=1.0)
        assert key == "svc/ready/plant", "an existing token satisfies the wait at once"
        with pytest.raises(TimeoutError):
            await wait_liveliness(watcher, "svc/ready/dashboard", timeout_s=0.05)
