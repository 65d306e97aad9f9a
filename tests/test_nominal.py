"""Tests of sewb_drake.control.nominal: the holistic nominal QP's numbers (Eq. QP_v) as its module
docstring states them, and what its answer does."""

import math

import numpy as np
import pytest

from sewb_drake.control.nominal import HolisticNominal
from sewb_drake.model.kinematics import manipulability_gradient
from sewb_drake.model.robot import NU, RobotLimits
from sewb_drake.scene.scenario import HOME_ARM_Q, NominalConfig, RobotConfig

LIMITS = RobotLimits.from_config(RobotConfig())


def _q(x=0.3, y=-0.2, phi=0.4):
    return np.concatenate([[x, y, phi], HOME_ARM_Q])


@pytest.mark.parametrize("distance", [0.05, 1.2, 3.0])  # near, in the blend, far
def test_the_qp_numbers_are_the_docstring_formulas(kin_eval, distance):
    config = NominalConfig()
    nominal = HolisticNominal(config=config, limits=LIMITS)
    kin = kin_eval(_q())
    direction = np.array([0.6, 0.64, -0.48])  # a unit vector
    target = kin.p_WE + distance * direction
    p = nominal.build_qp(kin, target)

    c = config
    e = target - kin.p_WE
    v = c.gain * e
    if np.linalg.norm(v) > c.ee_speed_max:
        v *= c.ee_speed_max / np.linalg.norm(v)
    np.testing.assert_allclose(p.A[:, :NU], kin.J_u, atol=0)
    np.testing.assert_allclose(p.A[:, NU:], np.eye(6), atol=0)
    np.testing.assert_allclose(p.lower, np.concatenate([np.zeros(3), v]), atol=1e-15)
    np.testing.assert_allclose(p.upper, p.lower, atol=0)
    blend = min(1.0, max(0.0, (distance - c.posture_near_m) / (c.posture_far_m - c.posture_near_m)))
    w = c.weight_arm * (1 + (c.posture_arm_weight - 1) * blend)
    np.testing.assert_allclose(np.diag(p.H)[2:NU], w, rtol=1e-15)
    np.testing.assert_allclose(np.diag(p.H)[:2], [c.weight_base_v, c.weight_base_omega])
    dm = manipulability_gradient(kin.J_u[:, 2:])[1]
    g_arm = -c.manipulability_gain * dm + w * c.posture_gain * blend * (
        kin.q[3:] - np.asarray(c.posture))
    np.testing.assert_allclose(p.f[2:NU], g_arm, atol=1e-12)
    bearing = math.atan2(target[1] - kin.q[1], target[0] - kin.q[0]) - kin.phi
    theta = math.atan2(math.sin(bearing), math.cos(bearing))
    assert p.f[1] == pytest.approx(-c.heading_gain * theta, abs=1e-15)
    assert p.f[0] == 0.0 and np.all(p.f[NU:] == 0.0)


def test_the_answer_moves_the_ee_towards_the_target_within_the_limits(kin_eval):
    nominal = HolisticNominal(config=NominalConfig(), limits=LIMITS)
    kin = kin_eval(_q())
    target = kin.p_WE + np.array([0.05, -0.03, 0.02])
    u_d, ok = nominal(kin, target)
    assert ok
    assert np.all(np.abs(u_d) <= LIMITS.u_max + 1e-9)
    v = (kin.J_u @ u_d)[3:]
    assert float(v @ (target - kin.p_WE)) > 0.0  # towards the target
    assert np.linalg.norm(v - NominalConfig().gain * (target - kin.p_WE)) < 0.2 * np.linalg.norm(v)
