"""The circulation CBF baseline (Gonçalves et al.): rows, fixed direction, the stall scene."""

import dataclasses as dc
from pathlib import Path

import numpy as np
import pytest

from sewb_drake.app.run import simulate
from sewb_drake.baselines.circulation import ArmCirculation, BaseCirculation, arm_rotation
from sewb_drake.control.constraints import Memory, Tick
from sewb_drake.control.scene_barriers import ArmBarrier, Barriers, BaseBarrier
from sewb_drake.model.kinematics import Kinematics
from sewb_drake.model.robot import NU
from sewb_drake.scene.scenario import ControllerConfig, load_scenario, with_controller

CONFIG = dc.replace(ControllerConfig(), circulation=True, aci_base=False, aci_arm=False)
STALL = Path(__file__).resolve().parent.parent / "diagrams" / "static_stall.yaml"


def _kin(phi=0.0):
    q = np.zeros(10)
    q[2] = phi
    return Kinematics.make(q, np.array([0.5, 0.0, 0.8]), np.zeros((6, NU)))


def _tick(base, arm=None, phi=0.0):
    return Tick(_kin(phi), Barriers(base, arm, base), np.zeros(NU),
                Memory(np.zeros(len(base)), np.zeros(NU)))


def _head_on(h):
    grad = np.zeros(NU)
    grad[0] = -1.0  # obstacle straight ahead: driving forward closes in
    return BaseBarrier(0, h, grad, grad.copy(), np.array([-1.0, 0.0, 0.0]),
                       np.array([1.0, 0.0, 0.2]), np.zeros(3))


def test_base_row_is_the_rotated_gradient_with_the_source_threshold():
    rows = BaseCirculation(CONFIG).compute_qp_inequalities(_tick([_head_on(0.1)]))
    assert rows.G.shape == (1, NU)
    assert rows.G[0] @ np.r_[-1.0, 0.0, np.zeros(7)] == pytest.approx(0.0)  # perpendicular
    assert np.linalg.norm(rows.G[0]) == pytest.approx(1.0)  # |Omega grad h| = |grad h|
    beta, d = CONFIG.circulation_gain, CONFIG.circulation_distance
    assert rows.h[0] == pytest.approx(beta * (1 - 0.1 / d))


def test_base_row_is_off_beyond_d_beta():
    rows = BaseCirculation(CONFIG).compute_qp_inequalities(
        _tick([_head_on(CONFIG.circulation_distance + 0.01)]))
    assert len(rows.h) == 0


def test_base_direction_is_fixed_counter_clockwise_whatever_the_heading():
    # The same obstacle seen at two headings: the row asks for the same sense in W.
    for phi in (0.0, 0.3, -0.3):
        rows = BaseCirculation(CONFIG).compute_qp_inequalities(_tick([_head_on(0.1)], phi=phi))
        l_b = rows.G[0, :2]
        from sewb_drake.control.aci import circulation_sense

        kin = _kin(phi)
        sense = circulation_sense(l_b, phi, kin.p_axle + 0.35 * kin.heading,
                                  np.array([1.0, 0.0, 0.2]), 0.35)
        assert sense == 1.0


def test_arm_rotation_is_skew_so_the_row_is_orthogonal_to_the_gradient():
    omega = arm_rotation()
    np.testing.assert_array_equal(omega, -omega.T)
    rng = np.random.default_rng(0)
    g = rng.normal(size=NU)
    arm = ArmBarrier(h=0.01, grad=g, grad_predicted=g, dh_dt=0.0, min_distance=0.15)
    rows = ArmCirculation(CONFIG).compute_qp_inequalities(_tick([], arm))
    assert rows.G[0] @ g == pytest.approx(0.0, abs=1e-12)
    assert np.all(rows.G[0, :2] == 0.0)  # the arm's rotation leaves the base alone
    assert rows.h[0] > 0


def test_circulation_cbf_does_not_stall_in_front_of_the_pillar():
    _, m = simulate(with_controller(load_scenario(STALL), "circulation_cbf"))
    assert m["targets_reached"] == 1 and m["collisions"] == 0
    assert m["min_obstacle_distance_m"] > 0
