"""The analytic distance backend (sewb_drake/model/primitive_distances.py): the same pairs as
SceneGraph's query, distances certified by their witness points and normals, the
kinematic tree against the plant, refused shapes, and a closed loop that runs as with
SceneGraph."""

import dataclasses as dc
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from test_world_model import CRATE, PILLAR, Scene

from sewb_drake.app.run import simulate
from sewb_drake.diagram.controller import MakeController
from sewb_drake.errors import ScenarioError
from sewb_drake.model.primitive_distances import PrimitiveDistances
from sewb_drake.model.robot import project_root
from sewb_drake.model.world_model import ARM
from sewb_drake.scene.obstacles import Box, Cylinder, ShaftEnd, SphereObstacle
from sewb_drake.scene.scenario import load_scenario
from sewb_drake.sim.monitor import RunMonitor

LOW = Box(name="low", center=[1.0, 0.8, 0.15], size=[0.6, 0.3, 0.3], yaw=0.4)
SHELF = Box(name="shelf", center=[0.9, -0.7, 0.9], size=[0.5, 0.4, 0.1], yaw=-0.3)
POST = Cylinder(name="post", center_xy=[-0.8, 0.7], radius=0.15, height=1.5)
SPHERES = [SphereObstacle("ball", 0.1), SphereObstacle("tip", 0.04, kind="pole"),
           SphereObstacle("shaft", 0.015, ShaftEnd(pole="tip", length_m=1.0), kind="shaft"),
           SphereObstacle("rolling", 0.2, kind="ground")]
ARM_LOW = np.array([-2.8, -1.7, -2.8, -3.0, -2.8, 0.0, -2.8])  # [rad]
ARM_HIGH = np.array([2.8, 1.7, 2.8, -0.1, 2.8, 3.7, 2.8])
CUTOFF = 0.6  # [m]


@pytest.fixture(scope="module")
def scene():
    """Every shape pair the backend measures: arm capsules and the base cylinder against
    spheres, a shaft (capsule), upright cylinders and turned boxes (one off the floor)."""
    s = Scene(with_predicted=True, spheres=SPHERES, statics=(PILLAR, CRATE, LOW, SHELF, POST))
    s.primitives = PrimitiveDistances(s.world)
    return s


def _draw(rng):
    """A robot pose near the statics and obstacles around it (some in contact)."""
    q = np.zeros(10)
    q[:3] = rng.uniform([-0.5, -0.5, -math.pi], [0.5, 0.5, math.pi])
    q[3:] = rng.uniform(ARM_LOW, ARM_HIGH)
    at = np.array([q[0], q[1], 0.0])
    p = np.zeros((2, 4, 3))  # estimated, predicted
    for s in p:
        s[0] = at + rng.uniform([-0.8, -0.8, 0.0], [0.8, 0.8, 1.4])
        s[1] = at + rng.uniform([-0.8, -0.8, 0.0], [0.8, 0.8, 1.2])
        d = rng.normal(size=3)
        s[2] = s[1] + d / np.linalg.norm(d) * rng.uniform(0.3, 1.0)  # the shaft's marker
        s[3] = at + rng.uniform([-1.0, -1.0, 0.2], [1.0, 1.0, 0.2])
    return q, p[0], p[1]


def _groups(pairs):
    out = defaultdict(list)
    for i in range(len(pairs)):
        key = (int(pairs.part[i]), int(pairs.obstacle[i]), bool(pairs.predicted[i]),
               int(pairs.joints[i]))
        out[key].append(float(pairs.distance[i]))
    return {k: sorted(v) for k, v in out.items()}


def _exact_in_scenegraph(obstacle):
    """Pairs SceneGraph measures in closed form too: with a sphere (tip, ball, rolling)."""
    return obstacle in (0, 1, 3)


