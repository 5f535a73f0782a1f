"""The shipped robots (rrp, panda, ur5): marble's rigid-body model against pinocchio's own URDF parser, against
Exudyn's robot model built from the same published parameters, against finite differences, and (rrp) against
marble.core.arm."""

import itertools

import numpy as np
import pinocchio as pin
import pytest
from exudyn.robotics.models import LinkDict2Robot, ManipulatorPANDA, ManipulatorUR5
from exudyn.robotics.roboticsCore import ModDHKK2HT, Robot, RobotLink

from marble.core import arm as A
from marble.robot import MODELS, describe, load, model_path

N_JOINTS = {"rrp": 3, "panda": 7, "ur5": 6}
SAMPLES = 20


def random_qs(robot, seed: int, n: int = SAMPLES) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(robot.q_min, robot.q_max) for _ in range(n)]


@pytest.fixture(scope="module", params=MODELS)
def model(request):
    return request.param


@pytest.fixture(scope="module")
def robot(model):
    return load(model)


# --- the description --------------------------------------------------------------------------------------


def test_every_shipped_model_is_described_with_its_number_of_joints(model):
    d = describe(model)
    assert d.n == N_JOINTS[model]
    assert all(j.mass > 0 for j in d.joints)
    assert all(j.effort > 0 and j.lower < j.upper for j in d.joints)


def test_the_end_point_is_the_flange():
    assert describe("panda").tip_link == "panda_flange"
    assert describe("ur5").tip_link == "tool0"


def test_the_effort_and_velocity_limits_are_the_datasheet_values():
    panda, ur5 = describe("panda"), describe("ur5")
    assert [j.effort for j in panda.joints] == [87, 87, 87, 87, 12, 12, 12]
    assert [j.velocity for j in panda.joints] == [2.175] * 4 + [2.61] * 3
    assert [j.effort for j in ur5.joints] == [150, 150, 150, 28, 28, 28]
    assert [j.velocity for j in ur5.joints] == [3.15] * 6


# --- marble's build against pinocchio's own URDF parser ----------------------------------------------------


def test_marble_agrees_with_pinocchios_urdf_parser(model, robot):
    pm = pin.buildModelFromUrdf(str(model_path(model)))
    pd = pm.createData()
    assert pm.nq == robot.n
    fid = pm.getFrameId(robot.description.tip_link)
    for q in random_qs(robot, 1):
        pin.framesForwardKinematics(pm, pd, q)
        x_pin, r_pin = pd.oMf[fid].translation, pd.oMf[fid].rotation
        x, r = robot.pose(q)
        np.testing.assert_allclose(x, x_pin, atol=1e-12, err_msg=f"{model}: end-point at q={q}")
        np.testing.assert_allclose(r, r_pin, atol=1e-12, err_msg=f"{model}: end-point rotation at q={q}")
        j_pin = pin.computeFrameJacobian(pm, pd, q, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(robot.jacobian(q), j_pin, atol=1e-12, err_msg=f"{model}: J at q={q}")
        g_pin = pin.computeGeneralizedGravity(pm, pd, q)
        np.testing.assert_allclose(robot.gravity(q), g_pin, atol=1e-10, err_msg=f"{model}: g at q={q}")
        m_pin = pin.crba(pm, pd, q)
        m_pin = np.triu(m_pin) + np.triu(m_pin, 1).T
        np.testing.assert_allclose(robot.mass_matrix(q), m_pin, atol=1e-12, err_msg=f"{model}: M at q={q}")


# --- the URDF conversion against Exudyn's own robot model ---------------------------------------------------


def exudyn_panda() -> Robot:
    """ManipulatorPANDA's modified-DH (Khalil-Kleinfinger) links as Exudyn builds them: preHT = Rx(alpha) Tx(a),
    joint Rz(q), localHT = Rz(theta) Tz(d); COM and inertia in the link (localHT) frame. (Exudyn's LinkDict2Robot
    refuses 'modDHKK', so the links are added the way its RobotLink documents.)"""
    d = ManipulatorPANDA()
    rob = Robot(gravity=d["gravity"])
    for i, link in enumerate(d["links"]):
        pre, local = ModDHKK2HT(link["modDHKK"])
        com = np.array(link["COM"], dtype=float)
        if i == 6:  # Gaz et al. give link 7's COM in Franka's frame 7, 0.107 m before Exudyn's (the flange)
            com[2] -= 0.107
        rob.AddLink(RobotLink(mass=link["mass"], COM=com.tolist(), inertia=link["inertia"], preHT=pre,
                              localHT=local))
    return rob


def exudyn_ur5() -> Robot:
    return LinkDict2Robot(ManipulatorUR5())


EXUDYN = {"panda": exudyn_panda, "ur5": exudyn_ur5}


@pytest.fixture(scope="module", params=sorted(EXUDYN))
def pair(request):
    return request.param, load(request.param), EXUDYN[request.param]()


def exudyn_joint_frames(name: str, rob: Robot, q: np.ndarray) -> list[np.ndarray]:
    """Exudyn's frame of each joint in the world, in the pose it turns the link: for modified DH the link frame
    (LinkHT), for standard DH the frame before the link's DH transform (JointHT)."""
    hts = rob.LinkHT(q) if name == "panda" else rob.JointHT(q)
    return [ht.HT44() for ht in hts]


def test_joint_frames_and_end_point_agree_with_exudyn(pair):
    name, robot, rob = pair
    for q in random_qs(robot, 2):
        x, r = robot.pose(q)
        frames = exudyn_joint_frames(name, rob, q)
        for i, h in enumerate(frames):
            o = robot.data.oMi[i + 1]
            if name == "panda" and i == 6:  # Exudyn's link-7 frame is the flange: Franka's frame 7 + 0.107 z7
                h = h @ np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, -0.107], [0, 0, 0, 1.0]])
            np.testing.assert_allclose(o.translation, h[:3, 3], atol=1e-12, err_msg=f"{name}: joint {i + 1} origin")
            np.testing.assert_allclose(o.rotation, h[:3, :3], atol=1e-12, err_msg=f"{name}: joint {i + 1} axes")
        tip = rob.LinkHT(q)[-1].HT44()  # the last link's frame: Panda's flange, the UR5's DH frame 6 (tool0)
        np.testing.assert_allclose(x, tip[:3, 3], atol=1e-12, err_msg=f"{name}: end-point at q={q}")
        np.testing.assert_allclose(r, tip[:3, :3], atol=1e-12, err_msg=f"{name}: end-point rotation at q={q}")


