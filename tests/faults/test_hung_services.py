"""Hung, not dead (issue 18): each service of ``marble up`` SIGSTOPped for 5 s, then SIGCONT if it still exists.

What is measured, per service (docs/operations.md, "Hung, not dead"): how soon the hang is detected and by what (the
plant's deadline monitor braking a silent axis, the axes' command time-to-live, the liveliness lease that ``marble
up`` sees expire), what the arm did meanwhile (braked, held, safe stop; no collision, nothing faster than the energy
bound of its command), when the hung process was replaced (or resumed) and when the arm moved again.

``marble up`` runs as a user starts it, with the default lease (1 s). A hung service is said within the issue's
0.5 s by its silence: every service sends a health message every 0.1 s, and the supervisor says one that has sent
none for 0.3 s. Its lease expiring (~1 s) is what makes ``marble up`` kill it, 1.5 s later (a 0.3 s lease, used
for that before, killed a perception starved of CPU three times in a 15-minute soak beside a CPU hog).
The rate is what the machine holds now (``rt_rate``, conftest.py); the figures are printed as one JSON line.
"""

from __future__ import annotations

import contextlib
import json
import re
import signal
import time
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

import psutil
import pytest
from faultkit import ROBOT, LooseState, MarbleUp, Recording, eventually, speed, tap

from marble.messages import keys
from marble.messages import types as T

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(150)]

LEASE_S = 1.0  # marble's default
SILENT_S = 0.3  # marble.services.supervisor.monitor.SILENT_S
GRACE_S = 1.5  # marble up's watchdog: a lost token kills its child this long after it was seen gone
DETECT_S = 0.5  # the bound
STOP_S = 5.0
MOVING_MPS = 0.05
SERVICES = ("supervisor", "plant", "perception", "axis0", "axis1", "axis2")
LOG_TIME = re.compile(r"^(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d+)Z ")


@dataclass
class Hang:
    """One service SIGSTOPped for ``STOP_S``: what the bus and marble up's log said, by wall clock (``stamp_s``)."""

    victim: str
    rate_hz: float
    w_stop: float = 0.0
    w_cont: float = 0.0
    resumed: bool = False  # SIGCONT reached the same process (it was not killed meanwhile)
    log: list[tuple[float, str]] = field(default_factory=list)  # marble up's lines after the SIGSTOP
    report: dict[str, Any] = field(default_factory=dict)
    figures: dict[str, float | None] = field(default_factory=dict)
    states: Recording = field(default_factory=Recording)
    deadline: Recording = field(default_factory=Recording)
    invaders: Recording = field(default_factory=Recording)
    every_token_back_s: float | None = None  # SIGCONT -> a fresh session sees every service through the router

    def said(self, text: str) -> float | None:
        """Seconds from the SIGSTOP to marble up's first line after it containing ``text``."""
        return next((t - self.w_stop for t, line in self.log if text in line), None)

    def report_before(self) -> T.DeadlineReport:
        return max((r for r in self.deadline.messages() if r.stamp_s < self.w_stop), key=lambda r: r.stamp_s)

    def in_force(self, t0_s: float, t1_s: float) -> float:
        """The share of the states stamped between ``t0_s`` and ``t1_s`` after the SIGSTOP with a command in force."""
        states = [s for s in self.states.messages() if self.w_stop + t0_s <= s.stamp_s < self.w_stop + t1_s]
        return sum(s.cmd_seq >= 0 for s in states) / max(1, len(states))

    def first_state(self, after_s: float, pred: Any) -> float | None:
        s = self.states.first_stamped_after(self.w_stop + after_s, pred)
        return None if s is None else float(s.stamp_s - self.w_stop)


def wall_lines(text: str, since: float) -> list[tuple[float, str]]:
    out = []
    for line in text.splitlines():
        if (m := LOG_TIME.match(line)) is not None:
            t = datetime.fromisoformat(m.group(1) + "+00:00").timestamp()
            if t >= since:
                out.append((t, line))
    return out


def victim_process(up: MarbleUp, victim: str) -> psutil.Process:
    return psutil.Process(up.proc.pid) if victim == "supervisor" else up.child(victim)


