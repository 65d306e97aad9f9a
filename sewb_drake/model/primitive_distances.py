"""Signed distances between the robot's primitive shapes and the obstacles, compiled.

The controller's other distance backend (``controller.distance_backend: analytic``): the
same robot-obstacle pairs within the cut-off that SceneGraph's
``ComputeSignedDistancePairwiseClosestPoints`` gives (:meth:`WorldModel.read_pairs`), as
one compiled loop over the robot's geometries and the obstacle slots instead of a query
and a Python read per pair (each read from pybind costs 3-4 us). It needs the shapes the
robot model and the obstacles are made of; anything else is refused at construction.

Shapes, each in its geometry frame G (z its axis):
- robot: capsules (radius r, half length H along z) and, on the base, one cylinder
  (radius R, half length H) whose axis stays vertical (the base moves in the plane);
- obstacles: spheres, capsules (a pole's shaft), cylinders and boxes; the static ones
  stand upright (cylinders) or are turned about z only (boxes).

How each pair is measured:
- capsule-sphere and capsule-capsule: closest points of segments, in closed form;
- base cylinder-cylinder and base cylinder-box: both are prisms over the floor (a disk or
  a rectangle times a height interval), so the signed distance combines a 2-D one and the
  gap of the height intervals: sqrt(d_xy^2 + d_z^2) when both are positive, else the
  larger; this is exact, in contact too;
- a segment against a cylinder or a box (an arm capsule against a static obstacle, the
  base against a shaft): the minimum over the segment of the obstacle's signed-distance
  function, which is convex along a line: at an end when its slope along the segment does
  not change sign there, else where the slope is zero (regula falsi and bisection, to
  1e-13 m). Exact when apart; in contact it is the deepest point of the segment
  (SceneGraph reports the least translation that separates them: the two agree only while
  apart).

Conventions as :class:`sewb_drake.model.world_model.PairSet`: ``nhat_W`` the unit normal from
the obstacle to the robot (moving the robot's witness point along it increases the
distance), ``p_WC`` the witness point on the robot, in W [m].
"""

from __future__ import annotations

import math

import numba
import numpy as np
from pydrake.geometry import Box as BoxShape
from pydrake.geometry import Capsule as CapsuleShape
from pydrake.geometry import Cylinder as CylinderShape
from pydrake.geometry import Sphere as SphereShape

from sewb_drake.model.kinematic_tree import KinematicTree, compose, forward_kinematics
from sewb_drake.model.robot import BASE_BODY, NQ
from sewb_drake.model.world_model import PairSet, WorldModel, arm_joints_moving

# Robot shapes
R_CAPSULE, R_CYLINDER = 0, 1
# Obstacle shapes
O_SPHERE, O_CAPSULE, O_CYLINDER, O_BOX = 0, 1, 2, 3

_SEARCH_STEPS = 80  # at most, for a minimum inside a segment (the bracket halves per 2)


@numba.njit(cache=True, inline="always")
def _sdf_box(p0, p1, p2, h0, h1, h2, grad):
    """Signed distance from a point (box frame) to a box of half sizes h; its gradient
    (unit, box frame) into ``grad``."""
    q0, q1, q2 = abs(p0) - h0, abs(p1) - h1, abs(p2) - h2
    o0, o1, o2 = max(q0, 0.0), max(q1, 0.0), max(q2, 0.0)
    outside = math.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
    if outside > 0.0:
        grad[0] = math.copysign(o0 / outside, p0)
        grad[1] = math.copysign(o1 / outside, p1)
        grad[2] = math.copysign(o2 / outside, p2)
        return outside
    grad[0] = grad[1] = grad[2] = 0.0
    if q0 >= q1 and q0 >= q2:
        grad[0] = math.copysign(1.0, p0)
        return q0
    if q1 >= q2:
        grad[1] = math.copysign(1.0, p1)
        return q1
    grad[2] = math.copysign(1.0, p2)
    return q2


