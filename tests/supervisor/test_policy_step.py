"""The supervisor's pure policy step, driven directly: no bus, no clock, the state passed in and handed back."""

from __future__ import annotations

import dataclasses
import math

import msgspec
import numpy as np
import pytest
from testkit import arm_state

from marble.core import arm
from marble.messages import types as T
from marble.messages.codec import Decoder, encode
from marble.messages.validate import Envelope
from marble.services.supervisor import SupervisorConfig
from marble.services.supervisor.policy import PolicyParams, reach_command
from marble.services.supervisor.step import STALE_STATE_S, StepInputs, StepOutput, SupervisorState, step
from marble.services.supervisor.supervisor import step_params

Q = (0.0, 0.3, 0.6)
X = tuple(arm.forward_kinematics(np.asarray(Q)).tolist())
PERIOD_S = 0.02
TICK_S = 0.025  # states a little more than a command period apart: each one is commanded
WALL_S = 1.7e9  # wall clock of the run (s since the epoch); commands are stamped with it


def params(**over: object):  # type: ignore[no-untyped-def]
    """The step's parameters as ``marble up`` builds them, with the arm's rest pose as the first target."""
    p = step_params(SupervisorConfig(scenario="free", spawn=False))
    return dataclasses.replace(p, **{"targets": (X, (0.55, 0.3, 0.7)), **over})


def deadline(brake: tuple[int, int, int], t_s: float = 0.0) -> T.DeadlineReport:
    return T.DeadlineReport(stamp_s=WALL_S, t_s=t_s, rate_hz=1000.0, clock="realtime", cycles=int(t_s * 1000),
                            on_time=(0, 0, 0), late=(0, 0, 0), missing=(0, 0, 0), brake=brake, overruns=0)


class Run:
    """The step fed one plant state per call, its state carried over like the shell carries it."""

    def __init__(self, p=None, task: T.TaskCommand | None = None) -> None:  # type: ignore[no-untyped-def]
        self.p = p if p is not None else params()
        self.state = SupervisorState()
        self.task = task
        self.deadline: T.DeadlineReport | None = None
        self.invaders: T.Invaders | None = None
        self.wall_s = WALL_S  # steady and epoch wall clocks move together here

    def at(self, t_s: float, q: T.Vec3 = Q, qd: T.Vec3 = (0.0, 0.0, 0.0),
           f_contact: T.Vec3 = (0.0, 0.0, 0.0), wall_s: float | None = None,
           late_s: float = 0.0) -> StepOutput:
        """The state of simulated time ``t_s``, observed ``late_s`` after the plant stamped it."""
        if wall_s is not None:
            self.wall_s = wall_s
        st = arm_state(round(t_s * 1000), q=q, qd=qd, t_s=t_s, f_contact=f_contact,  # type: ignore[arg-type]
                       stamp_s=self.wall_s - late_s)
        inputs = StepInputs(st, self.invaders, self.deadline, self.task, self.wall_s, self.wall_s)
        self.state, out = step(self.state, inputs, self.p)
        return out

    def every_period(self, t0_s: float, t1_s: float, **kw: object) -> list[StepOutput]:
        """One state per ``TICK_S`` from ``t0_s`` up to ``t1_s`` (simulated), the wall clock as fast."""
        n = math.floor((t1_s - t0_s) / TICK_S + 1e-9)
        return [self.at(t0_s + k * TICK_S, wall_s=WALL_S + t0_s + k * TICK_S, **kw)  # type: ignore[arg-type]
                for k in range(n + 1)]


def test_an_arm_at_rest_on_its_target_for_the_settle_time_reaches_it_and_the_valley_moves_on():
    run = Run()
    p = run.p
    run.every_period(0.0, p.settle_time_s - TICK_S)
    assert run.state.target_index == 0 and run.state.targets_reached == 0, \
        f"at rest on the target for less than {p.settle_time_s} s: not reached yet"
    out = run.at(p.settle_time_s + 1e-9)
    assert run.state.targets_reached == 1 and run.state.target_index == 1, \
        f"at rest within {p.reach_tol_m} m for {p.settle_time_s} s of simulated time: reached"
    assert out.command is not None and out.command.label == "reach target 2", out.command
    valley = out.command.fields[0]
    assert isinstance(valley, T.Valley) and valley.centre == p.targets[1], "the valley is at the next target now"
    assert out.events == (), "reaching a target is no event to log"


