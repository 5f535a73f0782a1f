"""The supervisor's check that every state's speed stays below the energy bound of the command in force."""

import msgspec
import numpy as np
from testkit import arm_state

from marble.messages import types as T
from marble.messages.codec import encode
from marble.runtime.bus import Sample
from marble.services.supervisor import policy
from marble.services.supervisor.monitor import Monitor


def state(seq: int, cmd_seq: int, speed: float) -> Sample:
    st = T.PlantState(seq=seq, t_s=seq * 1e-3, stamp_s=0.0, q=(0.0, 0.3, 0.6), qd=(0.0, 0.0, 0.0),
                      x=(0.6, 0.0, 0.5), v=(speed, 0.0, 0.0), f_contact=(0.0, 0.0, 0.0), f_ext=(0.0, 0.0, 0.0),
                      cmd_seq=cmd_seq, tau=(0.0, 0.0, 0.0))
    return Sample("marble/arm1/observe", encode(st), "application/msgpack", None)


def test_integrator_noise_at_rest_under_a_zero_bound_is_not_a_violation():
    mon = Monitor()
    mon.add_bound(7, 0.0)  # issued at rest at the command's own minimum: no energy, so no speed is allowed
    mon.on_state(state(1, 7, 2e-10))
    mon.on_state(state(2, 7, 6e-4))  # a fallback period's push on an overloaded machine (docker-check: 0.6 mm/s)
    assert mon.bound_violations == 0
    mon.on_state(state(3, 7, 5e-3))
    assert mon.bound_violations == 1, "a real speed under a zero bound is a violation"


def test_a_speed_above_the_bound_of_the_command_in_force_counts_once_per_state():
    mon = Monitor()
    mon.add_bound(1, 0.5)
    mon.add_bound(2, 2.0)
    mon.on_state(state(1, 1, 0.50))  # at the bound: within the discretisation tolerance
    mon.on_state(state(2, 1, 0.60))  # above command 1's bound
    mon.on_state(state(3, 2, 0.60))  # command 2 allows it
    assert mon.bound_violations == 1
    assert abs(mon.min_bound_margin - (0.5 - 0.6)) < 1e-12


def test_the_monitor_keeps_no_per_command_state_beyond_its_bounded_window():
    """An hour at 50 commands/s is 180,000 commands: the monitor's memory must not grow with them (the 1 h soak
    found a set of every acknowledged seq: +8 MB/h in the supervisor)."""
    import tracemalloc

    mon = Monitor()

    def commands(first: int, n: int) -> None:
        for seq in range(first, first + n):
            mon.add_bound(seq, 1.0)
            mon.on_state(state(seq, seq, 0.1))

    tracemalloc.start()
    commands(0, 5000)  # past the bounds window (2000): from here on nothing should accumulate
    before = tracemalloc.take_snapshot()
    commands(5000, 30000)
    grown = sum(s.size_diff for s in tracemalloc.take_snapshot().compare_to(before, "filename"))
    tracemalloc.stop()
    assert grown < 200_000, f"{grown} bytes kept for 30,000 more commands"
    assert len(mon.bounds) <= 2000


def test_a_restarted_plant_is_not_judged_by_the_bounds_of_the_previous_plant():
    """A new plant process starts again at its initial pose: the arm jumped there, an energy source outside the
    field. The axes' command in force was bounded from the old plant's state, so the new plant's first states,
    which echo that command until the next one is taken up, are not held to it; every later command is."""
    mon = Monitor()
    mon.add_bound(40, 0.01)  # issued near rest at the target, just before the plant was killed
    mon.on_state(state(5000, 40, 0.005))
    mon.on_state(state(0, 40, 0.0))  # the new plant, at rest at q0
    mon.on_state(state(1, 40, 0.02))  # the old command pulls it toward its valley from far away
    mon.on_state(state(2, 40, 0.04))
    assert mon.bound_violations == 0
    mon.add_bound(41, 0.5)  # the supervisor's first command for the new plant, bounded from its state
    mon.on_state(state(3, 41, 0.6))
    assert mon.bound_violations == 1, "the new plant's own commands are judged as before"
    assert mon.violations[0]["cmd_seq"] == 41 and mon.violations[0]["state_seq"] == 3


def moving_state(seq: int, cmd_seq: int, q: tuple[float, float, float], qd: tuple[float, float, float]) -> Sample:
    """A consistent state of the R-R-P arm (end-point and its velocity from the joints) under command ``cmd_seq``."""
    st = msgspec.structs.replace(arm_state(seq, q, qd, stamp_s=0.0), cmd_seq=cmd_seq)
    return Sample("marble/arm1/observe", encode(st), "application/msgpack", None)


def test_a_command_planned_from_a_late_state_is_judged_by_the_energy_it_took_effect_with():
    """States that reach the supervisor late (a healed partition delivers them in a burst) make it plan from the
    past: the arm at rest then, its a-priori bound ~0, while the arm moves by the time the axes take the command.
    Passivity bounds the speed from the energy the command took effect with, so that is the bound the arm is held
    to; a state faster than that is still a violation."""
    p = policy.PolicyParams()
    q_rest = (0.0, 0.3, 0.6)
    cmd, planned = policy.reach_command(9, 0.0, p.kin.fk(q_rest), [], np.array(q_rest), np.zeros(3), p)
    assert planned < 1e-3, "planned at rest at its own target: no energy, so a bound of ~0"
    mon = Monitor()
    mon.add_bound(9, planned, policy.command_bound_from(cmd, p))
    moving = (0.0, 0.2, 0.0)  # rad/s of the shoulder: the arm moves when the command takes effect
    mon.on_state(moving_state(100, 8, q_rest, moving))  # the last state under the previous command
    mon.on_state(moving_state(101, 9, q_rest, moving))  # the first under this one: the same energy, damped from here
    assert mon.bound_violations == 0, mon.violations
    took_effect = policy.command_bound(cmd, np.array(q_rest), np.array(moving), p)
    assert took_effect > 10 * planned + 1e-3, "the energy it took effect with allows the speed it moves at"
    mon.on_state(moving_state(102, 9, q_rest, (0.0, 0.4, 0.0)))  # twice as fast: four times the energy it took
    assert mon.bound_violations == 1, "faster than the energy it took effect with allows"
    assert abs(mon.violations[0]["bound_mps"] - took_effect) < 1e-9, mon.violations


def test_a_command_back_after_a_fallback_period_is_still_judged_from_its_own_take_over():
    """A period with a reused or braked effort echoes no command (-1). When the command's efforts come back, the
    energy the fallback added is not forgiven: the bound stays the one from the command's own take-over."""
    p = policy.PolicyParams()
    q = (0.0, 0.3, 0.6)
    cmd, planned = policy.reach_command(9, 0.0, p.kin.fk(q), [], np.array(q), np.zeros(3), p)
    mon = Monitor()
    mon.add_bound(9, planned, policy.command_bound_from(cmd, p))
    slow, fast = (0.0, 0.1, 0.0), (0.0, 0.3, 0.0)
    mon.on_state(moving_state(100, 8, q, slow))
    mon.on_state(moving_state(101, 9, q, slow))  # taken over at this energy
    mon.on_state(moving_state(102, -1, q, fast))  # a fallback period: judged by no command
    mon.on_state(moving_state(103, 9, q, fast))  # back: faster than command 9's take-over allows
    assert mon.bound_violations == 1, mon.violations
