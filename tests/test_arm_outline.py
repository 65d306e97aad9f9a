"""The arm's outline for the escape's look ahead (sewb_drake/model/arm_outline.py): its
spheres sit on the arm's capsules, in the base's frame."""

from __future__ import annotations

import math

import numpy as np

from sewb_drake.model.arm_outline import SPHERES_PER_CAPSULE, ArmOutline
from sewb_drake.model.primitive_distances import PrimitiveDistances
from sewb_drake.model.world_model import ARM, WorldModel
from sewb_drake.scene.obstacles import SphereObstacle
from sewb_drake.scene.scenario import RobotConfig

PROBE_M = 0.01  # the probe ball's radius [m]


def _world() -> WorldModel:
    return WorldModel(robot=RobotConfig(), spheres=[SphereObstacle("probe", PROBE_M)],
                      statics=[], with_predicted=False)


def _to_world(q, centre):
    c, s = math.cos(q[2]), math.sin(q[2])
    return np.array([q[0] + c * centre[0] - s * centre[1],
                     q[1] + s * centre[0] + c * centre[1], centre[2]])


def test_each_sphere_is_on_an_arm_capsule_s_axis(random_q):
    """A probe ball put at a sphere's centre (in W) is inside the arm by at least the
    sphere's radius plus its own (the closed-form distances of the controller), at
    random positions; and every arm capsule gives SPHERES_PER_CAPSULE spheres."""
    world = _world()
    outline = ArmOutline(world)
    distances = PrimitiveDistances(world)
    capsules = sum(1 for gid in world.robot_geometry_ids
                   if world.geometry_role(gid).part == ARM)
    assert outline.num_spheres == SPHERES_PER_CAPSULE * capsules > 0
    rng = np.random.default_rng(4)
    for _ in range(5):
        q = random_q(rng)
        spheres = outline.spheres(q).copy()
        for centre in spheres:
            p = _to_world(q, centre)[None, :]
            part, _, d = distances.read_distances(q, 1.0, p)
            arm = d[part == ARM]
            assert arm.size and arm.min() <= -(centre[3] + PROBE_M) + 1e-9


def test_the_spheres_are_the_same_in_the_base_s_frame_wherever_the_base_stands():
    """Only the arm's joints move the spheres in B: two base poses, one arm posture."""
    outline = ArmOutline(_world())
    arm = [0.3, -0.5, 0.1, -2.0, 0.2, 1.6, 0.7]
    at_origin = outline.spheres(np.array([0.0, 0.0, 0.0] + arm)).copy()
    moved = outline.spheres(np.array([1.3, -0.7, 2.1] + arm))
    np.testing.assert_allclose(moved, at_origin, atol=1e-12)
    folded = outline.spheres(np.array([0.0, 0.0, 0.0, 1.0, -0.5, 0.1, -2.0, 0.2, 1.6, 0.7]))
    assert np.abs(folded[:, :3] - at_origin[:, :3]).max() > 0.05  # the first joint turned
