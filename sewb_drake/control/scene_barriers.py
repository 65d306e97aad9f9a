"""The barriers of one tick, from the robot-obstacle pairs within the cut-off (paper §5.1).

:func:`evaluate_barriers` sorts the pairs (a :class:`sewb_drake.model.world_model.PairSet` with
the gradients of their distances along u) into what the constraint families read:

- per obstacle near the base, h_b = its closest base pair's distance less the safety
  margin, with its gradient now and at the obstacle's predicted position (Eq. d_b);
- per obstacle near any part of the robot, its closest pair as a barrier (what the base
  ACI circulates with ``base_aci_distance: closest_part``);
- h_m, the softmin over the arm's pairs (:func:`sewb_drake.control.barriers.arm_barrier`), its
  gradient now and predicted, and dh_m/dt from the obstacles' motion.

The sorting is one compiled loop; the barriers are small objects, one per obstacle.
"""

from __future__ import annotations

import dataclasses as dc
import typing

import numba
import numpy as np

from sewb_drake.control import barriers
from sewb_drake.control.barriers import arm_barrier_into
from sewb_drake.control.landing import LandingBarrier
from sewb_drake.model.kinematics import Kinematics, _gradient_rows
from sewb_drake.model.primitive_distances import pairs_into
from sewb_drake.model.robot import NQ, NU
from sewb_drake.model.world_model import BASE, FAR_BELOW, PairSet, pair_velocities_into
from sewb_drake.scene.scenario import ControllerConfig

_ZERO_U = np.zeros(NU)
_ZERO_U.flags.writeable = False


class BaseBarrier(typing.NamedTuple):
    """One obstacle's barrier at the base (a named tuple: several are made per tick)."""

    obstacle: int
    h: float  # h_b [m]
    grad: np.ndarray  # (9,) grad h_b w.r.t. u
    grad_predicted: np.ndarray  # (9,) grad h_b(q, xi_hat)
    nhat_W: np.ndarray  # (3,) normal from the obstacle to the base
    p_WO: np.ndarray  # (3,) obstacle witness point [m]
    v_obstacle: np.ndarray  # (3,) obstacle velocity estimate [m/s]


class ArmBarrier(typing.NamedTuple):
    """h_m and what the arm's rows read of it."""

    h: float  # h_m [m^2]
    grad: np.ndarray  # (9,)
    grad_predicted: np.ndarray  # (9,)
    dh_dt: float  # dh_m/dt from obstacle motion [m^2/s]
    min_distance: float  # [m]


@dc.dataclass
class Barriers:
    base: list[BaseBarrier]  # h_b per obstacle near the base (the base's CBF rows)
    arm: ArmBarrier | None
    # Per obstacle near any part of the robot, the closest pair (base or arm) as a barrier
    # through all inputs: what the base ACI circulates with "closest_part".
    closest: list[BaseBarrier] = dc.field(default_factory=list)
    # Per ball coming down on the deck: where and when (sewb_drake/control/landing.py).
    landing: list[LandingBarrier] = dc.field(default_factory=list)


def evaluate_barriers(pairs: PairSet, grad: np.ndarray, v_pairs: np.ndarray,
                      config: ControllerConfig, m_arm: int, num_spheres: int) -> Barriers:
    """h_b per obstacle and h_m, with gradients, from the pairs within the cut-off.

    ``grad`` (P x 9) holds d distance / du per pair; ``v_pairs`` (P x 3) the obstacle's
    velocity at each pair's witness point (zero for static ones; along a pole's shaft
    it varies, see ``WorldModel.pair_velocities``); ``m_arm`` the number of arm-obstacle
    pairs in the scene (the m of the softmin, fixed so h_m does not jump with culling);
    obstacles ``>= num_spheres`` are static. The pairs are sorted into barriers in one
    compiled loop (:func:`_sort_pairs`); per obstacle the base's barrier is its closest
    base pair now, with the gradient of its closest base pair at the predicted position.
    """
    if len(pairs) == 0:
        return Barriers([], None)
    counts, index, p_WO, arm = _sort_pairs(
        pairs.part, pairs.obstacle, pairs.predicted, pairs.distance, grad, pairs.p_WC,
        pairs.nhat_W, v_pairs, num_spheres, config.safety_margin_m, config.softmin_z, m_arm,
        softmin_delta(config, m_arm))
    return _assemble(pairs.distance, grad, pairs.nhat_W, v_pairs, counts, index, p_WO, arm,
                     config.safety_margin_m, num_spheres)