@pytest.mark.parametrize("seed", range(40))
def test_the_pairs_are_scenegraphs(scene, seed):
    """Same pairs within the cut-off; the same distances where SceneGraph's are exact (a
    sphere), and elsewhere never more than SceneGraph's (its GJK converges from above) and
    within its tolerance."""
    q, p, pred = _draw(np.random.default_rng(seed))
    ref = _groups(scene.world.read_pairs(scene.query(q, p, pred), CUTOFF, p, pred))
    got = _groups(scene.primitives.pairs(q, CUTOFF, p, pred))
    for key in set(ref) | set(got):
        a, b = ref.get(key, []), got.get(key, [])
        if len(a) != len(b):  # only a pair at the cut-off itself may be in one and not the other
            assert all(abs(d - CUTOFF) < 5e-3 for d in set(a) ^ set(b)), (key, a, b)
            continue
        for d_ref, d in zip(a, b, strict=True):
            if _exact_in_scenegraph(key[1]):
                assert d == pytest.approx(d_ref, abs=1e-7), key
            elif d_ref > 0:
                assert d <= d_ref + 1e-7 and d == pytest.approx(d_ref, abs=5e-3), key


@pytest.mark.parametrize("seed", range(6))
def test_read_distances_are_the_pairs_without_the_predicted(scene, seed):
    """What the run monitor reads: the pairs' (part, obstacle, distance) of the spheres and
    statics only, as the pairs without predicted positions give them (and those are
    SceneGraph's: test_the_pairs_are_scenegraphs)."""
    q, p, _ = _draw(np.random.default_rng(seed))
    pairs = scene.primitives.pairs(q, CUTOFF, p)
    part, obstacle, distance = scene.primitives.read_distances(q, CUTOFF, p)
    assert not pairs.predicted.any()
    np.testing.assert_array_equal(part, pairs.part)
    np.testing.assert_array_equal(obstacle, pairs.obstacle)
    np.testing.assert_array_equal(distance, pairs.distance)


# ------------------------------------------------------- an independent certificate
def _support(shape, X, n):
    """max over the shape of n . x (shape in its pose X = (R, p))."""
    R, c = X
    kind, size = shape
    if kind == "sphere":
        return n @ c + size[0]
    if kind == "capsule":
        u = R[:, 2]
        return n @ c + size[1] * abs(n @ u) + size[0]
    if kind == "cylinder":
        u = R[:, 2]
        radial = n - (n @ u) * u
        return n @ c + size[1] * abs(n @ u) + size[0] * np.linalg.norm(radial)
    return n @ c + sum(size[i] * abs(n @ R[:, i]) for i in range(3))  # box


def _sdf(shape, X, x):
    """Signed distance from the point x to the shape (exact; brute force kept simple)."""
    R, c = X
    kind, size = shape
    p = R.T @ (x - c)
    if kind == "sphere":
        return np.linalg.norm(p) - size[0]
    if kind == "capsule":
        z = np.clip(p[2], -size[1], size[1])
        return np.linalg.norm(p - [0, 0, z]) - size[0]
    if kind == "cylinder":
        d = np.array([np.hypot(p[0], p[1]) - size[0], abs(p[2]) - size[1]])
    else:
        d = np.abs(p) - size
    return np.linalg.norm(np.maximum(d, 0)) + min(d.max(), 0)


def _shape(inspector, gid):
    s = inspector.GetShape(gid)
    name = type(s).__name__.lower()
    if name == "box":
        return name, np.array([s.width(), s.depth(), s.height()]) / 2
    if name == "sphere":
        return name, np.array([s.radius(), 0.0])
    return name, np.array([s.radius(), s.length() / 2])


