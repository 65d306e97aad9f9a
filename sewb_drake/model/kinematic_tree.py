"""The robot's joints as tables for compiled forward kinematics (no plant in the tick).

:class:`KinematicTree` reads a plant's weld, revolute and planar joints once, parents
first, and checks its poses against the plant's; :func:`forward_kinematics` poses every
body from q in one compiled loop, and :func:`ee_kinematics` adds the EE's position and
its spatial Jacobian w.r.t. u. Used by :class:`sewb_drake.model.kinematics.KinematicsEvaluator`
(EE pose and J_u) and by the analytic distances (sewb_drake/model/primitive_distances.py).
Transforms are 3 x 4 arrays [R | p].
"""

from __future__ import annotations

import math

import numba
import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

J_FIXED, J_REVOLUTE, J_PLANAR = 0, 1, 2


class KinematicTree:
    """A plant's joints as tables for compiled forward kinematics, parents first.

    Each row is a body C with the joint from its parent P: X_WC = X_WP X_PF X_FM(q) X_MC,
    X_FM a turn about ``axis`` (revolute), (x, y, turn about z) (planar) or the identity
    (fixed; a weld's own X_FM folded into X_PF). Read from the plant when built and checked
    against the plant's body poses at a few positions; other joint types are refused
    (ValueError naming the joint and ``what``, the feature that needs the tables).
    """

    def __init__(self, plant: MultibodyPlant, robot: ModelInstanceIndex, what: str):
        pending = [plant.get_joint(j) for j in plant.GetJointIndices(robot)]
        world_body = int(plant.world_body().index())
        self.row_of_body: dict[int, int] = {}  # body index -> row
        rows = []
        while pending:
            joint = next((j for j in pending if int(j.parent_body().index()) == world_body
                          or int(j.parent_body().index()) in self.row_of_body), None)
            if joint is None:  # pragma: no cover - a plant's joints form a tree
                raise ValueError(f"{what}: the robot's joints do not form a tree from the world")
            pending.remove(joint)
            X_PF = joint.frame_on_parent().GetFixedPoseInBodyFrame()
            axis = np.zeros(3)
            kind = joint.type_name()
            if kind == "weld":
                X_PF, jtype = X_PF.multiply(joint.X_FM()), J_FIXED
            elif kind == "revolute":
                jtype, axis = J_REVOLUTE, joint.revolute_axis()
            elif kind == "planar":
                jtype = J_PLANAR
            else:
                raise ValueError(f"{what}: joint {joint.name()!r} is {kind}: expected weld, "
                                 "revolute or planar")
            parent = int(joint.parent_body().index())
            X_MC = joint.frame_on_child().GetFixedPoseInBodyFrame().inverse()
            self.row_of_body[int(joint.child_body().index())] = len(rows)
            rows.append((self.row_of_body.get(parent, -1), jtype, joint.position_start(), axis,
                         X_PF.GetAsMatrix34(), X_MC.GetAsMatrix34(), joint.child_body()))
        self.parent = np.array([r[0] for r in rows], np.int64)
        self.joint = np.array([r[1] for r in rows], np.int64)
        self.q_index = np.array([r[2] for r in rows], np.int64)
        self.axis = np.array([r[3] for r in rows]).reshape(-1, 3)
        self.X_PF = np.array([r[4] for r in rows]).reshape(-1, 3, 4)
        self.X_MC = np.array([r[5] for r in rows]).reshape(-1, 3, 4)
        self.X_WF = np.zeros((len(rows), 3, 4))  # per row its joint's frame F in W
        self.X_WB = np.zeros((len(rows), 3, 4))
        context = plant.CreateDefaultContext()
        rng = np.random.default_rng(0)
        for _ in range(3):  # the tables against the plant
            q = rng.uniform(-2.0, 2.0, plant.num_positions(robot))
            plant.SetPositions(context, robot, q)
            self.body_poses(q)
            for (*_, body), X in zip(rows, self.X_WB, strict=True):
                X_ref = plant.EvalBodyPoseInWorld(context, body).GetAsMatrix34()
                if not np.allclose(X, X_ref, atol=1e-9):  # pragma: no cover
                    raise ValueError(f"{what}: the pose of {body.name()!r} differs from the "
                                     "plant's")

    def body_poses(self, q: np.ndarray) -> np.ndarray:
        """X_WB (B x 3 x 4) of the bodies at positions q, in the tree's order (the tree's
        own buffer, overwritten by the next call)."""
        forward_kinematics(np.ascontiguousarray(q, dtype=float), self.parent, self.joint,
                           self.q_index, self.axis, self.X_PF, self.X_MC, self.X_WF,
                           self.X_WB)
        return self.X_WB