def test_jacobian_agrees_with_exudyn(pair):
    name, robot, rob = pair
    for q in random_qs(robot, 3):
        hts = rob.JointHT(q)
        j_exu = rob.Jacobian(hts, toolPosition=rob.LinkHT(q)[-1].translation, mode="all")
        np.testing.assert_allclose(robot.jacobian(q), j_exu, atol=1e-12, err_msg=f"{name}: J at q={q}")


def test_gravity_agrees_with_exudyn_static_torques(pair):
    """Exudyn's StaticTorques is the generalized force of gravity, J_com^T m g; marble's g(q) is the effort that
    holds the arm, its negative. This checks every mass and centre of mass of the conversion."""
    name, robot, rob = pair
    for q in random_qs(robot, 4):
        np.testing.assert_allclose(robot.gravity(q), -rob.StaticTorques(rob.JointHT(q)), atol=1e-10,
                                   err_msg=f"{name}: g at q={q}")


def exudyn_mass_matrix(rob: Robot, q: np.ndarray) -> np.ndarray:
    """M(q) = sum over links of m Jv^T Jv + Jw^T (R I R^T) Jw at each COM, from Exudyn's frames and parameters."""
    n = rob.NumberOfLinks()
    hts = rob.JointHT(q)
    m = np.zeros((n, n))
    for i, com in enumerate(rob.COMHT(hts)):
        link = rob.GetLink(i)
        jac = np.zeros((6, n))
        jac[:, : i + 1] = rob.Jacobian(hts[: i + 1], toolPosition=com.translation, mode="all")
        rot = com.rotation
        m += link.mass * jac[:3].T @ jac[:3] + jac[3:].T @ rot @ link.inertia @ rot.T @ jac[3:]
    return m


def test_mass_matrix_agrees_with_exudyn(pair):
    """Checks every inertia of the conversion (and its axes). The Panda's link-1 iyz (0.019169 from Gaz et al.,
    0.0192169 in Exudyn) cannot show: link 1 only turns about z."""
    name, robot, rob = pair
    for q in random_qs(robot, 5):
        np.testing.assert_allclose(robot.mass_matrix(q), exudyn_mass_matrix(rob, q), atol=1e-12,
                                   err_msg=f"{name}: M at q={q}")


# --- physics: finite differences, symmetry, positivity -----------------------------------------------------


def skew_to_vector(s: np.ndarray) -> np.ndarray:
    return 0.5 * np.array([s[2, 1] - s[1, 2], s[0, 2] - s[2, 0], s[1, 0] - s[0, 1]])


def test_jacobian_is_the_derivative_of_the_end_point_pose(model, robot):
    h = 1e-6
    for q in random_qs(robot, 6):
        num = np.zeros((6, robot.n))
        _, r0 = robot.pose(q)
        for i, e in enumerate(np.eye(robot.n)):
            xp, rp = robot.pose(q + h * e)
            xm, rm = robot.pose(q - h * e)
            num[:3, i] = (xp - xm) / (2 * h)
            num[3:, i] = skew_to_vector((rp - rm) / (2 * h) @ r0.T)  # dR/dq R^T = [omega_i]x
        np.testing.assert_allclose(robot.jacobian(q), num, atol=1e-8, err_msg=f"{model}: J vs FD at q={q}")


