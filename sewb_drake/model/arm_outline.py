"""The arm's collision capsules as a few spheres in the base's frame, for a look ahead.

The brake's escape and the nominal's steering (sewb_drake/control/escape.py) drive the
base along candidate arcs and score each by its clearance over a second. The deck alone
is not the robot: an arc that takes the deck out of a pole's sweep can carry the arm
into another pole (Exp 3b seed 65: the base drove 1.5 m forward out of a swing at the
deck, into the stab at the arm). :class:`ArmOutline` gives the arm as it stands now,
each capsule (radius r, half length H) as ``SPHERES_PER_CAPSULE`` spheres of radius r
along its axis, in the base frame B (x ahead, y left, from the axle centre on the floor,
z up), so that the escape moves it with the base along each arc, rigidly: the arm's own
motion over the arc is left to the arm's rows.

Units: m. Built from the world model's plant and SceneGraph; a robot whose joints the
compiled tree does not read has no outline (:meth:`ArmOutline.of` returns None).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from pydrake.geometry import Capsule as CapsuleShape

from sewb_drake.model.kinematic_tree import KinematicTree
from sewb_drake.model.world_model import ARM, WorldModel

SPHERES_PER_CAPSULE = 3  # along each capsule's axis: its two ends and its middle


class ArmOutline:
    """The arm's capsules as spheres (centre in B, radius) at positions q; see the module
    docstring."""

    def __init__(self, world: WorldModel):
        self._tree = KinematicTree(world.plant, world.robot_instance, "the escape's arm outline")
        inspector = world.scene_graph.model_inspector()
        rows, frames, radii, halves = [], [], [], []
        for gid in world.robot_geometry_ids:
            role = world.geometry_role(gid)
            shape = inspector.GetShape(gid)
            if role.part != ARM or not isinstance(shape, CapsuleShape):
                continue
            body = world.robot_bodies[role.body_index]
            rows.append(self._tree.row_of_body[int(body.index())])
            frames.append(role.X_BG.GetAsMatrix34())
            radii.append(shape.radius())
            halves.append(shape.length() / 2)
        self._rows = np.array(rows, np.int64)
        self._X_BG = np.array(frames).reshape(-1, 3, 4)
        self._radius = np.array(radii)
        self._half = np.array(halves)
        # (m, 4): each sphere's centre in B and its radius, written by spheres()
        self._out = np.zeros((SPHERES_PER_CAPSULE * len(rows), 4))
        _spheres_in_base(np.zeros(10), self._tree.body_poses(np.zeros(10)), self._rows,
                         self._X_BG, self._radius, self._half, self._out)  # compiled here

    @staticmethod
    def of(world: WorldModel) -> ArmOutline | None:
        """The world's arm outline, or None when its joints are not the tree's kinds."""
        try:
            return ArmOutline(world)
        except ValueError:
            return None

    @property
    def num_spheres(self) -> int:
        return len(self._out)

    def spheres(self, q: np.ndarray) -> np.ndarray:
        """(m, 4) each sphere's centre in B [m] and radius [m] at positions q (10): this
        object's array, overwritten by the next call."""
        X_WB = self._tree.body_poses(q)
        _spheres_in_base(np.ascontiguousarray(q, dtype=float), X_WB, self._rows, self._X_BG,
                         self._radius, self._half, self._out)
        return self._out


@numba.njit(cache=True)
def _spheres_in_base(q, X_WB, rows, X_BG, radius, half, out):
    """Each capsule's SPHERES_PER_CAPSULE centres, taken along its axis (z of its frame G)
    from -H to +H, in B: the world point less the axle centre (q[0], q[1], 0), turned by
    -phi (q[2]) about z."""
    c, s = math.cos(q[2]), math.sin(q[2])
    k = 0
    for g in range(rows.shape[0]):
        X = X_WB[rows[g]]
        G = X_BG[g]
        for j in range(SPHERES_PER_CAPSULE):
            z = half[g] * (2.0 * j / (SPHERES_PER_CAPSULE - 1) - 1.0)
            # the point (0, 0, z) of G in the body, then in W
            pb0 = G[0, 3] + G[0, 2] * z
            pb1 = G[1, 3] + G[1, 2] * z
            pb2 = G[2, 3] + G[2, 2] * z
            w0 = X[0, 0] * pb0 + X[0, 1] * pb1 + X[0, 2] * pb2 + X[0, 3] - q[0]
            w1 = X[1, 0] * pb0 + X[1, 1] * pb1 + X[1, 2] * pb2 + X[1, 3] - q[1]
            w2 = X[2, 0] * pb0 + X[2, 1] * pb1 + X[2, 2] * pb2 + X[2, 3]
            out[k, 0] = c * w0 + s * w1
            out[k, 1] = -s * w0 + c * w1
            out[k, 2] = w2
            out[k, 3] = radius[g]
            k += 1
