"""Clearance to the invaders: the plain-float law and its numpy twin agree; moving invaders are moved on."""

import math
from dataclasses import dataclass

import numpy as np

from marble.core.clearance import (
    OTHER_CLOCK_S,
    clearance,
    clearance_np,
    closing_speeds,
    collision_cause,
    state_clearance,
)


@dataclass(frozen=True)
class Inv:
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    radius: float


@dataclass(frozen=True)
class Invs:
    t_s: float
    invaders: list[Inv]


@dataclass(frozen=True)
class St:
    t_s: float
    x: tuple[float, float, float]


def test_plain_float_clearance_equals_its_numpy_twin():
    rng = np.random.default_rng(11)
    for n in (1, 2, 7):
        c, v, r = rng.uniform(-1, 1, (n, 3)), rng.normal(0, 0.5, (n, 3)), rng.uniform(0.02, 0.2, n)
        invs = [Inv(tuple(c[i]), tuple(v[i]), float(r[i])) for i in range(n)]  # type: ignore[arg-type]
        for _ in range(50):
            x, dt = rng.uniform(-1, 1, 3), float(rng.uniform(0, 0.1))
            assert math.isclose(clearance(tuple(x), invs, dt), clearance_np(x, c, v, r, dt), rel_tol=1e-12,
                                abs_tol=1e-12), f"{n} invaders at {x}, dt {dt}"


