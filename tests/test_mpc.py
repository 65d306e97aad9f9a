"""The MPC baseline: its condensed QP over the linearized kinematics, and a closed loop."""

import dataclasses as dc
from pathlib import Path

import numpy as np

from sewb_drake.app.run import simulate
from sewb_drake.baselines.mpc import MAX_PAIRS, MpcPolicy
from sewb_drake.control.qp import DaqpSolver
from sewb_drake.model.kinematics import point_gradients
from sewb_drake.model.robot import NU, RobotLimits
from sewb_drake.model.world_model import ARM, PairSet
from sewb_drake.scene.scenario import ControllerConfig, RobotConfig, load_scenario, with_controller

ROOT = Path(__file__).resolve().parent.parent
CONFIG = dc.replace(ControllerConfig(), method="mpc", mpc_horizon=5)
LIMITS = RobotLimits.from_config(RobotConfig())
READY = np.r_[0.0, 0.0, 0.0, 0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]


def _pair(kin, d):
    p = kin.p_WE[None, :]
    return PairSet(np.array([ARM]), np.array([0]), np.array([False]), np.array([d]),
                   np.array([7]), p, np.array([[-1.0, 0.0, 0.0]]))


def test_distance_rows_hold_along_the_whole_horizon(kin_eval):
    kin = kin_eval(READY)
    pairs = _pair(kin, 0.2)  # an obstacle 0.2 m ahead of the EE, the target beyond it
    grad = point_gradients(kin, pairs.p_WC, pairs.nhat_W, pairs.joints)
    policy = MpcPolicy(config=CONFIG, limits=LIMITS)
    p = policy.build_qp(kin, kin.p_WE + [2.0, 0.0, 0.0], pairs, grad, np.zeros((len(pairs), 3)))
    x = DaqpSolver(p.num_variables, p.num_rows).solve(p)
    assert p.violation(x) <= 1e-6
    U = x.reshape(CONFIG.mpc_horizon, NU)
    moved = np.cumsum(U, axis=0) * CONFIG.mpc_step_s
    predicted = 0.2 + moved @ grad[0]  # the linearized distance after each step
    assert np.all(predicted >= CONFIG.safety_margin_m - 1e-6)
    # ...and without the obstacle the first step heads for the target faster.
    no_pairs = pairs.select(np.array([False]))
    free = policy.build_qp(kin, kin.p_WE + [2.0, 0.0, 0.0], no_pairs, np.zeros((0, NU)),
                           np.zeros((0, 3)))
    x_free = DaqpSolver(free.num_variables, free.num_rows).solve(free)
    assert (kin.J_u[3:] @ x_free[:NU])[0] > (kin.J_u[3:] @ x[:NU])[0]


def test_rows_have_the_fixed_shape_of_the_program():
    policy = MpcPolicy(config=CONFIG, limits=LIMITS)
    assert policy.problem.num_variables == NU * CONFIG.mpc_horizon
    assert policy.problem.num_rows == (MAX_PAIRS + 7) * CONFIG.mpc_horizon


def test_mpc_reaches_the_stall_target_without_collision():
    # the ideal robot: the MPC plans velocities as published, not the drives'
    scenario = with_controller(load_scenario(ROOT / "diagrams/static_stall.yaml",
                                             overrides="driver: !SimDriver {robot: ideal}"),
                               "mpc")
    _, m = simulate(scenario)
    assert m["targets_reached"] == 1 and m["collisions"] == 0
    assert m["min_obstacle_distance_m"] > 0
