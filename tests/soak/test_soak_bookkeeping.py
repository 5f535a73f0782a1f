"""The soak's bookkeeping without processes: incarnations, fault windows, growth fits, acknowledgements, verdicts."""

import itertools
import math

import pytest

from marble.messages import types as T
from marble.tools import soak
from marble.tools.soak.run import plan_faults


def report(cycles: int, missed: int, t_s: float, on_time=None, p99=500.0, overruns=0) -> T.DeadlineReport:
    ok = on_time or (cycles - missed,) * 3
    return T.DeadlineReport(stamp_s=0.0, t_s=t_s, rate_hz=1000.0, clock="realtime", cycles=cycles,
                            on_time=ok, late=(0, 0, 0), missing=(0, 0, 0), brake=(0, 0, 0), overruns=overruns,
                            cycles_missed=missed, latency_us=T.Latency(p50=300.0, p99=p99),
                            latency_total_us=T.Latency(p50=300.0, p99=p99, p999=p99 + 100, max=p99 + 200))


def state(cmd_seq: int, x=(0.5, 0.0, 0.7), t_s=0.0) -> T.PlantState:
    z = (0.0, 0.0, 0.0)
    return T.PlantState(seq=0, t_s=t_s, stamp_s=0.0, q=z, qd=z, x=x, v=z, cmd_seq=cmd_seq)


def test_service_names_come_from_the_module_argument():
    assert soak.service_name(["python", "-u", "-m", "marble.services.axis", "--axis", "2", "--robot", "a"]) == "axis2"
    assert soak.service_name(["python", "-u", "-m", "marble.services.plant", "--rate", "1000"]) == "plant"
    assert soak.service_name(["python", "-m", "marble", "up"]) == "supervisor"
    assert soak.service_name(["bash", "-c", "true"]) is None, "processes that are not services are not sampled"


def test_counts_are_summed_over_plant_restarts():
    s = soak.DeadlineSeries()
    s.add(1.0, report(1000, 10, 1.0))
    s.add(2.0, report(2000, 20, 2.0))  # plant killed after this one
    s.add(3.0, report(500, 5, 0.5))  # the restarted plant counts from zero
    s.add(3.5, report(1000, 7, 1.0))
    assert len(s.last) == 2, "a drop in the cycle count is a new plant process"
    assert s.cycles == 3000 and s.cycles_missed == 27, "cumulative counts add up across processes"
    assert s.sim_s == pytest.approx(3.0), "simulated time is the sum of both processes' time"
    assert s.per_axis("missed") == {"axis0": 27, "axis1": 27, "axis2": 27}


def test_latency_over_several_plant_processes_keeps_the_worst_tail():
    s = soak.DeadlineSeries()
    s.add(1.0, report(3000, 0, 3.0, p99=400.0))
    s.add(2.0, report(1000, 0, 1.0, p99=900.0))
    lat = s.latency_total()
    assert lat["p99"] == 900.0 and lat["max"] == 1100.0, "the tail is the worst process's, never averaged away"


def test_misses_inside_a_fault_window_are_left_out_of_the_outside_rate():
    s = soak.DeadlineSeries()
    for k in range(1, 11):  # 100 cycles per 0.1 s report; 50 missed in the report at 0.5 s only
        s.add(k * 0.1, report(100 * k, 50 if k >= 5 else 0, k * 0.1))
    inside, _ = s.miss_rate_outside([])
    outside, counted = s.miss_rate_outside([(0.42, 0.48)])
    assert inside == pytest.approx(50 / 1000)
    assert outside == 0.0 and counted == 900, "the interval (0.4, 0.5] overlaps the window and is not counted"


def test_linear_fit_finds_a_steady_leak_and_ignores_a_late_step_less_than_end_minus_start():
    t = [60.0 * i for i in range(61)]  # one hour, one sample a minute
    leak = [100.0 + 10.0 * ti / 3600 + (0.3 if i % 2 else -0.3) for i, ti in enumerate(t)]
    slope, se = soak.linear_growth(t, leak)
    assert slope * 3600 == pytest.approx(10.0, abs=0.5), "a 10 MB/h leak reads as 10 MB/h despite noise"
    assert se * 3600 < 1.0
    step = [100.0 + (4.0 if ti > 3500 else 0.0) for ti in t]  # one 4 MB allocation in the last two minutes
    slope, _ = soak.linear_growth(t, step)
    assert slope * 3600 < 0.5 * (step[-1] - step[0]), "a late one-off allocation is not read as a 4 MB/h leak"


