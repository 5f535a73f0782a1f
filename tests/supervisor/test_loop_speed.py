"""How fast the loop ran, as `marble up`'s summary says: the plant's clock against the wall clock over its deadline
reports, not the run's start-up and teardown."""

from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import encode
from marble.runtime.bus import Sample
from marble.services.supervisor.embedded import loop_speed
from marble.services.supervisor.monitor import Monitor


def report(t_s: float, stamp_s: float) -> T.DeadlineReport:
    n = int(t_s * 1000)
    return T.DeadlineReport(stamp_s=stamp_s, t_s=t_s, rate_hz=1000.0, clock="lockstep", cycles=n, on_time=(n,) * 3,
                            late=(0,) * 3, missing=(0,) * 3, brake=(0,) * 3, overruns=0)


def heard(monitor: Monitor, dl: T.DeadlineReport) -> None:
    monitor.on_deadline(Sample(keys.deadline("arm1"), encode(dl), "application/msgpack", None))


def test_the_loop_speed_is_the_plants_clock_over_the_wall_clock_between_its_first_and_last_reports():
    m = Monitor()
    for i in range(201):  # 20 s simulated in 8 s of wall time: 2.5x real time
        heard(m, report(0.1 * i, 1000.0 + 0.04 * i))
    assert m.deadline_first is not None and m.deadline_first.t_s == 0.0
    # the run took 9 s in all: 1 s of start-up and teardown around the loop's 8
    assert abs(loop_speed(m.deadline, m.deadline_first, wall_s=9.0) - 2.5) < 1e-9


def test_a_restarted_plant_starts_the_loop_speed_again_and_a_short_run_falls_back_to_the_whole_wall_time():
    m = Monitor()
    for i in range(50):
        heard(m, report(0.1 * i, 1000.0 + 0.1 * i))
    for i in range(31):  # the plant restarted: its clock starts at 0 again, now at 2x real time
        heard(m, report(0.1 * i, 2000.0 + 0.05 * i))
    assert abs(loop_speed(m.deadline, m.deadline_first, wall_s=100.0) - 2.0) < 1e-9
    short = Monitor()
    heard(short, report(0.0, 1000.0))
    heard(short, report(0.5, 1000.2))
    assert loop_speed(short.deadline, short.deadline_first, wall_s=1.0) == 0.5, "0.5 s simulated in the run's 1 s"
    assert loop_speed(None, None, wall_s=1.0) == 0.0
