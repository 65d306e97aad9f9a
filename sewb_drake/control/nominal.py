"""Holistic whole-body nominal controller (paper §5.3, Eq. QP_v and Eq. equa).

nu = (u, delta) in R^15; min 1/2 nu^T H nu + g^T nu  s.t.  J_u u + delta = v*,
|u_i| <= u_max_i. v* = (0, sat(k (p_target - p_WE))) is a proportional EE servo (rows
[angular; linear], W frame); the angular slack is cheap, so the orientation is free (the
paper's targets are positions). H is diagonal and positive; g holds, as in Haviland et
al.'s holistic controller, the negative manipulability gradient on the arm joints and a
term turning the base towards the target: g_omega = -k_heading * theta, theta the bearing
of the target in the base frame.

Added to the paper's description (which leaves g open): a posture term. Far from the
target the arm's H entries grow by ``posture_arm_weight`` and g pulls the arm towards a
carrying posture, u_arm -> -k (q - q_posture); it fades out as the EE error falls from
``posture_far_m`` to ``posture_near_m``. Without it the nominal stretches the arm towards
a target metres away, to its joint limits, where it has no room left to dodge.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from sewb_drake.control.qp import INF, QpProblem, make_solver
from sewb_drake.errors import NoSolutionFound
from sewb_drake.model.kinematics import Kinematics, manipulability_gradient_into
from sewb_drake.model.robot import NU, RobotLimits
from sewb_drake.scene.scenario import NominalConfig

NV = NU + 6
MANIPULABILITY_REFRESH_RAD = 0.01  # recompute dm/dq after an arm joint moved this much [rad]


class HolisticNominal:
    """u_d(q) for an EE position target; ``__call__`` returns (u_d, ok)."""

    def __init__(self, *, config: NominalConfig, limits: RobotLimits, solver: str = "daqp"):
        self.config = config
        self.problem = QpProblem.allocate(NV, 6)
        c = config
        self.problem.H = np.diag([c.weight_base_v, c.weight_base_omega] + [c.weight_arm] * 7
                                 + [c.weight_slack_angular] * 3 + [c.weight_slack_linear] * 3)
        self.problem.lb[:NU], self.problem.ub[:NU] = -limits.u_max, limits.u_max
        self.problem.lb[NU:], self.problem.ub[NU:] = -INF, INF
        self.problem.A[:, NU:] = np.eye(6)
        self._solver = make_solver(solver, NV, 6)
        self._posture = np.asarray(config.posture, dtype=float)
        self._params = np.array([c.gain, c.ee_speed_max, c.posture_near_m, c.posture_far_m,
                                 c.weight_arm, c.posture_arm_weight, c.posture_gain,
                                 c.manipulability_gain, c.heading_gain])
        # dm/dq of the arm and the arm joints it was evaluated at (NaN: not yet)
        self._dm = np.zeros(7)
        self._dm_q = np.full(7, np.nan)
        self.problem.lower[:3] = self.problem.upper[:3] = 0.0
        # compiled (or loaded from numba's cache) here, not in the first control tick
        p = self.problem
        _fill_qp(np.zeros((6, NU)), np.zeros(3), np.zeros(10), np.ones(3), self._params,
                 self._posture, self._dm.copy(), self._dm_q.copy(), p.H.copy(), p.f.copy(),
                 p.A.copy(), p.lower.copy(), p.upper.copy())

    def build_qp(self, kin: Kinematics, target: np.ndarray) -> QpProblem:
        """The QP of this tick, written into the problem's arrays in one compiled loop."""
        p = self.problem
        _fill_qp(kin.J_u, kin.p_WE, kin.q, np.asarray(target, float),
                 self._params, self._posture, self._dm, self._dm_q, p.H, p.f, p.A, p.lower,
                 p.upper)
        return p

    def __call__(self, kin: Kinematics, target: np.ndarray) -> tuple[np.ndarray, bool]:
        try:
            x = self._solver.solve(self.build_qp(kin, target))
        except NoSolutionFound:
            return np.zeros(NU), False
        return x[:NU], True


@numba.njit(cache=True)
def _fill_qp(J_u, p_WE, q, target, params, posture, dm, dm_q, H, f, A, lower, upper):
    """Writes the nominal QP's numbers for EE position p_WE (Jacobian J_u), positions q and
    the target; returns the posture blend (0 near the target, 1 far from it).

    ``dm`` holds the arm's manipulability gradient dm/dq, evaluated at the arm joints
    ``dm_q``; it is evaluated again (both updated) when an arm joint has moved more than
    MANIPULABILITY_REFRESH_RAD since (it shapes the posture, it is not a safety row).

    - rows [angular; linear] of J_u u + delta = v*, v* = (0, sat(k e)), e = target - p_WE;
    - the arm's weights w = w_arm (1 + (posture_arm_weight - 1) blend) on H's diagonal;
    - g_arm = -k_m dm/dq + blend w k_p (q - q_posture), g_omega = -k_heading theta,
      theta the target's bearing in the base frame.
    """
    gain, speed_max, near, far, w_arm, posture_weight, posture_gain, k_m, k_heading = params
    moved = False
    for i in range(7):
        moved |= not abs(q[3 + i] - dm_q[i]) <= MANIPULABILITY_REFRESH_RAD  # NaN: moved
    if moved:
        manipulability_gradient_into(np.ascontiguousarray(J_u[:, 2:]), dm)
        dm_q[:] = q[3:]
    e0, e1, e2 = target[0] - p_WE[0], target[1] - p_WE[1], target[2] - p_WE[2]
    error = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    blend = min(1.0, max(0.0, (error - near) / (far - near)))
    w = w_arm * (1.0 + (posture_weight - 1.0) * blend)
    k = gain if gain * error <= speed_max else speed_max / max(error, 1e-12)
    for r in range(6):
        for j in range(J_u.shape[1]):
            A[r, j] = J_u[r, j]
    lower[3], lower[4], lower[5] = k * e0, k * e1, k * e2
    upper[3], upper[4], upper[5] = k * e0, k * e1, k * e2
    for i in range(7):
        H[2 + i, 2 + i] = w
        f[2 + i] = -k_m * dm[i]
        if blend > 0:
            f[2 + i] += w * posture_gain * blend * (q[3 + i] - posture[i])
    bearing = math.atan2(target[1] - q[1], target[0] - q[0]) - q[2]
    f[1] = -k_heading * math.atan2(math.sin(bearing), math.cos(bearing))
    return blend