def test_growth_is_fitted_on_the_longest_lived_process_after_its_warm_up():
    log = soak.ResourceLog()
    mb = int(soak.MB)
    for i in range(20):  # pid 1: allocates 50 MB in its first 10 s, then flat
        log.add(float(i * 10), "plant", 1, (50 + min(i, 1) * 50) * mb, float(i))
    for i in range(3):  # pid 2: a short-lived restart that grows fast
        log.add(200.0 + i, "plant", 2, (60 + 10 * i) * mb, float(i))
    s = log.summary(warmup_s=10.0)["plant"]
    assert s["processes"] == 2
    assert s["rss_growth_mb_per_h"] == pytest.approx(0.0, abs=1e-6), "warm-up and the short restart are left out"
    assert s["rss_start_mb"] == 50.0 and s["rss_end_mb"] == 80.0
    assert s["cpu_start_pct"] == pytest.approx(10.0), "1 s of CPU per 10 s sample is 10 % of a core"
    assert s["cpu_end_pct"] == pytest.approx(100.0), "the restarted process is busy"
    assert s["cpu_mean_pct"] == pytest.approx(100 * 21 / 192, abs=0.05), "CPU seconds over wall seconds, both runs"


def test_acknowledgements_count_distinct_echoed_commands_and_gaps():
    ob = soak.Observer()
    for seq in (-1, 1, 1, 2, 3, 3, 6, 7):
        ob.on_state(0.0, state(seq))
    assert ob.acknowledged == 5, "seqs 1, 2, 3, 6, 7 were echoed; -1 (none yet) is not a command"
    assert ob.gaps == [(0.0, 2)], "4 and 5 were never seen"


def test_clearance_and_collisions_are_counted_from_states_and_invaders():
    ob = soak.Observer()
    inv = T.Invader(id=1, position=(0.5, 0.0, 0.7), radius=0.05)
    ob.on_invaders(T.Invaders(seq=0, stamp_s=0.0, invaders=[inv]))
    for k, x in enumerate((0.7, 0.52, 0.51, 0.7, 0.53)):
        ob.on_state(0.1 * k, state(-1, (x, 0.0, 0.7)))
    assert ob.collisions == 2, "two separate entries into the invader"
    assert ob.min_clearance == pytest.approx(-0.04)
    assert min(ob.clearance.values()) == pytest.approx(-0.04)


def test_a_restarted_plant_is_not_judged_against_the_invaders_of_the_previous_plants_clock():
    # the old plant ran 421 s; an invader then sat where the new plant starts (its q0 end-point, at t = 0)
    inv = T.Invader(id=1, position=(0.5, 0.0, 0.7), radius=0.05, velocity=(0.1, 0.0, 0.0))
    ob = soak.Observer()
    ob.on_invaders(T.Invaders(seq=9, stamp_s=0.0, t_s=421.0, invaders=[inv]))
    ob.on_state(1.0, state(-1, (0.5, 0.0, 0.7), t_s=0.01))
    assert ob.collisions == 0 and ob.min_clearance == math.inf, "another clock's invaders say nothing of this state"
    ob.on_state(1.1, state(-1, (0.5, 0.0, 0.7), t_s=420.99))
    assert ob.collisions == 1, "a state of the same clock inside the invader is a collision"
    # perception down: the invaders get older than the state; they are still judged, moved on by their velocity
    ob = soak.Observer()
    ob.on_invaders(T.Invaders(seq=9, stamp_s=0.0, t_s=421.0, invaders=[inv]))
    ob.on_state(2.0, state(-1, (0.56, 0.0, 0.7), t_s=421.6))
    assert ob.collisions == 1 and ob.min_clearance == pytest.approx(-0.05)


def test_rejections_are_summed_over_restarts_of_a_service():
    book = soak.HealthBook()
    for n in (0, 3, 5, 1, 2):  # the service restarted after 5
        book.add(T.Health(service="axis0", stamp_s=0.0, status="ok", rejected=n))
    assert book.rejected() == {"axis0": 7}