@numba.njit(cache=True, inline="always")
def _sdf_cylinder(p0, p1, p2, radius, half, grad):
    """Signed distance from a point (cylinder frame) to a cylinder along z; its gradient
    (unit, cylinder frame) into ``grad``."""
    rho = math.sqrt(p0 * p0 + p1 * p1)
    if rho > 1e-12:
        e0, e1 = p0 / rho, p1 / rho
    else:
        e0, e1 = 1.0, 0.0
    dr, dz = rho - radius, abs(p2) - half
    o_r, o_z = max(dr, 0.0), max(dz, 0.0)
    outside = math.sqrt(o_r * o_r + o_z * o_z)
    if outside > 0.0:
        grad[0], grad[1] = e0 * o_r / outside, e1 * o_r / outside
        grad[2] = math.copysign(o_z / outside, p2)
        return outside
    if dr >= dz:
        grad[0], grad[1], grad[2] = e0, e1, 0.0
        return dr
    grad[0] = grad[1] = 0.0
    grad[2] = math.copysign(1.0, p2)
    return dz


@numba.njit(cache=True, inline="always")
def _sdf_posed(kind, R, t, size, x0, x1, x2, grad):
    """Signed distance from a world point to a posed cylinder or box (``size``: radius,
    half length or the three half sizes); its gradient in W into ``grad``."""
    d0, d1, d2 = x0 - t[0], x1 - t[1], x2 - t[2]
    p0 = R[0, 0] * d0 + R[1, 0] * d1 + R[2, 0] * d2  # R^T (x - t)
    p1 = R[0, 1] * d0 + R[1, 1] * d1 + R[2, 1] * d2
    p2 = R[0, 2] * d0 + R[1, 2] * d1 + R[2, 2] * d2
    if kind == O_BOX:
        f = _sdf_box(p0, p1, p2, size[0], size[1], size[2], grad)
    else:
        f = _sdf_cylinder(p0, p1, p2, size[0], size[1], grad)
    g0, g1, g2 = grad[0], grad[1], grad[2]
    grad[0] = R[0, 0] * g0 + R[0, 1] * g1 + R[0, 2] * g2
    grad[1] = R[1, 0] * g0 + R[1, 1] * g1 + R[1, 2] * g2
    grad[2] = R[2, 0] * g0 + R[2, 1] * g1 + R[2, 2] * g2
    return f


@numba.njit(cache=True)
def _segment_vs_posed(a, b, kind, R, t, size, grad, point):
    """min over s in [0, 1] of the posed shape's signed distance f(s) at a + s (b - a); the
    minimizer into ``point``, the gradient there into ``grad``.

    f is convex along the segment and f'(s) = grad sdf . (b - a) is nondecreasing: the
    minimum is at an end when f' does not change sign, else at the root of f' inside,
    found by regula falsi alternating with bisection (the bracket at least halves every
    two steps) until |f'| times the bracket, a bound on f's error, is below 1e-13 m.
    """
    e0, e1, e2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    f = _sdf_posed(kind, R, t, size, a[0], a[1], a[2], grad)
    g_lo = grad[0] * e0 + grad[1] * e1 + grad[2] * e2
    point[0], point[1], point[2] = a[0], a[1], a[2]
    if g_lo >= 0.0:  # rising from a (a zero-length segment too)
        return f
    f = _sdf_posed(kind, R, t, size, b[0], b[1], b[2], grad)
    g_hi = grad[0] * e0 + grad[1] * e1 + grad[2] * e2
    point[0], point[1], point[2] = b[0], b[1], b[2]
    if g_hi <= 0.0:  # falling all the way to b
        return f
    lo, hi = 0.0, 1.0
    for step in range(_SEARCH_STEPS):
        s = 0.5 * (lo + hi) if step % 2 else lo - g_lo * (hi - lo) / (g_hi - g_lo)
        if not lo < s < hi:
            s = 0.5 * (lo + hi)
        point[0], point[1], point[2] = a[0] + s * e0, a[1] + s * e1, a[2] + s * e2
        f = _sdf_posed(kind, R, t, size, point[0], point[1], point[2], grad)
        g = grad[0] * e0 + grad[1] * e1 + grad[2] * e2
        if g > 0.0:
            hi, g_hi = s, g
        elif g < 0.0:
            lo, g_lo = s, g
        else:
            break
        if abs(g) * (hi - lo) <= 1e-13:
            break
    return f


