"""One recorded lockstep run of the invader scenario, shared by the dashboard and figure tests.

The dashboard records it (`--rrd`) while a test subscriber on the same bus captures what was published
(states, efforts, invaders), so a test can compare the recording with the bus.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import pytest

from marble.messages import keys
from marble.messages import types as T
from marble.runtime.bus import Sample
from marble.runtime.config import BusConfig, free_port

ROBOT = "dashtest"
DURATION_S = 6.0  # the invader crosses the path between the first two targets at about 3-4 s
# Real time, not lockstep: a lockstep run goes ~4-5x faster than real time here (~20 000 messages/s), more than
# a Python subscriber (the dashboard, or this test's) receives; zenoh then drops states for it (measured).


@dataclass
class Captured:
    """What a test subscriber saw on the bus during the recorded run, by simulated time / period."""

    states: dict[int, T.PlantState] = field(default_factory=dict)  # by seq
    efforts: dict[tuple[int, int], T.AxisEffort] = field(default_factory=dict)  # by (axis, seq)
    invaders: list[T.Invaders] = field(default_factory=list)
    deadlines: list[T.DeadlineReport] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)


@dataclass
class Recording:
    rrd: Path
    captured: Captured
    up_output: str
    dashboard_figures: dict[str, float]


def _subscribe(bus, captured: Captured):  # type: ignore[no-untyped-def]
    dec_s, dec_e, dec_i, dec_d = (msgspec.msgpack.Decoder(t)
                                  for t in (T.PlantState, T.AxisEffort, T.Invaders, T.DeadlineReport))

    def on_state(s: Sample) -> None:
        st = dec_s.decode(s.payload)
        captured.states[st.seq] = st

    def on_effort(s: Sample) -> None:
        e = dec_e.decode(s.payload)
        captured.efforts[(e.axis, e.seq)] = e

    def on_invaders(s: Sample) -> None:
        with captured.lock:
            captured.invaders.append(dec_i.decode(s.payload))

    def on_deadline(s: Sample) -> None:
        with captured.lock:
            captured.deadlines.append(dec_d.decode(s.payload))

    return [bus.subscribe(keys.state(ROBOT), on_state), bus.subscribe(keys.effort(ROBOT, "*"), on_effort),
            bus.subscribe(keys.invaders(ROBOT), on_invaders), bus.subscribe(keys.deadline(ROBOT), on_deadline)]


def _dashboard_health(bus, seen: dict[str, float]):  # type: ignore[no-untyped-def]
    dec = msgspec.msgpack.Decoder(T.Health)

    def on_health(s: Sample) -> None:
        seen.update(dec.decode(s.payload).figures)

    return bus.subscribe(keys.health(ROBOT, "dashboard"), on_health)


@pytest.fixture(scope="session")
def invader_recording(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Recording]:
    """The dashboard is started on its own first (a peer opens before the router exists and joins it), so it
    records the run from its first period whatever order `marble up` starts its children in; then it is given
    time to work off any backlog, and stopped."""
    from marble.runtime import open_bus

    tmp = tmp_path_factory.mktemp("recording")
    router = f"tcp/127.0.0.1:{free_port()}"
    rrd = tmp / "invaders.rrd"
    (tmp / "logs").mkdir()
    captured, health = Captured(), {}
    bus = open_bus(BusConfig(mode="peer", connect=(router,)))
    subs = [*_subscribe(bus, captured), _dashboard_health(bus, health)]
    dash_log = open(tmp / "logs" / "dashboard-standalone.log", "w")  # noqa: SIM115 (closed below)
    dashboard = subprocess.Popen(
        [sys.executable, "-m", "marble.services.dashboard", "--no-web", "--efforts", "--rrd", str(rrd),
         "--robot", ROBOT,
         "--connect", router], stdout=dash_log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        _wait(lambda: " ready" in (tmp / "logs" / "dashboard-standalone.log").read_text(), 30, "dashboard ready")
        proc = subprocess.run(
            [sys.executable, "-m", "marble", "up",
             "--no-dashboard", "--duration", str(DURATION_S), "--scenario", "invaders",
             "--quiet", "--router", router, "--robot", ROBOT, "--log-dir", str(tmp / "logs")],
            capture_output=True, text=True, timeout=100,
        )
        last = {"n": -1.0, "t": time.monotonic()}

        def caught_up() -> bool:  # the dashboard's backlog is empty and it logged nothing new for 1 s
            n = health.get("state_logged", 0.0)
            if n != last["n"]:
                last["n"], last["t"] = n, time.monotonic()
            return health.get("backlog", 1.0) == 0.0 and time.monotonic() - last["t"] > 1.0

        _wait(caught_up, 60, "the dashboard did not catch up")
    finally:
        dashboard.send_signal(signal.SIGTERM)
        code = dashboard.wait(timeout=20)
        dash_log.close()
        for s in subs:
            s.close()
        bus.close()
    logs = "\n".join(f"--- {p.name}\n{p.read_text()[-1500:]}" for p in sorted((tmp / "logs").glob("*.log")))
    assert proc.returncode == 0, f"marble up failed:\n{proc.stdout}\n{proc.stderr}\n{logs}"
    assert code == 0, f"the dashboard exited with {code}:\n{logs}"
    assert rrd.exists(), f"the dashboard wrote no recording:\n{logs}"
    yield Recording(rrd, captured, proc.stdout + logs, dict(health))


def _wait(predicate, timeout_s: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(what)
        time.sleep(0.2)
