"""The supervisor's clearance and collision count, from the observed states and the invaders."""

import math
import time

from marble.messages import types as T
from marble.messages.codec import encode
from marble.runtime.bus import Sample
from marble.services.supervisor.monitor import Monitor


def state(t_s: float, x: tuple[float, float, float], v: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Sample:
    z = (0.0, 0.0, 0.0)
    st = T.PlantState(seq=int(t_s * 1000), t_s=t_s, stamp_s=0.0, q=z, qd=z, x=x, v=v, cmd_seq=-1)
    return Sample("marble/arm1/observe", encode(st), "application/msgpack", None)


def invaders(t_s: float, x: float, v: float = 0.0) -> Sample:
    inv = T.Invaders(seq=1, stamp_s=time.time(), t_s=t_s,
                     invaders=[T.Invader(id=1, position=(x, 0.0, 0.7), velocity=(v, 0.0, 0.0), radius=0.05)])
    return Sample("marble/arm1/invaders", encode(inv), "application/msgpack", None)


def test_a_restarted_plant_is_not_judged_against_the_invaders_of_the_old_plants_clock():
    mon = Monitor()
    mon.on_invaders(invaders(421.0, 0.5))  # the old plant's world, 421 s in: an invader where the new arm starts
    mon.on_state(state(0.01, (0.5, 0.0, 0.7)))  # the new plant, at its initial pose, t counted from 0 again
    assert mon.collisions == 0 and mon.min_clearance == math.inf
    mon.on_invaders(invaders(0.02, 0.8))  # perception has seen the new plant: its world at t = 0
    mon.on_state(state(0.03, (0.5, 0.0, 0.7)))
    assert mon.collisions == 0 and abs(mon.min_clearance - 0.25) < 1e-9


def test_an_entry_into_an_invader_is_one_collision_also_with_invaders_older_than_the_state():
    mon = Monitor()
    mon.on_invaders(invaders(10.0, 0.4, v=0.1))  # perception down: these get older, and move on at 0.1 m/s
    for t, x in ((10.0, 0.6), (11.0, 0.5), (11.5, 0.5), (12.0, 0.9)):
        mon.on_state(state(t, (x, 0.0, 0.7)))
    assert mon.collisions + mon.collisions_by_invader == 1, "inside at 11.0 s and 11.5 s: one entry"
    assert abs(mon.min_clearance - (-0.05)) < 1e-9


def test_an_arm_moving_into_a_still_invader_is_a_control_failure_and_an_invader_running_into_a_still_arm_is_not():
    mon = Monitor()
    mon.on_invaders(invaders(1.0, 0.5))
    mon.on_state(state(1.0, (0.40, 0.0, 0.7), v=(0.3, 0.0, 0.0)))
    mon.on_state(state(1.1, (0.46, 0.0, 0.7), v=(0.3, 0.0, 0.0)))  # inside, having driven in
    assert (mon.collisions, mon.collisions_by_invader) == (1, 0), "the arm moved into the invader"
    mon.on_state(state(1.2, (0.30, 0.0, 0.7)))  # out again
    mon.on_invaders(invaders(1.3, 0.36, v=-0.5))  # the invader comes at the arm, which is at rest
    mon.on_state(state(1.3, (0.32, 0.0, 0.7)))
    assert (mon.collisions, mon.collisions_by_invader) == (1, 1), "the second entry was the invader's doing"