@numba.njit(cache=True, inline="always")
def _closest_on_segment(a, b, x0, x1, x2, out):
    """The point of segment [a, b] closest to x, into ``out``."""
    e0, e1, e2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    ee = e0 * e0 + e1 * e1 + e2 * e2
    s = 0.0
    if ee > 0.0:
        s = min(1.0, max(0.0, ((x0 - a[0]) * e0 + (x1 - a[1]) * e1 + (x2 - a[2]) * e2) / ee))
    out[0], out[1], out[2] = a[0] + s * e0, a[1] + s * e1, a[2] + s * e2


@numba.njit(cache=True, inline="always")
def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


@numba.njit(cache=True)
def _segments_closest(a, b, c, d, pa, pc):
    """Closest points of segments [a, b] and [c, d] (Ericson, Real-Time Collision
    Detection, 5.1.9) into ``pa`` (on the first) and ``pc``."""
    d1, d2, r = b - a, d - c, a - c
    aa, ee, f = _dot(d1, d1), _dot(d2, d2), _dot(d2, r)
    if aa <= 1e-18 and ee <= 1e-18:
        s = t = 0.0
    elif aa <= 1e-18:
        s, t = 0.0, min(1.0, max(0.0, f / ee))
    else:
        cc = _dot(d1, r)
        if ee <= 1e-18:
            t, s = 0.0, min(1.0, max(0.0, -cc / aa))
        else:
            bb = _dot(d1, d2)
            den = aa * ee - bb * bb
            s = min(1.0, max(0.0, (bb * f - cc * ee) / den)) if den > 1e-18 else 0.0
            t = (bb * s + f) / ee
            if t < 0.0:
                t, s = 0.0, min(1.0, max(0.0, -cc / aa))
            elif t > 1.0:
                t, s = 1.0, min(1.0, max(0.0, (bb - cc) / aa))
    for i in range(3):
        pa[i] = a[i] + s * d1[i]
        pc[i] = c[i] + t * d2[i]


@numba.njit(cache=True, inline="always")
def _sdf_rect(p0, p1, h0, h1, grad):
    """2-D signed distance to a rectangle of half sizes h (its frame); gradient into grad."""
    q0, q1 = abs(p0) - h0, abs(p1) - h1
    o0, o1 = max(q0, 0.0), max(q1, 0.0)
    outside = math.sqrt(o0 * o0 + o1 * o1)
    if outside > 0.0:
        grad[0], grad[1] = math.copysign(o0 / outside, p0), math.copysign(o1 / outside, p1)
        return outside
    if q0 >= q1:
        grad[0], grad[1] = math.copysign(1.0, p0), 0.0
        return q0
    grad[0], grad[1] = 0.0, math.copysign(1.0, p1)
    return q1


@numba.njit(cache=True)
def _prisms(c, radius, half, kind, R, t, size, nhat, witness):
    """The base's upright cylinder (centre c, radius, half length) against an upright
    cylinder or a box turned about z: the 2-D distance and the height gap combined."""
    d0, d1 = c[0] - t[0], c[1] - t[1]
    if kind == O_BOX:
        p0 = R[0, 0] * d0 + R[1, 0] * d1  # in the box's frame (a turn about z)
        p1 = R[0, 1] * d0 + R[1, 1] * d1
        f = _sdf_rect(p0, p1, size[0], size[1], witness)  # the 2-D gradient, for now
        g0 = R[0, 0] * witness[0] + R[0, 1] * witness[1]
        g1 = R[1, 0] * witness[0] + R[1, 1] * witness[1]
        o_half = size[2]
    else:
        rho = math.sqrt(d0 * d0 + d1 * d1)
        f = rho - size[0]
        g0, g1 = (d0 / rho, d1 / rho) if rho > 1e-12 else (1.0, 0.0)
        o_half = size[1]
    dxy = f - radius
    r_lo, r_hi = c[2] - half, c[2] + half
    o_lo, o_hi = t[2] - o_half, t[2] + o_half
    up, down = o_hi - r_lo, r_hi - o_lo  # how far the robot must rise / sink to clear it
    if up <= 0.0:
        dz, sz, z = -up, 1.0, r_lo
    elif down <= 0.0:
        dz, sz, z = -down, -1.0, r_hi
    elif up < down:
        dz, sz, z = -up, 1.0, r_lo
    else:
        dz, sz, z = -down, -1.0, r_hi
    if dxy > 0.0 and dz > 0.0:
        dist = math.sqrt(dxy * dxy + dz * dz)
        nhat[0], nhat[1], nhat[2] = dxy * g0 / dist, dxy * g1 / dist, dz * sz / dist
    elif dxy >= dz:
        dist = dxy
        nhat[0], nhat[1], nhat[2] = g0, g1, 0.0
        z = 0.5 * (max(r_lo, o_lo) + min(r_hi, o_hi))  # the middle of the shared heights
    else:
        dist = dz
        nhat[0], nhat[1], nhat[2] = 0.0, 0.0, sz
    if dxy < 0.0 and not dxy >= dz:  # apart in height only: a point over both shapes,
        inset = max(f, 0.0)  # the obstacle's closest to the disk's centre
    else:
        inset = radius  # the disk's rim towards the obstacle
    witness[0], witness[1], witness[2] = c[0] - inset * g0, c[1] - inset * g1, z
    return dist


