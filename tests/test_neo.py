"""The NEO baseline (Haviland & Corke): its dampers, joint dampers and closed loop."""

import dataclasses as dc
from pathlib import Path

import numpy as np
import pytest

from sewb_drake.app.run import simulate
from sewb_drake.baselines.neo import NeoPolicy
from sewb_drake.control.nominal import NV
from sewb_drake.control.qp import INF, DaqpSolver
from sewb_drake.model.kinematics import point_gradients
from sewb_drake.model.robot import NU, RobotLimits
from sewb_drake.model.world_model import ARM, BASE, PairSet
from sewb_drake.scene.scenario import (
    ControllerConfig,
    NominalConfig,
    RobotConfig,
    load_scenario,
    with_controller,
)

ROOT = Path(__file__).resolve().parent.parent
CONFIG = dc.replace(ControllerConfig(), method="neo")
LIMITS = RobotLimits.from_config(RobotConfig())


def _policy():
    return NeoPolicy(config=CONFIG, nominal=NominalConfig(), limits=LIMITS, num_spheres=1)


def _pairs(kin, distances):
    n = len(distances)
    p_WC = np.tile(kin.p_WE, (n, 1))
    nhat = np.tile([-1.0, 0.0, 0.0], (n, 1))
    return PairSet(np.array([BASE] + [ARM] * (n - 1)), np.zeros(n, int), np.zeros(n, bool),
                   np.asarray(distances, float), np.array([0] + [7] * (n - 1)), p_WC, nhat)


def test_dampers_only_within_the_influence_distance_and_with_the_source_gain(kin_eval):
    kin = kin_eval(np.r_[0.0, 0.0, 0.0, 0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    pairs = _pairs(kin, [0.1, 0.2, 0.5])
    grad = point_gradients(kin, pairs.p_WC, pairs.nhat_W, pairs.joints)
    v = np.tile([0.5, 0.0, 0.0], (len(pairs), 1))  # the obstacle moves along -nhat: away
    G, h = _policy().damper_rows(pairs, grad, v)
    assert len(h) == 2  # 0.5 m is outside d_i = 0.3 m
    xi, d_i, d_s = CONFIG.neo_gain, CONFIG.neo_influence_m, CONFIG.neo_stop_m
    closing = -0.5  # nhat . v_obs
    np.testing.assert_allclose(h, -xi * (np.array([0.1, 0.2]) - d_s) / (d_i - d_s) + closing)
    np.testing.assert_allclose(G, grad[:2])


def test_joint_dampers_act_only_near_a_limit():
    policy = _policy()
    q = (LIMITS.q_lower + LIMITS.q_upper) / 2
    G, h = policy.joint_rows(q)
    assert np.all(h <= -INF / 2)  # mid-range: none on
    q[0] = LIMITS.q_upper[0] - 0.2  # 0.2 rad from the upper limit of joint 1
    G, h = policy.joint_rows(q)
    on = np.flatnonzero(h > -INF / 2)
    assert list(on) == [0]
    span = CONFIG.neo_joint_influence - CONFIG.neo_joint_stop
    assert h[0] == pytest.approx(-CONFIG.neo_joint_gain * (0.2 - CONFIG.neo_joint_stop) / span)
    assert G[0, 2] == -1.0  # -qdot_1 >= h: qdot_1 <= eta (rho - rho_s) / span


def test_one_qp_holds_the_task_equality_and_the_dampers(kin_eval):
    kin = kin_eval(np.r_[0.0, 0.0, 0.0, 0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    pairs = _pairs(kin, [0.08, 0.15])
    grad = point_gradients(kin, pairs.p_WC, pairs.nhat_W, pairs.joints)
    policy = _policy()
    p = policy.build_qp(kin, np.array([3.0, 0.0, 0.8]), pairs, grad, np.zeros((len(pairs), 3)))
    assert p.num_variables == NV
    x = DaqpSolver(NV, p.num_rows).solve(p)
    assert p.violation(x) <= 1e-6
    np.testing.assert_allclose(kin.J_u @ x[:NU] + x[NU:], p.lower[:6], atol=1e-6)
    u, ok = policy(kin, np.array([3.0, 0.0, 0.8]), pairs, grad, np.zeros((len(pairs), 3)))
    assert ok and np.all(np.abs(u) <= LIMITS.u_max + 1e-9)


def test_neo_runs_the_stall_scene_without_collision():
    # the ideal robot: NEO's dampers are velocity-level, as published
    _, m = simulate(with_controller(load_scenario(ROOT / "diagrams/static_stall.yaml",
                                                  overrides="driver: !SimDriver {robot: ideal}"),
                                    "neo"))
    assert m["collisions"] == 0 and m["min_obstacle_distance_m"] > 0
    assert m["targets_reached"] == 1  # as measured: the task slack lets NEO slide round
