"""NEO (Haviland & Corke 2021), extended to the mobile base as in their holistic
controller: the baseline ``neo`` of Table 1 and of Experiments 2-3.

Source formulation: one QP over x = (qdot, delta),

    min 1/2 x^T Q x + C^T x   s.t.  J qdot + delta = nu_e        (slack-augmented task)
                                    d_dot >= -xi (d - d_s) / (d_i - d_s)   per pair, d < d_i
                                    joint velocity dampers near the limits
                                    x- <= x <= x+

with d_dot = nhat . (J_p qdot) - nhat . v_obs for a moving obstacle (NEO eliminates the
relative velocity, which is why it turns infeasible when a fast obstacle closes in). There
is no separate nominal: the task and the dampers are one QP.

What we chose for this robot: the task part (Q, C, J, nu_e) is exactly our holistic
nominal's (``nominal.HolisticNominal``: same weights, manipulability and heading terms,
posture), so NEO and SEWB differ only in how they avoid obstacles. The dampers run over
every robot-obstacle pair (base and links) within the influence distance, with the
gradient over all 9 inputs (base motion moves the links). Joint dampers: qdot_i <=
eta (rho - rho_s) / (rho_i - rho_s) with rho the distance to the upper limit (and the
mirror image at the lower one) while rho < rho_i. A failed solve falls back to the same
soft braking QP as SEWB (softened dampers, least violation, least motion).
"""

from __future__ import annotations

import numpy as np

from sewb_drake.control.nominal import NV, HolisticNominal
from sewb_drake.control.qp import INF, QpProblem, SoftBrakeSolver, make_solver, solve_checked
from sewb_drake.errors import NoSolutionFound
from sewb_drake.model.kinematics import Kinematics
from sewb_drake.model.robot import NU, RobotLimits
from sewb_drake.model.world_model import PairSet
from sewb_drake.scene.scenario import ControllerConfig, NominalConfig

MAX_PAIR_ROWS = 64  # damper rows at most (the closest pairs first)


class NeoPolicy:
    """NEO's single QP; ``__call__`` returns (u, ok, num_rows)."""

    def __init__(self, *, config: ControllerConfig, nominal: NominalConfig,
                 limits: RobotLimits, num_spheres: int):
        self.config = config
        self.limits = limits
        self.num_spheres = num_spheres
        self._task = HolisticNominal(config=nominal, limits=limits)
        self._rows = 6 + MAX_PAIR_ROWS + 14
        self.problem = QpProblem.allocate(NV, self._rows)
        self._solver = make_solver(config.solver, NV, self._rows)
        self._soft = SoftBrakeSolver(NV, self._rows)

    def damper_rows(self, pairs: PairSet, grad: np.ndarray, v_pairs: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """G u >= h for the pairs within the influence distance (closest first);
        ``v_pairs`` (P x 3) the obstacle's velocity at each pair's witness point [m/s]."""
        c = self.config
        near = np.flatnonzero((pairs.distance < c.neo_influence_m) & ~pairs.predicted)
        near = near[np.argsort(pairs.distance[near])][:MAX_PAIR_ROWS]
        d = pairs.distance[near]
        closing = (pairs.nhat_W[near] * v_pairs[near]).sum(axis=1)
        h = -c.neo_gain * (d - c.neo_stop_m) / (c.neo_influence_m - c.neo_stop_m) + closing
        return grad[near], h

    def joint_rows(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The joint velocity dampers as G u >= h (14 rows; inactive ones at -inf)."""
        c, lim = self.config, self.limits
        span = c.neo_joint_influence - c.neo_joint_stop
        G = np.zeros((14, NU))
        h = np.full(14, -INF)
        rho_up, rho_lo = lim.q_upper - q_arm, q_arm - lim.q_lower
        for j in range(7):
            if rho_up[j] < c.neo_joint_influence:  # -qdot_j >= -eta (rho - rho_s) / span
                G[j, 2 + j] = -1.0
                h[j] = -c.neo_joint_gain * (rho_up[j] - c.neo_joint_stop) / span
            if rho_lo[j] < c.neo_joint_influence:  # qdot_j >= -eta (rho - rho_s) / span
                G[7 + j, 2 + j] = 1.0
                h[7 + j] = -c.neo_joint_gain * (rho_lo[j] - c.neo_joint_stop) / span
        return G, h

    def build_qp(self, kin: Kinematics, target: np.ndarray, pairs: PairSet, grad: np.ndarray,
                 v_pairs: np.ndarray) -> QpProblem:
        task = self._task.build_qp(kin, target)
        p = self.problem
        p.H, p.f[:], p.lb[:], p.ub[:] = task.H, task.f, task.lb, task.ub
        p.clear_rows()
        p.A[:6], p.lower[:6], p.upper[:6] = task.A, task.lower, task.upper
        G, h = self.damper_rows(pairs, grad, v_pairs)
        k = 6 + len(h)
        p.A[6:k, :NU], p.lower[6:k] = G, h
        G, h = self.joint_rows(kin.q[3:])
        p.A[k:k + 14, :NU], p.lower[k:k + 14] = G, h
        return p

    def __call__(self, kin: Kinematics, target: np.ndarray, pairs: PairSet, grad: np.ndarray,
                 v_pairs: np.ndarray) -> tuple[np.ndarray, bool]:
        p = self.build_qp(kin, target, pairs, grad, v_pairs)
        try:
            return solve_checked(self._solver, p)[:NU], True
        except NoSolutionFound:
            pass
        # Soft brake: the inequality rows softened, the task dropped (as SEWB's fallback).
        p.lower[:6], p.upper[:6] = -INF, INF
        p.f[:] = 0.0
        p.lb[NU:], p.ub[NU:] = 0.0, 0.0
        try:
            return self._soft.solve(p)[:NU], False
        except NoSolutionFound:
            return np.zeros(NU), False