@numba.njit(cache=True)
def forward_kinematics(q, parent, joint, q_index, axis, X_PF, X_MC, X_WF, X_WB):
    """Body poses X_WB (B, 3, 4) and joint frames X_WF of a tree in topological order:
    X_WF = X_WP X_PF, X_WC = X_WF X_FM(q) X_MC (see :class:`KinematicTree`)."""
    M = np.empty((3, 4))
    A = np.empty((3, 4))
    for b in range(parent.shape[0]):
        # M = X_FM
        M[:, :] = 0.0
        M[0, 0] = M[1, 1] = M[2, 2] = 1.0
        if joint[b] == J_REVOLUTE:
            th = q[q_index[b]]
            c, s = math.cos(th), math.sin(th)
            x, y, z = axis[b, 0], axis[b, 1], axis[b, 2]
            C = 1.0 - c
            M[0, 0], M[0, 1], M[0, 2] = c + x * x * C, x * y * C - z * s, x * z * C + y * s
            M[1, 0], M[1, 1], M[1, 2] = y * x * C + z * s, c + y * y * C, y * z * C - x * s
            M[2, 0], M[2, 1], M[2, 2] = z * x * C - y * s, z * y * C + x * s, c + z * z * C
        elif joint[b] == J_PLANAR:
            i = q_index[b]
            c, s = math.cos(q[i + 2]), math.sin(q[i + 2])
            M[0, 0], M[0, 1], M[1, 0], M[1, 1] = c, -s, s, c
            M[0, 3], M[1, 3] = q[i], q[i + 1]
        if parent[b] >= 0:
            compose(X_WB[parent[b]], X_PF[b], X_WF[b])
        else:
            X_WF[b] = X_PF[b]
        compose(X_WF[b], M, A)  # X_WM
        compose(A, X_MC[b], X_WB[b])


@numba.njit(cache=True, inline="always")
def compose(X, Y, out):
    """out = X Y for 3 x 4 rigid transforms [R | p]."""
    for i in range(3):
        for j in range(4):
            v = X[i, 0] * Y[0, j] + X[i, 1] * Y[1, j] + X[i, 2] * Y[2, j]
            out[i, j] = v + X[i, 3] if j == 3 else v


@numba.njit(cache=True)
def point_in_world(X_WB, row, p_B, out):
    """out = X_WB[row] p_B: a point fixed in the body of ``row``, at p_B (3) in its frame B,
    in W."""
    X = X_WB[row]
    for i in range(3):
        out[i] = X[i, 0] * p_B[0] + X[i, 1] * p_B[1] + X[i, 2] * p_B[2] + X[i, 3]


@numba.njit(cache=True)
def ee_kinematics(q, parent, joint, q_index, axis, X_PF, X_MC, X_WF, X_WB, ee_row, X_BE,
                  on_path, N, J_v, p_WE, J_u):
    """The EE's position p_WE and J_u = J_v N (rows [angular; linear], W) into the last
    three arrays; ``on_path`` marks the rows whose joint moves the EE."""
    forward_kinematics(q, parent, joint, q_index, axis, X_PF, X_MC, X_WF, X_WB)
    point_in_world(X_WB, ee_row, X_BE[:, 3], p_WE)
    J_v[:, :] = 0.0
    w, r = np.empty(3), np.empty(3)
    for b in range(parent.shape[0]):
        if not on_path[b] or joint[b] == J_FIXED:
            continue
        F, i = X_WF[b], q_index[b]
        if joint[b] == J_REVOLUTE:
            for k in range(3):
                w[k] = F[k, 0] * axis[b, 0] + F[k, 1] * axis[b, 1] + F[k, 2] * axis[b, 2]
                r[k] = p_WE[k] - F[k, 3]
            col = i
        else:  # planar: x and y along F's axes, then the turn about F's z at M's origin
            x, y = q[i], q[i + 1]
            for k in range(3):
                J_v[3 + k, i], J_v[3 + k, i + 1] = F[k, 0], F[k, 1]
                w[k] = F[k, 2]
                r[k] = p_WE[k] - (F[k, 3] + F[k, 0] * x + F[k, 1] * y)
            col = i + 2
        J_v[0, col], J_v[1, col], J_v[2, col] = w[0], w[1], w[2]
        J_v[3, col] += w[1] * r[2] - w[2] * r[1]
        J_v[4, col] += w[2] * r[0] - w[0] * r[2]
        J_v[5, col] += w[0] * r[1] - w[1] * r[0]
    for a in range(6):
        for c in range(N.shape[1]):
            total = 0.0
            for k in range(N.shape[0]):
                total += J_v[a, k] * N[k, c]
            J_u[a, c] = total
