"""Perception stub: invaders that move unpredictably (to the arm), published at ~30 Hz of simulated time.

Reads ``marble/<robot>/observe`` (for the simulated clock, so lockstep runs replay the same motion); writes
``marble/<robot>/invaders`` (Invaders) and ``marble/<robot>/health/perception``; liveliness token
``marble/<robot>/alive/perception``.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

from marble import scenarios
from marble.messages import keys
from marble.messages import types as T
from marble.messages.boundary import HotDecoder
from marble.messages.codec import encode
from marble.runtime.bus import Bus, Latest, Sample
from marble.runtime.service import CommonConfig, ServiceShell


@dataclass(frozen=True, slots=True)
class PerceptionConfig:
    common: CommonConfig = field(default_factory=CommonConfig)
    scenario: str = "invaders"
    rate_hz: float = 30.0
    n_random: int | None = None  # override the scenario's number of random invaders
    model: str = "rrp"  # the robot: the scenario is placed where its end-point works


def invaders_message(scenario: scenarios.Scenario, t_s: float, seq: int, stamp_s: float) -> T.Invaders:
    return T.Invaders(
        seq=seq,
        stamp_s=stamp_s,
        t_s=t_s,
        invaders=[
            T.Invader(id=i.id, position=i.position, velocity=i.velocity, radius=i.radius)
            for i in scenario.invaders(t_s)
        ],
    )


def run(config: PerceptionConfig, shell: ServiceShell, stop: threading.Event) -> None:
    import time

    scenario = scenarios.SCENARIOS[config.scenario]
    if config.n_random is not None:
        scenario = scenarios.Scenario(**{**scenario.__dict__, "n_random": config.n_random})
    if config.model != "rrp":
        from marble.robot.arm import arm_model  # pinocchio, for another arm than the paper's

        kin = arm_model(config.model)
        scenario = scenario.placed_for(kin.shoulder, kin.workspace_m())
    latest: Latest[T.PlantState] = Latest()
    decoder = HotDecoder(shell.boundary, T.PlantState)
    period = 1.0 / config.rate_hz
    last_t, seq = -1.0, 0
    due = [-math.inf]  # simulated time of the next publication: the thread sets it, the callback reads it

    def on_observe(sample: Sample) -> None:  # decoded at arrival: every bad sample is reported, not just the last
        st = decoder.decode(sample.key, sample.payload, sample.encoding)
        # the thread is woken only when a publication is due (or the clock went back: a restarted plant), not by
        # every observed state (~100 a second for ~30 publications)
        if st is not None and (st.t_s >= due[0] or st.t_s < due[0] - period):
            latest.put(st)

    sub = shell.bus.subscribe(keys.observe(shell.robot), on_observe, realtime=True)  # microseconds, never blocks
    pub = shell.bus.publisher(keys.invaders(shell.robot))
    try:
        while not stop.is_set():
            state = latest.wait(period)  # wakes with a state a publication is due for, or idles at the rate
            t_sim = last_t if state is None else state.t_s
            if seq == 0 or t_sim >= last_t + period or t_sim < last_t:
                pub.put(encode(invaders_message(scenario, max(t_sim, 0.0), seq, time.time())))
                last_t, seq = t_sim, seq + 1
                due[0] = last_t + period
    finally:
        sub.close()


def main(config: PerceptionConfig, bus: Bus | None = None) -> int:
    with ServiceShell(config.common, "perception", bus) as shell:
        thread = threading.Thread(target=run, args=(config, shell, shell.stop), daemon=True)
        thread.start()
        shell.announce(f"scenario {config.scenario}")
        try:
            shell.run_until_stopped(lambda: ("ok", f"scenario {config.scenario}", {}))
        finally:
            shell.stop.set()
            thread.join(timeout=2.0)
    return 0
