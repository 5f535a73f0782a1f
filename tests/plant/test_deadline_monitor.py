"""Deadline monitoring: what each period's axes got is counted (misses, brakes), latencies are reported.

Which fallback an axis gets is decided by the pure cycle (tests/plant/test_plant_cycle.py); the monitor counts it.
"""

from marble.services.plant.cycle import all_effort
from marble.services.plant.deadline import DeadlineMonitor

ON_TIME = ("effort", "effort", "effort")


def on_time_unless(*missing: bool) -> tuple[str, str, str]:
    """Per axis: "effort", or "reuse" where ``missing`` says so."""
    a, b, c = ("reuse" if m else "effort" for m in missing)
    return (a, b, c)


def test_misses_and_brakes_are_counted_per_axis_and_a_period_with_any_miss_is_a_missed_cycle():
    m = DeadlineMonitor()
    m.count_cycle(ON_TIME, 300.0)
    m.count_cycle(("effort", "reuse", "effort"), None)
    m.count_cycle(("effort", "brake", "effort"), None)
    m.count_cycle(("effort", "brake", "brake"), None)
    m.count_cycle(ON_TIME, 310.0)
    assert m.on_time == [5, 2, 4], "an axis is on time in every period it answered"
    assert m.missed == [0, 3, 1], "a reused and a braked period are both misses"
    assert m.brake == [0, 2, 1], "only the braked periods count as brakes"
    assert m.cycles_missed == 3 and m.cycles == 5, "a period with any miss is one missed cycle"
    assert abs(m.miss_rate - 0.6) < 1e-12, "3 missed cycles in 5"


def test_a_period_the_cycle_closed_with_every_effort_counts_as_any_period_with_every_effort():
    """The pure cycle hands the monitor one shared tuple when every axis answered; the monitor's shortcut for it
    counts exactly what its general path counts for an equal tuple."""
    shared, general = DeadlineMonitor(n_axes=7, window=10), DeadlineMonitor(n_axes=7, window=10)
    for i in range(25):
        latency = 100.0 + 7.0 * i
        missing = i in (1, 2, 3)
        shared.count_cycle(("effort", "reuse") + ("effort",) * 5 if missing else all_effort(7), latency)
        general.count_cycle(tuple(["effort", "reuse" if missing else "effort"] + ["effort"] * 5), latency)
    assert shared.report(1.0, 1.0, 1000.0, "realtime") == general.report(1.0, 1.0, 1000.0, "realtime")
    assert shared.on_time == [25, 22, 25, 25, 25, 25, 25] and shared.cycles_missed == 3


def test_report_counts_late_separately_and_gives_latency_percentiles():
    m = DeadlineMonitor(window=100)
    for i in range(1000):
        m.count_cycle(on_time_unless(False, False, i % 100 == 0), float(200 + i % 100))
        if i == 5:
            m.count_overrun()
    m.count_late(2)
    r = m.report(stamp_s=1.0, t_s=1.0, rate_hz=1000.0, clock="realtime")
    assert r.cycles == 1000 and r.overruns == 1 and r.on_time == (1000, 1000, 990)
    assert r.late == (0, 0, 1) and r.missing == (0, 0, 9), "late efforts are not counted as never-arrived"
    assert 240 <= r.latency_us.p50 <= 260 and r.latency_us.max == 299.0, r.latency_us
    assert 245 <= r.latency_total_us.p50 <= 255 and r.latency_total_us.max >= 299.0, r.latency_total_us


def test_window_percentiles_equal_numpys_and_incomplete_cycles_are_left_out():
    import numpy as np

    rng = np.random.default_rng(4)
    m = DeadlineMonitor(window=500)
    lat = rng.gamma(4.0, 80.0, 1700)
    for i, x in enumerate(lat):
        m.count_cycle(on_time_unless(False, False, i % 7 == 0), None if i % 7 == 0 else float(x))
    kept = np.array([x for i, x in enumerate(lat) if i % 7 != 0 and i >= 1700 - 500])
    w = m.window_latency()
    for got, p in ((w.p50, 50), (w.p99, 99), (w.p999, 99.9)):
        assert abs(got - np.percentile(kept, p)) < 1e-9, (p, got, np.percentile(kept, p))
    assert w.max == kept.max()
    t = m.total_latency()
    every = np.array([x for i, x in enumerate(lat) if i % 7 != 0])
    assert abs(t.p50 - np.percentile(every, 50)) <= 5.0 and t.max >= every.max() > t.max - 5.0, "5 us bins"


def test_total_percentiles_equal_those_of_the_full_histogram():
    import numpy as np

    from marble.services.plant.deadline import BIN_US

    rng = np.random.default_rng(5)
    m = DeadlineMonitor()
    lat = np.concatenate([rng.gamma(4.0, 80.0, 20000), rng.uniform(900, 30000, 50)])
    for x in lat:
        m.count_cycle(ON_TIME, float(x))
    bins = np.minimum((lat / BIN_US).astype(int), 19999)
    cdf = np.cumsum(np.bincount(bins, minlength=20000))
    t = m.total_latency()
    for got, p in ((t.p50, 0.5), (t.p99, 0.99), (t.p999, 0.999)):
        assert got == (int(np.searchsorted(cdf, p * len(lat))) + 0.5) * BIN_US, p
