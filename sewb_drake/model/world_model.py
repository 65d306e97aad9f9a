"""A world model: a MultibodyPlant + SceneGraph of the robot and the obstacles.

The controller owns one (robot from the measured state, spheres at the estimated and at
the predicted obstacle positions, static obstacles from the scenario's map); the sim
station owns another as ground truth. Both answer signed-distance queries through
SceneGraph, culled by a cut-off distance, with robot-robot and obstacle-obstacle pairs
filtered out.

Notation: W world frame; B a robot body frame; G a geometry frame; C a witness point.
``p_BC`` is the witness point on the robot in B [m]; ``nhat_W`` the unit normal from the
obstacle to the robot, in W. Positions of the plant: the robot's 10 first, then one free
body per moving obstacle (quaternion wxyz, then p_WO): a sphere at its position, or for a
pole's shaft (kind "shaft") a capsule posed between the pole's tip and the shaft's marker
(:func:`shaft_pose`).
"""

from __future__ import annotations

import dataclasses as dc
import math
import typing

import numba
import numpy as np
from pydrake.geometry import (
    Box as BoxShape,
)
from pydrake.geometry import (
    Capsule as CapsuleShape,
)
from pydrake.geometry import (
    CollisionFilterDeclaration,
    GeometryId,
    GeometrySet,
    QueryObject,
    SceneGraph,
)
from pydrake.geometry import (
    Cylinder as CylinderShape,
)
from pydrake.geometry import (
    Sphere as SphereShape,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import SpatialInertia, UnitInertia
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from sewb_drake.model.robot import BASE_BODY, NQ, add_robot
from sewb_drake.scene.obstacles import (
    Box,
    Cylinder,
    SphereObstacle,
    StaticObstacle,
    shaft_length,
    shaft_links,
)
from sewb_drake.scene.scenario import RobotConfig

BASE, ARM = 0, 1
FAR_BELOW = np.array([0.0, 0.0, -1000.0])  # where untracked spheres are parked [m]
COLORS = {"airborne": [0.9, 0.1, 0.1, 1.0], "ground": [0.1, 0.7, 0.2, 1.0],
          "pole": [0.15, 0.35, 0.9, 1.0], "shaft": [0.45, 0.3, 0.15, 1.0],
          "static": [0.55, 0.45, 0.35, 1.0]}


@dc.dataclass(frozen=True)
class BaseFootprint:
    """The base's collision cylinder (vertical axis), in the base frame."""

    offset_m: float  # cylinder axis ahead of the axle along the heading [m]
    radius_m: float  # [m]
    top_m: float  # deck height above the floor [m]


@dc.dataclass(frozen=True)
class RobotGeometry:
    part: int  # BASE or ARM
    body_index: int  # index into WorldModel.robot_bodies
    X_BG: RigidTransform  # geometry pose in its body frame


@dc.dataclass(frozen=True)
class ObstacleGeometry:
    index: int  # dynamic spheres first (0..N-1), then static obstacles (N..N+S-1)
    predicted: bool  # a sphere at the predicted position (controller only)


@dc.dataclass
class PairSet:
    """Robot-obstacle pairs within the cut-off, as arrays over pairs (P of them)."""

    part: np.ndarray  # (P,) BASE or ARM
    obstacle: np.ndarray  # (P,) obstacle index (spheres, then statics)
    predicted: np.ndarray  # (P,) bool: the pair is with a predicted sphere
    distance: np.ndarray  # (P,) signed distance [m]
    joints: np.ndarray  # (P,) how many arm joints move the robot's witness point
    p_WC: np.ndarray  # (P, 3) witness point on the robot, in W [m]
    nhat_W: np.ndarray  # (P, 3) unit normal from the obstacle to the robot, in W

    def select(self, mask: np.ndarray) -> PairSet:
        return PairSet(*(getattr(self, f.name)[mask] for f in dc.fields(self)))

    def __len__(self) -> int:
        return len(self.distance)


@numba.njit(cache=True)
def shaft_pose(p_tip: np.ndarray, p_end: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R_WG, p_WG, quaternion wxyz) of a capsule from ``p_tip`` to ``p_end`` (its z axis
    along the shaft, its origin half way); parked far below when an end is not in the scene
    (below z = -50 m, or not finite) or the two ends meet."""
    a0, a1, a2 = p_end[0] - p_tip[0], p_end[1] - p_tip[1], p_end[2] - p_tip[2]
    norm = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)  # NaN when an end is not finite
    if p_tip[2] < -50.0 or p_end[2] < -50.0 or not norm > 1e-9 or not math.isfinite(norm):
        return np.eye(3), FAR_BELOW.copy(), np.array([1.0, 0.0, 0.0, 0.0])
    u0, u1, u2 = a0 / norm, a1 / norm, a2 / norm
    if u2 < -1.0 + 1e-12:  # pointing straight down: half a turn about x
        w, x, y, z = 0.0, 1.0, 0.0, 0.0
    else:  # the shortest rotation taking z to u: (1 + z.u, z x u), normalized
        w, x, y = 1.0 + u2, -u1, u0
        scale = math.sqrt(w * w + x * x + y * y)
        w, x, y, z = w / scale, x / scale, y / scale, 0.0
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    return R, 0.5 * (p_tip + p_end), np.array([w, x, y, z])


@numba.njit(cache=True)
def _pose_shafts(p_spheres, p_predicted, with_predicted, shaft, pole, offset, R, t):
    """Each shaft's slot (and, ``with_predicted``, its predicted slot ``offset`` on) posed
    between its pole's tip and its own marker."""
    for i in range(shaft.shape[0]):
        k, tip = shaft[i], pole[i]
        R[k], t[k], _ = shaft_pose(p_spheres[tip], p_spheres[k])
        if with_predicted:
            R[offset + k], t[offset + k], _ = shaft_pose(p_predicted[tip], p_predicted[k])


@numba.njit(cache=True)
def _pair_velocities(obstacle, predicted, p_WC, distance, nhat_W, v_obstacles, p_spheres,
                     p_predicted, with_predicted, pole_of):
    """WorldModel.pair_velocities in one loop: per pair the obstacle's velocity, along a
    shaft interpolated between its tip's and its marker's at the witness point."""
    v = np.empty((obstacle.shape[0], 3))
    pair_velocities_into(obstacle, predicted, p_WC, distance, nhat_W, v_obstacles, p_spheres,
                         p_predicted, with_predicted, pole_of, v)
    return v


@numba.njit(cache=True)
def pair_velocities_into(obstacle, predicted, p_WC, distance, nhat_W, v_obstacles, p_spheres,
                         p_predicted, with_predicted, pole_of, v):
    """:func:`_pair_velocities` into ``v`` (P x 3)."""
    for i in range(obstacle.shape[0]):
        k = obstacle[i]
        tip = pole_of[k]
        if tip < 0:
            v[i] = v_obstacles[k]
            continue
        ends = p_predicted if with_predicted and predicted[i] else p_spheres
        num = den = 0.0
        for c in range(3):
            ab = ends[k, c] - ends[tip, c]
            num += (p_WC[i, c] - distance[i] * nhat_W[i, c] - ends[tip, c]) * ab
            den += ab * ab
        s = min(max(num / max(den, 1e-12), 0.0), 1.0)
        for c in range(3):
            v[i, c] = (1.0 - s) * v_obstacles[tip, c] + s * v_obstacles[k, c]


def arm_joints_moving(body_name: str) -> int:
    """How many arm joints move a point on this body (base and link0: none; hand: all 7)."""
    if body_name.startswith("panda_link"):
        return min(7, int(body_name[len("panda_link"):]))
    if body_name.startswith("panda_hand"):
        return 7
    return 0


class WorldModel:
    """Builds the plant and scene graph; classifies and reads distance pairs.

    Args:
        robot: the robot's model and limits.
        spheres: the dynamic obstacles (radius, name, kind).
        statics: the static obstacles (the map).
        with_predicted: also add a sphere per obstacle at its predicted position.
    """

    def __init__(self, *, robot: RobotConfig, spheres: typing.Sequence[SphereObstacle],
                 statics: typing.Sequence[StaticObstacle], with_predicted: bool):
        self.num_spheres = len(spheres)
        self.sphere_kinds = [s.kind for s in spheres]  # SphereObstacle.kind per sphere
        self.num_static = len(statics)
        self.statics = tuple(statics)  # the map
        self.with_predicted = with_predicted
        self.plant = MultibodyPlant(time_step=0.0)
        self.scene_graph = SceneGraph()
        self.plant.RegisterAsSourceForSceneGraph(self.scene_graph)
        self.robot_instance = add_robot(self.plant, robot)
        self._obstacle_instance = self.plant.AddModelInstance("obstacles")
        # A shaft obstacle (kind "shaft") is a capsule from its pole's tip to its own marker.
        self.shafts = shaft_links(spheres)  # {shaft index: pole (tip) index}
        lengths = {k: shaft_length(spheres, k, i) for k, i in self.shafts.items()}
        self._sphere_bodies = []
        self._sphere_radius = np.array([0.0 if k in self.shafts else float(s.radius)
                                        for k, s in enumerate(spheres)])
        # (num_spheres,) each obstacle's radius, a shaft's capsule's too [m]
        self.obstacle_radius = np.array([float(s.radius) for s in spheres])
        for k, s in enumerate(spheres):
            self._sphere_bodies.append(self._add_sphere(s, f"{s.name}", s.kind,
                                                        lengths.get(k)))
        self._pred_bodies = []
        if with_predicted:
            for k, s in enumerate(spheres):
                self._pred_bodies.append(self._add_sphere(s, f"{s.name}_predicted", "predicted",
                                                          lengths.get(k)))
        self._static_ids = [self._add_static(o) for o in statics]
        self.plant.Finalize()
        self.ee_frame = self.plant.GetFrameByName("panda_tcp")
        self.base_body = self.plant.GetBodyByName(BASE_BODY)
        self._sphere_q = [b.floating_positions_start() for b in self._sphere_bodies]
        self._pred_q = [b.floating_positions_start() for b in self._pred_bodies]
        self.num_positions = self.plant.num_positions()
        self._classify_geometry()
        self._filter_collisions()
        # The per-tick loops compiled (or loaded from numba's cache) here, not in a tick.
        parked = np.tile(FAR_BELOW, (self.num_spheres, 1))
        self.obstacle_poses(parked, parked if with_predicted else None)
        self.pair_velocities(PairSet(np.zeros(0, np.int64), np.zeros(0, np.int64),
                                     np.zeros(0, bool), np.zeros(0), np.zeros(0, np.int64),
                                     np.zeros((0, 3)), np.zeros((0, 3))),
                             np.zeros((self.num_spheres + self.num_static, 3)), parked, parked)
        if self.shafts:
            shaft_pose(FAR_BELOW, FAR_BELOW)

    # -- construction -------------------------------------------------------------------
    def _add_sphere(self, s: SphereObstacle, name: str, kind: str, length: float | None):
        """A free body: a sphere, or (``length`` given) a capsule along its z axis."""
        inertia = SpatialInertia(mass=1.0, p_PScm_E=np.zeros(3),
                                 G_SP_E=UnitInertia.SolidSphere(s.radius))
        body = self.plant.AddRigidBody(name, self._obstacle_instance, inertia)
        shape = SphereShape(s.radius) if length is None else CapsuleShape(s.radius, length)
        self.plant.RegisterCollisionGeometry(body, RigidTransform(), shape, name,
                                             CoulombFriction(0.5, 0.5))
        color = COLORS.get(kind, [0.9, 0.5, 0.1, 0.25])
        self.plant.RegisterVisualGeometry(body, RigidTransform(), shape, name + "_visual",
                                          np.array(color))
        return body

    def _add_static(self, o: StaticObstacle) -> GeometryId:
        if isinstance(o, Cylinder):
            X = RigidTransform([o.center_xy[0], o.center_xy[1], o.height / 2])
            shape = CylinderShape(o.radius, o.height)
        elif isinstance(o, Box):
            X = RigidTransform(RotationMatrix.MakeZRotation(o.yaw), o.center)
            shape = BoxShape(*o.size)
        else:  # pragma: no cover - the scenario types are closed
            raise TypeError(f"unknown static obstacle {o!r}")
        world = self.plant.world_body()
        gid = self.plant.RegisterCollisionGeometry(world, X, shape, o.name,
                                                   CoulombFriction(0.5, 0.5))
        self.plant.RegisterVisualGeometry(world, X, shape, o.name + "_visual",
                                          np.array(COLORS["static"]))
        return gid

    def _classify_geometry(self) -> None:
        inspector = self.scene_graph.model_inspector()
        self.robot_bodies = []
        self._roles: dict[GeometryId, RobotGeometry | ObstacleGeometry] = {}
        self.robot_geometry_ids: list[GeometryId] = []
        for body_index in self.plant.GetBodyIndices(self.robot_instance):
            body = self.plant.get_body(body_index)
            ids = self.plant.GetCollisionGeometriesForBody(body)
            if not ids:
                continue
            k = len(self.robot_bodies)
            self.robot_bodies.append(body)
            part = BASE if body.name() == BASE_BODY else ARM
            for gid in ids:
                self._roles[gid] = RobotGeometry(part, k, inspector.GetPoseInFrame(gid))
                self.robot_geometry_ids.append(gid)
        self.obstacle_geometry_ids: list[GeometryId] = []
        for k, body in enumerate(self._sphere_bodies):
            for gid in self.plant.GetCollisionGeometriesForBody(body):
                self._roles[gid] = ObstacleGeometry(k, False)
                self.obstacle_geometry_ids.append(gid)
        for k, body in enumerate(self._pred_bodies):
            for gid in self.plant.GetCollisionGeometriesForBody(body):
                self._roles[gid] = ObstacleGeometry(k, True)
                self.obstacle_geometry_ids.append(gid)
        for k, gid in enumerate(self._static_ids):
            self._roles[gid] = ObstacleGeometry(self.num_spheres + k, False)
            self.obstacle_geometry_ids.append(gid)
        # Integer-keyed roles for the tick: robot (part, joints moving it, 0),
        # obstacle (-1, index, predicted).
        self._int_roles: dict[int, tuple[int, int, bool]] = {}
        for gid, role in self._roles.items():
            if isinstance(role, RobotGeometry):
                body = self.robot_bodies[role.body_index]
                joints = arm_joints_moving(body.name())
                self._int_roles[gid.get_value()] = (role.part, joints, False)
            else:
                self._int_roles[gid.get_value()] = (-1, role.index, role.predicted)
        # Obstacle slots, k = index + (N + S) * predicted: spheres 0..N-1, statics N..N+S-1,
        # predicted spheres N+S..2N+S-1. Spheres are translated only; statics are posed.
        n, ns = self.num_spheres, self.num_static
        self._slot_R = np.tile(np.eye(3), (2 * n + ns, 1, 1))
        self._slot_t = np.zeros((2 * n + ns, 3))
        self._slot_radius = np.zeros(2 * n + ns)  # spheres' radii [m]; posed slots 0
        self._slot_radius[:n] = self._slot_radius[n + ns:] = self._sphere_radius
        # per obstacle index: its witness point is posed (R p + t), not centre + r nhat
        self._posed = [k in self.shafts for k in range(n)] + [True] * ns
        self._pole_of = np.full(n + ns, -1, np.int64)  # per obstacle: its pole's, for a shaft
        for k, pole in self.shafts.items():
            self._pole_of[k] = pole
        self._shaft = np.array(list(self.shafts), np.int64)
        self._shaft_pole = np.array(list(self.shafts.values()), np.int64)
        for k, gid in enumerate(self._static_ids):
            X = inspector.GetPoseInFrame(gid)
            self._slot_R[n + k] = X.rotation().matrix()
            self._slot_t[n + k] = X.translation()
        self.num_arm_geometries = sum(
            1 for r in self._roles.values() if isinstance(r, RobotGeometry) and r.part == ARM)

    @property
    def sphere_radius(self) -> np.ndarray:
        """(num_spheres,) each sphere obstacle's radius [m]; 0 for a shaft."""
        return self._sphere_radius

    def base_footprint(self) -> BaseFootprint | None:
        """The base's collision geometry as the landing barrier's deck, if it is one
        upright cylinder on the base's axis; else None."""
        ids = self.plant.GetCollisionGeometriesForBody(self.base_body)
        if len(ids) != 1:
            return None
        inspector = self.scene_graph.model_inspector()
        shape = inspector.GetShape(ids[0])
        X = inspector.GetPoseInFrame(ids[0])
        upright = abs(X.rotation().matrix()[2, 2] - 1.0) < 1e-9
        if not (isinstance(shape, CylinderShape) and upright and abs(X.translation()[1]) < 1e-9):
            return None
        return BaseFootprint(float(X.translation()[0]), shape.radius(),
                             float(X.translation()[2]) + shape.length() / 2)

    def _filter_collisions(self) -> None:
        manager = self.scene_graph.collision_filter_manager()
        declaration = CollisionFilterDeclaration()
        declaration.ExcludeWithin(GeometrySet(self.robot_geometry_ids))
        declaration.ExcludeWithin(GeometrySet(self.obstacle_geometry_ids))
        manager.Apply(declaration)

    def add_to_builder(self, builder: DiagramBuilder, prefix: str):
        """Adds the scene graph and a positions->poses system; returns (scene_graph, to_pose)."""
        sg = builder.AddNamedSystem(f"{prefix}.scene_graph", self.scene_graph)
        to_pose = builder.AddNamedSystem(f"{prefix}.to_pose",
                                         MultibodyPositionToGeometryPose(self.plant))
        builder.Connect(to_pose.get_output_port(),
                        sg.get_source_pose_port(self.plant.get_source_id()))
        return sg, to_pose

    # -- per tick -----------------------------------------------------------------------
    def default_positions(self) -> np.ndarray:
        q = np.zeros(self.num_positions)
        for start in self._sphere_q + self._pred_q:
            q[start] = 1.0  # identity quaternion
            q[start + 4:start + 7] = FAR_BELOW
        return q

    def write_positions(self, q_full: np.ndarray, q_robot: np.ndarray, p_spheres: np.ndarray,
                        p_predicted: np.ndarray | None = None) -> None:
        """Writes robot q (10) and sphere centres (N x 3, W) into ``q_full`` in place; a
        shaft's capsule is posed between its pole's tip and its own marker."""
        q_full[:NQ] = q_robot
        for k, start in enumerate(self._sphere_q):
            q_full[start + 4:start + 7] = p_spheres[k]
        if p_predicted is not None:
            for k, start in enumerate(self._pred_q):
                q_full[start + 4:start + 7] = p_predicted[k]
        for k, pole in self.shafts.items():
            for starts, p in ((self._sphere_q, p_spheres), (self._pred_q, p_predicted)):
                if starts and p is not None:
                    _, t, quat = shaft_pose(p[pole], p[k])
                    q_full[starts[k]:starts[k] + 4] = quat
                    q_full[starts[k] + 4:starts[k] + 7] = t

    def read_pairs(self, query: QueryObject, cutoff: float, p_spheres: np.ndarray,
                   p_predicted: np.ndarray | None = None) -> PairSet:
        """Robot-obstacle pairs within ``cutoff`` [m].

        ``p_spheres`` (and ``p_predicted``) are the obstacle positions the positions were
        written with (for a shaft, its marker). The robot's witness point is p_WCo +
        distance * nhat (SceneGraph's convention), with the obstacle's witness point p_WCo =
        centre + radius * nhat on a sphere, and posed from SceneGraph's witness point on a
        static obstacle or a shaft (the only pairs whose witness is read: each read from
        pybind costs about a microsecond).
        """
        roles = self._int_roles
        posed = self._posed
        robot_rows, other_rows, distance, nhat, posed_pairs = [], [], [], [], []
        for sd in query.ComputeSignedDistancePairwiseClosestPoints(cutoff):
            role_a = roles[sd.id_A.get_value()]
            role_b = roles[sd.id_B.get_value()]
            if role_a[0] >= 0:  # A is the robot, B the obstacle
                robot_rows.append(role_a)
                other_rows.append(role_b)
                nhat.append(sd.nhat_BA_W)
                if posed[role_b[1]]:
                    posed_pairs.append((len(distance), sd.p_BCb))
            else:  # the normal must point from the obstacle to the robot
                robot_rows.append(role_b)
                other_rows.append(role_a)
                nhat.append(-sd.nhat_BA_W)
                if posed[role_a[1]]:
                    posed_pairs.append((len(distance), sd.p_ACa))
            distance.append(sd.distance)
        if not distance:
            return PairSet(np.zeros(0, int), np.zeros(0, int), np.zeros(0, bool), np.zeros(0),
                           np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3)))
        robot = np.array(robot_rows)
        other = np.array(other_rows)
        d = np.array(distance)
        nhat_W = np.array(nhat)
        slot = other[:, 1] + (self.num_spheres + self.num_static) * other[:, 2]
        R, t = self.obstacle_poses(p_spheres, p_predicted)
        # robot witness = obstacle witness + d nhat; on a sphere (radius r; posed slots 0
        # here) the obstacle witness is t + r nhat, on a static or a shaft R p_GCo + t.
        p_WC = t[slot] + (self._slot_radius[slot] + d)[:, None] * nhat_W
        if posed_pairs:
            index = [i for i, _ in posed_pairs]
            p_GCo = np.array([p for _, p in posed_pairs])
            p_WC[index] += np.matmul(R[slot[index]], p_GCo[:, :, None])[:, :, 0]
        c = np.ascontiguousarray  # the compiled consumers take one layout
        return PairSet(c(robot[:, 0], np.int64), c(other[:, 1], np.int64),
                       other[:, 2].astype(bool), d, c(robot[:, 1], np.int64),
                       p_WC, nhat_W)

    def read_distances(self, query: QueryObject, cutoff: float
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(part, obstacle index, signed distance [m]) per robot-obstacle pair within
        ``cutoff`` [m]: the same pairs and distances as :meth:`read_pairs`, without their
        witness points and normals (what a distance monitor reads; each value read from
        pybind costs about a microsecond)."""
        roles = self._int_roles
        part, obstacle, distance = [], [], []
        for sd in query.ComputeSignedDistancePairwiseClosestPoints(cutoff):
            role_a = roles[sd.id_A.get_value()]
            role_b = roles[sd.id_B.get_value()]
            robot, other = (role_a, role_b) if role_a[0] >= 0 else (role_b, role_a)
            part.append(robot[0])
            obstacle.append(other[1])
            distance.append(sd.distance)
        return (np.array(part, np.int64), np.array(obstacle, np.int64),
                np.array(distance, float))

    @property
    def pole_of(self) -> np.ndarray:
        """Per obstacle index its pole's (a shaft's tip), -1 for the others (read only)."""
        return self._pole_of

    def slot_pose_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The arrays :meth:`obstacle_poses` writes and returns (K x 3 x 3, K x 3), as
        they are."""
        return self._slot_R, self._slot_t

    def obstacle_poses(self, p_spheres: np.ndarray, p_predicted: np.ndarray | None
                       ) -> tuple[np.ndarray, np.ndarray]:
        """Rotations (K, 3, 3) and translations (K, 3) of the obstacle slots in W: spheres
        (N), statics (S), predicted spheres (N; left as they were without ``p_predicted``).
        The arrays are the world model's own, overwritten by the next call."""
        n, ns = self.num_spheres, self.num_static
        R, t = self._slot_R, self._slot_t
        t[:n] = p_spheres
        if p_predicted is not None:
            t[n + ns:] = p_predicted
        if self.shafts:
            with_predicted = p_predicted is not None
            _pose_shafts(p_spheres, p_predicted if with_predicted else p_spheres,
                         with_predicted, self._shaft, self._shaft_pole, n + ns, R, t)
        return R, t

    def pair_velocities(self, pairs: PairSet, v_obstacles: np.ndarray, p_spheres: np.ndarray,
                        p_predicted: np.ndarray | None = None) -> np.ndarray:
        """The obstacle's velocity at each pair's witness point (P x 3) [m/s]: the
        obstacle's own, and along a shaft interpolated between its tip and its marker
        (between the predicted ends for a pair with a predicted shaft).
        ``v_obstacles`` (num_obstacles x 3) per obstacle index."""
        with_predicted = p_predicted is not None
        return _pair_velocities(pairs.obstacle, pairs.predicted, pairs.p_WC, pairs.distance,
                                pairs.nhat_W, v_obstacles, p_spheres,
                                p_predicted if with_predicted else p_spheres, with_predicted,
                                self._pole_of)

    def role_counts(self) -> tuple[int, int]:
        """(base geometries, arm geometries)."""
        base = sum(1 for r in self._roles.values()
                   if isinstance(r, RobotGeometry) and r.part == BASE)
        return base, self.num_arm_geometries

    def geometry_role(self, gid: GeometryId):
        return self._roles[gid]