def minimal_report(**over) -> dict:
    r = {"marble_up_exit_code": 0, "duration_s": 20.0, "config": {"duration_s": 20.0, "faults": False},
         "miss_rate": 0.0005, "miss_rate_outside_faults": 0.0005, "collisions": 0,
         "services": {"plant": {"rss_growth_mb_per_h": 30.0, "rss_fit_window_s": 10.0, "rss_start_mb": 70.0,
                                "rss_end_mb": 71.0}},
         "cycle_latency_us": {"p50": 300.0, "p99": 600.0}, "targets_reached": 3, "rejected_messages": 0,
         "ack_ratio": 0.99, "commands_acknowledged": 99, "commands_sent": 100, "safe_stops": 0, "faults": []}
    r.update(over)
    return r


def test_a_failed_threshold_is_named_with_its_option():
    checks = soak.evaluate(minimal_report(miss_rate=0.01), soak.Thresholds(), faults=False)
    failed = [c for c in checks if not c.passed]
    assert [c.name for c in failed] == ["miss rate"], "only the miss rate is beyond its threshold"
    text = soak.verdict_text(checks)
    assert text.startswith("soak FAILED") and "--max-miss-rate" in text.splitlines()[0]


def test_the_plants_late_ticks_are_judged_beside_the_misses():
    """A stall the plant catches up from spares the axes the blame, not the verdict: its late ticks have their own
    threshold. A report from before the figure existed is judged without it."""
    stalls = {"plant_overruns": 250, "seconds_with_overruns": 1, "cycles_missed_in_them": 0, "share_of_missed": None}
    checks = soak.evaluate(minimal_report(cycles=100_000, plant_stalls=stalls), soak.Thresholds(), faults=False)
    failed = [c for c in checks if not c.passed]
    assert [(c.name, c.value) for c in failed] == [("plant overruns", 0.0025)]
    assert "--max-overrun-rate" in soak.verdict_text(checks).splitlines()[0]
    ok = soak.evaluate(minimal_report(cycles=1_000_000, plant_stalls=stalls), soak.Thresholds(), faults=False)
    assert all(c.passed for c in ok), "250 late ticks in a million are within 0.1 %"
    assert "plant overruns" not in {c.name for c in soak.evaluate(minimal_report(cycles=100_000),
                                                                   soak.Thresholds(), faults=False)}


def test_rss_growth_over_a_short_fit_is_reported_but_not_judged():
    checks = {c.name: c for c in soak.evaluate(minimal_report(), soak.Thresholds(), faults=False)}
    growth = checks["RSS growth (worst process)"]
    assert growth.passed and not growth.judged, "10 s of samples say nothing about MB per hour"
    long_enough = soak.Thresholds(min_rss_window_s=5.0)
    checks = {c.name: c for c in soak.evaluate(minimal_report(), long_enough, faults=False)}
    assert not checks["RSS growth (worst process)"].passed, "30 MB/h over a long enough fit fails the 5 MB/h limit"
    assert "plant" in checks["RSS growth (worst process)"].detail, "the verdict says which process grows"


def test_a_gross_increase_fails_at_any_run_length():
    services = {"plant": {"rss_growth_mb_per_h": 3000.0, "rss_fit_window_s": 10.0, "rss_start_mb": 70.0,
                          "rss_end_mb": 80.0},
                "axis1": {"rss_growth_mb_per_h": 9000.0, "rss_fit_window_s": 10.0, "rss_start_mb": 50.0,
                          "rss_end_mb": 90.0}}
    checks = {c.name: c for c in soak.evaluate(minimal_report(services=services), soak.Thresholds(), faults=False)}
    inc = checks["RSS increase (worst process)"]
    assert not inc.passed and inc.value == 40.0 and "axis1" in inc.detail, "40 MB more at the end is a leak"


def test_with_faults_the_outside_rate_is_judged_and_every_fault_must_recover():
    faults = [{"t_s": 5.0, "service": "axis1", "recovered_s": 0.8},
              {"t_s": 9.0, "service": "plant", "recovered_s": None}]
    r = minimal_report(miss_rate=0.05, faults=faults, config={"duration_s": 20.0, "faults": True})
    checks = {c.name: c for c in soak.evaluate(r, soak.Thresholds(), faults=True)}
    assert checks["miss rate outside fault windows"].passed, "misses while a killed axis is down are expected"
    rec = checks["every injected fault recovered"]
    assert not rec.passed and "plant at 9 s" in rec.detail