def hang(tmp_path, rate_hz: float, victim: str, *extra: str) -> Hang:
    h = Hang(victim, rate_hz)
    up = MarbleUp(tmp_path, "--scenario", "soak", "--duration", "600", "--rate", str(rate_hz), *extra)
    try:
        up.wait_ready()
        with tap(up.endpoint) as t:
            h.states = t.record(keys.state(ROBOT), LooseState)
            h.deadline = t.record(keys.deadline(ROBOT), T.DeadlineReport)
            h.invaders = t.record(keys.invaders(ROBOT), T.Invaders)
            assert eventually(lambda: any(speed(s.v) > MOVING_MPS for s in h.states.since(time.monotonic() - 0.5)),
                              30.0), "the arm never started moving"
            time.sleep(2.0)  # mid-motion, past the loop's first seconds
            p = victim_process(up, victim)
            h.w_stop = time.time()
            p.send_signal(signal.SIGSTOP)
            time.sleep(STOP_S)
            h.w_cont = time.time()
            with contextlib.suppress(psutil.NoSuchProcess):
                if p.status() != psutil.STATUS_ZOMBIE:
                    p.send_signal(signal.SIGCONT)
                    h.resumed = True
            if not h.resumed:  # killed meanwhile: its replacement is ready (a dashboard takes seconds to start)
                assert eventually(lambda: f"{victim} is back" in up.output(), 30.0), f"{victim} was never replaced"
            settled = time.monotonic() + 20.0  # the arm moving again under a command, after the outage
            assert eventually(lambda: h.states.first_stamped_after(
                max(h.w_cont, h.w_stop + GRACE_S + 2.0), lambda s: s.cmd_seq >= 0 and speed(s.v) > MOVING_MPS)
                is not None, settled - time.monotonic()), f"the arm never moved again after {victim} hung"
            with tap(up.endpoint) as fresh:  # a session that knows only the router: is everyone reachable again?
                if eventually(lambda: {k for k, a in fresh.alive.items() if a} >= set(SERVICES), 15.0):
                    h.every_token_back_s = time.time() - h.w_cont
            time.sleep(1.0)
        h.log = wall_lines(up.output(), h.w_stop)
        for t_line, line in h.log:
            print(f"+{t_line - h.w_stop:.3f} s: {line}")
        h.report, _ = up.stop()
    finally:
        up.close()
    return h


def measured(h: Hang, **figures: float | None) -> None:
    r = h.report
    h.figures = {k: None if v is None else round(v, 3) for k, v in figures.items()}
    print(f"hung {h.victim} at {h.rate_hz:g} Hz:", json.dumps({
        **h.figures, "resumed": h.resumed, "restarts": r["restarts_by_service"], "recovery_s": r["recovery_s"],
        "safe_stops": r["safe_stops"], "collisions": r["collisions"],
        "speed_bound_violations": r["speed_bound_violations"], "braked_periods": r["braked_periods"],
        "every_token_back_after_cont_s": h.every_token_back_s}))


def assert_arm_safe(h: Hang) -> None:
    r = h.report
    assert r["collisions"] == 0, f"no collision the arm moved into while {h.victim} hung"
    assert r["speed_bound_violations"] == 0, \
        f"nothing moved faster than the energy bound of its command: {r['speed_bound_violation_first']}"
    assert h.every_token_back_s is not None, "afterwards every service is reachable through the router again"


def assert_silence_said(h: Hang) -> float:
    silent = h.said(f"{h.victim} silent for")
    # (its last health message went out up to 0.1 s before the SIGSTOP)
    assert silent is not None and SILENT_S - 0.15 <= silent <= DETECT_S, \
        f"marble up said {h.victim} silent within {DETECT_S} s of the SIGSTOP: {silent} s"
    return silent


