"""Fault injection on the running system (real time at 500 Hz, processes on a private router port).

The expected behaviour is written down in docs/operations.md; each test checks one paragraph:

* a killed child of ``marble up`` (each axis worker, the perception stub, the plant, the router) is restarted by
  the supervisor while the rest stays safe, and motion resumes; the time to recover is measured and reported;
* a killed supervisor leaves the axes holding once its last command expires; a new one resumes motion;
* the router killed and started again: every service reconnects and the loop never stops, with no restart;
* dropped and delayed efforts: deadline monitoring sees them, the fallback holds the arm, repeated misses lead
  to the safe stop and the system recovers when they end;
* nothing lost: every accepted command is acknowledged (its seq echoed), every rejected one has an error report.
"""

from __future__ import annotations

import json
import math
import time

import msgpack
import msgspec
import pytest
from faultkit import RATE_HZ, ROBOT, LooseState, MarbleUp, Services, eventually, speed, tap

from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import encode

pytestmark = pytest.mark.integration

MOVING_MPS = 0.05


def wait_moving(states, timeout_s: float = 30.0) -> None:  # type: ignore[no-untyped-def]
    def moving() -> bool:
        recent = states.since(time.monotonic() - 0.5)
        return bool(recent) and max(speed(s.v) for s in recent) > MOVING_MPS

    assert eventually(moving, timeout_s), "the arm never started moving"


# --- children of marble up, killed in turn ---------------------------------------------------------------


def report_at(deadline, when: float, timeout_s: float = 5.0) -> T.DeadlineReport:  # type: ignore[no-untyped-def]
    """The plant's counters at ``when``: its first deadline report (~10 Hz) that arrived at or after it."""
    assert eventually(lambda: deadline.first_after(when) is not None, timeout_s), "no deadline report"
    return next(m for t, m in deadline.timed() if t > when)  # type: ignore[no-any-return]


SERVICES = {"plant", "perception", "axis0", "axis1", "axis2", "supervisor"}


def axis_back(deadline, axis: int, wall_kill: float) -> T.DeadlineReport | None:  # type: ignore[no-untyped-def]
    """The plant's report after which ``axis`` missed no more deadlines (two reports, ~100 ms, without a miss),
    once its outage began; its ``stamp_s`` (the plant's wall clock) is when the axis was back."""
    after = [r for r in deadline.messages() if r.stamp_s > wall_kill]
    for a, b, c in zip(after, after[1:], after[2:], strict=False):
        if a.missing[axis] < b.missing[axis] == c.missing[axis]:
            return b  # type: ignore[no-any-return]
    return None


def all_alive(endpoint: str, timeout_s: float) -> bool:
    """A fresh session, which learns of the others only through the router, sees every service's token."""
    with tap(endpoint) as fresh:
        return eventually(lambda: {k for k, a in fresh.alive.items() if a} >= SERVICES, timeout_s)


@pytest.mark.slow
def test_each_killed_child_is_restarted_by_the_supervisor_and_motion_resumes(tmp_path, rt_rate):
    up = MarbleUp(tmp_path, "--scenario", "soak", "--duration", "300", "--rate", str(rt_rate))
    recovered: dict[str, float] = {}
    try:
        up.wait_ready()
        with tap(up.endpoint) as t:
            states = t.record(keys.state(ROBOT), LooseState)
            invaders = t.record(keys.invaders(ROBOT), T.Invaders)
            deadline = t.record(keys.deadline(ROBOT), T.DeadlineReport)
            wait_moving(states)
            for victim in ("axis0", "axis1", "axis2", "perception", "plant", "router"):
                time.sleep(1.0)  # mid-motion
                last_invaders = invaders.last().seq
                wall_kill = time.time()
                t_kill, pid = up.kill(victim)
                # when the victim's replacement is back in the loop (by the publishers' clocks, not our arrivals)
                back_at = {
                    "perception": lambda w=wall_kill, s=last_invaders: invaders.first_stamped_after(
                        w, lambda m: m.seq < s),
                    "plant": lambda w=wall_kill: states.first_stamped_after(
                        w, lambda s: s.seq < 1000 and s.cmd_seq >= 0),
                    "router": lambda: all_alive(up.endpoint, 30.0) or None,
                }.get(victim, lambda w=wall_kill, a=victim[-1]: axis_back(deadline, int(a), w))
                if victim == "router":  # the peers' direct links carry the loop meanwhile
                    before = report_at(deadline, t_kill)
                    assert back_at(), "every service reachable through the new router"
                    recovered[victim] = time.monotonic() - t_kill
                    time.sleep(max(0.0, t_kill + 3.0 - time.monotonic()))
                    after = report_at(deadline, time.monotonic())
                    cycles = after.cycles - before.cycles
                    assert cycles > rt_rate, "the loop went on without the router"
                    assert after.cycles_missed - before.cycles_missed < 0.2 * cycles, "and kept its deadlines"
                else:
                    assert eventually(lambda f=back_at: f() is not None, 30.0), f"{victim} is back in the loop"
                    recovered[victim] = back_at().stamp_s - wall_kill
                if victim.startswith("axis"):
                    axis = int(victim[4:])
                    before = max((r for r in deadline.messages() if r.stamp_s < wall_kill), key=lambda r: r.stamp_s)
                    after = back_at()
                    down = after.missing[axis] - before.missing[axis]
                    assert down > 0.2 * rt_rate, f"the plant went on stepping while {victim} was down ({down} periods)"
                    assert after.brake[axis] - before.brake[axis] >= down - 10, \
                        f"the plant braked {victim} from the second missing period on (one reused effort)"
                assert up.child(victim).pid != pid, f"{victim} is a new process"
                wait_moving(states)
            final = states.since(time.monotonic() - 5.0)
            assert final and all(all(map(math.isfinite, (*s.q, *s.qd, *s.x, *s.v))) for s in final)
        r, out = up.stop()
    finally:
        up.close()
    print("time to recover (kill -> back in the loop), s:", json.dumps({k: round(v, 3) for k, v in recovered.items()}))
    print("supervisor's restart times (death -> ready), s:", [round(v, 3) for v in r["recovery_s"]])
    assert r["restarts_by_service"] == {v: 1 for v in recovered}, f"each victim restarted once:\n{out[-2000:]}"
    assert len(r["recovery_s"]) == len(recovered) and max(r["recovery_s"]) < 15.0, r["recovery_s"]
    assert r["speed_bound_violations"] == 0, "nothing moved faster than the energy bound of its command"
    assert max(recovered.values()) < 15.0, recovered


