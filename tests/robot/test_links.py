"""Whole-arm avoidance (marble.robot.links): the invaders' hills act on every link, their efforts are exactly
``-d phi_links/dq``, an invader at the elbow pushes the elbow away, and nothing acts beyond every hill's range."""

from __future__ import annotations

import numpy as np
import pytest

from marble import robot
from marble.robot import links
from marble.robot.arm import arm_model

RNG = np.random.default_rng(16)


def pose(r: robot.Robot) -> np.ndarray:
    return RNG.uniform(np.clip(r.q_min, -np.pi, np.pi), np.clip(r.q_max, -np.pi, np.pi))


def hills_near(points: np.ndarray, k: int) -> list[links.Hill]:
    """``k`` hills, each near a random point of the chain (so that most reach some link)."""
    out = []
    for _ in range(k):
        c = points[RNG.integers(len(points))] + RNG.normal(0.0, 0.08, 3)
        out.append((*map(float, c), float(RNG.uniform(2.0, 30.0)), float(RNG.uniform(0.12, 0.25)) ** 2))
    return out


@pytest.mark.parametrize("model", ["panda", "ur5", "rrp"])
def test_origin_jacobians_are_the_derivatives_of_the_joint_origins(model):
    r = robot.load(model)
    for _ in range(3):
        q = pose(r)
        pts, jac = r.origin_jacobians(q)
        assert np.allclose(pts, r.joint_origins(q), atol=1e-12)
        assert np.allclose(jac[-1], r.jacobian(q)[:3], atol=1e-12), "the last point is the end-point"
        eps = 1e-6
        for k in range(r.n):
            dq = np.zeros(r.n)
            dq[k] = eps
            fd = (r.joint_origins(q + dq) - r.joint_origins(q - dq)) / (2 * eps)
            assert np.allclose(fd, jac[:, :, k], atol=1e-7), f"{model}: column {k} of the points' Jacobians"


@pytest.mark.parametrize("model", ["panda", "ur5"])
@pytest.mark.parametrize("end_point_hill", [True, False])
def test_link_efforts_are_minus_the_gradient_of_the_links_potential(model, end_point_hill):
    r = robot.load(model)
    checked = 0
    for _ in range(8):
        q = pose(r)
        hills = hills_near(r.joint_origins(q), 3)
        tau, phi, near = links.link_hill_efforts(r, q, hills, end_point_hill=end_point_hill)
        tau_np, phi_np = links.link_hill_efforts_np(r, q, hills, end_point_hill=end_point_hill)
        assert np.allclose(tau, tau_np, atol=1e-10) and abs(phi - phi_np) < 1e-10, "plain floats = numpy"
        eps = 1e-6
        fd = np.zeros(r.n)
        for k in range(r.n):
            dq = np.zeros(r.n)
            dq[k] = eps
            fd[k] = -(links.link_potential(r, q + dq, hills, end_point_hill=end_point_hill)
                      - links.link_potential(r, q - dq, hills, end_point_hill=end_point_hill)) / (2 * eps)
        assert np.allclose(tau, fd, atol=1e-6 * (1.0 + np.abs(tau).max())), \
            f"{model}: tau = -d phi_links/dq (conservative), tau {tau}, finite differences {fd}"
        checked += bool(near)
    assert checked >= 4, "most poses had a hill on some link"


def test_the_paper_arms_hand_derived_links_equal_pinocchios():
    arm, r = arm_model("rrp"), robot.load("rrp")
    for _ in range(10):
        q = RNG.uniform(arm.q_min, arm.q_max)
        hills = hills_near(r.joint_origins(q), 2)
        tau, phi = arm.link_hill_efforts(q, hills)
        ref, phi_ref, _ = links.link_hill_efforts(r, q, hills, radius_m=links.link_radius_m("rrp"))
        assert np.allclose(tau, ref, atol=1e-10) and abs(phi - phi_ref) < 1e-10
        assert np.allclose(arm.link_segments(q), links.robot_links(r, 0.04).segments(r.joint_origins(q)))
    assert arm.link_radii().tolist() == [0.04, 0.04], "the column and the boom"


def test_the_paper_arms_closed_form_axis_efforts_equal_its_chain_form():
    """An axis's tick takes its link effort in closed form (RRPArm._axis_link_effort); the chain's form is its
    reference, itself equal to pinocchio's (above). Hills near the column, along the boom and past the hand."""
    arm = arm_model("rrp")
    reached = 0
    for _ in range(200):
        q = RNG.uniform(arm.q_min, arm.q_max)
        base, shoulder, hand = arm.points(q)
        hills = hills_near(np.array([base, shoulder, 0.5 * (shoulder + hand), hand]), 2)
        tau, phi = arm.link_hill_efforts(q, hills)  # every axis: the chain's form
        for i in range(3):
            own, phi_i = arm.link_hill_efforts(q, hills, i)
            assert abs(own[i] - tau[i]) < 1e-9 * (1.0 + abs(tau[i])) and abs(phi_i - phi) < 1e-9 * (1.0 + phi)
            assert own[:i] + own[i + 1:] == [0.0, 0.0], "an axis's own effort only"
        reached += any(abs(t) > 1e-3 for t in tau)
    assert reached > 100, "most poses had a hill pushing some axis"


