"""The CBF rows' promises checked against the true distances, not against the rows.

A CBF row G u >= -alpha h + c says what h does under the command u: dh/dt = G u - c' (the
base's: grad h_b . u - n . v_obs; the arm's: grad h_m . u + dh_m/dt). test_guarantees.py
checks that the commands keep the rows; this checks that the rows are right. For random
robot states, commands and obstacle motions (balls, and poles with their shafts turning as
rigid bodies), the rate read from each family's row (BaseCbf, ArmCbf, whole-body and
arm-only, the SceneGraph path and the analytic one) must match the central difference of
h computed from SceneGraph's distances with the robot moved by N(q) u and the obstacles
by their velocities over +-dt. A sign or frame error in any gradient, in the obstacles'
velocity at a witness point or in the time-varying terms fails it.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
import pytest
from test_world_model import Scene

from sewb_drake.control.constraints import ArmCbf, BaseCbf, Memory, Tick
from sewb_drake.control.scene_barriers import PairBarriers, evaluate_barriers
from sewb_drake.model.kinematics import KinematicsEvaluator, point_gradients
from sewb_drake.model.primitive_distances import PrimitiveDistances
from sewb_drake.model.robot import ARM_Q_LOWER, ARM_Q_UPPER, NU, RobotLimits
from sewb_drake.scene.obstacles import shaft_length
from sewb_drake.scene.scenario import ControllerConfig, RobotConfig, load_scenario, project_root

DT = 1e-3  # [s]: SceneGraph's cylinder-capsule distance (GJK) is good to about 1e-7 m
CUTOFF = 1.5  # [m]
# SceneGraph's distances between the base's cylinder and a capsule come from FCL's GJK:
# their witnesses and normals are good to about a millimetre per metre, so the rates agree
# to a few mm/s there (elsewhere to 1e-5). A sign or frame error is off by tenths of m/s.
RATE_TOL = 5e-3  # [m/s] (h_m: [m^2/s])
SPHERES = load_scenario(project_root() / "diagrams/exp3b_two_poles.yaml").obstacles
SHAFTS = {k: SPHERES.index(next(o for o in SPHERES if o.name == s.motion.pole))
          for k, s in enumerate(SPHERES) if s.kind == "shaft"}


@pytest.fixture(scope="module")
def scene():
    return Scene(spheres=SPHERES, statics=())


def _moved(q, u, v, p, t):
    """The robot driven by u (unicycle, arm rates) and the obstacles by v for t [s] (an arc
    step is exact to the second order; the difference below is central)."""
    q = q.copy()
    phi = q[2]
    q[0] += u[0] * t * math.cos(phi + 0.5 * u[1] * t)
    q[1] += u[0] * t * math.sin(phi + 0.5 * u[1] * t)
    q[2] += u[1] * t
    q[3:] += u[2:] * t
    return q, p + v * t


def _draw(rng, config):
    """A robot state, a command and obstacle positions and velocities, every obstacle
    within the cut-off and none closer than 3 cm to the robot: balls and pole tips near the
    arm and the deck, each shaft its pole's length back from the tip, turning about it."""
    q = np.concatenate([rng.uniform(-1, 1, 2), rng.uniform(-math.pi, math.pi, 1),
                        rng.uniform(ARM_Q_LOWER + 0.2, ARM_Q_UPPER - 0.2)])
    u = np.concatenate([rng.uniform(-1.0, 1.0, 2), rng.uniform(-1.0, 1.0, 7)])
    n = len(SPHERES)
    p, v = np.zeros((n, 3)), rng.normal(0.0, 1.0, (n, 3))
    heading = np.array([math.cos(q[2]), math.sin(q[2]), 0.0])
    for k in range(n):
        if k in SHAFTS:
            continue
        centre = np.array([q[0], q[1], 0.0]) + heading * rng.uniform(-0.3, 0.9)
        p[k] = centre + rng.uniform([-0.8, -0.8, 0.1], [0.8, 0.8, 1.3])
    for k, tip in SHAFTS.items():
        length = shaft_length(SPHERES, k, tip)
        r = rng.normal(0.0, 1.0, 3)
        r *= length / np.linalg.norm(r)
        p[k] = p[tip] + r
        w = rng.normal(0.0, 1.0, 3)  # the pole turning about its tip: |r| stays the length
        v[k] = v[tip] + np.cross(w, r)
    return q, u, p, v


def _rates(bars, kin, u, config, arm_inputs):
    """{(family, obstacle or -1): (h, the rate the row promises)} from the families' rows."""
    memory = Memory(np.zeros(len(SPHERES)), np.zeros(NU))
    tick = Tick(kin, bars, u, memory)
    out = {}
    base_rows = BaseCbf(config).compute_qp_inequalities(tick)
    kept = [b for b in bars.base if float(b.grad.dot(b.grad)) >= 1e-12]
    for b, G, rhs in zip(kept, base_rows.G, base_rows.h, strict=True):
        # G u >= -alpha h + n . v  =>  dh/dt = G u - (rhs + alpha h)
        out[("base", b.obstacle)] = (b.h, float(G @ u) - (rhs + config.cbf_alpha * b.h))
    arm_config = dc.replace(config, arm_cbf_inputs=arm_inputs)
    arm_rows = ArmCbf(arm_config).compute_qp_inequalities(tick)
    if len(arm_rows.h):
        # G u >= -alpha h_m - dh_m/dt  =>  dh_m/dt = G u - (rhs + alpha h_m)
        h_m = bars.arm.h
        out[("arm", -1)] = (h_m, float(arm_rows.G[0] @ u) - (arm_rows.h[0]
                                                             + config.cbf_alpha * h_m))
    return out


