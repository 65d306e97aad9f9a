"""Tests of sewb_drake.model.kinematics (Jacobians w.r.t. u without finite differences) and of
sewb_drake.model.robot.integrate, against finite differences of Drake's forward kinematics."""

import math

import numpy as np
import pytest
from pydrake.math import RotationMatrix

from sewb_drake.model.kinematics import (
    arm_hessian,
    cross3,
    manipulability_gradient,
    point_gradients,
    point_jacobian,
)
from sewb_drake.model.robot import (
    ARM_Q_LOWER,
    ARM_Q_UPPER,
    EE_FRAME,
    NQ,
    NU,
    RobotLimits,
    input_map,
    integrate,
)
from sewb_drake.model.world_model import arm_joints_moving
from sewb_drake.scene.scenario import RobotConfig

EPS = 1e-6
BODIES = ("base_link", "panda_link3", "panda_link7", "panda_hand")
# Points fixed in each body's frame [m] (on or near its collision geometry).
POINTS_B = {
    "base_link": np.array([[0.45, 0.0, 0.2], [0.1, -0.35, 0.4]]),
    "panda_link3": np.array([[0.0, 0.065, -0.1], [0.03, 0.0, -0.03]]),
    "panda_link7": np.array([[0.055, 0.0, 0.04], [0.0, -0.05, 0.08]]),
    "panda_hand": np.array([[0.0, 0.075, 0.03], [0.0, 0.0, 0.12]]),
}
SEEDS = range(5)


@pytest.fixture(scope="module")
def fk(robot_world):
    """Drake forward kinematics on a scratch context: p_W(q, body, p_B) and X_WE(q)."""
    plant = robot_world.plant
    context = plant.CreateDefaultContext()
    world = plant.world_frame()
    ee = plant.GetFrameByName(EE_FRAME)

    def position(q, body_name, p_B):
        plant.SetPositions(context, robot_world.robot_instance, q)
        frame = plant.GetBodyByName(body_name).body_frame()
        return plant.CalcPointsPositions(context, frame, np.asarray(p_B).T, world).T

    def ee_pose(q):
        plant.SetPositions(context, robot_world.robot_instance, q)
        return ee.CalcPoseInWorld(context)

    return position, ee_pose


def _fd_along_u(f, q, eps=EPS):
    """Columns d f / d u_k by central differences of f(q + eps N(phi) e_k)."""
    N = input_map(q[2])
    cols = []
    for k in range(NU):
        dq = eps * N[:, k]
        cols.append((np.asarray(f(q + dq)) - np.asarray(f(q - dq))) / (2 * eps))
    return np.stack(cols, axis=-1)


def test_input_map():
    N = input_map(0.3)
    assert N.shape == (NQ, NU)
    np.testing.assert_allclose(N[:3, :2], [[math.cos(0.3), 0], [math.sin(0.3), 0], [0, 1]])
    np.testing.assert_array_equal(N[3:, 2:], np.eye(7))
    np.testing.assert_array_equal(N[:3, 2:], 0.0)
    np.testing.assert_array_equal(N[3:, :2], 0.0)
    out = input_map(0.0)
    assert input_map(1.1, out) is out  # written in place
    np.testing.assert_allclose(out, input_map(1.1))


@pytest.mark.parametrize("body", BODIES)
@pytest.mark.parametrize("seed", SEEDS)
def test_point_jacobian_matches_finite_differences(kin_eval, fk, random_q, body, seed):
    position, _ = fk
    q = random_q(np.random.default_rng(seed))
    kin = kin_eval(q)
    joints = arm_joints_moving(body)
    for p_B in POINTS_B[body]:
        p_W = position(q, body, p_B[None])[0]
        J = point_jacobian(kin, p_W, joints)
        J_fd = _fd_along_u(lambda qq, p_B=p_B: position(qq, body, p_B[None])[0], q)
        np.testing.assert_allclose(J, J_fd, atol=1e-6)


@pytest.mark.parametrize("seed", SEEDS)
def test_point_gradients_match_finite_differences(kin_eval, fk, random_q, seed):
    position, _ = fk
    rng = np.random.default_rng(50 + seed)
    q = random_q(rng)
    kin = kin_eval(q)
    p_W, nhat, joints, fd_rows = [], [], [], []
    for body in BODIES:
        for p_B in POINTS_B[body]:
            n = rng.normal(size=3)
            n /= np.linalg.norm(n)
            p_W.append(position(q, body, p_B[None])[0])
            nhat.append(n)
            joints.append(arm_joints_moving(body))
            J_fd = _fd_along_u(lambda qq, p_B=p_B, body=body: position(qq, body, p_B[None])[0],
                               q)
            fd_rows.append(n @ J_fd)
    rows = point_gradients(kin, np.array(p_W), np.array(nhat), np.array(joints))
    assert rows.shape == (len(p_W), NU)
    np.testing.assert_allclose(rows, np.array(fd_rows), atol=1e-6)