# --- the supervisor ---------------------------------------------------------------------------------------


def test_killed_supervisor_leaves_the_axes_holding_and_a_new_one_resumes_motion(tmp_path):
    with Services(tmp_path) as sys_, tap(sys_.endpoint) as t:
        efforts = t.record(keys.effort(ROBOT, "*"), T.AxisEffort)
        sys_.loop()
        states = t.record(keys.state(ROBOT), LooseState)
        wait_moving(states)
        time.sleep(1.0)
        wall_kill = time.time()
        sys_.kill("supervisor")
        assert eventually(lambda: states.first_stamped_after(wall_kill + 2.0) is not None, 10.0)

        def stamped(t0: float, t1: float) -> list[LooseState]:  # by the plant's clock, not our arrivals
            return [s for s in states.messages() if wall_kill + t0 <= s.stamp_s < wall_kill + t1]

        held_seqs = {s.seq for s in stamped(0.4, 2.0)}
        held = [e for e in efforts.messages() if e.seq in held_seqs]
        assert len(held) > 2 * RATE_HZ and all(e.holding and e.cmd_seq == -1 for e in held), \
            "0.25 s after the last command every axis holds (damping only)"
        hold = states.first_stamped_after(wall_kill, lambda s: s.cmd_seq == -1)  # the efforts it applied held
        assert hold is not None and hold.stamp_s - wall_kill < 0.4, "the last command expired after its ttl"
        first_hold = hold.stamp_s - wall_kill
        assert max(speed(s.v) for s in stamped(1.8, 2.0)) < MOVING_MPS, \
            "holding (damping only, weight compensated) brings the arm to rest"
        assert all(sys_.procs[n].proc.poll() is None for n in ("plant", "axis0", "axis1", "axis2")), \
            "the loop itself never stopped"
        wall_start = time.time()
        sys_.start("supervisor", "marble.services.supervisor", "--scenario", "soak", "--quiet")
        assert eventually(lambda: states.first_stamped_after(wall_start, lambda s: s.cmd_seq >= 0) is not None,
                          20.0), "the new supervisor's commands are in force"
        resumed = states.first_stamped_after(wall_start, lambda s: s.cmd_seq >= 0).stamp_s - wall_start
        wait_moving(states)
        print(f"supervisor: axes holding {first_hold:.3f} s after the kill; a new supervisor commanded "
              f"{resumed:.3f} s after it was started")
        codes = sys_.stop_all()
    assert all(c == 0 for c in codes.values()), f"clean exits: {codes}"