def test_fault_plan_is_seeded_spread_and_covers_every_kind():
    plan = plan_faults(120.0, 30.0, ["axis", "perception", "plant", "router"], seed=7)
    assert plan == plan_faults(120.0, 30.0, ["axis", "perception", "plant", "router"], seed=7), "reproducible"
    assert len(plan) == 4
    times = [t for t, _ in plan]
    assert times == sorted(times) and times[0] >= 12.0 and times[-1] <= 96.0, "within 10-80 % of the run"
    assert min(b - a for a, b in itertools.pairwise(times)) > 0.4 * 0.7 * 120 / 4 - 1e-9
    kinds = {"axis" if s.startswith("axis") else s for _, s in plan}
    assert kinds == {"axis", "perception", "plant", "router"}
    assert plan != plan_faults(120.0, 30.0, ["axis", "perception", "plant", "router"], seed=8)


def test_timeline_bins_misses_latency_and_clearance_per_second():
    data = soak.SoakData(t0_wall_s=10.0)
    for k in range(1, 31):  # 3 s of reports, 10 misses in each report of the second second
        data.deadline.add(10.0 + 0.1 * k, report(100 * k, 10 * max(0, min(k, 20) - 10), 0.1 * k))
    data.observer.on_invaders(T.Invaders(seq=0, stamp_s=0.0, invaders=[T.Invader(id=0, position=(0, 0, 0),
                                                                                   radius=0.1)]))
    data.observer.on_state(11.5, state(-1, (0.3, 0.0, 0.0)))
    tl = data.timeline()
    assert tl["t_s"][:3] == [0.0, 1.0, 2.0]
    assert sum(tl["cycles_missed"]) == 100 and tl["cycles_missed"][1] == 90, "misses land in their second"
    assert tl["clearance_m"][1] == pytest.approx(0.2) and tl["clearance_m"][0] is None
    assert not any(isinstance(v, float) and math.isnan(v) for v in tl["latency_p99_us"])


def summarised(host: dict) -> dict:
    """A report with what the summary prints."""
    return minimal_report(host=host, wall_s=20.0, cycles=20000, rate_hz=1000.0, plant_processes=1, cycles_missed=10,
                          deadline_misses={"axis0": 10}, min_clearance_m=0.1,
                          cycle_latency_us={"p50": 300.0, "p99": 600.0, "p999": 700.0, "max": 900.0},
                          services={"plant": {"rss_growth_mb_per_h": 0.1, "cpu_mean_pct": 30.0}})


def test_host_steal_time_is_binned_per_second_and_the_misses_it_explains_are_counted():
    data = soak.SoakData(t0_wall_s=10.0, ticks_per_s=100.0, cpus=2)
    for k in range(1, 31):  # 3 s of reports; 10 misses in each report of the second second
        data.deadline.add(10.0 + 0.1 * k, report(100 * k, 10 * max(0, min(k, 20) - 10), 0.1 * k))
    # one sample a second; the host takes 10 ticks (0.1 s of one CPU) during the second second only
    data.steal = [(10.0, 500), (11.0, 500), (12.0, 510), (13.0, 510)]
    tl = data.timeline()
    assert tl["steal_pct"][:3] == [pytest.approx(0.0), pytest.approx(5.0), pytest.approx(0.0)], \
        "0.1 s of one of two CPUs in a second is 5 %, in the second it was taken in"
    host = data.steal_summary()
    assert host["steal_pct"] == pytest.approx(100 * 10 / 100 / 3.0 / 2)
    assert host["seconds_with_steal"] == 1 and host["seconds"] == 3
    assert host["cycles_missed_in_them"] == 90 and host["share_of_missed"] == pytest.approx(0.9), \
        "90 of the 100 missed cycles fell in the second the host took time"
    assert "90 % of the missed cycles (90) fell in those seconds" in soak.summary_text(summarised(host))