def softmin_delta(config: ControllerConfig, m_arm: int) -> float:
    """delta_s of h_m: the configured one, or the smallest that keeps h_m >= 0 sound."""
    return (barriers.softmin_margin(config.softmin_z, m_arm) if config.softmin_delta is None
            else config.softmin_delta)


def _assemble(d, grad, nhat_W, v_pairs, counts, index, p_WO, arm, margin: float,
              num_spheres: int) -> Barriers:
    """The barrier objects from the sorted pairs (:func:`_sort_pairs`' outputs). ``d``,
    ``grad``, ``nhat_W``, ``v_pairs`` and ``p_WO`` are read by pair index only: arrays over
    the pairs, or lists of their rows."""

    def barrier(k: int, i: int, j: int) -> BaseBarrier:
        # A static obstacle is where it is now; a sphere whose prediction left the cut-off
        # adds nothing (j < 0).
        g_pred = grad[j] if j >= 0 else (grad[i] if k >= num_spheres else _ZERO_U)
        return BaseBarrier(k, float(d[i]) - margin, grad[i], g_pred, nhat_W[i],
                           p_WO[i], v_pairs[i])

    base_order, any_order, now, future, closest_now, closest_future = index.tolist()
    n_base, n_any, n_arm = counts.tolist()
    base = [barrier(k, now[k], future[k]) for k in base_order[:n_base]]
    closest = [barrier(k, closest_now[k], closest_future[k]) for k in any_order[:n_any]]
    if not n_arm:
        return Barriers(base, None, closest)
    return Barriers(base, ArmBarrier(float(arm[0]), arm[3:3 + NU], arm[3 + NU:],
                                     float(arm[1]), float(arm[2])), closest)


@numba.njit(cache=True)
def _sort_pairs(part, obstacle, predicted, distance, grad, p_WC, nhat_W, v_pairs,
                num_spheres, margin, z, m_arm, delta_s):
    """:func:`_sort_pairs_into` into new arrays; returns (counts, index, p_WO, arm)."""
    P, nu = distance.shape[0], grad.shape[1]
    counts, index = np.zeros(3, np.int64), np.empty((6, obstacle.max() + 1), np.int64)
    p_WO, arm = np.empty((P, 3)), np.zeros(3 + 2 * nu)
    _sort_pairs_into(part, obstacle, predicted, distance, grad, p_WC, nhat_W, v_pairs,
                     num_spheres, margin, z, m_arm, delta_s, counts, index, p_WO, arm)
    return counts, index, p_WO, arm


