"""Whole-body kinematics with respect to u (paper §3.1, Eq. exp_v), without finite differences.

One :class:`Kinematics` snapshot per tick holds the EE pose and its spatial Jacobian J_u
(6 x 9, rows [angular; linear], W frame). From its columns alone come:

- the Jacobian of any robot point p: the arm column j is J_v,j(EE) + w_j x (p - p_WE)
  for the joints j that move p (w_j the joint axis, the angular column), the base columns
  are (cos phi, sin phi, 0) for v and z x (p - p_axle) for omega; so a distance gradient is
  dd/du = nhat^T J_p(u) (docs/how-it-works.md, "Distances and their gradients");
- the kinematic Hessian of the arm (Haviland & Corke, "Manipulator Differential
  Kinematics", part I) and with it the gradient of the manipulability
  m = sqrt(det(J J^T)) for the nominal controller.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numba
import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame, JacobianWrtVariable, ModelInstanceIndex

from sewb_drake.model.kinematic_tree import KinematicTree, ee_kinematics, point_in_world
from sewb_drake.model.robot import NQ, NU, input_map


@dc.dataclass
class Kinematics:
    q: np.ndarray  # (10,) robot positions
    p_WE: np.ndarray  # (3,) EE (TCP) position in W [m]
    J_u: np.ndarray  # (6, 9) EE spatial Jacobian w.r.t. u, rows [angular; linear]
    phi: float = 0.0  # base yaw [rad]
    p_axle: np.ndarray = dc.field(default_factory=lambda: np.zeros(3))  # axle centre in W [m]
    heading: np.ndarray = dc.field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))

    @staticmethod
    def make(q: np.ndarray, p_WE: np.ndarray, J_u: np.ndarray) -> Kinematics:
        phi = float(q[2])
        c, s = math.cos(phi), math.sin(phi)
        return Kinematics(q, p_WE, J_u, phi, np.array([q[0], q[1], 0.0]),
                          np.array([c, s, 0.0]))

    @property
    def arm_axes(self) -> np.ndarray:
        """(3, 7) joint axes w_j in W."""
        return self.J_u[:3, 2:]

    @property
    def arm_linear(self) -> np.ndarray:
        """(3, 7) EE linear velocity per unit joint rate, J_v,j."""
        return self.J_u[3:, 2:]


class KinematicsEvaluator:
    """Computes :class:`Kinematics` from q for a plant of the robot.

    The EE pose and J_u come from the robot's :class:`KinematicTree` in one compiled
    call: joint j's column of the spatial Jacobian is [w_j; w_j x (p_WE - o_j)] (axis w_j
    and origin o_j of its frame, revolute), [0; e_x], [0; e_y], [e_z; e_z x (p_WE - o)]
    (planar), and J_u = J_v N(phi). When built it is checked against the plant's
    CalcJacobianSpatialVelocity at a few positions; a model it does not fit (another joint
    type, or a mismatch) is computed by the plant instead. The last result is kept, so
    that the systems of one tick (nominal, SEWB) share one evaluation.
    """

    def __init__(self, plant: MultibodyPlant, robot: ModelInstanceIndex, ee_frame: Frame):
        self._plant = plant
        self._robot = robot
        self._ee = ee_frame
        self._context = plant.CreateDefaultContext()
        self._N = input_map(0.0)
        self._origin = np.zeros(3)
        self._last: Kinematics | None = None
        self._tree = self._compiled_tree(ee_frame)
        # point_gradients' loop and the cache test compiled (or loaded from numba's cache)
        # here, not in a tick
        _same(self._origin, self._origin)
        if self._tree is not None:
            self.ee_position_from(self._tree.X_WB)
        point_gradients(Kinematics.make(np.zeros(NQ), np.zeros(3), np.zeros((6, NU))),
                        np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64))

    @property
    def compiled(self) -> bool:
        """True when the compiled tree computes the kinematics (False: the plant)."""
        return self._tree is not None

    def _compiled_tree(self, ee_frame: Frame) -> KinematicTree | None:
        try:
            tree = KinematicTree(self._plant, self._robot, "KinematicsEvaluator")
        except ValueError:
            return None
        row = tree.row_of_body.get(int(ee_frame.body().index()))
        if row is None or self._plant.num_positions(self._robot) != NQ:
            return None
        self._ee_row = row
        on_path = np.zeros(len(tree.parent), bool)  # the joints between the EE and the world
        while row >= 0:
            on_path[row] = True
            row = int(tree.parent[row])
        self._X_BE = ee_frame.GetFixedPoseInBodyFrame().GetAsMatrix34()
        self._p_BE = np.ascontiguousarray(self._X_BE[:, 3])  # the EE's origin in its body
        self._on_path = on_path
        self._J_v = np.zeros((6, NQ))
        self._tree = tree
        rng = np.random.default_rng(1)
        for _ in range(3):  # against the plant's
            q = rng.uniform(-2.0, 2.0, NQ)
            mine, ref = self._from_tree(q), self._from_plant(q)
            if not (np.allclose(mine.p_WE, ref.p_WE, atol=1e-9)
                    and np.allclose(mine.J_u, ref.J_u, atol=1e-9)):  # pragma: no cover
                return None
        return tree

    def ee_position(self, q: np.ndarray) -> np.ndarray:
        """p_WE (3) [m] for robot positions q (10)."""
        return self(q).p_WE

    def ee_position_from(self, X_WB: np.ndarray) -> np.ndarray | None:
        """p_WE (3) [m] from the robot's body poses X_WB (B x 3 x 4) of a KinematicTree of
        the same plant (its rows in the same order), with the same arithmetic as
        :meth:`ee_position`'s: no second forward kinematics. None without the compiled
        tree."""
        if self._tree is None:
            return None
        p_WE = np.empty(3)
        point_in_world(X_WB, self._ee_row, self._p_BE, p_WE)
        return p_WE

    def __call__(self, q: np.ndarray) -> Kinematics:
        last = self._last
        if last is not None and _same(last.q, q):
            return last
        self._last = self._from_tree(q) if self._tree is not None else self._from_plant(q)
        return self._last

    def _from_tree(self, q: np.ndarray) -> Kinematics:
        t = self._tree
        q = np.array(q, dtype=float)  # a copy, kept by the snapshot
        p_WE, J_u, p_axle, heading = np.empty(3), np.empty((6, NU)), np.empty(3), np.empty(3)
        _tree_kinematics(q, t.parent, t.joint, t.q_index, t.axis, t.X_PF, t.X_MC, t.X_WF,
                         t.X_WB, self._ee_row, self._X_BE, self._on_path, self._N, self._J_v,
                         p_WE, J_u, p_axle, heading)
        return Kinematics(q, p_WE, J_u, float(q[2]), p_axle, heading)

    def _from_plant(self, q: np.ndarray) -> Kinematics:
        plant, context = self._plant, self._context
        plant.SetPositions(context, self._robot, q)
        world = plant.world_frame()
        J_v = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, self._ee,
                                                self._origin, world, world)[:, :NQ]
        p_WE = plant.CalcPointsPositions(context, self._ee, self._origin, world)[:, 0]
        return Kinematics.make(np.array(q, dtype=float), p_WE, J_v @ input_map(q[2], self._N))


@numba.njit(cache=True)
def _tree_kinematics(q, parent, joint, q_index, axis, X_PF, X_MC, X_WF, X_WB, ee_row, X_BE,
                     on_path, N, J_v, p_WE, J_u, p_axle, heading):
    """ee_kinematics with N = N(phi) (robot.input_map's, written into ``N``), and the axle
    centre and the heading of Kinematics.make: a snapshot in one compiled call."""
    c, s = math.cos(q[2]), math.sin(q[2])
    N[0, 0], N[1, 0], N[2, 1] = c, s, 1.0
    ee_kinematics(q, parent, joint, q_index, axis, X_PF, X_MC, X_WF, X_WB, ee_row, X_BE,
                  on_path, N, J_v, p_WE, J_u)
    p_axle[0], p_axle[1], p_axle[2] = q[0], q[1], 0.0
    heading[0], heading[1], heading[2] = c, s, 0.0


@numba.njit(cache=True)
def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """a == b elementwise, same length (np.array_equal's answer at a tenth of its cost)."""
    if a.shape[0] != b.shape[0]:
        return False
    for i in range(a.shape[0]):
        if a[i] != b[i]:
            return False
    return True


def point_gradients(kin: Kinematics, p_W: np.ndarray, nhat_W: np.ndarray,
                    joints: np.ndarray) -> np.ndarray:
    """Rows nhat^T dp/du (P x 9) for robot points p_W (P x 3) moved by ``joints`` arm joints.

    The derivative of a signed distance with witness point p and normal nhat (from the
    obstacle to the robot) along u: v moves p along the heading, omega about the axle
    (z x (p - p_axle)), arm joint j < joints by J_v,j + w_j x (p - p_WE). One compiled loop
    over the pairs (a dozen numpy calls cost more than the arithmetic).
    """
    out = np.empty((len(p_W), NU))
    _gradient_rows(kin.J_u, kin.p_axle, kin.heading, kin.p_WE, p_W, nhat_W,
                   np.asarray(joints, np.int64), out)
    return out


@numba.njit(cache=True)
def _gradient_rows(J_u, p_axle, heading, p_WE, p_W, nhat_W, joints, out):
    for i in range(p_W.shape[0]):
        n0, n1, n2 = nhat_W[i, 0], nhat_W[i, 1], nhat_W[i, 2]
        out[i, 0] = n0 * heading[0] + n1 * heading[1] + n2 * heading[2]
        out[i, 1] = n1 * (p_W[i, 0] - p_axle[0]) - n0 * (p_W[i, 1] - p_axle[1])
        d0, d1, d2 = p_W[i, 0] - p_WE[0], p_W[i, 1] - p_WE[1], p_W[i, 2] - p_WE[2]
        c0, c1, c2 = d1 * n2 - d2 * n1, d2 * n0 - d0 * n2, d0 * n1 - d1 * n0  # d x nhat
        for j in range(7):
            col = 2 + j
            if j < joints[i]:  # w_j . (d x nhat) = nhat . (w_j x d)
                out[i, col] = (n0 * J_u[3, col] + n1 * J_u[4, col] + n2 * J_u[5, col]
                               + c0 * J_u[0, col] + c1 * J_u[1, col] + c2 * J_u[2, col])
            else:
                out[i, col] = 0.0


def point_jacobian(kin: Kinematics, p_W: np.ndarray, joints: int) -> np.ndarray:
    """dp/du (3 x 9) of one robot point (the tests check point_gradients against it)."""
    J = np.zeros((3, NU))
    J[:, 0] = kin.heading
    r = p_W - kin.p_axle
    J[:, 1] = [-r[1], r[0], 0.0]
    d = p_W - kin.p_WE
    if joints:
        axes = kin.arm_axes[:, :joints].T
        J[:, 2:2 + joints] = kin.arm_linear[:, :joints] + cross3(
            axes, np.broadcast_to(d, axes.shape)).T
    return J


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (3) of two arrays of the same shape; cheap for small arrays."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


_UPPER = np.triu(np.ones((7, 7), bool), k=1)[:, :, None]  # [j, i]: j < i
_UPPER_EQ = np.triu(np.ones((7, 7), bool))[:, :, None]  # [j, i]: j <= i


def arm_hessian(J: np.ndarray) -> np.ndarray:
    """Kinematic Hessian H[j] = dJ/dq_j (7 x 6 x 7) of the arm's spatial Jacobian J (6 x 7).

    Rows of J are [angular; linear]. For revolute joints (Haviland & Corke, part I):
    d w_i/dq_j = w_j x w_i for j < i, else 0; d v_i/dq_j = w_j x v_i for j <= i, and
    w_i x v_j for j > i.
    """
    w, v = J[:3].T, J[3:].T  # (7, 3)
    W = np.broadcast_to(w[:, None, :], (7, 7, 3))  # [j, i] = w_j
    ww = cross3(W, np.broadcast_to(w[None, :, :], (7, 7, 3)))  # [j, i] = w_j x w_i
    wv = cross3(W, np.broadcast_to(v[None, :, :], (7, 7, 3)))  # [j, i] = w_j x v_i
    H = np.empty((7, 7, 6))  # [j, i, row]
    H[:, :, :3] = ww * _UPPER
    H[:, :, 3:] = np.where(_UPPER_EQ, wv, wv.transpose(1, 0, 2))
    return H.transpose(0, 2, 1)


def manipulability_gradient(J: np.ndarray) -> tuple[float, np.ndarray]:
    """m = sqrt(det(J J^T)) and dm/dq (7,) for the arm Jacobian J (6 x 7), rows [w; v].

    dm/dq_j = m <A, H_j>_F with A = (J J^T)^-1 J and H_j = dJ/dq_j (Haviland & Corke,
    part I). The sum is taken in O(n) with the triple-product identity instead of forming
    H (``arm_hessian`` does, and tests check the two against each other):
    <A, H_j> = w_j . (sum_{i>j} w_i x a_i + sum_{i>=j} v_i x b_i) + v_j . sum_{i<j} b_i x w_i,
    where a_i, b_i are the angular and linear parts of column i of A. One compiled loop;
    (0, 0) when J J^T is singular.
    """
    grad = np.empty(J.shape[1])
    return manipulability_gradient_into(np.ascontiguousarray(J, dtype=float), grad), grad


@numba.njit(cache=True)
def manipulability_gradient_into(J, grad):
    """m; dm/dq into ``grad`` (zeros when J J^T is singular)."""
    n = J.shape[1]
    grad[:] = 0.0
    # J J^T = L L^T (Cholesky, 6 x 6); m = prod diag L
    L = np.zeros((6, 6))
    for i in range(6):
        for k in range(i + 1):
            total = 0.0
            for j in range(n):
                total += J[i, j] * J[k, j]
            for j in range(k):
                total -= L[i, j] * L[k, j]
            if i == k:
                if total <= 0.0:
                    return 0.0  # singular: not positive definite
                L[i, i] = math.sqrt(total)
            else:
                L[i, k] = total / L[k, k]
    m = 1.0
    for i in range(6):
        m *= L[i, i]
    if m < 1e-9:
        return m
    A = np.empty((6, n))  # (J J^T)^-1 J: forward then back substitution per column
    for c in range(n):
        for i in range(6):
            total = J[i, c]
            for j in range(i):
                total -= L[i, j] * A[j, c]
            A[i, c] = total / L[i, i]
        for i in range(5, -1, -1):
            total = A[i, c]
            for j in range(i + 1, 6):
                total -= L[j, i] * A[j, c]
            A[i, c] = total / L[i, i]
    suffix = np.zeros(3)  # sum_{i>j} w_i x a_i + sum_{i>=j} v_i x b_i, j from the last
    for j in range(n - 1, -1, -1):
        w, v, b = J[:3, j], J[3:, j], A[3:, j]
        suffix[0] += v[1] * b[2] - v[2] * b[1]
        suffix[1] += v[2] * b[0] - v[0] * b[2]
        suffix[2] += v[0] * b[1] - v[1] * b[0]
        grad[j] = w[0] * suffix[0] + w[1] * suffix[1] + w[2] * suffix[2]
        a = A[:3, j]
        suffix[0] += w[1] * a[2] - w[2] * a[1]
        suffix[1] += w[2] * a[0] - w[0] * a[2]
        suffix[2] += w[0] * a[1] - w[1] * a[0]
    prefix = np.zeros(3)  # sum_{i<j} b_i x w_i
    for j in range(n):
        v = J[3:, j]
        grad[j] = m * (grad[j] + v[0] * prefix[0] + v[1] * prefix[1] + v[2] * prefix[2])
        w, b = J[:3, j], A[3:, j]
        prefix[0] += b[1] * w[2] - b[2] * w[1]
        prefix[1] += b[2] * w[0] - b[0] * w[2]
        prefix[2] += b[0] * w[1] - b[1] * w[0]
    return m