def test_an_arm_on_its_target_but_moving_faster_than_the_settle_speed_has_not_reached_it():
    run = Run()
    # 0.1 m/s along the slide (joint 2 is prismatic): twice the settle speed
    qd = (0.0, 0.0, 0.1)
    v = float(np.linalg.norm(arm.end_point_velocity(np.asarray(Q), np.asarray(qd))))
    assert v > run.p.settle_speed_mps, f"precondition: the end-point moves at {v:.3f} m/s"
    run.every_period(0.0, 1.0, qd=qd)
    assert run.state.targets_reached == 0 and run.state.settled_since is None, \
        "passing through the target is not reaching it"


def test_a_target_not_reached_within_its_timeout_is_given_up_with_a_message():
    run = Run(params(targets=((0.55, -0.3, 0.7), (0.55, 0.3, 0.7)), target_timeout_s=1.0))
    outs = run.every_period(0.0, 1.0)  # the arm stays put, 0.3 m away from the target
    assert run.state.target_index == 0 and all(o.events == () for o in outs), "up to the timeout: still trying"
    out = run.at(1.0 + TICK_S)
    assert run.state.target_index == 1 and run.state.targets_reached == 0, "given up, not reached"
    assert out.events == ("target 1 not reached in 1.0 s; moving on",), out.events


def test_no_command_goes_out_before_the_command_period_of_simulated_time_has_passed():
    run = Run()
    first = run.at(0.0)
    assert first.command is not None and first.command.seq == 1, "the first state is commanded at once"
    before = run.state
    late_wall = run.at(PERIOD_S - 0.001, wall_s=WALL_S + 5.0)  # 5 s of wall time, 19 ms of simulated time
    assert late_wall.command is None, "the period is simulated time: wall time alone commands nothing"
    assert run.state is before, "a step with nothing due leaves the state as it was"
    due = run.at(PERIOD_S)
    assert due.command is not None and due.command.seq == 2, "20 ms of simulated time later: the next command"
    assert due.command.stamp_s == WALL_S + 5.0, "stamped with the wall clock it is sent at (its TTL counts from it)"
    observed = [1.0 + k * 0.01 for k in range(101)]  # the observe rate: 100 Hz
    sent = [t for t in observed if run.at(t).command is not None]
    gaps_ms = np.diff(sent) * 1000
    assert gaps_ms.min() > PERIOD_S * 1000 - 1e-6, f"never two commands within 20 ms: {gaps_ms.min():.3f} ms"
    assert gaps_ms.max() < PERIOD_S * 1000 + 10 + 1e-6, \
        f"each at the first state 20 ms or more after the last (states 10 ms apart): {gaps_ms.max():.3f} ms"


def test_states_a_link_held_and_delivered_late_in_a_burst_are_not_commanded_from():
    """The axes' host cut off for 2 s, then healed: the supervisor's link delivered 1.3 s of the plant's states
    within 0.1 s. Each 20 ms of their simulated time was commanded, from the braked arm at rest of up to 1.3 s ago,
    while the first of those commands had already set the arm moving: the bounds (~1e-6 m/s, the energy of the arm
    at rest) were beaten by 0.02-0.04 m/s. A command is planned from a current state only."""
    run = Run()
    assert run.at(0.0).command is not None, "a current state is commanded"
    outs = [run.at(0.02 * k, late_s=1.3 - 0.1 * k, wall_s=WALL_S + 1.3 + 0.001 * k) for k in range(1, 11)]
    assert all(o.command is None for o in outs), \
        f"no command from a state observed 0.3-1.2 s after its stamp: {[o.command.seq for o in outs if o.command]}"
    said = [e for o in outs for e in o.events]
    assert len(said) == 1 and "after their stamp" in said[0], f"said once, with why: {said}"
    assert run.state.stale_states == 10, f"every due step counted: {run.state.stale_states}"
    qd = (0.1, 0.0, 0.0)  # the arm moves now (turning at 0.1 rad/s, ~0.06 m/s at the end-point)
    current = run.at(0.22, qd=qd, late_s=0.003)
    speed = float(np.linalg.norm(arm.end_point_velocity(np.asarray(Q), np.asarray(qd))))
    assert current.command is not None and current.command.seq == 2, "the first current state is commanded at once"
    assert current.bound_mps >= speed, \
        f"its bound is from the arm as it is now: {current.bound_mps:.4f} m/s >= {speed:.4f} m/s"
    assert not run.state.stale, "current again"
    late = run.at(0.24, late_s=0.24)
    assert late.command is not None, f"a state {STALE_STATE_S} s old or younger is current (a starved supervisor's)"


