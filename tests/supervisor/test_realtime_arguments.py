"""What `marble up` asks of the scheduler for each child: SCHED_FIFO in real time, fast wake-ups in lockstep."""

from __future__ import annotations

from marble.services.supervisor import service_children
from marble.services.supervisor.cli import config_from_args
from marble.tools import cli


def children_argv(*argv: str) -> dict[str, list[str]]:
    args = cli.build_parser().parse_args(["up", "--no-dashboard", *argv])
    return {c.name: c.argv for c in service_children(config_from_args(args, embedded=True))}


def option(argv: list[str], name: str) -> str | None:
    return argv[argv.index(name) + 1] if name in argv else None


def test_in_real_time_the_plant_runs_one_fifo_level_above_the_axes_and_nothing_else_is_real_time():
    kids = children_argv("--clock", "realtime", "--rt-priority", "50")
    assert {n: option(a, "--rt-priority") for n, a in kids.items()} == {
        "axis0": "50", "axis1": "50", "axis2": "50", "plant": "51", "perception": None}
    assert not any("--fast-wake" in a for a in kids.values()), "--rt-priority already holds the wake latency"


def test_in_lockstep_nothing_is_fifo_but_the_loop_wakes_fast():
    kids = children_argv("--clock", "lockstep", "--rt-priority", "50")
    assert not any("--rt-priority" in a for a in kids.values()), "FIFO in lockstep would starve the machine"
    assert {n for n, a in kids.items() if "--fast-wake" in a} == {"axis0", "axis1", "axis2", "plant"}


def test_rt_priority_0_turns_every_real_time_request_off():
    for clock in ("realtime", "lockstep"):
        kids = children_argv("--clock", clock, "--rt-priority", "0")
        assert not any("--rt-priority" in a or "--fast-wake" in a for a in kids.values()), clock


def test_fast_wake_alone_asks_only_for_the_wake_latency_in_both_clocks():
    for clock in ("realtime", "lockstep"):
        kids = children_argv("--clock", clock, "--rt-priority", "0", "--fast-wake")
        assert {n for n, a in kids.items() if "--fast-wake" in a} == {"axis0", "axis1", "axis2", "plant"}, clock
        assert not any("--rt-priority" in a for a in kids.values()), clock
