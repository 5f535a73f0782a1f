"""Whole-arm avoidance: an invader that comes at the Panda's elbow (its hand holding its target), or down onto the
paper's arm's boom, meets the hill on the links and is kept out; with the hills on the end-point only (the paper's
rule) the same invader runs into the arm. Closed loop in lockstep without a bus: the plant and the per-axis
steps."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from marble import robot
from marble.core.clearance import segments_clearance
from marble.messages import types as T
from marble.robot.arm import arm_model
from marble.services.axis.step import AxisParams, compile_command, step
from marble.services.plant.model import ArmPlant, default_q0

INVADER_RADIUS, MARGIN = 0.05, 0.14  # the policy's hill: the invader's radius plus its margin


def held_still(model: str, plant: ArmPlant, invader_at: Callable[[float], np.ndarray], whole_arm: bool,
               seconds: float, **command: object) -> float:
    """Closed loop: the arm's hand held where it starts (a stiff spring) under the hill of an invader at
    ``invader_at(t)``; the smallest clearance between any link and the invader."""
    kin = arm_model(model)
    hand = kin.fk(plant.q)
    params = [AxisParams(axis=i, model=model) for i in range(kin.n)]
    for p in params:  # the model's switch (on for every model), off to show what the links' hills do
        object.__setattr__(p, "whole_arm", whole_arm)
    worst = np.inf
    for k in range(int(seconds * 1000)):
        centre = invader_at(k * 1e-3)
        cmd = T.ImpedanceCommand(seq=k, stamp_s=0.0, ttl_s=1.0, x0=tuple(float(v) for v in hand),
                                 stiffness=((600.0, 0, 0), (0, 600.0, 0), (0, 0, 600.0)),
                                 damping=((60.0, 0, 0), (0, 60.0, 0), (0, 0, 60.0)),
                                 fields=[T.Hill(centre=tuple(float(v) for v in centre), height=30.0,
                                                range=INVADER_RADIUS + MARGIN)], **command)
        q, qd = tuple(plant.q.tolist()), tuple(plant.qd.tolist())
        taus = [step(compile_command(cmd, 0.0, p), q, qd, 0.0, p).tau for p in params]
        plant.step(taus)
        worst = min(worst, segments_clearance(kin.link_segments(q), kin.link_radii(), centre[None, :],
                                              np.array([INVADER_RADIUS])))
    return worst


def elbow_run(whole_arm: bool, seconds: float = 3.0) -> float:
    """The smallest clearance between any link and an invader that sweeps through the elbow's place, at 0.1 m/s."""
    r = robot.load("panda")
    q0 = np.array(default_q0(r.description))
    plant = ArmPlant(period_s=1e-3, q0=q0, description=robot.describe("panda"))
    elbow = r.joint_origins(q0)[4]  # joint 4's origin
    start, velocity = elbow + np.array([0.0, 0.35, 0.0]), np.array([0.0, -0.1, 0.0])  # at the elbow from the side
    return held_still("panda", plant, lambda t: start + velocity * t, whole_arm, seconds, posture_damping=2.0)


def test_with_hills_on_the_end_point_only_the_same_invader_runs_into_the_elbow_and_with_them_it_does_not():
    assert elbow_run(whole_arm=False, seconds=3.0) < 0.0, "the hand's hill alone does not protect the elbow"
    assert elbow_run(whole_arm=True, seconds=3.0) > 0.0, "the links' hills do"


STOP_S = 2.2  # the invader comes down from 0.3 m over the boom to 0.08 m, at 0.1 m/s


def boom_run(whole_arm: bool, seconds: float = 4.0) -> float:
    """The paper's arm holding its hand still while an invader comes down at 0.1 m/s and stops 8 cm over the
    middle of its boom (there the boom's capsule would be 1 cm inside it): the smallest clearance between the
    column or the boom and the invader."""
    q0 = np.array([0.0, 0.2, 0.7])
    points = arm_model("rrp").points(q0)  # base, shoulder, hand
    middle = 0.5 * (points[1] + points[2])
    start, velocity = middle + np.array([0.0, 0.0, 0.3]), np.array([0.0, 0.0, -0.1])  # from above the boom
    return held_still("rrp", ArmPlant(period_s=1e-3, q0=q0), lambda t: start + velocity * min(t, STOP_S),
                      whole_arm, seconds)


def test_the_paper_arms_boom_gives_way_to_an_invader_that_comes_down_onto_it():
    assert boom_run(whole_arm=False) < 0.0, "the hand's hill alone does not protect the boom (1 cm inside)"
    assert boom_run(whole_arm=True) > 0.02, "the boom's hill does: it dips away, > 2 cm clear"