def test_a_restarted_plant_is_commanded_at_once_and_its_target_timeout_counts_from_the_restart():
    run = Run(params(targets=((0.55, -0.3, 0.7),)))
    run.every_period(0.0, 20.0)
    seq = run.state.seq
    out = run.at(0.5)  # the new plant's clock, 0.5 s in: behind the last command's 20 s
    assert out.command is not None, "a plant whose clock went back is commanded at once, not in 19.5 s"
    assert out.command.seq == seq + 1, "seqs keep counting up across the restart (the axes take only newer ones)"
    assert run.at(0.5 + 29.9).events == (), "29.9 s after the restart: the target is still being tried"
    assert run.at(0.5 + 30.1).events == ("target 1 not reached in 30.0 s; moving on",), \
        "the 30 s timeout counts from the restart, not from the old plant's clock"


def test_twenty_braked_periods_in_one_deadline_report_stop_safely_and_a_healthy_second_resumes():
    run = Run()
    run.deadline = deadline((0, 3, 0))
    run.at(0.0)  # the first report only sets the baseline: braked periods are counted between reports
    run.deadline = deadline((0, 3 + 19, 0), 0.1)
    assert run.at(0.025).command.label.startswith("reach"), "19 braked periods: not yet a safe stop"  # type: ignore[union-attr]
    run.deadline = deadline((0, 22 + 20, 0), 0.2)
    out = run.at(0.05, wall_s=WALL_S + 0.05)
    assert run.state.safe_mode and run.state.safe_stops == 1, "20 braked periods of axis 1 in one report"
    assert out.events == ("repeated deadline misses (20 braked periods): safe stop",), out.events
    cmd = out.command
    assert cmd is not None and cmd.label == "safe stop" and cmd.stiffness == T.ZERO33, cmd
    b = policy_damping()
    assert cmd.damping == ((b, 0.0, 0.0), (0.0, b, 0.0), (0.0, 0.0, b)), "the safe stop is damping only"
    stays = run.at(0.075, wall_s=WALL_S + 0.05 + 1.0)  # the same report: no new brakes, not healthy long enough
    assert run.state.safe_mode and stays.command.label == "safe stop", "healthy for 1.0 s: not longer yet"  # type: ignore[union-attr]
    out = run.at(0.1, wall_s=WALL_S + 0.05 + 1.01)
    assert not run.state.safe_mode and out.events == ("axes healthy again: resuming",), out.events
    assert out.command is not None and out.command.label.startswith("reach"), "resumed in the same step"
    assert run.state.safe_stops == 1, "one safe stop counted"


def policy_damping() -> float:
    return params().policy.safe_damping_ns_per_m


def test_a_contact_force_above_the_envelopes_limit_stops_safely():
    run = Run(params(envelope=Envelope(max_interface_force_n=50.0)))
    out = run.at(0.0, f_contact=(0.0, 30.0, 40.0))  # 50 N: at the limit, not above
    assert not run.state.safe_mode and out.command.label.startswith("reach")  # type: ignore[union-attr]
    out = run.at(PERIOD_S, f_contact=(0.0, 0.0, 80.0))
    assert run.state.safe_mode and run.state.safe_stops == 1, "80 N against a 50 N limit"
    assert out.events == ("interface force 80.0 N > 50.0 N: safe stop",), out.events
    assert out.command is not None and out.command.label == "safe stop"