@numba.njit(cache=True)
def robot_obstacle_pairs(X_WB, geometry_body, X_BG, X_WG, robot_kind, robot_radius,
                         robot_half, robot_bound, slot_kind, slot_R, slot_t, slot_size,
                         slot_bound, slot_on, cutoff, out_geometry, out_slot, out_distance,
                         out_p, out_n):
    """All (robot geometry, obstacle slot) pairs with signed distance <= ``cutoff``.

    X_WB (B, 3, 4) robot body poses, ``geometry_body`` (G) each geometry's body, X_BG
    (G, 3, 4) its pose there, X_WG (G, 3, 4) a buffer for the poses in W; ``robot_kind``
    R_CAPSULE / R_CYLINDER; the slots' ``slot_kind`` O_*, poses (R, t), ``slot_size``
    (radius; half length | box half sizes), ``slot_on`` False for a slot not in the
    scene; ``*_bound`` bounding-sphere radii [m]. Writes the pairs into the ``out_*``
    arrays (G * K rows); returns how many.
    """
    G, K = X_BG.shape[0], slot_t.shape[0]
    for g in range(G):
        compose(X_WB[geometry_body[g]], X_BG[g], X_WG[g])
    a, b = np.empty(3), np.empty(3)  # the robot capsule's segment
    e0, e1 = np.empty(3), np.empty(3)  # the obstacle's segment (a shaft; a sphere: a point)
    pa, pc = np.empty(3), np.empty(3)
    grad, point = np.empty(3), np.empty(3)
    nhat, p = np.empty(3), np.empty(3)
    size_c = np.zeros(3)
    n = 0
    for g in range(G):
        R, c = X_WG[g, :, :3], X_WG[g, :, 3]
        r, half = robot_radius[g], robot_half[g]
        for i in range(3):
            a[i], b[i] = c[i] - half * R[i, 2], c[i] + half * R[i, 2]
        for k in range(K):
            if not slot_on[k]:
                continue
            t = slot_t[k]
            dc = math.sqrt((c[0] - t[0]) ** 2 + (c[1] - t[1]) ** 2 + (c[2] - t[2]) ** 2)
            if dc - robot_bound[g] - slot_bound[k] > cutoff:
                continue
            kind = slot_kind[k]
            size = slot_size[k]
            s_half = size[1] if kind == O_CAPSULE else 0.0
            for i in range(3):
                e0[i] = t[i] - s_half * slot_R[k, i, 2]
                e1[i] = t[i] + s_half * slot_R[k, i, 2]
            if robot_kind[g] == R_CAPSULE:
                if kind == O_SPHERE or kind == O_CAPSULE:
                    _segments_closest(a, b, e0, e1, pa, pc)
                    v0, v1, v2 = pa[0] - pc[0], pa[1] - pc[1], pa[2] - pc[2]
                    norm = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
                    if norm > 1e-12:
                        nhat[0], nhat[1], nhat[2] = v0 / norm, v1 / norm, v2 / norm
                    else:  # the cores meet: any direction
                        nhat[0], nhat[1], nhat[2] = 0.0, 0.0, 1.0
                    dist = norm - r - size[0]
                    for i in range(3):
                        p[i] = pa[i] - r * nhat[i]
                else:
                    # sdf is 1-Lipschitz: along the segment it is at least its value at the
                    # centre less the half length (one evaluation culls most far statics)
                    if _sdf_posed(kind, slot_R[k], t, size, c[0], c[1], c[2],
                                  grad) - half - r > cutoff:
                        continue
                    f = _segment_vs_posed(a, b, kind, slot_R[k], t, size, grad, point)
                    dist = f - r
                    for i in range(3):
                        nhat[i] = grad[i]
                        p[i] = point[i] - r * grad[i]
            else:  # the base's upright cylinder
                if kind == O_SPHERE or kind == O_CAPSULE:
                    size_c[0], size_c[1] = r, half
                    if _sdf_posed(O_CYLINDER, R, c, size_c, t[0], t[1], t[2],
                                  grad) - s_half - size[0] > cutoff:
                        continue
                    f = _segment_vs_posed(e0, e1, O_CYLINDER, R, c, size_c, grad, point)
                    dist = f - size[0]
                    for i in range(3):
                        nhat[i] = -grad[i]
                        p[i] = point[i] - f * grad[i]
                else:
                    dist = _prisms(c, r, half, kind, slot_R[k], t, size, nhat, p)
            if dist <= cutoff:
                out_geometry[n], out_slot[n], out_distance[n] = g, k, dist
                out_p[n] = p
                out_n[n] = nhat
                n += 1
    return n