def _h_true(scene, world, q, p, config, m_arm, kin_eval):
    """h per barrier from SceneGraph's distances at (q, p) (their gradients not used)."""
    pairs = world.read_pairs(scene.query(q, p), CUTOFF, p, None)
    kin = kin_eval(q)
    grad = point_gradients(kin, pairs.p_WC, pairs.nhat_W, pairs.joints)
    v_pairs = np.zeros((len(pairs), 3))
    bars = evaluate_barriers(pairs, grad, v_pairs, config, m_arm, world.num_spheres)
    h = {("base", b.obstacle): b.h for b in bars.base}
    if bars.arm is not None:
        h[("arm", -1)] = bars.arm.h
    return h, len(pairs)


@pytest.mark.parametrize("backend", ["scenegraph", "analytic"])
@pytest.mark.parametrize("arm_inputs", ["whole_body", "arm_only"])
def test_each_cbf_row_promises_the_rate_of_the_true_distance(scene, backend, arm_inputs):
    world = scene.world
    config = ControllerConfig(time_varying=True, arm_cbf_inputs=arm_inputs)
    m_arm = max(1, world.num_arm_geometries * world.num_spheres)
    kin_eval = KinematicsEvaluator(world.plant, world.robot_instance, world.ee_frame)
    pair_barriers = (PairBarriers(PrimitiveDistances(world), world, config, m_arm)
                     if backend == "analytic" else None)
    assert RobotLimits.from_config(RobotConfig()).u_max.shape == (NU,)
    rng = np.random.default_rng(5 if arm_inputs == "whole_body" else 6)
    checked = {"base": 0, "arm": 0, "shaft": 0}
    kinks = 0
    for _ in range(60):
        q, u, p, v = _draw(rng, config)
        if arm_inputs == "arm_only":  # the row on the arm's inputs: its rate with the base still
            u[:2] = 0.0
        kin = kin_eval(q)
        if pair_barriers is not None:
            v_obs = np.zeros((world.num_spheres + world.num_static, 3))
            v_obs[:world.num_spheres] = v
            _, _, _, bars = pair_barriers(kin, q, CUTOFF, p, v_obs, p)
        else:
            pairs = world.read_pairs(scene.query(q, p), CUTOFF, p, None)
            grad = point_gradients(kin, pairs.p_WC, pairs.nhat_W, pairs.joints)
            v_pairs = world.pair_velocities(pairs, v, p, None)
            bars = evaluate_barriers(pairs, grad, v_pairs, config, m_arm, world.num_spheres)
        if not bars.base and bars.arm is None:
            continue
        if (any(b.h < 0.03 for b in bars.base)
                or (bars.arm is not None and bars.arm.min_distance - 0.05 < 0.03)):
            continue  # near contact the witness can jump
        promised = _rates(bars, kin, u, config, arm_inputs)
        differences = [_central(scene, world, q, u, v, p, dt, config, m_arm, kin_eval)
                       for dt in (DT, DT / 4)]
        if differences[0] is None or differences[1] is None:
            continue  # a pair crossed the cut-off within the step
        for key, (_h, rate) in promised.items():
            if key not in differences[0] or key not in differences[1]:
                continue
            true_rate, finer = differences[0][key], differences[1][key]
            if abs(true_rate - finer) > RATE_TOL:  # h is not smooth here (a witness jumped
                kinks += 1  # from one pair to another within the step): no rate to check
                continue
            assert rate == pytest.approx(true_rate, abs=RATE_TOL, rel=0.01), (key, q, u, p, v)
            checked[key[0]] += 1
            checked["shaft"] += key[0] == "base" and key[1] in SHAFTS
    assert checked["base"] >= 20 and checked["arm"] >= 20 and checked["shaft"] >= 3, checked
    assert kinks <= 0.1 * (checked["base"] + checked["arm"]), (kinks, checked)


def _central(scene, world, q, u, v, p, dt, config, m_arm, kin_eval):
    """{barrier key: (h(t + dt) - h(t - dt)) / 2 dt} from SceneGraph's distances, or None
    when the pairs within the cut-off differ between the two."""
    ahead, n_ahead = _h_true(scene, world, *_moved(q, u, v, p, dt), config, m_arm, kin_eval)
    behind, n_behind = _h_true(scene, world, *_moved(q, u, v, p, -dt), config, m_arm, kin_eval)
    if n_ahead != n_behind:
        return None
    return {key: (ahead[key] - behind[key]) / (2 * dt) for key in ahead if key in behind}