def test_a_reach_whose_bound_exceeds_the_speed_limit_pulls_less_hard_and_stays_within_it():
    # the reach from rest to a target 0.3 m away allows ~2 m/s at the valley's full pull (15 N)
    run = Run(params(targets=((0.55, -0.3, 0.7),), envelope=Envelope(max_speed_mps=0.5)))
    outs = run.every_period(0.0, 0.1)
    assert all(o.command is not None and o.command.label.startswith("reach") for o in outs), "no stop: a slower reach"
    assert all(o.bound_mps <= 0.95 * 0.5 for o in outs), "every reach's bound within the first line's limit"
    valleys = [c for o in outs for c in o.command.fields if isinstance(c, T.Valley)]  # type: ignore[union-attr]
    assert valleys and all(v.fmax < 15.0 for v in valleys), "the valley's pull was lowered"
    assert run.state.envelope_refusals == 0


def test_an_own_command_outside_the_envelope_is_replaced_by_a_safe_stop_and_said_once():
    # even the valley's weakest pull (7 % of 15 N) from rest, 0.3 m away, allows more than 0.1 m/s
    run = Run(params(targets=((0.55, -0.3, 0.7),), envelope=Envelope(max_speed_mps=0.1)))
    outs = run.every_period(0.0, 0.1)
    assert all(o.command is not None and o.command.label == "safe stop" for o in outs), "every reach is refused"
    assert run.state.envelope_refusals == len(outs) and run.state.mode == "safe_stop (envelope)"
    said = [e for o in outs for e in o.events]
    assert len(said) == 1 and said[0].startswith("own command outside the envelope, safe stop instead:"), said
    assert all(o.bound_mps <= 0.95 * 0.1 for o in outs), "the stop's own bound is within the first line's limit"
    assert not run.state.safe_mode, "a refusal is no safe mode: the next reach is tried again"


def test_a_hold_task_gives_stiffness_and_damping_with_damping_ratio_0707_per_eigen_axis():
    ftol, xtol = 15.0, 0.01
    q = (0.3, 0.2, 0.6)
    target = tuple(arm.forward_kinematics(np.asarray(q)).tolist())
    task = T.TaskCommand(seq=1, stamp_s=WALL_S, kind="hold", target=target, force_tol_n=ftol,  # type: ignore[arg-type]
                         position_tol_m=xtol)
    run = Run(task=task)
    out = run.at(0.0, q=q)
    cmd = out.command
    assert cmd is not None and cmd.label == "hold" and cmd.x0 == target and cmd.fields == [], cmd
    assert run.state.mode == "hold"
    masses, axes = np.linalg.eigh(arm.end_point_inertia(np.asarray(q)))
    k_mat, b_mat = np.asarray(cmd.stiffness), np.asarray(cmd.damping)
    for i, (m, a) in enumerate(zip(masses, axes.T, strict=True)):
        k, b = float(a @ k_mat @ a), float(a @ b_mat @ a)
        assert k == pytest.approx(ftol / xtol, rel=1e-9), f"k = Ftol/Xtol = 1500 N/m along eigen-axis {i}"
        assert b / (2 * math.sqrt(k * m)) == pytest.approx(1 / math.sqrt(2), rel=1e-6), \
            f"zeta = b / (2 sqrt(k m)) = 0.707 along eigen-axis {i} (m = {m:.3f} kg)"
        assert run.state.choice[f"axis{i}_zeta"] == pytest.approx(1 / math.sqrt(2), rel=1e-6), \
            "the choice is kept for the health figures"
    assert len(set(np.round(masses, 2))) == 3, f"three different eigen-masses here: {masses}"
    assert run.state.targets_reached == 0 and run.state.target_index == 0, "a task leaves the scenario's targets"


def test_reaching_the_last_target_with_until_done_says_the_run_is_done():
    run = Run(params(targets=(X,), until_done=True))
    run.every_period(0.0, run.p.settle_time_s + TICK_S)
    assert run.state.done and run.state.targets_reached == 1, "the only target reached: the run is done"
    looping = Run(params(targets=(X,), loop_targets=True, until_done=True))
    looping.every_period(0.0, looping.p.settle_time_s + TICK_S)
    assert not looping.state.done and looping.state.target_index == 0, "a looping scenario starts again instead"