def test_coincident_joint_origins_make_no_link():
    assert len(links.robot_links(robot.load("panda")).links) == 6, "panda: 9 points, joints 1-2 and 5-6 coincide"
    segs = arm_model("panda").link_segments([0.0] * 7)
    assert segs.shape == (6, 2, 3) and np.all(np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1) > 0.05)


def test_the_force_is_exactly_zero_when_every_hill_is_out_of_range_of_every_link():
    r = robot.load("panda")
    q = np.array([0.1, -0.3, 0.2, -2.0, 0.1, 1.8, 0.5])
    segs = links.robot_links(r).segments(r.joint_origins(q))
    c = segs.reshape(-1, 3).max(axis=0) + 0.3
    from marble.core.clearance import segments_clearance
    gap = segments_clearance(segs, np.zeros(len(segs)), c[None, :], np.zeros(1))
    rng_m = gap - links.DEFAULT_LINK_RADIUS_M - 1e-9  # the hill's range reaches up to just short of every link
    tau, phi, near = links.link_hill_efforts(r, q, [(*map(float, c), 50.0, rng_m**2)])
    assert phi == 0.0 and not near and np.all(tau == 0.0), "nothing acts beyond the (link-enlarged) range"
    tau, phi, _ = links.link_hill_efforts(r, q, [(*map(float, c), 50.0, (rng_m + 2e-3) ** 2)])
    assert phi > 0.0 and np.any(tau != 0.0), "and just inside it, something does"


def test_the_end_point_hill_is_not_counted_twice():
    r = robot.load("panda")
    q = np.array([0.1, -0.3, 0.2, -2.0, 0.1, 1.8, 0.5])
    x = r.fk(q)
    hill = (*map(float, x + np.array([0.0, 0.0, 0.08])), 10.0, 0.15**2)
    tip = 10.0 * (1.0 - 0.08**2 / 0.15**2) ** 3
    _, net, _ = links.link_hill_efforts(r, q, [hill])
    _, whole, _ = links.link_hill_efforts(r, q, [hill], end_point_hill=False)
    assert net >= 0.0 and abs(net + tip - whole) < 1e-12, "the links' share plus the end-point's own is each once"


def test_an_invader_at_the_elbow_pushes_the_elbow_away():
    r = robot.load("panda")
    q = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])
    pts = r.joint_origins(q)
    elbow = pts[4]  # joint 4's origin
    out = elbow - 0.5 * (pts[3] + pts[5])  # from the links beside it, outwards
    c = elbow + 0.12 * out / np.linalg.norm(out)
    hill = (*map(float, c), 20.0, (0.05 + 0.14) ** 2)  # an invader of radius 5 cm, the policy's 14 cm margin
    assert np.linalg.norm(r.fk(q) - c) > 0.19, "the hand is out of the hill's range: the end-point alone feels nothing"
    tau, phi, near = links.link_hill_efforts(r, q, [hill])
    assert phi > 0.0 and near
    qdd = np.linalg.solve(r.mass_matrix(q), tau)  # the arm at rest, the hill's efforts alone
    for dt in (1e-3, 1e-2):
        q1 = q + 0.5 * qdd * dt**2
        d0, d1 = np.linalg.norm(elbow - c), np.linalg.norm(r.joint_origins(q1)[4] - c)
        assert d1 > d0, f"the elbow moves away from the invader ({d0:.6f} -> {d1:.6f} m after {dt} s)"
    assert float(tau @ qdd) > 0.0, "the hill does positive work: the links' potential falls"


@pytest.mark.parametrize("model", ["rrp", "panda", "ur5"])
def test_the_plain_segment_pairs_are_the_link_segments(model):
    arm = arm_model(model)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(-1.0, 1.0, arm.n).tolist()
        if model == "rrp":
            q[2] = 0.6  # the boom's length, within its stroke
        pairs = arm.link_segment_pairs(q)
        assert np.allclose(np.array(pairs, dtype=float), arm.link_segments(q), atol=1e-12)


@pytest.mark.parametrize("model", ["panda", "ur5"])
def test_hills_near_and_far_act_as_the_vectorised_reference_says(model):
    """Near the arm, at the edge of its reach and far beyond it: the plain floats (which pass over the links only
    for a hill that reaches the box around the chain) and the numpy reference give the same efforts and potential."""
    r = robot.load(model)
    far = 0
    for _ in range(12):
        q = pose(r)
        pts = r.joint_origins(q)
        hills = []
        for _ in range(4):
            c = pts[RNG.integers(len(pts))] + RNG.normal(0.0, RNG.choice([0.05, 0.3, 1.0]), 3)
            hills.append((*map(float, c), float(RNG.uniform(2.0, 30.0)), float(RNG.uniform(0.05, 0.25)) ** 2))
        tau, phi, _ = links.link_hill_efforts(r, q, hills)
        tau_np, phi_np = links.link_hill_efforts_np(r, q, hills)
        assert np.allclose(tau, tau_np, atol=1e-10) and abs(phi - phi_np) < 1e-10, f"{model}: plain floats = numpy"
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        far += sum(bool(np.any((np.array(h[:3]) < lo - 0.6) | (np.array(h[:3]) > hi + 0.6))) for h in hills)
    assert far >= 5, "some hills were far beyond the chain's box"
