"""How soon ``marble up`` can see a hung child (issue 18, "Hung, not dead"): the others declare a node gone after the
lease that node announces, so ``--lease-ms`` reaches every child; the watchdog says a lost token at once and kills
a grace later, unless the token comes back first. The real-time figures: tests/faults/test_hung_services.py."""

from __future__ import annotations

import asyncio
import logging
import sys
from types import SimpleNamespace

import pytest
from testkit import WatchedLiveness

from marble.services.supervisor import _finishing, _watchdog, router_child, service_children
from marble.services.supervisor.children import Child, Children
from marble.services.supervisor.cli import config_from_args
from marble.tools import cli


def children_argv(*argv: str) -> dict[str, list[str]]:
    config = config_from_args(cli.build_parser().parse_args(["up", "--dashboard", *argv]), embedded=True)
    return {c.name: c.argv for c in [router_child(config), *service_children(config)]}


def lease_of(argv: list[str]) -> str | None:
    return argv[argv.index("--lease-ms") + 1] if "--lease-ms" in argv else None


def test_a_lease_given_to_marble_up_is_handed_to_every_child_router_included():
    leases = {name: lease_of(argv) for name, argv in children_argv("--lease-ms", "300").items()}
    assert set(leases) >= {"router", "plant", "perception", "axis0", "axis1", "axis2"}, leases
    assert all(v == "300" for v in leases.values()), f"each child announces the lease it is judged by: {leases}"


def test_the_default_lease_leaves_the_command_lines_as_they_were():
    assert all(lease_of(argv) is None for argv in children_argv().values()), "no --lease-ms at the default"


STAY_UP = """
import signal, sys, time
signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
print("svc ready", flush=True)
time.sleep(60)
"""


@pytest.mark.asyncio
async def test_a_lost_token_is_said_when_seen_and_one_back_within_the_grace_is_not_killed(caplog):
    children = Children()
    sup = WatchedLiveness()
    stop = asyncio.Event()
    await children.start(Child("svc", [sys.executable, "-c", STAY_UP], ready_timeout_s=30.0))
    proc = children.children["svc"].proc
    assert proc is not None
    watch = asyncio.create_task(_watchdog(sup, children, stop, grace_s=0.4, period_s=0.02))
    try:
        sup.monitor.alive["svc"] = True
        await asyncio.sleep(0.5)  # ready for longer than the grace
        with caplog.at_level(logging.INFO, logger="marble.services.supervisor"):
            sup.monitor.alive["svc"] = False  # its lease expired (or our own link closed)
            await asyncio.sleep(0.1)
            assert any("svc lost its liveliness token but still runs" in r.message for r in caplog.records), \
                "the loss is said within a period of the watchdog, not after the grace"
            sup.monitor.alive["svc"] = True  # back before the grace is over
            await asyncio.sleep(0.6)
        assert proc.returncode is None, "a token back within the grace: not killed"
        assert any("svc has its liveliness token again" in r.message for r in caplog.records)
        sup.monitor.alive["svc"] = False
        async with asyncio.timeout(5):
            await proc.wait()
        assert proc.returncode == -9, "gone for longer than the grace: killed as hung"
    finally:
        stop.set()
        children.stopping = True
        await asyncio.gather(watch, return_exceptions=True)
        await children.stop_all(["svc"])


def test_the_plant_closing_its_token_at_the_end_of_its_duration_is_not_said_to_be_hung():
    def sup(t_s: float, duration_s: float | None = 10.0) -> SimpleNamespace:
        return SimpleNamespace(config=SimpleNamespace(duration_s=duration_s), monitor=SimpleNamespace(
            state=SimpleNamespace(t_s=t_s)))

    plant, axis = Child("plant", [], finishes=True), Child("axis0", [])
    assert _finishing(sup(9.95), plant), "its last period of --duration 10: on its way out"  # type: ignore[arg-type]
    assert not _finishing(sup(5.0), plant), "mid-run: a lost token may be a hang"  # type: ignore[arg-type]
    assert not _finishing(sup(9.95, None), plant), "no duration: it never finishes"  # type: ignore[arg-type]
    assert not _finishing(sup(9.95), axis), "only the plant finishes"  # type: ignore[arg-type]


def test_a_lease_other_than_the_one_the_environment_gives_the_children_is_handed_on(monkeypatch):
    """With $MARBLE_LEASE_MS=300, a child started without the option would take 300: marble up --lease-ms 1000
    (the built-in default) must say so, and marble up at the environment's own lease need not."""
    monkeypatch.setenv("MARBLE_LEASE_MS", "300")
    assert all(lease_of(argv) == "1000" for argv in children_argv("--lease-ms", "1000").values())
    assert all(lease_of(argv) is None for argv in children_argv().values()), "300 from the environment for all"