@numba.njit(cache=True)
def _sort_pairs_into(part, obstacle, predicted, distance, grad, p_WC, nhat_W, v_pairs,
                     num_spheres, margin, z, m_arm, delta_s, counts, index, p_WO, arm):
    """The barriers' pairs, in one loop, into (counts, index, p_WO, arm), the first P rows
    of p_WO; ``index`` has a column per obstacle index at least, arm is written only when
    there are arm pairs (counts[2] > 0):

    - ``index`` (6 x obstacles): per obstacle k, rows 2-5 its closest base pair now and at
      the predicted position, its closest pair of any part now and predicted (-1: none);
      row 0 lists the obstacles with a base pair now, in the order their first one comes,
      row 1 those with any pair now, likewise; ``counts`` = (how many in row 0, in row 1,
      arm pairs now);
    - ``p_WO`` (P x 3) the obstacle's witness points;
    - ``arm`` (3 + 2 * 9): h_m, dh_m/dt, the smallest arm distance, grad h_m, and grad h_m
      at the predicted positions (statics where they are).
    """
    P, nu = distance.shape[0], grad.shape[1]
    index[:] = -1
    n_base = n_any = n_now = n_future = 0
    arm_now = np.empty(P, np.int64)
    arm_future = np.empty(P, np.int64)
    for i in range(P):
        k = obstacle[i]
        for c in range(3):
            p_WO[i, c] = p_WC[i, c] - distance[i] * nhat_W[i, c]
        row = 5 if predicted[i] else 4  # the closest pair of any part
        if row == 4 and index[4, k] < 0:
            index[1, n_any] = k
            n_any += 1
        if index[row, k] < 0 or distance[i] < distance[index[row, k]]:
            index[row, k] = i
        if part[i] == BASE:
            row = 3 if predicted[i] else 2
            if row == 2 and index[2, k] < 0:
                index[0, n_base] = k
                n_base += 1
            if index[row, k] < 0 or distance[i] < distance[index[row, k]]:
                index[row, k] = i
        else:
            if not predicted[i]:
                arm_now[n_now] = i
                n_now += 1
            if predicted[i] or k >= num_spheres:  # statics are where they are now
                arm_future[n_future] = i
                n_future += 1
    counts[0], counts[1], counts[2] = n_base, n_any, n_now
    if n_now == 0:
        return
    d = np.empty(n_now)
    g = np.empty((n_now, nu))
    dh_dd = np.empty(n_now)
    d_min = distance[arm_now[0]]
    for j in range(n_now):
        i = arm_now[j]
        d[j] = distance[i] - margin
        d_min = min(d_min, distance[i])
        g[j] = grad[i]
    arm[0] = arm_barrier_into(d, g, z, m_arm, delta_s, arm[3:3 + nu], dh_dd)
    dh_dt = 0.0
    for j in range(n_now):  # dd/dt = -nhat . v_obs (statics have v = 0)
        i = arm_now[j]
        dh_dt -= dh_dd[j] * (nhat_W[i, 0] * v_pairs[i, 0] + nhat_W[i, 1] * v_pairs[i, 1]
                             + nhat_W[i, 2] * v_pairs[i, 2])
    arm[1], arm[2] = dh_dt, d_min
    if n_future == 0:
        arm[3 + nu:] = 0.0
    else:
        d = np.empty(n_future)
        g = np.empty((n_future, nu))
        for j in range(n_future):
            i = arm_future[j]
            d[j] = distance[i] - margin
            g[j] = grad[i]
        arm_barrier_into(d, g, z, m_arm, delta_s, arm[3 + nu:], np.empty(n_future))


