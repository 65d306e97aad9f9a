"""Tests of sewb_drake.control.barriers: values and analytic gradients against finite
differences."""

import math

import numpy as np
import pytest

from sewb_drake.control import barriers
from sewb_drake.control.barriers import (
    arm_barrier,
    base_point_jacobian,
    joint_limit_barrier,
    reach_barrier,
    softmin,
    softmin_margin,
)
from sewb_drake.model.robot import ARM_Q_LOWER, ARM_Q_UPPER, NU, input_map

EPS = 1e-6


def _softmin_reference(G, z, m):
    """-z ln((1/m) sum exp(-G/z)), the intended softmin (barriers.py), computed naively."""
    return -z * math.log(np.sum(np.exp(-np.asarray(G) / z)) / m)


# --------------------------------------------------------------------------- softmin
@pytest.mark.parametrize("seed", range(10))
def test_softmin_bounds(seed):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, 12))
    z = float(rng.uniform(0.01, 0.5))
    G = rng.normal(0.0, 0.5, k)
    value, _ = softmin(G, z, k)
    assert G.min() - 1e-12 <= value <= G.min() + z * math.log(k) + 1e-12
    assert value == pytest.approx(_softmin_reference(G, z, k), rel=1e-10, abs=1e-12)


def test_softmin_upper_bound_is_attained_with_absent_terms():
    # One term present out of m: softmin = G + z ln m exactly (the others are at +inf).
    z, m = 0.01, 5
    value, weights = softmin(np.array([0.2]), z, m)
    assert value == pytest.approx(0.2 + z * math.log(m), abs=1e-14)
    np.testing.assert_allclose(weights, [1.0])


def test_softmin_is_stable_for_large_arguments():
    # A naive exp(-G/z) underflows to 0 here; the shifted form must stay finite and exact.
    G = np.array([50.0, 50.0 + 1e-3, 60.0])
    value, weights = softmin(G, 1e-3, 3)
    assert math.isfinite(value)
    assert G.min() <= value <= G.min() + 1e-3 * math.log(3)
    assert np.all(np.isfinite(weights))
    assert weights.sum() == pytest.approx(1.0)


@pytest.mark.parametrize("seed", range(10))
def test_softmin_weights_are_the_gradient(seed):
    rng = np.random.default_rng(100 + seed)
    k = int(rng.integers(1, 10))
    m = k + int(rng.integers(0, 4))
    z = float(rng.uniform(0.02, 0.3))
    G = rng.normal(0.0, 0.3, k)
    _, weights = softmin(G, z, m)
    assert weights.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.all(weights >= 0)
    fd = np.empty(k)
    for i in range(k):
        e = np.zeros(k)
        e[i] = EPS
        fd[i] = (softmin(G + e, z, m)[0] - softmin(G - e, z, m)[0]) / (2 * EPS)
    np.testing.assert_allclose(weights, fd, atol=1e-7)


def test_softmin_rejects_too_small_m_and_handles_empty():
    with pytest.raises(ValueError, match="m = 2"):
        softmin(np.zeros(3), 0.1, 2)
    value, weights = softmin(np.zeros(0), 0.1, 4)
    assert value == math.inf
    assert weights.shape == (0,)


@pytest.mark.parametrize("z, m", [(0.002, 1), (0.002, 11), (0.1, 3), (1.0, 100)])
def test_softmin_margin(z, m):
    assert softmin_margin(z, m) == pytest.approx(z * math.log(m), abs=1e-15)


# --------------------------------------------------------------------------- arm barrier
def _random_pairs(rng, k):
    d = rng.uniform(-0.05, 0.6, k)
    grad_d = rng.normal(size=(k, NU))
    return d, grad_d