# --- the router -------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_router_killed_and_started_again_every_service_reconnects_without_restarting(tmp_path, rt_rate):
    with Services(tmp_path, rate_hz=rt_rate) as sys_, tap(sys_.endpoint) as t:
        efforts = t.record(keys.effort(ROBOT, "*"), T.AxisEffort)
        deadline = t.record(keys.deadline(ROBOT), T.DeadlineReport)
        sys_.loop()
        states = t.record(keys.state(ROBOT), LooseState)
        wait_moving(states)
        pids = {n: p.proc.pid for n, p in sys_.procs.items() if n != "router"}
        start = report_at(deadline, time.monotonic())
        time.sleep(2.0)  # a baseline: how often deadlines are missed on this machine right now
        before = report_at(deadline, time.monotonic())
        baseline = (before.cycles_missed - start.cycles_missed) / max(1, before.cycles - start.cycles)
        t_kill = sys_.kill("router")
        time.sleep(3.0)
        after = report_at(deadline, time.monotonic())
        cycles = after.cycles - before.cycles
        assert cycles > rt_rate, "no router: the peers' direct links carry the loop"
        missed = (after.cycles_missed - before.cycles_missed) / cycles
        assert missed < max(0.1, 2 * baseline), f"it keeps its deadlines: {missed:.1%} missed, {baseline:.1%} before"
        for axis in range(3):
            assert sum(e.axis == axis for e in efforts.since(t_kill)) > rt_rate, f"axis{axis} kept answering"
        t_restart = time.monotonic()
        sys_.start("router", "marble.services.router")
        with tap(sys_.endpoint) as fresh:  # a session that only knows the new router
            assert eventually(lambda: {k for k, a in fresh.alive.items() if a} >= SERVICES, 15.0), \
                f"every service reconnected to the new router: {fresh.alive}"
            print(f"router: every service reachable through the new router {time.monotonic() - t_restart:.2f} s "
                  "after it was started")
            seen = fresh.record(keys.state(ROBOT), LooseState)
            assert eventually(lambda: len(seen.items) > 100, 10.0), "a newcomer receives the loop's states"
        assert {n: p.proc.pid for n, p in sys_.procs.items() if n != "router"} == pids
        assert all(p.proc.poll() is None for n, p in sys_.procs.items()), "no service restarted or exited"
        wait_moving(states)
        codes = sys_.stop_all()
    assert all(c == 0 for n, c in codes.items() if n != "router"), codes


# --- dropped and delayed efforts --------------------------------------------------------------------------


@pytest.mark.slow
def test_dropped_and_delayed_efforts_are_seen_braked_lead_to_the_safe_stop_and_recover(tmp_path, rt_rate):
    fault_after, fault_for = 4.0, 3.0
    axis_args = {1: ("--fault-drop-fraction", "0.9", "--fault-after", str(fault_after), "--fault-for", str(fault_for)),
                 2: ("--fault-delay-us", str(0.95e6 / rt_rate), "--fault-after", str(fault_after), "--fault-for",
                     str(fault_for))}  # later than the deadline (90 % of the period), within the period
    with Services(tmp_path, rate_hz=rt_rate) as sys_, tap(sys_.endpoint) as t:
        deadline = t.record(keys.deadline(ROBOT), T.DeadlineReport)
        health = t.record(keys.health(ROBOT, "supervisor"), T.Health)
        sys_.loop(axis_args=axis_args)
        t0 = time.monotonic()  # ~ the first state (the plant starts last)
        states = t.record(keys.state(ROBOT), LooseState)
        assert eventually(lambda: health.first_after(t0, lambda h: h.status == "safe_stop") is not None,
                          fault_after + fault_for + 5.0), "repeated misses lead to the safe stop"
        t_safe = health.first_after(t0, lambda h: h.status == "safe_stop")
        assert eventually(lambda: health.first_after(t_safe, lambda h: h.status == "ok") is not None, 15.0), \
            "the supervisor resumes once the axes answer again"
        t_ok = health.first_after(t_safe, lambda h: h.status == "ok")
        start, end = report_at(deadline, t0 + fault_after - 0.5), report_at(deadline, t_ok)
        periods = fault_for * rt_rate
        assert end.missing[1] - start.missing[1] > 0.6 * periods, "deadline monitoring sees axis 1's dropped efforts"
        assert end.brake[1] - start.brake[1] > 0.3 * periods, "the silent axis is braked after one reused effort"
        assert end.late[2] - start.late[2] > 0.2 * periods, "and sees the delayed efforts of axis 2 arrive late"
        held = states.between(t_safe + 1.0, t_safe + 1.5)
        assert held and max(speed(s.v) for s in held) < 0.2, "in the safe stop the arm is held (damped)"
        wait_moving(states)
        time.sleep(1.0)  # past the fault's last periods and the safe stop's release
        after = report_at(deadline, time.monotonic())
        time.sleep(1.0)
        later = report_at(deadline, time.monotonic())
        # during the fault axis 1 was braked in most periods; after it only a scheduling stall of the machine (a
        # burst of host steal time) can brake it, and then for a few periods, not a share of the second
        assert later.brake[1] - after.brake[1] <= 0.02 * rt_rate, "once the fault ends, the brakes stop"
        print(f"faults: safe stop {t_safe - t0 - fault_after:.2f} s into the fault, resumed "
              f"{t_ok - (t0 + fault_after + fault_for):.2f} s after it ended")
        codes = sys_.stop_all()
    assert all(c == 0 for c in codes.values()), codes