class PairBarriers:
    """The analytic backend's pairs, their gradients and velocities and the barriers'
    sorting in one compiled call: what ``PrimitiveDistances.pairs``, ``point_gradients``,
    ``WorldModel.pair_velocities`` and :func:`evaluate_barriers` give one by one, with the
    same numbers (the same compiled loops), into arrays it owns. The PairSet, gradients and
    velocities it returns are views of them: valid until its next call (the tick's)."""

    def __init__(self, primitives, world, config: ControllerConfig, m_arm: int):
        self._world = world
        self._kernel = primitives.kernel_arrays()
        self._outputs = primitives.output_arrays()
        rows = len(self._outputs[0])  # the most pairs there can be
        self._grad = np.zeros((rows, NU))
        self._v_pairs = np.zeros((rows, 3))
        # _sort_pairs_into's outputs
        self._counts = np.zeros(3, np.int64)
        self._index = np.zeros((6, world.num_spheres + world.num_static), np.int64)
        self._p_WO = np.zeros((rows, 3))
        self._arm = np.zeros(3 + 2 * NU)
        # What _assemble takes a row of, as lists of row views (a list's item instead of a
        # new view of the array for each), and per pair count the PairSet and the
        # gradients' and velocities' views: the arrays are the same at every call.
        distance, nhat_W = self._outputs[3], self._outputs[6]
        self._rows = tuple(list(a) for a in (self._grad, nhat_W, self._v_pairs, self._p_WO))
        self._views = [(PairSet(*(a[:n] for a in self._outputs)), self._grad[:n],
                        self._v_pairs[:n], distance[:n]) for n in range(rows + 1)]
        self._num_spheres, self._margin = world.num_spheres, config.safety_margin_m
        # _sort_pairs' parameters
        self._params = (self._num_spheres, self._margin, config.softmin_z, m_arm,
                        softmin_delta(config, m_arm))
        self._used = primitives.num_slots  # every slot, the predicted spheres' too
        # compiled (or loaded from numba's cache) here, not in the first control tick
        parked = np.tile(FAR_BELOW, (world.num_spheres, 1))
        self(Kinematics.make(np.zeros(NQ), np.zeros(3), np.zeros((6, NU))), np.zeros(NQ), 0.0,
             parked, np.zeros((world.num_spheres + world.num_static, 3)), parked)

    def __call__(self, kin, q: np.ndarray, cutoff: float, p: np.ndarray,
                 v_obstacles: np.ndarray, pred: np.ndarray
                 ) -> tuple[PairSet, np.ndarray, np.ndarray, Barriers]:
        """(pairs, d distance / du per pair (P x 9), the obstacle's velocity at each pair
        (P x 3), the barriers) for the robot at q (10), the spheres at p and pred (n x 3,
        non-finite ones out of the scene), ``v_obstacles`` per obstacle (n + statics, 3)."""
        self._world.obstacle_poses(p, pred)
        n = _pair_barriers(
            *self._outputs, kin.J_u, kin.p_axle, kin.heading, kin.p_WE, v_obstacles, p, pred,
            self._world.pole_of, self._grad, self._v_pairs, *self._params, self._counts,
            self._index, self._p_WO, self._arm, np.ascontiguousarray(q, dtype=float),
            *self._kernel, self._used, cutoff)
        pairs, grad, v_pairs, distance = self._views[n]
        if n == 0:
            return pairs, grad, v_pairs, Barriers([], None)
        grad_rows, nhat_rows, v_rows, p_WO_rows = self._rows
        return pairs, grad, v_pairs, _assemble(distance.tolist(), grad_rows, nhat_rows, v_rows,
                                               self._counts, self._index, p_WO_rows, self._arm,
                                               self._margin, self._num_spheres)


@numba.njit(cache=True)
def _pair_barriers(part, obstacle, predicted, distance, joints, p_WC, nhat_W, J_u, p_axle,
                   heading, p_WE, v_obstacles, p_spheres, p_predicted, pole_of, grad, v_pairs,
                   num_spheres, margin, z, m_arm, delta_s, counts, index, p_WO, arm, q,
                   *kernel):
    """:class:`PairBarriers`' call: ``pairs_into(q, *kernel)``, which writes the pairs into
    the first n rows of ``part`` ... ``nhat_W`` (PrimitiveDistances.output_arrays, among
    its arrays), then _gradient_rows, pair_velocities_into and _sort_pairs_into (into
    counts, index, p_WO and arm) on them; returns n (when 0, nothing but the pairs is
    written)."""
    n = pairs_into(q, *kernel)
    if n == 0:
        return n
    _gradient_rows(J_u, p_axle, heading, p_WE, p_WC[:n], nhat_W[:n], joints[:n], grad[:n])
    pair_velocities_into(obstacle[:n], predicted[:n], p_WC[:n], distance[:n], nhat_W[:n],
                         v_obstacles, p_spheres, p_predicted, True, pole_of, v_pairs[:n])
    _sort_pairs_into(part[:n], obstacle[:n], predicted[:n], distance[:n], grad[:n], p_WC[:n],
                     nhat_W[:n], v_pairs[:n], num_spheres, margin, z, m_arm, delta_s, counts,
                     index, p_WO, arm)
    return n


def compile_barriers(config: ControllerConfig) -> None:
    """Compiles (or loads from numba's cache) :func:`evaluate_barriers`' loop, so that the
    first control tick does not."""
    pairs = PairSet(np.array([BASE, 1]), np.zeros(2, np.int64), np.zeros(2, bool),
                    np.ones(2), np.zeros(2, np.int64), np.zeros((2, 3)), np.zeros((2, 3)))
    evaluate_barriers(pairs, np.zeros((2, NU)), np.zeros((2, 3)), config, 2, 1)