def test_the_step_returns_a_new_state_and_leaves_the_one_it_was_given_alone():
    before = SupervisorState()
    st = arm_state(0, f_contact=(0.0, 0.0, 500.0), stamp_s=WALL_S)
    after, out = step(before, StepInputs(st, None, None, None, WALL_S, WALL_S), params())
    assert out.command is not None and after.seq == 1 and after.safe_mode
    assert before == SupervisorState(), f"the given state is unchanged: {before}"
    again, out2 = step(before, StepInputs(st, None, None, None, WALL_S, WALL_S), params())
    assert again == after and out2 == out, "the same state and inputs give the same step"


def test_a_stiff_hold_far_from_the_arm_reaches_the_target_first_and_then_holds_it():
    """k = Ftol/Xtol = 1000 N/m at 0.46 m stores ~106 J: far beyond what the speed envelope allows. The task is not
    refused and the arm not stopped: the supervisor reaches toward the target, then holds it with the optimum."""
    q_far, q_near = (0.0, 0.3, 0.6), (0.9, 0.1, 0.45)
    target = tuple(arm.forward_kinematics(np.asarray(q_near)).tolist())
    assert math.dist(target, X) > 0.4, "the target is far from where the arm is"
    task = T.TaskCommand(seq=1, stamp_s=WALL_S, kind="hold", target=target, force_tol_n=10.0,  # type: ignore[arg-type]
                         position_tol_m=0.01)
    run = Run(task=task)
    far = run.at(0.0, q=q_far).command
    assert far is not None and far.label == "reach, then hold" and far.x0 == target, far
    assert any(isinstance(f, T.Valley) and f.centre == target for f in far.fields), "a valley at the task's target"
    assert run.state.mode.startswith("hold (reaching") and run.state.envelope_refusals == 0, run.state
    assert not run.state.safe_mode, "no safe stop: the task is being done"
    near = run.at(1.0, q=q_near).command
    assert near is not None and near.label == "hold" and run.state.mode == "hold", near
    k = np.linalg.eigvalsh(np.asarray(near.stiffness))
    assert k == pytest.approx([1000.0] * 3, rel=1e-9), "at the target: the optimal hold, k = Ftol/Xtol"


def test_with_states_every_10_ms_a_command_goes_out_every_20_ms_of_simulated_time():
    """t_s is a sum of plant periods in floats; 0.02 s after a command may read as 0.019999999 s. That must still
    count as a command period (it read as too early, and half the commands went out 30 ms apart)."""
    run = Run()
    t, times = 0.0, []
    for _ in range(200):
        for _ in range(10):
            t += 0.001  # the plant's clock, summed period by period
        if run.at(t).command is not None:
            times.append(t)
    gaps = np.diff(times)
    assert np.allclose(gaps, 0.02, atol=1e-6), f"gaps between commands: {sorted(set(np.round(gaps, 4)))}"


def test_a_slow_start_of_more_axis_processes_than_cores_says_how_to_group_them():
    """The Panda's seven axis processes saturate two cores (91 % misses at 1 kHz); as 4 + 3 they held 1 kHz there.
    A slow start says so, with the G that fits; an arm of at most two processes a core, or grouped, gets none."""
    from marble.services.supervisor.step import crowded_hint, slow_start

    hint = crowded_hint(7, 1, 2)
    assert "--axes-per-worker 4" in hint and "7 processes on 2 cores" in hint, hint
    assert crowded_hint(6, 1, 2) == "; its 6 axes run in 6 processes on 2 cores: --axes-per-worker 3 serves 3 axes " \
                                    "a process"
    assert crowded_hint(3, 1, 2) == "", "the paper's arm's three processes hold 1 kHz on two cores"
    assert crowded_hint(7, 1, 4) == "" and crowded_hint(7, 4, 2) == "" and crowded_hint(7, 1, None) == ""
    said = slow_start(0.2, 5000, 1000.0, floor_miss=None, crowded=hint)
    assert said is not None and said.endswith(hint) and "marble doctor" in said, said
    said = slow_start(0.05, 5000, 1000.0, floor_miss=0.001, crowded=hint)
    assert said is not None and said.endswith(hint), said
    p = step_params(SupervisorConfig(scenario="free", spawn=False, policy=PolicyParams(model="panda")))
    assert p.crowded == "", "not spawning (compose, several hosts): where the axes run is not known here"