def test_gravity_is_the_gradient_of_the_potential_energy(model, robot):
    h = 1e-6
    for q in random_qs(robot, 7):
        num = np.array([(robot.gravity_potential(q + h * e) - robot.gravity_potential(q - h * e)) / (2 * h)
                        for e in np.eye(robot.n)])
        np.testing.assert_allclose(robot.gravity(q), num, atol=1e-6, err_msg=f"{model}: g vs dV/dq at q={q}")


def test_mass_matrix_is_symmetric_positive_definite(model, robot):
    for q in random_qs(robot, 8):
        m = robot.mass_matrix(q)
        np.testing.assert_array_equal(m, m.T)
        assert np.linalg.eigvalsh(m)[0] > 0.0, f"{model}: M not positive definite at q={q}"
        qd = np.random.default_rng(9).normal(size=robot.n)
        assert robot.kinetic_energy(q, qd) == pytest.approx(0.5 * qd @ m @ qd, rel=1e-12), "T = qd^T M qd / 2"
        assert robot.kinetic_energy(q, qd) > 0.0


# --- rrp is marble.core.arm -------------------------------------------------------------------------------


def test_rrp_is_the_reference_arm_of_marble_core():
    robot = load("rrp")
    for q in random_qs(robot, 10):
        np.testing.assert_allclose(robot.fk(q), A.forward_kinematics(q), atol=1e-9, err_msg=f"x at q={q}")
        jac = robot.jacobian(q)
        np.testing.assert_allclose(jac[:3], A.jacobian(q), atol=1e-9, err_msg=f"J at q={q}")
        np.testing.assert_allclose(robot.gravity(q), A.gravity_effort(q), atol=1e-9, err_msg=f"g at q={q}")
        np.testing.assert_allclose(robot.mass_matrix(q), A.mass_matrix(q), atol=1e-9, err_msg=f"M at q={q}")
        np.testing.assert_allclose(robot.end_point_inertia(q), A.end_point_inertia(q), atol=1e-9,
                                   err_msg=f"Lambda at q={q}")
    lo, hi = np.array(A.ArmParams().q_min), np.array(A.ArmParams().q_max)
    np.testing.assert_array_equal(robot.q_min, lo)
    np.testing.assert_array_equal(robot.q_max, hi)
    np.testing.assert_array_equal(robot.effort_limit, A.ArmParams().effort_limit)


def test_one_pass_kinematics_is_the_pose_velocity_and_jacobian(model, robot):
    qs = random_qs(robot, 12)
    qd = np.random.default_rng(13).normal(size=robot.n)
    for before, q in itertools.pairwise(qs):
        robot.kinematics(before, qd)  # stale work data from another pose must not leak
        x, v, r, jac = robot.kinematics(q, qd)
        x_ref, r_ref = robot.pose(q)
        np.testing.assert_allclose(x, x_ref, atol=1e-13)
        np.testing.assert_allclose(r, r_ref, atol=1e-13)
        np.testing.assert_allclose(jac, robot.jacobian(q), atol=1e-13)
        np.testing.assert_allclose(v, jac[:3] @ qd, atol=1e-13)
        pts = robot.joint_origins(q)
        assert pts.shape == (robot.n + 2, 3)
        np.testing.assert_array_equal(pts[0], np.zeros(3))
        np.testing.assert_allclose(pts[-1], x_ref, atol=1e-13)


def test_the_null_space_projection_is_the_end_points_and_exerts_nothing_there(model, robot):
    """The projection of joint efforts, made with the chain's world Jacobian and pinocchio's ``M^-1``, is the
    definition's ``(I - J^T Lambda J M^-1) tau0`` with the end-point's Jacobian and ``M`` solved, and accelerates
    the end-point not at all (an arm of fewer than 7 axes has no null space away from its singularities: zero)."""
    rng = np.random.default_rng(21)
    qs = random_qs(robot, 14)
    for before, q in itertools.pairwise(qs):
        robot.kinematics(before, np.zeros(robot.n))  # stale work data from another pose must not leak
        tau0 = rng.normal(size=(robot.n, 2)) * 10.0
        jac, mass = robot.jacobian(q), robot.mass_matrix(q)
        m_inv_jt = np.linalg.solve(mass, jac.T)
        ref = tau0 - jac.T @ np.linalg.lstsq(jac @ m_inv_jt, m_inv_jt.T @ tau0, rcond=None)[0]
        got = robot.null_space_effort(q, tau0)
        np.testing.assert_allclose(got, ref, atol=1e-7 * np.abs(tau0).max(), err_msg=f"{model} at q={q}")
        np.testing.assert_allclose(jac @ np.linalg.solve(mass, got), 0.0, atol=1e-7 * np.abs(tau0).max())
    if robot.n > 6:
        assert np.abs(got).max() > 0.1 * np.abs(tau0).max(), "a redundant arm keeps a part of the efforts"