# --- nothing lost -----------------------------------------------------------------------------------------


def _valid(seq: int, k: int) -> T.ImpedanceCommand:
    target = (0.55, -0.2 + 0.4 * ((k * 7) % 10) / 10, 0.7)
    return T.ImpedanceCommand(seq=seq, stamp_s=time.time(), ttl_s=0.5, x0=target,
                              damping=((35.0, 0, 0), (0, 35.0, 0), (0, 0, 35.0)),
                              fields=[T.Valley(centre=target, k=300.0, fmax=15.0)], label=f"valid {k}")


def _invalid(seq: int, k: int) -> bytes:
    d = msgspec.to_builtins(_valid(seq, k))
    kind = k % 8
    if kind == 0:
        d["x0"] = [0.5, float("nan"), 0.7]
    elif kind == 1:
        d["stiffness"] = [[100.0, 9.0, 0.0], [0.0, 100.0, 0.0], [0.0, 0.0, 100.0]]
    elif kind == 2:
        d["stamp_s"] = time.time() - 60.0
    elif kind == 3:
        d["version"] = 2
    elif kind == 4:
        d["fields"] = [{"kind": "hill", "centre": [0.5, 0.0, 0.7], "height": 5.0, "range": 0.0}]
    elif kind == 5:
        d["fields"] = [{"kind": "uniform", "force": [250.0, 0.0, 0.0]}]  # the energy bound allows ~8 m/s
    elif kind == 6:
        d["damping"] = [[1e4, 0.0, 0.0], [0.0, 1e4, 0.0], [0.0, 0.0, 1e4]]
    else:
        d["ttl_s"] = "long"
    return msgpack.packb(d)


def test_nothing_lost_every_command_is_acknowledged_or_reported(tmp_path):
    with Services(tmp_path) as sys_, tap(sys_.endpoint) as t:
        sys_.loop(perception=False, supervisor_args=None)
        efforts = t.record(keys.effort(ROBOT, "*"), T.AxisEffort)
        errors = t.record(keys.error(ROBOT), T.ErrorReport)
        health = [t.record(keys.health(ROBOT, f"axis{i}"), T.Health) for i in range(3)]
        assert eventually(lambda: len(efforts.items) > 300, 10.0)
        pub = t.publisher(keys.impedance(ROBOT))
        valid, invalid, unreadable = set(), set(), 0
        base = 10**9
        t_first = time.monotonic()
        for k in range(240):
            seq = base + k
            if k % 3 == 2:
                pub.put(_invalid(seq, k))
                invalid.add(seq)
            elif k % 40 == 39:
                pub.put(b"\x85\xa3seq")  # truncated: no seq to read
                unreadable += 1
            else:
                pub.put(encode(_valid(seq, k)))
                valid.add(seq)
            time.sleep(0.02)
        t_last = time.monotonic()
        time.sleep(0.5)
        sent = valid | invalid
        for axis in range(3):
            acked = {h.cmd_seq for h in health[axis].since(t_first)} - {-1}
            echoed = {e.cmd_seq for e in efforts.since(t_first) if e.axis == axis} - {-1}
            reports = [r for r in errors.since(t_first) if r.service == f"axis{axis}"]
            rejected = {r.seq for r in reports} - {-1}
            assert acked == valid, f"axis{axis}: every accepted command acknowledged, nothing else: missing " \
                                   f"{sorted(valid - acked)[:5]}, extra {sorted(acked - valid)[:5]}"
            assert rejected == invalid, f"axis{axis}: every rejected command reported: {sorted(invalid ^ rejected)}"
            assert acked | rejected == sent and not acked & rejected, "the two sets cover everything sent"
            assert sum(r.seq == -1 for r in reports) == unreadable, "unreadable ones are reported too"
            assert echoed <= valid and len(echoed) > 0.5 * len(valid), \
                f"the efforts apply accepted commands only ({len(echoed)} of {len(valid)} were in force at a tick)"
            mine = [e for e in efforts.between(t_first, t_last) if e.axis == axis]
            start = next(i for i, e in enumerate(mine) if e.cmd_seq >= base)  # our first command in force
            assert not any(e.holding for e in mine[start:]), "a refused command never interrupts the one in force"
        reasons = {r.reason.split(":")[0] for r in errors.since(t_first)}
        assert any("would allow" in r for r in reasons), f"the energy bound refused the steep field: {reasons}"
        codes = sys_.stop_all()
    assert all(c == 0 for c in codes.values()), codes