def assert_lease_detected_and_replaced(h: Hang) -> tuple[float, float, float, float]:
    """marble up said the silence within the bound, saw the token go with the lease, killed the child a grace
    later, and its replacement is back."""
    silent = assert_silence_said(h)
    seen = h.said(f"{h.victim} lost its liveliness token but still runs")
    assert seen is not None and 0.7 * LEASE_S <= seen <= LEASE_S + 0.5, \
        f"marble up saw {h.victim}'s lease ({LEASE_S} s) expire: {seen} s after the SIGSTOP"
    killed = h.said(f"{h.victim} lost its liveliness token {GRACE_S:g} s ago but still runs: hung; killing it")
    assert killed is not None and seen + GRACE_S <= killed + 0.05 <= seen + GRACE_S + 0.5, \
        f"killed {GRACE_S} s after it was seen gone: seen {seen} s, killed {killed} s"
    back = h.said(f"{h.victim} is back")
    assert back is not None and not h.resumed, f"{h.victim} was replaced, not resumed"
    assert h.report["restarts_by_service"] == {h.victim: 1}, f"only {h.victim} restarted, once"
    assert h.said(f"{h.victim} speaks again") is not None, "and its replacement is heard again"
    return silent, seen, killed, back


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_a_hung_axis_worker_is_braked_by_the_plant_at_once_stopped_safely_and_replaced(tmp_path, rt_rate, axis):
    h = hang(tmp_path, rt_rate, f"axis{axis}")
    before = h.report_before()
    braking = next((r for r in h.deadline.messages() if r.stamp_s > h.w_stop and r.brake[axis] > before.brake[axis]),
                   None)
    assert braking is not None, f"the plant braked axis{axis}"
    braked_s = braking.stamp_s - h.w_stop  # its deadline report (10 Hz): an upper bound
    assert braked_s <= DETECT_S, f"the plant's deadline monitor braked the silent axis within {DETECT_S} s: {braked_s}"
    safe = h.said("safe stop")
    assert safe is not None and safe <= DETECT_S, f"the supervisor stopped safely within {DETECT_S} s: {safe}"
    silent, seen, killed, back = assert_lease_detected_and_replaced(h)
    killed_report = next(r for r in h.deadline.messages() if r.stamp_s > h.w_stop + killed)
    down = killed_report.missing[axis] - before.missing[axis]
    assert down > 0.8 * killed * h.rate_hz, f"the plant went on stepping without axis{axis} ({down} periods missed)"
    assert killed_report.brake[axis] - before.brake[axis] >= down - 10, "and braked it from the second one on"
    moving = h.first_state(back, lambda s: s.cmd_seq >= 0 and speed(s.v) > MOVING_MPS)
    measured(h, braked_s=braked_s, safe_stop_s=safe, silent_s=silent, lease_seen_s=seen, killed_s=killed, back_s=back,
             resuming_s=h.said("resuming"), moving_s=moving)
    assert_arm_safe(h)


def test_a_hung_plant_freezes_the_arm_is_seen_by_its_lease_and_replaced(tmp_path, rt_rate):
    h = hang(tmp_path, rt_rate, "plant")
    silent, seen, killed, back = assert_lease_detected_and_replaced(h)
    frozen = [s for s in h.states.messages() if h.w_stop + 0.05 < s.stamp_s < h.w_stop + killed]
    assert not frozen, "a stopped plant publishes nothing: the (simulated) arm does not move"
    new = h.first_state(0.0, lambda s: s.t_s < 1.0)  # the old plant had run for longer
    commanded = h.first_state(0.0, lambda s: s.t_s < 1.0 and s.cmd_seq >= 0)
    assert new is not None and commanded is not None and commanded - back < 2.0, \
        f"the new plant (from t = 0) is commanded at once: its first state {new} s, commanded {commanded} s"
    moving = h.first_state(back, lambda s: s.cmd_seq >= 0 and speed(s.v) > MOVING_MPS)
    measured(h, silent_s=silent, lease_seen_s=seen, killed_s=killed, back_s=back, first_state_s=new,
             commanded_s=commanded,
             moving_s=moving)
    assert_arm_safe(h)


