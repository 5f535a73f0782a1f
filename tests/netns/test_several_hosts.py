"""marble on three hosts with network stacks of their own (network namespaces joined by veths; root only).

Host a runs the plant, host b the three axis workers, host c the supervisor, the perception stub and the observer
that records the bus (benchmarks/multihost.py); the faults go on host b's links (tests/netns/netkit.py). The loop
runs at 250 Hz with one router (the mesh of a router per host at 125 Hz): what this 2-core machine holds with every
service and router on it (docs/deploy.md, "Measured in network namespaces", has the figures at every condition).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import netkit
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import multihost

pytestmark = pytest.mark.netns

RATE_HZ = 250.0
# a router per host: every state and effort crosses two routers, which this machine holds at 125 Hz, not 250 Hz
RATE_BY_TOPOLOGY = {"star": RATE_HZ, "mesh": 125.0}
ROUTER_PORT = multihost.PORT


@pytest.fixture(scope="module", autouse=True)
def namespaces_can_be_made() -> None:
    reason = netkit.unavailable()
    if reason is not None:
        pytest.skip(f"cannot make network namespaces here: {reason}")


def steady(c: multihost.Cell, seconds: float) -> multihost.LinkFigures:
    t0 = time.monotonic()
    time.sleep(seconds)
    return multihost.link_figures(c.events(), t0, time.monotonic())


def assert_safe(report: dict[str, Any], bound: bool = True) -> None:
    assert report, "the supervisor wrote its report"
    assert report["collisions"] == 0, f"no collision the arm moved into: {report['collisions']}"
    if bound:
        assert report["speed_bound_violations"] == 0, \
            f"the arm stayed within the energy bound of every command: {report['speed_bound_violation_first']}"


@pytest.mark.timeout(110)
@pytest.mark.parametrize("topology", ["mesh", "star"])
def test_the_loop_runs_across_three_hosts_on_the_path_its_topology_gives(tmp_path, topology):
    rate_hz = RATE_BY_TOPOLOGY[topology]
    with multihost.cell(tmp_path, rate_hz, topology) as c:
        time.sleep(2.0)
        f = steady(c, 4.0)
        links = c.net.tcp_links("b", "a")
        ev = c.events()
        report = c.down()
    assert f.cycles > 0.8 * 4.0 * rate_hz, f"the plant stepped in real time across the hosts: {f.cycles} cycles in 4 s"
    assert f.miss_rate < 0.15, f"the axes on another host answer in time: {100 * f.miss_rate:.1f} % of periods missed"
    assert any(e["k"] == "st" for e in ev), "host c observes the plant's states of host a"
    assert any(e["k"] == "h" and e["m"]["service"] == "supervisor" and e["m"]["status"] == "ok" for e in ev), \
        "the supervisor on host c commands the arm"
    direct = [(lp, rp) for lp, rp in links if ROUTER_PORT not in (lp, rp)]
    if topology == "mesh":
        assert links and not direct, f"with a router per host, hosts a and b are linked router to router only: {links}"
    else:
        assert len(direct) >= 3, f"with one router, the plant and each axis link directly across the hosts: {links}"
    assert_safe(report)


@pytest.mark.timeout(110)
def test_loss_and_delay_on_the_axes_links_cost_misses_and_latency_and_lose_no_command(tmp_path):
    with multihost.cell(tmp_path, RATE_HZ, "star") as c:
        net = c.net
        time.sleep(2.0)
        t0 = time.monotonic()
        base = steady(c, 5.0)
        t1 = time.monotonic()
        net.loss("b", 0.05)
        time.sleep(1.0)
        lossy = steady(c, 6.0)
        net.loss("b", 0.0)
        t2 = time.monotonic()
        time.sleep(2.0)
        net.delay("b", 0.5e-3, 0.1e-3, tmp_path)
        time.sleep(1.0)
        delayed = steady(c, 5.0)
        stats = net.undelay("b")
        t3 = time.monotonic()
        time.sleep(1.0)
        ev = c.events()
        report = c.down()
    print(f"base {base}\n5 % loss {lossy}\n0.5 ms delay {delayed}\ndelay's own lateness {stats}")
    assert lossy.miss_rate > base.miss_rate + 0.002, \
        f"TCP retransmissions after lost packets make efforts late: {lossy.miss_rate:.4f} vs {base.miss_rate:.4f}"
    assert lossy.braked > base.braked, "and the plant brakes axes whose efforts stall behind a retransmission"
    assert delayed.p50_us > base.p50_us + 0.8e3, \
        f"0.5 ms each way adds ~1 ms to the cycle: p50 {delayed.p50_us:.0f} us vs {base.p50_us:.0f} us"
    assert stats.get("late_p50_us", 1e9) < 100, f"the delay itself releases packets close to their due time: {stats}"
    for name, (a, b) in {"no fault": (t0, t1), "5 % loss": (t1, t2), "0.5 ms delay": (t2, t3)}.items():
        lost = multihost.lost_commands(ev, a, b)
        assert not any(lost.values()), f"{name}: every command acknowledged or reported by every axis: {lost}"
    assert_safe(report)


@pytest.mark.timeout(110)
def test_a_partition_of_the_axes_host_brakes_them_stops_safely_and_resumes_after_healing(tmp_path):
    with multihost.cell(tmp_path, RATE_HZ, "star") as c:
        time.sleep(3.0)
        t_cut = time.monotonic()
        c.net.partition("b")
        time.sleep(2.0)
        t_heal = time.monotonic()
        c.net.heal("b")
        time.sleep(10.0)
        t_read = time.monotonic()  # the record holds what came by then (an acknowledgement takes a few ms)
        ev = c.events()
        report = c.down()
    p = multihost.partition_figures(ev, t_cut, t_heal)
    print(multihost.partition_text(p, 2.0))
    assert p.braked_after_s is not None and p.braked_after_s < 0.5, \
        f"the plant brakes every silent axis at once: {p.braked_after_s}"
    assert p.safe_stop_after_s is not None and p.safe_stop_after_s < 1.5, \
        f"the supervisor stops the arm safely: {p.safe_stop_after_s}"
    assert p.max_speed_held_mps < 0.2, f"the braked arm is held while cut off: {p.max_speed_held_mps:.3f} m/s"
    assert p.resumed_after_s is not None and p.resumed_after_s < 8.0, \
        f"the axes answer on time again after healing: {p.resumed_after_s}"
    assert p.ok_after_s is not None and p.ok_after_s < 9.0, f"the supervisor resumes: {p.ok_after_s}"
    lost = multihost.lost_commands(ev, 0.0, t_cut)
    assert not any(lost.values()), f"before the cut every command was acknowledged or reported: {lost}"
    after = t_heal + (p.resumed_after_s or 0.0) + 0.5
    lost = multihost.lost_commands(ev, after, t_read)
    assert not any(lost.values()), f"and after the loop resumed: {lost}"
    assert_safe(report)