class PrimitiveDistances:
    """The robot-obstacle pairs of a :class:`WorldModel` within a cut-off, compiled.

    Reads the shapes and frames once from the world model's SceneGraph and the joints
    from its plant; per tick it takes the robot's positions q and the obstacle positions,
    poses the robot's bodies with its own forward kinematics, and gives the
    :class:`PairSet` that
    :meth:`WorldModel.read_pairs` gives from a SceneGraph query (up to the order of the
    pairs). Raises ValueError naming ``controller.distance_backend`` for a shape it does
    not measure.
    """

    def __init__(self, world: WorldModel):
        inspector = world.scene_graph.model_inspector()
        self._world = world
        try:
            self._tree = KinematicTree(world.plant, world.robot_instance,
                                       "controller.distance_backend = 'analytic'")
        except ValueError as e:
            raise ValueError(f"{e} (use distance_backend: scenegraph)") from e
        kinds, radius, half, bound, body, X_BG, part, joints = [], [], [], [], [], [], [], []
        base = world.plant.GetBodyByName(BASE_BODY)
        for gid in world.robot_geometry_ids:
            role = world.geometry_role(gid)
            shape = inspector.GetShape(gid)
            X = role.X_BG.GetAsMatrix34()
            name = inspector.GetName(gid)
            robot_body = world.robot_bodies[role.body_index]
            if isinstance(shape, CapsuleShape):
                kinds.append(R_CAPSULE)
                r, h = shape.radius(), shape.length() / 2
                bound.append(h + r)
            elif (isinstance(shape, CylinderShape) and robot_body.index() == base.index()
                  and abs(X[2, 2] - 1.0) < 1e-9):
                kinds.append(R_CYLINDER)
                r, h = shape.radius(), shape.length() / 2
                bound.append(math.hypot(r, h))
            else:
                raise ValueError(
                    f"controller.distance_backend = 'analytic': the robot's collision "
                    f"geometry {name!r} is a {type(shape).__name__}: expected a capsule, or "
                    "an upright cylinder on the base (use distance_backend: scenegraph)")
            radius.append(r)
            half.append(h)
            body.append(self._tree.row_of_body[int(robot_body.index())])
            X_BG.append(X)
            part.append(role.part)
            joints.append(arm_joints_moving(robot_body.name()))
        self._robot_kind = np.array(kinds, np.int64)
        self._robot_radius = np.array(radius)
        self._robot_half = np.array(half)
        self._robot_bound = np.array(bound)
        self._geometry_body = np.array(body, np.int64)
        self._X_BG = np.array(X_BG).reshape(-1, 3, 4)
        self._part = np.array(part, np.int64)
        self._joints = np.array(joints, np.int64)
        self._slots(world, inspector)
        G, K = len(kinds), len(self._slot_kind)
        self._out_geometry = np.zeros(G * K, np.int64)
        self._out_slot = np.zeros(G * K, np.int64)
        self._out_distance = np.zeros(G * K)
        self._out_p = np.zeros((G * K, 3))
        self._out_n = np.zeros((G * K, 3))
        self._out_part = np.zeros(G * K, np.int64)
        self._out_obstacle = np.zeros(G * K, np.int64)
        self._out_predicted = np.zeros(G * K, bool)
        self._out_joints = np.zeros(G * K, np.int64)
        self._slot_on = np.zeros(K, bool)
        self._X_WG = np.zeros((G, 3, 4))  # the robot geometries' poses, written per tick
        R, t = world.slot_pose_arrays()
        tree = self._tree
        self._kernel_arrays = (
            tree.parent, tree.joint, tree.q_index, tree.axis, tree.X_PF, tree.X_MC,
            tree.X_WF, tree.X_WB, self._geometry_body, self._X_BG, self._X_WG,
            self._robot_kind, self._robot_radius, self._robot_half, self._robot_bound,
            self._slot_kind, R[:K], t[:K], self._slot_size, self._slot_bound, self._slot_on,
            self._part, self._joints, self._slot_obstacle, self._slot_predicted,
            self._out_geometry, self._out_slot, self._out_distance, self._out_p, self._out_n,
            self._out_part, self._out_obstacle, self._out_predicted, self._out_joints)
        # Compiled (or loaded from numba's cache) here, not in the first control tick.
        parked = np.tile([0.0, 0.0, -1000.0], (world.num_spheres, 1))
        self.pairs(np.zeros(NQ), 0.0, parked, parked)

    def body_poses(self, q: np.ndarray) -> np.ndarray:
        """X_WB (3 x 4) of the robot's bodies at positions q (10), in the tree's order."""
        return self._tree.body_poses(q)

    def _slots(self, world: WorldModel, inspector) -> None:
        """The obstacle slots, as WorldModel orders them: spheres (N), statics (S), the
        predicted spheres (N, when the world has them)."""
        n, ns = world.num_spheres, world.num_static
        ids = {role.index if not role.predicted else n + ns + role.index: gid
               for gid in world.obstacle_geometry_ids
               for role in [world.geometry_role(gid)]}
        K = 2 * n + ns if world.with_predicted else n + ns
        kind, size, bound = np.zeros(K, np.int64), np.zeros((K, 3)), np.zeros(K)
        for k in range(K):
            shape = inspector.GetShape(ids[k])
            if isinstance(shape, SphereShape):
                kind[k], size[k, 0], bound[k] = O_SPHERE, shape.radius(), shape.radius()
            elif isinstance(shape, CapsuleShape):
                kind[k] = O_CAPSULE
                size[k, :2] = shape.radius(), shape.length() / 2
                bound[k] = shape.radius() + shape.length() / 2
            elif isinstance(shape, CylinderShape):
                kind[k] = O_CYLINDER
                size[k, :2] = shape.radius(), shape.length() / 2
                bound[k] = math.hypot(shape.radius(), shape.length() / 2)
            elif isinstance(shape, BoxShape):
                kind[k] = O_BOX
                size[k] = shape.width() / 2, shape.depth() / 2, shape.height() / 2
                bound[k] = float(np.linalg.norm(size[k]))
            else:  # pragma: no cover - the world model adds only these
                raise ValueError(f"controller.distance_backend = 'analytic': obstacle "
                                 f"{inspector.GetName(ids[k])!r}: no {type(shape).__name__}")
        self._slot_kind, self._slot_size, self._slot_bound = kind, size, bound
        index = np.arange(K)
        self._slot_obstacle = np.where(index >= n + ns, index - (n + ns), index)
        self._slot_predicted = index >= n + ns

    def pairs(self, q: np.ndarray, cutoff: float, p_spheres: np.ndarray,
              p_predicted: np.ndarray | None = None) -> PairSet:
        """The pairs within ``cutoff`` [m]: the robot at positions q (10), the spheres at
        ``p_spheres`` (N x 3, W; parked ones far below) and at ``p_predicted``. A sphere
        (or a shaft) with a non-finite position is not in the scene."""
        n = self._pairs_into(q, cutoff, p_spheres, p_predicted)
        return PairSet(*(a[:n].copy() for a in self.output_arrays()))

    def read_distances(self, q: np.ndarray, cutoff: float, p_spheres: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(part, obstacle index, signed distance [m]) of the pairs within ``cutoff``, as
        :meth:`WorldModel.read_distances` reads them from a query (the spheres only, no
        predicted ones): views of this object's arrays, overwritten by the next call."""
        n = self._pairs_into(q, cutoff, p_spheres, None)
        return self._out_part[:n], self._out_obstacle[:n], self._out_distance[:n]

    def last_body_poses(self) -> np.ndarray:
        """X_WB (B x 3 x 4) of the robot's bodies at the last call's q, in its tree's order
        (the tree's buffer, overwritten by the next call)."""
        return self._tree.X_WB

    def _pairs_into(self, q: np.ndarray, cutoff: float, p_spheres: np.ndarray,
                    p_predicted: np.ndarray | None) -> int:
        """The pairs into the output arrays; returns their number."""
        self._world.obstacle_poses(p_spheres, p_predicted)
        used = (len(self._slot_kind) if p_predicted is not None
                else self._world.num_spheres + self._world.num_static)
        return pairs_into(np.ascontiguousarray(q, dtype=float), *self.kernel_arrays(), used,
                          cutoff)

    @property
    def num_slots(self) -> int:
        """Obstacle slots: spheres, statics, and the predicted spheres when there are."""
        return len(self._slot_kind)

    def output_arrays(self) -> tuple:
        """The arrays :func:`pairs_into` writes the pairs into, in PairSet's order (part,
        obstacle, predicted, distance, joints, p_WC, nhat_W), with room for every pair."""
        return (self._out_part, self._out_obstacle, self._out_predicted, self._out_distance,
                self._out_joints, self._out_p, self._out_n)

    def kernel_arrays(self) -> tuple:
        """The arrays :func:`pairs_into` takes between q and (used, cutoff), in its order:
        the robot's tree and geometries, the obstacle slots (their poses are the world
        model's own arrays, which ``WorldModel.obstacle_poses`` writes in place) and the
        outputs. The same objects at every call."""
        return self._kernel_arrays


@numba.njit(cache=True)
def pairs_into(q, parent, joint, q_index, axis, X_PF, X_MC, X_WF, X_WB, geometry_body, X_BG,
               X_WG, robot_kind, robot_radius, robot_half, robot_bound, slot_kind, slot_R,
               slot_t, slot_size, slot_bound, slot_on, part, joints, slot_obstacle,
               slot_predicted, out_geometry, out_slot, out_distance, out_p, out_n, out_part,
               out_obstacle, out_predicted, out_joints, used, cutoff):
    """The robot posed at q, the slots from ``used`` on and those parked (below z = -50 m)
    or not finite left out, the pairs into the first n rows of the ``out_*`` arrays (the
    PairSet's arrays: out_part, out_obstacle, out_predicted, out_distance, out_joints,
    out_p = p_WC, out_n = nhat_W); returns n."""
    forward_kinematics(q, parent, joint, q_index, axis, X_PF, X_MC, X_WF, X_WB)
    for k in range(slot_t.shape[0]):
        finite = True
        for i in range(3):
            finite &= math.isfinite(slot_t[k, i])
            for j in range(3):
                finite &= math.isfinite(slot_R[k, i, j])
        slot_on[k] = k < used and finite and slot_t[k, 2] > -50.0
    n = robot_obstacle_pairs(X_WB, geometry_body, X_BG, X_WG, robot_kind, robot_radius,
                             robot_half, robot_bound, slot_kind, slot_R, slot_t, slot_size,
                             slot_bound, slot_on, cutoff, out_geometry, out_slot, out_distance,
                             out_p, out_n)
    for i in range(n):
        g, k = out_geometry[i], out_slot[i]
        out_part[i], out_joints[i] = part[g], joints[g]
        out_obstacle[i], out_predicted[i] = slot_obstacle[k], slot_predicted[k]
    return n