@pytest.mark.parametrize("seed", range(8))
def test_arm_barrier_value(seed):
    rng = np.random.default_rng(200 + seed)
    k = int(rng.integers(1, 8))
    m = k + int(rng.integers(0, 5))
    z = float(rng.uniform(0.002, 0.05))
    delta_s = float(rng.uniform(0.0, 0.1))
    d, grad_d = _random_pairs(rng, k)
    h, _, _ = arm_barrier(d, grad_d, z, m, delta_s)
    G = 0.5 * d * np.abs(d)
    assert h == pytest.approx(_softmin_reference(G, z, m) - delta_s, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("seed", range(8))
def test_arm_barrier_gradient_matches_finite_differences(seed):
    rng = np.random.default_rng(300 + seed)
    k = int(rng.integers(1, 8))
    m = k + int(rng.integers(0, 3))
    z = float(rng.uniform(0.01, 0.05))
    d, grad_d = _random_pairs(rng, k)
    delta_s = softmin_margin(z, m)
    _, grad_h, dh_dd = arm_barrier(d, grad_d, z, m, delta_s)
    assert grad_h.shape == (NU,)
    assert dh_dd.shape == (k,)
    for _ in range(3):
        du = rng.normal(size=NU)
        dd = grad_d @ du  # the distances move along their gradients
        hp = arm_barrier(d + EPS * dd, grad_d, z, m, delta_s)[0]
        hm = arm_barrier(d - EPS * dd, grad_d, z, m, delta_s)[0]
        assert grad_h @ du == pytest.approx((hp - hm) / (2 * EPS), rel=1e-6, abs=1e-8)
    for i in range(k):
        e = np.zeros(k)
        e[i] = EPS
        fd = (arm_barrier(d + e, grad_d, z, m, delta_s)[0]
              - arm_barrier(d - e, grad_d, z, m, delta_s)[0]) / (2 * EPS)
        assert dh_dd[i] == pytest.approx(fd, rel=1e-6, abs=1e-8)


def test_arm_barrier_penetration_lowers_h():
    # G = 1/2 d |d| is signed: a deeper penetration gives a smaller h (not a larger one).
    grad_d = np.zeros((1, NU))
    h_touch = arm_barrier(np.array([0.0]), grad_d, 0.002, 1, 0.0)[0]
    h_in = arm_barrier(np.array([-0.1]), grad_d, 0.002, 1, 0.0)[0]
    h_deeper = arm_barrier(np.array([-0.2]), grad_d, 0.002, 1, 0.0)[0]
    assert h_deeper < h_in < h_touch


def test_arm_barrier_nonnegative_implies_every_pair_safe():
    rng = np.random.default_rng(7)
    safe_seen = unsafe_seen = 0
    for _ in range(3000):
        k = int(rng.integers(1, 10))
        m = k + int(rng.integers(0, 4))
        z = float(10 ** rng.uniform(-3, -1))
        # Distances near the boundary, so that both outcomes occur.
        d = rng.uniform(-0.05, 0.3, k) * rng.choice([1.0, 0.1], k)
        G = 0.5 * d * np.abs(d)
        h, _, _ = arm_barrier(d, np.zeros((k, NU)), z, m, softmin_margin(z, m))
        if h >= 0:
            safe_seen += 1
            assert np.all(G >= 0), (d, z, m, h)
        if np.any(G < 0):
            unsafe_seen += 1
            assert h < 0
    assert safe_seen > 100 and unsafe_seen > 100  # the check was exercised both ways


def test_arm_barrier_margin_is_tight():
    # With delta_s below z ln m, h_m >= 0 no longer implies G >= 0 (one pair of m present).
    z, m = 0.01, 8
    d = np.array([-0.01])
    h_tight = arm_barrier(d, np.zeros((1, NU)), z, m, softmin_margin(z, m))[0]
    h_loose = arm_barrier(d, np.zeros((1, NU)), z, m, 0.5 * softmin_margin(z, m))[0]
    assert h_tight < 0
    assert h_loose > 0


# --------------------------------------------------------------------------- joint limits
def test_joint_limit_barrier_gradient_and_sign():
    rng = np.random.default_rng(11)
    lower, upper = ARM_Q_LOWER, ARM_Q_UPPER
    for _ in range(20):
        q = rng.uniform(lower - 0.3, upper + 0.3)
        b, db = joint_limit_barrier(q, lower, upper)
        fd = (joint_limit_barrier(q + EPS, lower, upper)[0]
              - joint_limit_barrier(q - EPS, lower, upper)[0]) / (2 * EPS)
        np.testing.assert_allclose(db, fd, atol=1e-8)
        inside = (q > lower) & (q < upper)
        outside = (q < lower) | (q > upper)
        assert np.all(b[inside] > 0)
        assert np.all(b[outside] < 0)
    b_at, _ = joint_limit_barrier(lower.copy(), lower, upper)
    np.testing.assert_allclose(b_at, 0.0, atol=1e-15)
    b_mid, db_mid = joint_limit_barrier((lower + upper) / 2, lower, upper)
    np.testing.assert_allclose(b_mid, (upper - lower) / 4)  # (span/2)^2 / span
    np.testing.assert_allclose(db_mid, 0.0, atol=1e-15)


# --------------------------------------------------------------------------- reach
@pytest.mark.parametrize("seed", range(6))
def test_reach_barrier_gradient_matches_finite_differences(seed):
    rng = np.random.default_rng(400 + seed)
    p_WE, p_WB = rng.normal(size=3), rng.normal(size=3)
    J_E, J_B = rng.normal(size=(3, NU)), rng.normal(size=(3, NU))
    p_max = 0.85
    p_WE0, p_WB0 = p_WE.copy(), p_WB.copy()
    b, grad = reach_barrier(p_WE, J_E, p_WB, J_B, p_max)
    np.testing.assert_array_equal(p_WE, p_WE0)  # inputs are not modified
    np.testing.assert_array_equal(p_WB, p_WB0)
    r = (p_WE - p_WB)[:2]
    assert b == pytest.approx(p_max**2 - r @ r)
    for _ in range(3):
        du = rng.normal(size=NU)
        bp = reach_barrier(p_WE + EPS * J_E @ du, J_E, p_WB + EPS * J_B @ du, J_B, p_max)[0]
        bm = reach_barrier(p_WE - EPS * J_E @ du, J_E, p_WB - EPS * J_B @ du, J_B, p_max)[0]
        assert grad @ du == pytest.approx((bp - bm) / (2 * EPS), rel=1e-6, abs=1e-8)


@pytest.mark.parametrize("seed", range(3))
def test_reach_barrier_on_the_robot_matches_finite_differences(kin_eval, random_q, seed):
    # As the self-collision family uses it: J_E the EE's linear Jacobian, the base point the
    # axle; b_sc(q) by Drake's kinematics at q +- eps N(phi) du.
    q = random_q(np.random.default_rng(500 + seed))
    kin = kin_eval(q)

    def b_of(qq):
        k = kin_eval(qq)
        return reach_barrier(k.p_WE, k.J_u[3:], k.p_axle, base_point_jacobian(k.phi), 0.85)[0]

    _, grad = reach_barrier(kin.p_WE, kin.J_u[3:], kin.p_axle, base_point_jacobian(kin.phi),
                            0.85)
    N = input_map(q[2])
    fd = np.array([(b_of(q + EPS * N[:, k]) - b_of(q - EPS * N[:, k])) / (2 * EPS)
                   for k in range(NU)])
    np.testing.assert_allclose(grad, fd, atol=1e-6)
    assert grad[1] == pytest.approx(fd[1], abs=1e-6)  # turning in place moves the EE too


def test_reach_barrier_ignores_height():
    J = np.zeros((3, NU))
    b_low, _ = reach_barrier(np.array([0.5, 0.0, 0.2]), J, np.zeros(3), J, 0.85)
    b_high, _ = reach_barrier(np.array([0.5, 0.0, 1.5]), J, np.zeros(3), J, 0.85)
    assert b_low == pytest.approx(b_high)
    assert b_low == pytest.approx(0.85**2 - 0.25)


def test_base_point_jacobian():
    phi = 0.7
    J = base_point_jacobian(phi)
    assert J.shape == (3, NU)
    np.testing.assert_allclose(J[:, 0], [math.cos(phi), math.sin(phi), 0.0])
    np.testing.assert_array_equal(J[:, 1:], 0.0)
    assert barriers.NU == NU
