"""The supervisor's check that every state's speed stays below the energy bound of the command in force."""

from marble.messages import types as T
from marble.messages.codec import encode
from marble.runtime.bus import Sample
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
    assert mon.bound_violations == 0
    mon.on_state(state(2, 7, 1e-3))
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