def test_clearance_is_the_distance_to_the_surface_negative_inside_and_infinite_without_invaders():
    inv = Inv((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.1)
    assert math.isclose(clearance((0.0, 0.0, 0.0), [inv]), 0.9), "1 m to the centre, 0.1 m radius"
    assert math.isclose(clearance((1.0, 0.05, 0.0), [inv]), -0.05), "inside the invader: negative"
    assert clearance((0.0, 0.0, 0.0), []) == math.inf


def test_an_older_invader_set_is_moved_on_to_the_states_time():
    invs = Invs(t_s=1.0, invaders=[Inv((1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), 0.1)])
    c = state_clearance(St(t_s=1.5, x=(0.0, 0.0, 0.0)), invs)
    assert c is not None and math.isclose(c, 0.4), f"the invader moved 0.5 m toward the arm: clearance {c}"


def test_invaders_of_another_plants_clock_say_nothing_about_a_state():
    invs = Invs(t_s=400.0, invaders=[Inv((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.1)])
    assert state_clearance(St(t_s=400.0 - 2 * OTHER_CLOCK_S, x=(0.0, 0.0, 0.0)), invs) is None
    assert state_clearance(St(t_s=400.0, x=(0.0, 0.0, 0.0)), invs) is not None


@dataclass(frozen=True)
class Moving:
    t_s: float
    x: tuple[float, float, float]
    v: tuple[float, float, float]


def test_closing_speeds_split_the_shrinking_distance_between_the_arm_and_the_invader():
    inv = Inv((1.0, 0.0, 0.0), (-0.3, 0.0, 0.0), 0.1)
    arm, invader = closing_speeds((0.0, 0.0, 0.0), (0.2, 0.5, 0.0), inv)
    assert math.isclose(arm, 0.2) and math.isclose(invader, 0.3), "only the motion along the line between counts"
    assert math.isclose(arm + invader, 0.5), "together: the rate at which the distance shrinks"


def test_an_arm_driven_into_a_still_invader_is_the_arms_collision_and_an_invader_hitting_a_still_arm_is_not():
    still = Invs(t_s=1.0, invaders=[Inv((0.5, 0.0, 0.0), (0.0, 0.0, 0.0), 0.1)])
    moving = Invs(t_s=1.0, invaders=[Inv((0.5, 0.0, 0.0), (-0.4, 0.0, 0.0), 0.1)])
    assert collision_cause(Moving(1.0, (0.41, 0.0, 0.0), (0.3, 0.0, 0.0)), still) == "arm"
    assert collision_cause(Moving(1.0, (0.41, 0.0, 0.0), (0.0, 0.0, 0.0)), moving) == "invader", \
        "a braked arm at rest cannot avoid an invader that runs into it"
    assert collision_cause(Moving(1.0, (0.41, 0.0, 0.0), (-0.1, 0.0, 0.0)), moving) == "invader", \
        "an arm backing away is not the cause"
    assert collision_cause(Moving(1.0, (0.41, 0.0, 0.0), (0.5, 0.0, 0.0)), moving) == "arm", \
        "an arm that closes faster than the invader is"


# --- the whole arm: links as capsules -----------------------------------------------------------------------------


def test_segments_clearance_equals_a_brute_force_sampling_of_points_along_the_links():
    from marble.core.clearance import segments_clearance

    rng = np.random.default_rng(12)
    for k, m in ((1, 1), (3, 2), (6, 4)):
        seg = rng.uniform(-1, 1, (k, 2, 3))
        radii, centres, inv_r = rng.uniform(0.02, 0.08, k), rng.uniform(-1, 1, (m, 3)), rng.uniform(0.02, 0.2, m)
        s = np.linspace(0.0, 1.0, 20001)
        pts = seg[:, None, 0, :] + s[None, :, None] * (seg[:, None, 1, :] - seg[:, None, 0, :])  # (k, S, 3)
        brute = min(float(np.linalg.norm(pts[i] - centres[j], axis=1).min()) - radii[i] - inv_r[j]
                    for i in range(k) for j in range(m))
        got = segments_clearance(seg, radii, centres, inv_r)
        assert got <= brute + 1e-12, "the exact minimum is at most any sampled one"
        assert brute - got < 2e-4, f"and the sampling (step 1e-4 of a link) gets within its resolution: {brute - got}"


def test_segments_clearance_of_a_zero_length_link_is_a_ball_and_without_invaders_infinite():
    from marble.core.clearance import segments_clearance

    seg = np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    got = segments_clearance(seg, np.array([0.1]), np.array([[1.0, 0.0, 0.0]]), np.array([0.2]))
    assert abs(got - 0.7) < 1e-12, "a point link is its ball"
    assert segments_clearance(seg, np.array([0.1]), np.zeros((0, 3)), np.zeros(0)) == math.inf


def test_a_link_entering_an_invader_is_one_collision_however_long_it_stays():
    from marble.core.clearance import LinkCollisionCount

    count = LinkCollisionCount()
    inv = Invs(t_s=1.0, invaders=[Inv((0.5, 0.0, 0.0), (0.0, 0.0, 0.0), 0.1)])
    radii = np.array([0.05])
    for t, y in ((1.0, 0.3), (1.1, 0.1), (1.2, 0.0), (1.3, 0.3), (1.4, 0.12)):
        seg = np.array([[[0.0, y, 0.0], [1.0, y, 0.0]]])  # a link passing the invader at height y
        count.observe(t, lambda seg=seg: seg, radii, inv)
    assert count.collisions == 2, "in at 1.1 s (and still at 1.2 s), out at 1.3 s, in again at 1.4 s"
    assert abs(count.min_clearance - (-0.15)) < 1e-12, "the link's axis through the invader's centre"
    assert count.observe(0.0, lambda: seg, radii, inv) is None, "invaders of another plant's clock say nothing"


def test_the_monitors_plain_float_links_clearance_equals_the_numpy_one_for_moving_invaders():
    from marble.core.clearance import invader_arrays, links_clearance, segments_clearance
    from marble.messages import types as T

    rng = np.random.default_rng(7)
    for k, m in ((1, 1), (2, 3), (3, 3), (7, 5)):
        seg = rng.uniform(-1, 1, (k, 2, 3))
        seg[0, 1] = seg[0, 0]  # a point link among them
        radii = rng.uniform(0.02, 0.08, k)
        inv = T.Invaders(seq=1, stamp_s=0.0, t_s=0.0, invaders=[
            T.Invader(id=j, position=tuple(rng.uniform(-1, 1, 3)), velocity=tuple(rng.uniform(-0.5, 0.5, 3)),
                      radius=float(rng.uniform(0.02, 0.2))) for j in range(m)])
        for dt in (0.0, 0.3):
            want = segments_clearance(seg, radii, *invader_arrays(inv, dt))
            got = links_clearance([(tuple(a), tuple(b)) for a, b in seg.tolist()], radii.tolist(), inv, dt)
            assert abs(got - want) < 1e-12, (k, m, dt, got, want)
    assert links_clearance([((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))], [0.1],
                           T.Invaders(seq=1, stamp_s=0.0, t_s=0.0, invaders=[])) == math.inf