def test_the_loops_first_seconds_far_above_the_machines_floor_are_said_once():
    from marble.services.supervisor.step import START_CYCLES, slow_start

    assert slow_start(0.002, 5000, 1000.0, floor_miss=0.001) is None, "2x the floor: noise"
    said = slow_start(0.05, 5000, 1000.0, floor_miss=0.001)
    assert said is not None and "50x this machine's floor" in said and "--rate auto" in said, said
    assert slow_start(0.005, 5000, 1000.0, floor_miss=None) is None, "unmeasured: under 1 % is not worth a word"
    said = slow_start(0.2, 5000, 1000.0, floor_miss=None)
    assert said is not None and "marble doctor" in said, said
    run = Run()
    run.deadline = msgspec.structs.replace(deadline((0, 0, 0), t_s=1.0), cycles=START_CYCLES // 2, cycles_missed=900)
    assert not run.at(0.0).events, "too few cycles to judge"
    run.deadline = msgspec.structs.replace(deadline((0, 0, 0), t_s=3.0), cycles=START_CYCLES, cycles_missed=900)
    events = run.at(3.0).events
    assert len(events) == 1 and "45.00 % of its first 2000 cycles" in events[0], events
    run.deadline = msgspec.structs.replace(run.deadline, cycles=2 * START_CYCLES, cycles_missed=1800)
    assert not run.at(3.1).events, "said once"


def test_at_a_low_rate_a_report_full_of_braked_periods_stops_safely_too():
    """At 125 Hz a deadline report (every 0.1 s) spans 12 periods: 20 braked periods can never be in one. 40 % of the
    periods between two reports braked is the safe stop there; at 1 kHz the threshold stays 20."""
    run = Run()
    run.deadline = msgspec.structs.replace(deadline((0, 0, 0), 0.0), cycles=0, rate_hz=125.0)
    run.at(0.0)
    run.deadline = msgspec.structs.replace(deadline((0, 4, 0), 0.1), cycles=12, rate_hz=125.0)
    run.at(0.025)
    assert not run.state.safe_mode, "4 of 12 periods braked (33 %): not yet"
    run.deadline = msgspec.structs.replace(deadline((0, 4 + 5, 0), 0.2), cycles=24, rate_hz=125.0)
    out = run.at(0.05)
    assert run.state.safe_mode and out.events == ("repeated deadline misses (5 braked periods): safe stop",), \
        "5 of 12 periods braked (42 %): the safe stop"


@pytest.mark.parametrize("speed", [1.0, 2.0])
def test_a_reach_command_among_invaders_is_plain_numbers_any_msgpack_reader_takes(speed):
    """Hill heights between the envelope's floor and ceiling come from the arm's energy (numpy's floats on the way):
    the command sent must still hold plain numbers (msgspec refuses numpy's), every field alike."""
    p = PolicyParams()
    inv = [T.Invader(id=i, position=(0.45, -0.2 + 0.2 * i, 0.7), radius=0.05) for i in range(3)]
    q, qd = np.array([0.1, 0.35, 0.6]), np.array([0.0, 0.0, speed / 0.6])
    cmd, _ = reach_command(1, WALL_S, (0.6, 0.0, 0.7), inv, q, qd, p)
    heights = [h.height for h in cmd.fields if isinstance(h, T.Hill)]
    assert any(p.hill_min_height_j < h < p.hill_max_height_j for h in heights), f"not at floor or ceiling: {heights}"
    assert all(type(h) is float for h in heights), [type(h) for h in heights]
    assert Decoder(T.ImpedanceCommand).decode(encode(cmd)) == cmd