@pytest.mark.parametrize("seed", range(40, 60))
def test_each_distance_is_certified_by_its_witnesses_and_normal(scene, seed):
    """Apart, a pair's distance d is exact if the robot's witness p lies on one of its
    geometries, the obstacle's witness p - d nhat on the obstacle, and nhat separates the
    two (support of the obstacle along nhat and of the robot along -nhat at the witnesses):
    no other pair of points can be closer."""
    q, p, pred = _draw(np.random.default_rng(seed))
    query = scene.query(q, p, pred)
    inspector = scene.world.scene_graph.model_inspector()

    def pose(gid):
        X = query.GetPoseInWorld(gid)
        return X.rotation().matrix(), X.translation()

    obstacles = {(r.index, r.predicted): gid for gid in scene.world.obstacle_geometry_ids
                 for r in [scene.world.geometry_role(gid)]}
    robot = [(gid, scene.world.geometry_role(gid)) for gid in scene.world.robot_geometry_ids]
    pairs = scene.primitives.pairs(q, CUTOFF, p, pred)
    checked = 0
    for i in range(len(pairs)):
        d, n, x = pairs.distance[i], pairs.nhat_W[i], pairs.p_WC[i]
        if d < 1e-4:
            continue
        assert np.linalg.norm(n) == pytest.approx(1.0)
        gid_o = obstacles[(int(pairs.obstacle[i]), bool(pairs.predicted[i]))]
        shape_o, X_o = _shape(inspector, gid_o), pose(gid_o)
        y = x - d * n
        assert abs(_sdf(shape_o, X_o, y)) < 1e-7
        assert _support(shape_o, X_o, n) <= n @ y + 1e-7
        mine = [gid for gid, role in robot if role.part == pairs.part[i]
                and abs(_sdf(_shape(inspector, gid), pose(gid), x)) < 1e-7
                and _support(_shape(inspector, gid), pose(gid), -n) <= -n @ x + 1e-7]
        assert mine, f"pair {i}: the robot's witness is on no geometry it separates"
        checked += 1
    assert checked > 0


def test_the_kinematic_tree_is_the_plants(scene):
    plant = scene.world.plant
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(7)
    for _ in range(10):
        q = np.concatenate([rng.uniform(-3, 3, 3), rng.uniform(ARM_LOW, ARM_HIGH)])
        plant.SetPositions(context, scene.world.robot_instance, q)
        X_WB = scene.primitives.body_poses(q)
        for body in scene.world.robot_bodies:
            X = plant.EvalBodyPoseInWorld(context, body).GetAsMatrix34()
            assert any(np.allclose(X, Y, atol=1e-12) for Y in X_WB), body.name()


def test_obstacles_out_of_the_scene_give_no_pairs(scene):
    q, p, pred = _draw(np.random.default_rng(3))
    p[:] = pred[:] = [0.0, 0.0, -1000.0]  # parked, as untracked ones are
    pairs = scene.primitives.pairs(q, CUTOFF, p, pred)
    assert set(pairs.obstacle.tolist()) <= set(range(4, 9))  # the statics only
    assert not pairs.predicted.any()
    without = scene.primitives.pairs(q, CUTOFF, p)
    assert not without.predicted.any()


def test_obstacles_with_a_non_finite_position_give_no_pairs(scene):
    q, p, pred = _draw(np.random.default_rng(3))
    p[:] = np.nan  # a lost track: NaN rows; each sphere (and the shaft it carries) is left out
    pred[1:] = np.inf
    pred[0] = [q[0] + 0.6, q[1], 0.3]  # one finite sphere, beside the base
    pairs = scene.primitives.pairs(q, CUTOFF, p, pred)
    assert np.all(np.isfinite(pairs.distance)) and np.all(np.isfinite(pairs.nhat_W))
    assert set(pairs.obstacle[~pairs.predicted].tolist()) <= set(range(4, 9))  # statics
    assert set(pairs.obstacle[pairs.predicted].tolist()) == {0}


def test_a_robot_shape_it_cannot_measure_is_refused_naming_the_field(tmp_path):
    urdf = (project_root() / "models/mobile_panda.urdf").read_text()
    boxed = urdf.replace('<geometry><capsule radius="0.045" length="0.15"/></geometry>',
                         '<geometry><box size="0.09 0.09 0.2"/></geometry>')
    assert boxed != urdf
    (tmp_path / "boxed_hand.urdf").write_text(boxed)
    model = f"robot: {{model: {tmp_path / 'boxed_hand.urdf'}}}"
    scenario = load_scenario(project_root() / "diagrams/exp1_dynamic.yaml", overrides=model)
    with pytest.raises(ValueError, match=r"distance_backend.*panda_hand.*Box"):
        MakeController(scenario)  # the default backend
    MakeController(dc.replace(scenario, controller=dc.replace(
        scenario.controller, distance_backend="scenegraph")))  # SceneGraph measures any shape