def test_misses_in_the_seconds_the_plant_itself_stalled_are_told_apart():
    """A 150 ms stall of the plant: it catches up tick by tick, each catch-up tick woke late (an overrun) and
    closed before any axis could answer. Those misses are the simulator's, not the axes'; a miss elsewhere is not."""
    data = soak.SoakData(t0_wall_s=10.0)
    total_missed = total_overruns = 0
    for k in range(1, 31):  # 3 s of reports
        stalled = k == 15  # in the second second: 150 missed cycles, each an overrun tick
        total_missed += 150 if stalled else (1 if k == 25 else 0)  # and one ordinary miss in the third second
        total_overruns += 150 if stalled else 0
        data.deadline.add(10.0 + 0.1 * k, report(100 * k, total_missed, 0.1 * k, overruns=total_overruns))
    data.deadline.add(13.5, report(50, 0, 0.05, overruns=0))  # a restarted plant counts from zero again
    tl = data.timeline()
    assert tl["plant_overruns"][:4] == [0.0, 150.0, 0.0, 0.0], "the overruns land in the second they happened"
    stalls = data.stall_summary()
    assert stalls["plant_overruns"] == 150 and stalls["seconds_with_overruns"] == 1
    assert stalls["cycles_missed_in_them"] == 150 and stalls["share_of_missed"] == pytest.approx(150 / 151)
    text = soak.summary_text({**summarised({}), "plant_stalls": stalls})
    assert "late on 150 ticks, in 1 s; 99 % of the missed cycles (150) fell in those seconds" in text
    assert "plant stalls" not in soak.summary_text({**summarised({}), "plant_stalls": soak.SoakData().stall_summary()})


def test_a_run_without_steal_samples_says_nothing_about_the_host():
    host = soak.SoakData().steal_summary()
    assert host["steal_pct"] is None and host["share_of_missed"] is None
    assert "steal" not in soak.summary_text(summarised(host))


def test_steal_ticks_reads_the_eighth_counter_of_the_cpu_line(tmp_path):
    from marble.runtime.service import steal_ticks

    stat = tmp_path / "stat"
    stat.write_text("cpu  1766513 29349 566027 2140728 5841 0 96028 2558 0 0\ncpu0 1 2 3 4 5 6 7 8 9 10\n")
    assert steal_ticks(str(stat)) == 2558
    assert steal_ticks(str(tmp_path / "missing")) == 0, "no /proc/stat (not Linux): unknown, not an error"


def test_the_wake_up_probe_is_kept_per_second_and_shows_when_the_machine_slowed_down():
    data = soak.SoakData(t0_wall_s=0.0)
    for second in range(180):  # 100 round trips a second; from the third minute on, one in ten takes 1 ms
        for i in range(100):
            slow = second >= 120 and i % 10 == 0
            data.hops.add(second + i / 100, 1000.0 if slow else 60.0 + (i % 5))
    probe = data.probe_summary()
    assert probe["probe_round_trips"] == 18000
    assert 60.0 <= probe["probe_rtt_p50_us"] <= 70.0
    assert probe["probe_rtt_p99_us"] == pytest.approx(1005.0), "1 in 30 round trips overall took 1 ms"
    assert probe["probe_p99_by_minute_us"]["first"] == pytest.approx(64.0)
    assert probe["probe_p99_by_minute_us"]["worst"] == pytest.approx(1000.0), "the third minute's p99 is 1 ms"
    text = soak.summary_text(summarised(probe))
    assert "p99 per minute 64 us in the first, 64 best, 1000 worst" in text


def test_the_probe_lands_in_the_seconds_of_the_time_line():
    data = soak.SoakData(t0_wall_s=10.0)
    for k in range(1, 31):
        data.deadline.add(10.0 + 0.1 * k, report(100 * k, 0, 0.1 * k))
    for i in range(300):  # 100 Hz from wall 10 s to 13 s; slow in the second second of the run only
        t = 10.0 + i / 100
        data.hops.add(t, 900.0 if 11.0 <= t < 12.0 else 50.0)
    tl = data.timeline()
    assert tl["probe_rtt_p99_us"][:3] == [50.0, 900.0, 50.0]


def test_probe_round_trips_before_the_loop_started_are_left_out():
    data = soak.SoakData()
    data.add_probe(1.0, 5000.0)  # start-up: no deadline report yet
    data.t0_wall_s = 2.0
    data.add_probe(1.5, 5000.0)  # a sample taken before the first report, added late
    for i in range(100):
        data.add_probe(2.0 + i / 100, 50.0)
    probe = data.probe_summary()
    assert probe["probe_round_trips"] == 100 and probe["probe_rtt_p99_us"] == pytest.approx(55.0)
    assert probe["probe_p99_by_minute_us"]["first"] == 50.0, "the first minute is the loop's first minute"


def test_the_soak_summary_tells_the_link_collisions_marble_up_counted():
    r = {**summarised({}), "link_collisions": 2, "min_link_clearance_m": -0.005}
    assert "2 link collisions (min clearance -5 mm)" in soak.summary_text(r)
    assert "link collisions" not in soak.summary_text(summarised({})), "not said when marble up's report has none"
