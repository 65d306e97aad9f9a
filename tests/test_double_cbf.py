"""The double CBF baseline (Reis et al., our transfer to a u_d-tracking QP)."""

import dataclasses as dc
import math
from pathlib import Path

import numpy as np
import pytest

from sewb_drake.app.run import simulate
from sewb_drake.baselines.double_cbf import rotate_towards_tangent, shape_nominal
from sewb_drake.control.constraints import Memory, Tick
from sewb_drake.control.scene_barriers import Barriers, BaseBarrier
from sewb_drake.model.kinematics import Kinematics
from sewb_drake.model.robot import NU
from sewb_drake.scene.scenario import ControllerConfig, load_scenario, with_controller

ROOT = Path(__file__).resolve().parent.parent
CONFIG = dc.replace(ControllerConfig(), double_cbf=True, aci_base=False, aci_arm=False)


def test_a_head_on_reference_gets_a_tangential_part_and_keeps_its_side():
    g = np.array([-1.0, 0.0])  # moving forward closes in
    u = np.array([1.0, 0.0])  # the nominal drives straight at the obstacle
    out, side = rotate_towards_tangent(u, g, 0.5, 0.0)
    assert side == 1.0  # the tie: the first tangent
    assert abs(out[1]) == pytest.approx(0.5)  # gain * |u| along the tangent
    out2, side2 = rotate_towards_tangent(np.array([1.0, -0.3]), g, 0.5, side)
    assert side2 == side and np.sign(out2[1] - (-0.3)) == np.sign(out[1])  # held


def test_a_reference_or_gradient_not_finite_is_passed_on_unrotated():
    """No arithmetic on what is not finite (no NaN made of an inf): the primary QP's
    bounds and checks take it."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for u, g in (([math.inf, 0.0], [-1.0, 0.0]), ([1.0, 0.0], [math.nan, 0.0]),
                     ([0.1] * 6 + [math.inf], [0.2] * 7)):
            out, side = rotate_towards_tangent(np.array(u), np.array(g), 0.5, 1.0)
            np.testing.assert_array_equal(out, u)
            assert side == 1.0


def test_no_shaping_outside_the_proximity_region():
    q = np.zeros(10)
    kin = Kinematics.make(q, np.array([0.5, 0.0, 0.8]), np.zeros((6, NU)))
    grad = np.zeros(NU)
    grad[0] = -1.0
    far = BaseBarrier(0, CONFIG.double_cbf_distance + 0.01, grad, grad, np.array([-1.0, 0, 0]),
                      np.array([1.0, 0.0, 0.2]), np.zeros(3))
    u_d = np.r_[1.0, 0.0, np.zeros(7)]
    tick = Tick(kin, Barriers([far], None, [far]), u_d, Memory(np.zeros(1), np.zeros(NU)))
    np.testing.assert_array_equal(shape_nominal(tick, CONFIG), u_d)
    near = far._replace(h=0.1)
    tick = Tick(kin, Barriers([near], None, [near]), u_d, Memory(np.zeros(1), np.zeros(NU)))
    shaped = shape_nominal(tick, CONFIG)
    assert shaped[1] != 0.0 and shaped[0] == u_d[0]  # turned, not slowed
    assert tick.memory.base_side[0] != 0.0


def test_double_cbf_does_not_stall_in_front_of_the_pillar():
    _, m = simulate(with_controller(load_scenario(ROOT / "diagrams/static_stall.yaml"),
                                    "double_cbf"))
    assert m["targets_reached"] == 1 and m["collisions"] == 0
    assert m["min_obstacle_distance_m"] > 0