def test_a_bad_backend_name_fails_naming_the_field():
    with pytest.raises(ScenarioError, match="controller.distance_backend"):
        load_scenario(project_root() / "diagrams/exp1_dynamic.yaml",
                      overrides="controller: {distance_backend: fcl}")


def test_the_closed_loop_runs_as_with_scenegraph():
    """Exp 1's first seconds (the base driving past the pillar, the arm reaching): the
    same commands to well below a millimetre of motion, both backends, on the ideal robot
    (on the realistic one a row out of the drives' reach switches a tick's problem, and
    the two runs part by centimetres)."""
    rows = {}
    for backend in ("scenegraph", "analytic"):
        scenario = load_scenario(project_root() / "diagrams/exp1_dynamic.yaml",
                                 overrides=f"{{controller: {{distance_backend: {backend}}}, "
                                 "driver: !SimDriver {robot: ideal}}")
        assembled, _ = simulate(scenario, duration_s=3.0)
        rows[backend] = np.array(assembled.monitor.record.rows)
    cols = RunMonitor.columns(len(scenario.obstacles))
    q = [cols.index(f"q{i}") for i in range(10)]
    a, b = rows["scenegraph"][:, q], rows["analytic"][:, q]
    assert a.shape == b.shape and len(a) > 10
    assert np.abs(a[-1, :2] - a[0, :2]).max() > 0.5  # it went somewhere
    assert np.abs(a - b).max() < 1e-4


