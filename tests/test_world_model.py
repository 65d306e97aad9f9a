"""Tests of sewb_drake.model.world_model: SceneGraph distances against hand-computed ones."""

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from sewb_drake.model.robot import NQ
from sewb_drake.model.world_model import ARM, BASE, RobotGeometry, WorldModel, arm_joints_moving
from sewb_drake.scene.obstacles import Box, Cylinder, SphereObstacle
from sewb_drake.scene.scenario import HOME_ARM_Q, RobotConfig

ROOT = Path(__file__).resolve().parent.parent
SPHERE_R = 0.1
PILLAR = Cylinder(name="pillar", center_xy=[-3.0, 0.0], radius=0.2, height=1.0)
CRATE = Box(name="crate", center=[0.0, -3.0, 0.3], size=[0.4, 1.0, 0.6], yaw=math.pi / 2)
FAR = np.array([[20.0, 20.0, 0.5]])  # a sphere out of everyone's way [m]


def _generator():
    spec = importlib.util.spec_from_file_location("generate_mobile_panda",
                                                  ROOT / "models" / "generate_mobile_panda.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


GEN = _generator()
BASE_RADIUS, BASE_HEIGHT = GEN.BASE_RADIUS, GEN.BASE_HEIGHT
AXLE_BEHIND = GEN.AXLE_BEHIND_CENTRE


class Scene:
    """A WorldModel in a Diagram whose plant positions come from a ConstantVectorSource."""

    def __init__(self, with_predicted=False, spheres=None, statics=(PILLAR, CRATE)):
        spheres = [SphereObstacle("ball", SPHERE_R)] if spheres is None else spheres
        self.world = WorldModel(robot=RobotConfig(), spheres=spheres, statics=list(statics),
                                with_predicted=with_predicted)
        builder = DiagramBuilder()
        self.sg, to_pose = self.world.add_to_builder(builder, "model")
        self.q = self.world.default_positions()
        self.source = builder.AddSystem(ConstantVectorSource(self.q))
        builder.Connect(self.source.get_output_port(), to_pose.get_input_port())
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self.plant_context = self.world.plant.CreateDefaultContext()

    def query(self, q_robot, p_spheres, p_predicted=None):
        self.world.write_positions(self.q, q_robot, p_spheres, p_predicted)
        source_context = self.source.GetMyContextFromRoot(self.context)
        self.source.get_mutable_source_value(source_context).SetFromVector(self.q)
        self.world.plant.SetPositions(self.plant_context, self.q)
        return self.sg.get_query_output_port().Eval(self.sg.GetMyContextFromRoot(self.context))

    def body_pose(self, name):
        plant = self.world.plant
        return plant.EvalBodyPoseInWorld(self.plant_context, plant.GetBodyByName(name))


@pytest.fixture(scope="module")
def scene():
    return Scene()


def _q_robot(x, y, phi, arm=HOME_ARM_Q):
    return np.array([x, y, phi, *arm])


def _base_axis(q):
    """The base cylinder's axis (x, y) in W: AXLE_BEHIND ahead of the axle."""
    return q[:2] + AXLE_BEHIND * np.array([math.cos(q[2]), math.sin(q[2])])


def _select(pairs, part, obstacle):
    return pairs.select((pairs.part == part) & (pairs.obstacle == obstacle)
                        & ~pairs.predicted)


def test_roles(scene):
    world = scene.world
    assert world.role_counts() == (1, len(GEN.LINK_CAPSULES))
    assert world.num_positions == NQ + 7
    q = world.default_positions()
    np.testing.assert_array_equal(q[:NQ], 0.0)
    for gid in world.robot_geometry_ids:
        assert isinstance(world.geometry_role(gid), RobotGeometry)


# --------------------------------------------------------------------------- sphere-base
def test_sphere_base_cylinder_side_on_known_pose(scene):
    q = _q_robot(1.0, 2.0, math.pi / 2)  # base axis at (1.0, 2.1)
    p = np.array([[1.0, 2.1 + BASE_RADIUS + SPHERE_R + 0.15, 0.2]])
    pairs = _select(scene.world.read_pairs(scene.query(q, p), 0.5, p), BASE, 0)
    assert len(pairs) == 1
    assert pairs.distance[0] == pytest.approx(0.15, abs=1e-6)
    assert pairs.joints[0] == 0
    np.testing.assert_allclose(pairs.nhat_W[0], [0.0, -1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(pairs.p_WC[0], [1.0, 2.1 + BASE_RADIUS, 0.2], atol=1e-6)


@pytest.mark.parametrize("seed", range(5))
def test_sphere_base_cylinder_side_on_random(scene, seed):
    rng = np.random.default_rng(seed)
    q = _q_robot(*rng.uniform(-0.5, 0.5, 2), rng.uniform(-math.pi, math.pi))
    axis = _base_axis(q)
    angle = rng.uniform(-math.pi, math.pi)
    radial = np.array([math.cos(angle), math.sin(angle)])
    gap = rng.uniform(0.02, 0.4)
    z = rng.uniform(0.05, BASE_HEIGHT - 0.05)
    c = np.array([*(axis + (BASE_RADIUS + SPHERE_R + gap) * radial), z])
    pairs = _select(scene.world.read_pairs(scene.query(q, c[None]), 0.6, c[None]), BASE, 0)
    assert len(pairs) == 1
    assert pairs.distance[0] == pytest.approx(gap, abs=1e-6)
    nhat = pairs.nhat_W[0]
    np.testing.assert_allclose(nhat, [-radial[0], -radial[1], 0.0], atol=1e-6)  # -> robot
    p_WC = pairs.p_WC[0]
    assert np.linalg.norm(p_WC[:2] - axis) == pytest.approx(BASE_RADIUS, abs=1e-6)
    assert 0.0 <= p_WC[2] <= BASE_HEIGHT
    p_WO = p_WC - pairs.distance[0] * nhat
    assert np.linalg.norm(p_WO - c) == pytest.approx(SPHERE_R, abs=1e-6)


def test_sphere_above_base_top_face(scene):
    q = _q_robot(0.0, 0.0, 0.0)
    axis = _base_axis(q)
    # Over the top face, away from the arm's link0 (at the axis, -0.04 m) and its radius.
    c = np.array([axis[0] + 0.25, axis[1] + 0.1, BASE_HEIGHT + SPHERE_R + 0.05])
    pairs = _select(scene.world.read_pairs(scene.query(q, c[None]), 0.5, c[None]), BASE, 0)
    assert len(pairs) == 1
    assert pairs.distance[0] == pytest.approx(0.05, abs=1e-6)
    np.testing.assert_allclose(pairs.nhat_W[0], [0.0, 0.0, -1.0], atol=1e-6)
    np.testing.assert_allclose(pairs.p_WC[0], [c[0], c[1], BASE_HEIGHT], atol=1e-6)


# --------------------------------------------------------------------------- sphere-links
def _segment_distance(c, a, b):
    ab = b - a
    t = np.clip((c - a) @ ab / (ab @ ab), 0.0, 1.0) if ab @ ab > 0 else 0.0
    closest = a + t * ab
    return float(np.linalg.norm(c - closest)), closest


def _capsules_in_world(scene):
    """(p0_W, p1_W, radius) of every link capsule, from the generator's own numbers."""
    out = []
    for link, p0, p1, r in GEN.LINK_CAPSULES:
        X = scene.body_pose(link)
        out.append((X @ np.array(p0, float), X @ np.array(p1, float), r))
    return out


ARM_CONFIGS = [
    HOME_ARM_Q,
    [0.5, 0.3, -0.4, -1.8, 0.6, 1.5, -0.3],
    [-1.0, -0.6, 1.2, -2.5, -1.1, 2.8, 1.4],
]


@pytest.mark.parametrize("arm", range(len(ARM_CONFIGS)))
@pytest.mark.parametrize("link", ["panda_link7", "panda_link3", "panda_hand"])
def test_sphere_capsule_distances(scene, arm, link):
    rng = np.random.default_rng(10 * arm + len(link))
    q = _q_robot(0.4, -0.3, 0.8, ARM_CONFIGS[arm])
    scene.query(q, FAR)  # sets the plant context for the body poses
    capsules = _capsules_in_world(scene)
    # A sphere 0.1 m from the first capsule of ``link``, perpendicular to its axis.
    k = next(i for i, cap in enumerate(GEN.LINK_CAPSULES) if cap[0] == link)
    a, b, r = capsules[k]
    axis = (b - a) / np.linalg.norm(b - a)
    side = np.cross(axis, rng.normal(size=3))
    side /= np.linalg.norm(side)
    c = (a + b) / 2 + (r + SPHERE_R + 0.1) * side
    expected = []
    for (a_i, b_i, r_i), (link_i, *_) in zip(capsules, GEN.LINK_CAPSULES, strict=True):
        dist, closest = _segment_distance(c, a_i, b_i)
        expected.append((dist - r_i - SPHERE_R, closest, r_i, link_i))
    # A cut-off with no pair on the fence.
    cutoff = next(x for x in (0.45, 0.5, 0.4, 0.55)
                  if all(abs(e[0] - x) > 5e-3 for e in expected))
    pairs = _select(scene.world.read_pairs(scene.query(q, c[None]), cutoff, c[None]), ARM, 0)
    want = sorted(e[0] for e in expected if e[0] <= cutoff)
    assert len(want) >= 1
    np.testing.assert_allclose(sorted(pairs.distance), want, atol=1e-6)
    assert min(pairs.distance) <= 0.1 + 1e-6
    for i in range(len(pairs)):
        d = pairs.distance[i]
        e = min(expected, key=lambda e, d=d: abs(e[0] - d))
        _, closest, r_i, link_i = e
        assert pairs.joints[i] == arm_joints_moving(link_i)
        nhat = pairs.nhat_W[i]
        np.testing.assert_allclose(nhat, (closest - c) / np.linalg.norm(closest - c),
                                   atol=1e-6)  # from the obstacle to the robot
        assert np.linalg.norm(pairs.p_WC[i] - closest) == pytest.approx(r_i, abs=1e-6)
        p_WO = pairs.p_WC[i] - d * nhat
        assert np.linalg.norm(p_WO - c) == pytest.approx(SPHERE_R, abs=1e-6)


# --------------------------------------------------------------------------- statics (GJK)
def test_base_cylinder_to_box_side_on(scene):
    # CRATE: centre (0, -3), yaw pi/2, so its 0.4 m side runs along W y: face at y = -2.8.
    gap = 0.12
    axis = np.array([0.05, -2.8 + BASE_RADIUS + gap])
    phi = 0.3
    q = _q_robot(*(axis - AXLE_BEHIND * np.array([math.cos(phi), math.sin(phi)])), phi)
    pairs = _select(scene.world.read_pairs(scene.query(q, FAR), 0.5, FAR), BASE, 2)
    assert len(pairs) == 1
    assert pairs.distance[0] == pytest.approx(gap, abs=1e-4)
    np.testing.assert_allclose(pairs.nhat_W[0], [0.0, 1.0, 0.0], atol=1e-4)
    p_WC = pairs.p_WC[0]
    assert np.linalg.norm(p_WC[:2] - axis) == pytest.approx(BASE_RADIUS, abs=1e-4)
    p_WO = p_WC - pairs.distance[0] * pairs.nhat_W[0]
    assert p_WO[1] == pytest.approx(-2.8, abs=1e-4)  # on the face
    assert abs(p_WO[0]) <= 0.5 + 1e-4 and -1e-4 <= p_WO[2] <= 0.6 + 1e-4


def test_base_cylinder_to_static_cylinder_side_on(scene):
    gap = 0.2
    angle = 0.7
    axis = np.array(PILLAR.center_xy) + (PILLAR.radius + BASE_RADIUS + gap) * np.array(
        [math.cos(angle), math.sin(angle)])
    phi = -1.0
    q = _q_robot(*(axis - AXLE_BEHIND * np.array([math.cos(phi), math.sin(phi)])), phi)
    pairs = _select(scene.world.read_pairs(scene.query(q, FAR), 0.5, FAR), BASE, 1)
    assert len(pairs) == 1
    assert pairs.distance[0] == pytest.approx(gap, abs=1e-4)
    np.testing.assert_allclose(pairs.nhat_W[0], [math.cos(angle), math.sin(angle), 0.0],
                               atol=1e-3)  # GJK: the normal to ~1.6e-4 here
    p_WC = pairs.p_WC[0]
    assert np.linalg.norm(p_WC[:2] - axis) == pytest.approx(BASE_RADIUS, abs=1e-4)
    p_WO = p_WC - pairs.distance[0] * pairs.nhat_W[0]
    assert np.linalg.norm(p_WO[:2] - PILLAR.center_xy) == pytest.approx(PILLAR.radius,
                                                                         abs=1e-4)


# --------------------------------------------------------------------------- filtering
def test_cutoff_culls_pairs(scene):
    q = _q_robot(1.0, 2.0, math.pi / 2)
    p = np.array([[1.0, 2.1 + BASE_RADIUS + SPHERE_R + 0.15, 0.2]])
    query = scene.query(q, p)
    near = scene.world.read_pairs(query, 0.1, p)
    assert len(_select(near, BASE, 0)) == 0
    assert np.all(near.distance <= 0.1)
    wider = scene.world.read_pairs(query, 0.2, p)
    assert len(_select(wider, BASE, 0)) == 1
    assert np.all(wider.distance <= 0.2)
    assert len(wider) >= len(near)
    # Nothing within 1 mm: empty arrays of the right shapes.
    none = scene.world.read_pairs(scene.query(q, FAR), 1e-3, FAR)
    assert len(none) == 0
    assert none.p_WC.shape == (0, 3) and none.nhat_W.shape == (0, 3)


def test_only_robot_obstacle_pairs(scene):
    # The sphere inside the crate, the arm folded onto itself: obstacle-obstacle and
    # robot-robot pairs are at (or below) zero distance, yet none may appear.
    q = _q_robot(0.0, 0.0, 0.0)
    p = np.array([CRATE.center])
    query = scene.query(q, p)
    world = scene.world
    robot_ids = {g.get_value() for g in world.robot_geometry_ids}
    obstacle_ids = {g.get_value() for g in world.obstacle_geometry_ids}
    raw = query.ComputeSignedDistancePairwiseClosestPoints(100.0)
    for sd in raw:
        ids = {sd.id_A.get_value(), sd.id_B.get_value()}
        assert len(ids & robot_ids) == 1 and len(ids & obstacle_ids) == 1
    num_robot = 1 + len(GEN.LINK_CAPSULES)
    assert len(raw) == num_robot * 3  # every robot geometry with each of 3 obstacles
    pairs = world.read_pairs(query, 100.0, p)
    assert len(pairs) == num_robot * 3
    assert set(pairs.part) <= {BASE, ARM}
    for k in range(3):
        assert np.sum((pairs.obstacle == k) & (pairs.part == BASE)) == 1
        assert np.sum((pairs.obstacle == k) & (pairs.part == ARM)) == len(GEN.LINK_CAPSULES)
    assert not pairs.predicted.any()


def test_predicted_spheres_are_placed_and_flagged():
    scene = Scene(with_predicted=True)
    q = _q_robot(0.0, 0.0, 0.0)
    axis = _base_axis(q)
    p_now = np.array([[axis[0] + BASE_RADIUS + SPHERE_R + 0.3, axis[1], 0.2]])
    p_pred = np.array([[axis[0] + BASE_RADIUS + SPHERE_R + 0.1, axis[1], 0.2]])
    pairs = scene.world.read_pairs(scene.query(q, p_now, p_pred), 0.5, p_now, p_pred)
    base = pairs.select((pairs.part == BASE) & (pairs.obstacle == 0))
    assert len(base) == 2
    now, pred = base.distance[~base.predicted], base.distance[base.predicted]
    assert now[0] == pytest.approx(0.3, abs=1e-6)
    assert pred[0] == pytest.approx(0.1, abs=1e-6)
    p_WO = base.p_WC[base.predicted][0] - pred[0] * base.nhat_W[base.predicted][0]
    assert np.linalg.norm(p_WO - p_pred[0]) == pytest.approx(SPHERE_R, abs=1e-6)


# --------------------------------------------------------------------------- pole shafts
SHAFT_R, SHAFT_L = 0.015, 1.0


@pytest.fixture(scope="module")
def shaft_scene():
    """A pole tip (sphere) and its shaft (a ShaftEnd obstacle: capsule tip -> marker)."""
    from sewb_drake.scene.obstacles import ShaftEnd

    return Scene(with_predicted=True, statics=(), spheres=[
        SphereObstacle("tip", 0.04, kind="pole"),
        SphereObstacle("shaft", SHAFT_R, ShaftEnd(pole="tip", length_m=SHAFT_L), kind="shaft")])


@pytest.mark.parametrize("seed", range(4))
def test_a_shaft_beside_the_base_is_a_capsule_from_tip_to_marker(shaft_scene, seed):
    """A vertical shaft beside the base, within its height: the distance is the gap
    between the axis lines less both radii, the normal horizontal, the witness on the
    base's side; a horizontal one pointing at the base: its tip end is the closest."""
    rng = np.random.default_rng(seed)
    q = _q_robot(*rng.uniform(-0.5, 0.5, 2), rng.uniform(-math.pi, math.pi))
    axis = _base_axis(q)
    angle = rng.uniform(-math.pi, math.pi)
    radial = np.array([math.cos(angle), math.sin(angle), 0.0])
    gap = rng.uniform(0.05, 0.3)
    r = BASE_RADIUS + SHAFT_R + gap
    foot = np.array([*axis, 0.0]) + r * radial
    p = np.array([[*foot[:2], 0.2 - SHAFT_L], [*foot[:2], 0.2]])  # tip below, marker above
    # ...the shaft then spans z in [0.2 - L, 0.2]: beside the base from the floor up to 0.2
    pairs = _select(shaft_scene.world.read_pairs(shaft_scene.query(q, p, p), 0.6, p, p),
                    BASE, 1)
    assert len(pairs) == 1
    assert pairs.distance[0] == pytest.approx(gap, abs=1e-5)
    # (capsule-cylinder goes through FCL's convex solver: its normal is good to ~1e-3)
    np.testing.assert_allclose(pairs.nhat_W[0], -radial, atol=5e-3)
    assert np.linalg.norm(pairs.p_WC[0][:2] - axis) == pytest.approx(BASE_RADIUS, abs=2e-3)
    # pointing at the base, 0.15 m high: the tip end is where it is closest
    tip = np.array([*axis, 0.0]) + (BASE_RADIUS + SHAFT_R + gap) * radial + [0, 0, 0.15]
    p = np.array([tip, tip + SHAFT_L * radial])
    pairs = _select(shaft_scene.world.read_pairs(shaft_scene.query(q, p, p), 0.6, p, p),
                    BASE, 1)
    assert pairs.distance[0] == pytest.approx(gap, abs=1e-5)
    p_WO = pairs.p_WC[0] - pairs.distance[0] * pairs.nhat_W[0]
    assert np.linalg.norm(p_WO - tip) == pytest.approx(SHAFT_R, abs=2e-3)
    # ...and the velocity there is the tip's, a point half way has the mean of the ends'
    v = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    np.testing.assert_allclose(shaft_scene.world.pair_velocities(pairs, v, p)[0], v[0],
                               atol=5e-3)


def test_shaft_velocity_is_interpolated_along_it(shaft_scene):
    """Beside the base with its middle closest, the shaft's velocity there is the mean."""
    q = _q_robot(0.0, 0.0, 0.0)
    axis = _base_axis(q)
    x = axis[0] + BASE_RADIUS + SHAFT_R + 0.1
    p = np.array([[x, axis[1] - 0.5, 0.2], [x, axis[1] + 0.5, 0.2]])  # across, 0.1 m off
    pairs = _select(shaft_scene.world.read_pairs(shaft_scene.query(q, p, p), 0.6, p, p),
                    BASE, 1)
    assert pairs.distance[0] == pytest.approx(0.1, abs=1e-5)
    v = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    np.testing.assert_allclose(shaft_scene.world.pair_velocities(pairs, v, p, p)[0],
                               [0.5, 1.0, 0.0], atol=5e-3)


def test_a_shaft_with_an_end_out_of_the_scene_is_parked(shaft_scene):
    q = _q_robot(0.0, 0.0, 0.0)
    p = np.array([[0.6, 0.0, 0.2], [0.0, 0.0, -100.0]])  # the marker is not seen
    pairs = shaft_scene.world.read_pairs(shaft_scene.query(q, p, p), 2.0, p, p)
    assert np.any(pairs.obstacle == 0) and not np.any(pairs.obstacle == 1)


def test_read_distances_gives_read_pairs_distances():
    """The monitor's lean read: the same pairs, parts, obstacles and distances as
    read_pairs, on a scene with a sphere near the base and the arm and the statics."""
    scene = Scene()
    q = _q_robot(0.0, 0.0, 0.0)
    p = np.array([[0.3, 0.1, 0.9]])
    query = scene.query(q, p)
    for cutoff in (100.0, 0.5, 1e-3):
        pairs = scene.world.read_pairs(query, cutoff, p)
        part, obstacle, distance = scene.world.read_distances(query, cutoff)
        np.testing.assert_array_equal(part, pairs.part)
        np.testing.assert_array_equal(obstacle, pairs.obstacle)
        np.testing.assert_array_equal(distance, pairs.distance)
    assert len(scene.world.read_distances(query, 100.0)[2]) > 3