def test_arm_joints_moving():
    assert arm_joints_moving("base_link") == 0
    assert arm_joints_moving("panda_link0") == 0
    assert arm_joints_moving("panda_link3") == 3
    assert arm_joints_moving("panda_link7") == 7
    assert arm_joints_moving("panda_hand") == 7


@pytest.mark.parametrize("seed", SEEDS)
def test_ee_spatial_jacobian_rows_angular_then_linear(kin_eval, fk, random_q, seed):
    _, ee_pose = fk
    q = random_q(np.random.default_rng(100 + seed))
    kin = kin_eval(q)
    X = ee_pose(q)
    np.testing.assert_allclose(kin.p_WE, X.translation(), atol=1e-12)
    assert kin.J_u.shape == (6, NU)
    lin_fd = _fd_along_u(lambda qq: ee_pose(qq).translation(), q)
    np.testing.assert_allclose(kin.J_u[3:], lin_fd, atol=1e-6)
    # Angular: R(q + eps N e_k) R(q)^T ~ I + eps [w_k]x.
    R0 = X.rotation().matrix()
    N = input_map(q[2])
    ang_fd = np.empty((3, NU))
    for k in range(NU):
        dq = EPS * N[:, k]
        dR = (ee_pose(q + dq).rotation().matrix() - ee_pose(q - dq).rotation().matrix())
        W = dR @ R0.T / (2 * EPS)
        ang_fd[:, k] = [W[2, 1], W[0, 2], W[1, 0]]
    np.testing.assert_allclose(kin.J_u[:3], ang_fd, atol=1e-6)
    np.testing.assert_allclose(kin.arm_axes, kin.J_u[:3, 2:])
    np.testing.assert_allclose(kin.arm_linear, kin.J_u[3:, 2:])
    # Base columns: v moves the EE along the heading, omega turns about z.
    np.testing.assert_allclose(kin.J_u[:3, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(kin.J_u[:3, 1], [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(kin.J_u[3:, 0], kin.heading, atol=1e-12)


def test_kinematics_properties(kin_eval):
    q = np.array([1.0, -2.0, 0.4, 0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
    kin = kin_eval(q)
    assert kin.phi == pytest.approx(0.4)
    np.testing.assert_allclose(kin.p_axle, [1.0, -2.0, 0.0])
    np.testing.assert_allclose(kin.heading, [math.cos(0.4), math.sin(0.4), 0.0])
    q2 = q.copy()
    q2[5] += 0.1
    assert not np.allclose(kin_eval(q2).p_WE, kin.p_WE)  # the cache follows q
    np.testing.assert_allclose(kin_eval(q).p_WE, kin.p_WE)
    np.testing.assert_allclose(kin_eval.ee_position(q), kin.p_WE)


def _arm_J(kin_eval, q):
    return kin_eval(q).J_u[:, 2:].copy()


@pytest.mark.parametrize("seed", SEEDS)
def test_arm_hessian_matches_finite_differences(kin_eval, random_q, seed):
    q = random_q(np.random.default_rng(200 + seed))
    J = _arm_J(kin_eval, q)
    H = arm_hessian(J)
    assert H.shape == (7, 6, 7)
    for j in range(7):
        dq = np.zeros(NQ)
        dq[3 + j] = EPS
        H_fd = (_arm_J(kin_eval, q + dq) - _arm_J(kin_eval, q - dq)) / (2 * EPS)
        np.testing.assert_allclose(H[j], H_fd, atol=1e-6, err_msg=f"joint {j}")


@pytest.mark.parametrize("seed", SEEDS)
def test_manipulability_gradient_matches_finite_differences(kin_eval, random_q, seed):
    q = random_q(np.random.default_rng(300 + seed))
    J = _arm_J(kin_eval, q)
    m, grad = manipulability_gradient(J)
    assert m == pytest.approx(math.sqrt(np.linalg.det(J @ J.T)))
    assert m > 1e-6

    def manip(qq):
        Jq = _arm_J(kin_eval, qq)
        return math.sqrt(np.linalg.det(Jq @ Jq.T))

    fd = np.empty(7)
    for j in range(7):
        dq = np.zeros(NQ)
        dq[3 + j] = EPS
        fd[j] = (manip(q + dq) - manip(q - dq)) / (2 * EPS)
    np.testing.assert_allclose(grad, fd, atol=1e-6, rtol=1e-5)


def test_manipulability_is_invariant_to_the_base_pose(kin_eval):
    q = np.array([0.0, 0.0, 0.0, 0.3, -0.4, 0.2, -2.0, 0.1, 1.8, 0.5])
    q2 = q.copy()
    q2[:3] = [3.0, -1.0, 2.0]
    m1, g1 = manipulability_gradient(_arm_J(kin_eval, q))
    m2, g2 = manipulability_gradient(_arm_J(kin_eval, q2))
    assert m1 == pytest.approx(m2)
    np.testing.assert_allclose(g1, g2, atol=1e-10)


def test_manipulability_singular_is_zero():
    J = np.zeros((6, 7))
    J[0, 0] = 1.0
    m, grad = manipulability_gradient(J)
    assert m == 0.0
    np.testing.assert_array_equal(grad, 0.0)


def test_cross3_matches_numpy():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(5, 4, 3)), rng.normal(size=(5, 4, 3))
    np.testing.assert_allclose(cross3(a, b), np.cross(a, b))
    np.testing.assert_allclose(cross3(a[0, 0], b[0, 0]), np.cross(a[0, 0], b[0, 0]))


# --------------------------------------------------------------------------- integrate
LIMITS = RobotLimits.from_config(RobotConfig())
ARM_MID = (ARM_Q_LOWER + ARM_Q_UPPER) / 2


def _q(x, y, phi, arm=ARM_MID):
    return np.concatenate([[x, y, phi], arm])


def test_integrate_straight_along_heading():
    q = _q(1.0, 2.0, 0.7)
    u = np.zeros(NU)
    u[0] = 0.5
    q1 = integrate(q, u, 1.0, LIMITS)
    np.testing.assert_allclose(q1[:3], [1.0 + 0.5 * math.cos(0.7), 2.0 + 0.5 * math.sin(0.7),
                                        0.7], atol=1e-12)
    np.testing.assert_array_equal(q1[3:], ARM_MID)
    np.testing.assert_array_equal(q[:3], [1.0, 2.0, 0.7])  # not modified


@pytest.mark.parametrize("v, omega", [(0.8, 0.5), (1.2, -2.0), (-0.5, 1.0), (0.0, 1.5)])
def test_integrate_lands_on_the_exact_arc(v, omega):
    x0, y0, phi0 = 0.3, -0.4, 1.1
    q = _q(x0, y0, phi0)
    u = np.zeros(NU)
    u[:2] = v, omega
    q1 = integrate(q, u, 1.0, LIMITS)
    radius = v / omega
    centre = np.array([x0 - radius * math.sin(phi0), y0 + radius * math.cos(phi0)])
    phi1 = phi0 + omega
    expected = centre + radius * np.array([math.sin(phi1), -math.cos(phi1)])
    np.testing.assert_allclose(q1[:2], expected, atol=1e-12)
    assert q1[2] == pytest.approx(phi1)
    # The same as many short steps (the arc is exact, so steps compose).
    qk = q.copy()
    for _ in range(100):
        qk = integrate(qk, u, 0.01, LIMITS)
    np.testing.assert_allclose(qk, q1, atol=1e-12)
    # ...and as a fine Euler integration of x' = v cos phi, y' = v sin phi.
    xs, ys, ph = x0, y0, phi0
    n = 20000
    for _ in range(n):
        xs += v * math.cos(ph + omega * 0.5 / n) / n
        ys += v * math.sin(ph + omega * 0.5 / n) / n
        ph += omega / n
    np.testing.assert_allclose(q1[:2], [xs, ys], atol=1e-7)


def test_integrate_joints_stop_at_limits():
    q = _q(0.0, 0.0, 0.0)
    u = np.zeros(NU)
    u[2:] = [5.0, -5.0, 5.0, -5.0, 5.0, -5.0, 0.1]
    q1 = integrate(q, u, 10.0, LIMITS)
    expected = np.where(u[2:] > 0, ARM_Q_UPPER, ARM_Q_LOWER)
    expected[6] = ARM_MID[6] + 1.0
    np.testing.assert_allclose(q1[3:], expected)
    assert np.all(q1[3:] <= ARM_Q_UPPER) and np.all(q1[3:] >= ARM_Q_LOWER)


def test_base_rotation_matches_drake_yaw(fk):
    _, ee_pose = fk
    q = _q(0.0, 0.0, 0.0)
    q2 = _q(0.0, 0.0, 0.9)
    R1 = ee_pose(q).rotation()
    R2 = ee_pose(q2).rotation()
    np.testing.assert_allclose((RotationMatrix.MakeZRotation(0.9) @ R1).matrix(), R2.matrix(),
                               atol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_the_compiled_tree_gives_the_plants_ee_pose_and_jacobian(kin_eval, random_q, seed):
    """KinematicsEvaluator's compiled tree against the plant's own (CalcPointsPositions,
    CalcJacobianSpatialVelocity times N(phi)) at random positions, base turned included."""
    assert kin_eval.compiled
    q = random_q(np.random.default_rng(500 + seed))
    q[:3] = np.random.default_rng(seed).uniform([-5.0, -5.0, -7.0], [5.0, 5.0, 7.0])
    mine, ref = kin_eval._from_tree(q), kin_eval._from_plant(q)
    np.testing.assert_allclose(mine.p_WE, ref.p_WE, atol=1e-12)
    np.testing.assert_allclose(mine.J_u, ref.J_u, atol=1e-12)
    assert kin_eval(q).q is not q  # the snapshot keeps its own copy