@pytest.mark.parametrize("seed", range(12))
def test_pair_barriers_in_one_call_are_the_step_by_step_ones(scene, seed):
    """scene_barriers.PairBarriers (the SEWB tick's one compiled call) gives bit for bit
    the pairs, gradients, velocities (along the shaft too) and barriers of
    PrimitiveDistances.pairs, point_gradients, WorldModel.pair_velocities and
    evaluate_barriers; a sphere not seen (NaN) is out of the scene in both."""
    from sewb_drake.control.scene_barriers import PairBarriers, evaluate_barriers
    from sewb_drake.model.kinematics import KinematicsEvaluator, point_gradients
    from sewb_drake.scene.scenario import ControllerConfig

    rng = np.random.default_rng(100 + seed)
    q, p, pred = _draw(rng)
    if seed % 3 == 0:
        p[0] = pred[0] = np.nan  # the ball not seen
    world, config = scene.world, ControllerConfig()
    kin = KinematicsEvaluator(world.plant, world.robot_instance, world.ee_frame)(q)
    v = rng.normal(size=(world.num_spheres + world.num_static, 3))
    v[world.num_spheres:] = 0.0
    m_arm = max(1, world.num_arm_geometries * (world.num_spheres + world.num_static))
    fused = PairBarriers(scene.primitives, world, config, m_arm)
    pairs, grad, v_pairs, bars = fused(kin, q, CUTOFF, p, v, pred)
    ref = scene.primitives.pairs(q, CUTOFF, p, pred)
    assert len(ref) > 0 and len(pairs) == len(ref)
    for f in dc.fields(ref):
        np.testing.assert_array_equal(getattr(pairs, f.name), getattr(ref, f.name))
    ref_grad = point_gradients(kin, ref.p_WC, ref.nhat_W, ref.joints)
    ref_v = world.pair_velocities(ref, v, p, pred)
    np.testing.assert_array_equal(grad, ref_grad)
    np.testing.assert_array_equal(v_pairs, ref_v)
    ref_bars = evaluate_barriers(ref, ref_grad, ref_v, config, m_arm, world.num_spheres)
    for got, want in ((bars.base, ref_bars.base), (bars.closest, ref_bars.closest)):
        assert [b.obstacle for b in got] == [b.obstacle for b in want]
        for a, b in zip(got, want, strict=True):
            assert a.h == b.h
            for name in ("grad", "grad_predicted", "nhat_W", "p_WO", "v_obstacle"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert (bars.arm is None) == (ref_bars.arm is None)
    if bars.arm is not None:
        assert (bars.arm.h, bars.arm.dh_dt, bars.arm.min_distance) == (
            ref_bars.arm.h, ref_bars.arm.dh_dt, ref_bars.arm.min_distance)
        np.testing.assert_array_equal(bars.arm.grad, ref_bars.arm.grad)
        np.testing.assert_array_equal(bars.arm.grad_predicted, ref_bars.arm.grad_predicted)
    far = np.full_like(p, np.nan)  # nothing seen: no pairs but the statics'
    pairs, grad, v_pairs, bars = fused(kin, q, 1e-3, far, v, far)
    assert grad.shape == (len(pairs), 9) and v_pairs.shape == (len(pairs), 3)
    assert not np.isin(pairs.obstacle, np.arange(world.num_spheres)).any()


# Exp 1 (fault row "noise 0.02 m", seed 5) at t = 13.26 s: the hand's capsule 0.1895 m from
# the crate. SceneGraph's query gave 0.2408 m here (Drake 1.51.1), 5 cm long: its convex
# solver's answer for a capsule against a box at one pose, gone when q is rounded to six
# digits. The run's monitor warned (truth_check_below_m 0.036).
GJK_POSE = [-2.8859802323683206, 3.941537367239654, 0.5877263478082088, -0.09093790486706205,
            -0.7842504464475274, -0.06234008491599283, -2.4631998533212487,
            -0.021159487892366567, 1.465577246260942, 0.8004432967170281]


def test_the_closed_form_is_exact_where_scenegraph_was_5_cm_long():
    """At GJK_POSE each arm capsule's distance to Exp 1's crate is the dense-sampled one
    (the capsule's axis at 2e5 points against the box's exact point distance), to 1e-6 m;
    SceneGraph is never shorter than the closed form."""
    from pydrake.geometry import Capsule
    from test_world_model import Scene

    exp1 = load_scenario(Path(__file__).resolve().parent.parent / "diagrams" /
                         "exp1_dynamic.yaml")
    s = Scene(spheres=list(exp1.obstacles), statics=list(exp1.static_obstacles))
    crate = next(k for k, o in enumerate(exp1.static_obstacles) if o.name == "crate")
    obstacle = len(exp1.obstacles) + crate
    box = exp1.static_obstacles[crate]
    q, p = np.array(GJK_POSE), np.full((len(exp1.obstacles), 3), [0.0, 0.0, -1000.0])
    closed = PrimitiveDistances(s.world).pairs(q, 0.5, p)
    query = s.query(q, p)
    graph = s.world.read_pairs(query, 0.5, p)
    inspector = query.inspector()
    dense = []
    t = np.linspace(0.0, 1.0, 200_001)[:, None]
    center, half = np.array(box.center), 0.5 * np.array(box.size)
    for gid in inspector.GetAllGeometryIds():
        shape = inspector.GetShape(gid)
        if not isinstance(shape, Capsule):
            continue
        X = query.GetPoseInWorld(gid)
        axis = X.rotation().matrix()[:, 2] * 0.5 * shape.length()
        points = X.translation() - axis + t * 2 * axis
        d = np.abs(points - center) - half  # the crate is not turned (yaw 0)
        outside = np.linalg.norm(np.maximum(d, 0.0), axis=1) + np.minimum(d.max(axis=1), 0.0)
        if outside.min() - shape.radius() < 0.5:
            dense.append(outside.min() - shape.radius())
    mine = np.sort(closed.distance[(closed.obstacle == obstacle) & (closed.part == ARM)])
    np.testing.assert_allclose(mine, np.sort(dense), atol=1e-6)
    theirs = np.sort(graph.distance[(graph.obstacle == obstacle) & (graph.part == ARM)])
    assert len(theirs) == len(mine) and np.all(theirs >= mine - 1e-9)
    assert mine.min() == pytest.approx(0.18951, abs=1e-5)