def assert_loop_went_on(h: Hang, what: str) -> int:
    """The plant kept its period through the hang, its axes braked only briefly; returns the most braked periods."""
    before = h.report_before()
    after = next(r for r in h.deadline.messages() if r.stamp_s > h.w_cont)
    cycles = after.cycles - before.cycles
    assert cycles > 0.9 * STOP_S * h.rate_hz, f"{what} ({cycles} cycles)"
    braked = max(b - a for a, b in zip(before.brake, after.brake, strict=True))
    # The one disturbance: as each peer's lease of the hung one expires, the loop stalls for a few periods (the
    # braked burst measured 10-30 ms of every axis); anything near a tenth of the outage would be more than that.
    assert braked < 0.1 * STOP_S * h.rate_hz, f"the axes were braked only briefly ({braked} periods)"
    return braked


@pytest.mark.parametrize("victim,extra", [("perception", ()), ("dashboard", ("--dashboard",))])
def test_a_hung_perception_or_dashboard_is_seen_by_its_lease_and_replaced_while_the_loop_goes_on(
        tmp_path, rt_rate, victim, extra):
    h = hang(tmp_path, rt_rate, victim, *extra)
    silent, seen, killed, back = assert_lease_detected_and_replaced(h)
    braked = assert_loop_went_on(h, f"the loop kept its period while {victim} hung")
    assert h.in_force(0.5, STOP_S) > 0.9, "the supervisor's commands stayed in force through the hang"
    fresh = h.invaders.first_stamped_after(h.w_stop + back) if victim == "perception" else None
    assert victim != "perception" or fresh is not None, "the new perception publishes invaders"
    moving = h.first_state(back, lambda s: s.cmd_seq >= 0 and speed(s.v) > MOVING_MPS)
    measured(h, silent_s=silent, lease_seen_s=seen, killed_s=killed, back_s=back, braked_periods=float(braked),
             safe_stop_s=h.said("safe stop"), moving_s=moving)
    assert_arm_safe(h)


def test_a_hung_router_stops_nothing_the_peers_carry_the_loop_and_it_resumes(tmp_path, rt_rate):
    h = hang(tmp_path, rt_rate, "router")
    assert h.said("router silent for") is None, "the router sends no health: nobody awaits it"
    assert h.resumed and h.report["restarts"] == 0, "no token, no kill: the router resumes, nothing restarts"
    braked = assert_loop_went_on(h, "the peers' direct links carried the loop")
    assert h.in_force(0.5, STOP_S) > 0.9, "the supervisor's commands reached the axes through the hang"
    measured(h, braked_periods=float(braked), safe_stop_s=h.said("safe stop"),
             every_token_back_s=h.every_token_back_s)
    assert_arm_safe(h)


def test_a_hung_supervisor_lets_its_commands_expire_the_axes_hold_and_it_resumes(tmp_path, rt_rate):
    h = hang(tmp_path, rt_rate, "supervisor")
    holding = h.first_state(0.0, lambda s: s.cmd_seq == -1)
    assert holding is not None and holding <= DETECT_S, \
        f"the last command expired (ttl 0.25 s) and every axis holds within {DETECT_S} s: {holding}"
    held = [s for s in h.states.messages() if h.w_stop + 0.5 <= s.stamp_s < h.w_cont]
    assert len(held) > 50 and all(s.cmd_seq == -1 for s in held), "held until the supervisor came back"
    assert max(speed(s.v) for s in held if s.stamp_s > h.w_stop + 2.0) < MOVING_MPS, "holding brings the arm to rest"
    assert h.resumed and h.report["restarts"] == 0, "marble up itself resumed, and killed no child for its pause"
    assert h.said("silent for") is None, "its own pause is not the others' silence"
    commanded = h.first_state(STOP_S, lambda s: s.cmd_seq >= 0)
    moving = h.first_state(STOP_S, lambda s: s.cmd_seq >= 0 and speed(s.v) > MOVING_MPS)
    assert commanded is not None and commanded - STOP_S < 2.0, f"it commands again at once: {commanded} s"
    measured(h, holding_s=holding, commanded_s=commanded, safe_stop_s=h.said("safe stop"), moving_s=moving)
    assert_arm_safe(h)
