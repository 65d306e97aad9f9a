"""A receding-horizon MPC over the linearized whole-body kinematics: the baseline ``mpc``
of Table 1 (the paper's [mpc_mm]).

Formulation (condensed, decision variables U = (u_0 .. u_{N-1}), 9N of them): with step
dt and horizon N, the robot moves by dt * sum_{j<k} u_j after k steps, linearized at the
current state (yaw frozen: J_u = J N(phi_0)). Then

    min  sum_k w_p |p_WE + dt J_E sum_{j<k} u_j - p_target|^2 + rho |U|^2
    s.t. d_i + dt grad_i . sum_{j<k} u_j - k dt (nhat_i . v_obs,i) >= margin
                                              (each pair i, each step k = 1..N)
         q_arm + dt sum_{j<k} u_arm,j  within the joint limits          (each step)
         |u_k| <= u_max

with the obstacles extrapolated at the predictor's velocity. The sums are block
lower-triangular, so every block of H and A is a Kronecker product. The program is a
``MathematicalProgram`` of fixed shape built once and refilled per solve (``DrakeSolver``,
Clarabel by default); DAQP is selectable. The MPC runs at ``mpc_rate_hz`` in simulated
time, and its *measured* solve time gives the frequency it could run at (the result the
paper reports: 9.58 Hz for theirs).

What we had to choose: the EE position cost only (the paper's targets are positions),
the target error clipped to what the horizon can travel (conditioning), the 16 closest
pairs as distance rows, the same safety margin and soft-brake fallback as SEWB.
"""

from __future__ import annotations

import math

import numpy as np

from sewb_drake.control.qp import QpProblem, SoftBrakeSolver, make_solver, solve_checked
from sewb_drake.errors import NoSolutionFound
from sewb_drake.model.kinematics import Kinematics
from sewb_drake.model.robot import NU, RobotLimits
from sewb_drake.model.world_model import PairSet
from sewb_drake.scene.scenario import ControllerConfig

MAX_PAIRS = 16


class MpcPolicy:
    """``__call__(kin, target, pairs, grad, v_pairs) -> (u_0, ok)``."""

    def __init__(self, *, config: ControllerConfig, limits: RobotLimits):
        self.config = config
        self.limits = limits
        N, dt = config.mpc_horizon, config.mpc_step_s
        self.N, self.dt = N, dt
        self._L = np.tril(np.ones((N, N)))  # step k (row) sums u_0 .. u_k
        self._n = NU * N
        self._m = MAX_PAIRS * N + 7 * N
        self.problem = QpProblem.allocate(self._n, self._m)
        self.problem.lb[:] = np.tile(-limits.u_max, N)
        self.problem.ub[:] = np.tile(limits.u_max, N)
        E = np.zeros((7, NU))
        E[:, 2:] = np.eye(7)
        self._joint_A = np.kron(self._L, dt * E)
        self._solver = make_solver(config.mpc_solver, self._n, self._m)
        self._soft = SoftBrakeSolver(self._n, self._m)

    def build_qp(self, kin: Kinematics, target: np.ndarray, pairs: PairSet, grad: np.ndarray,
                 v_pairs: np.ndarray) -> QpProblem:
        c, p, N, dt, L = self.config, self.problem, self.N, self.dt, self._L
        J = kin.J_u[3:]  # EE linear rows (3 x 9)
        e = kin.p_WE - target
        reach = c.mpc_reach_speed * N * dt
        norm = float(np.linalg.norm(e))
        if not math.isfinite(norm):  # no target to track: the input weight holds the robot
            e = np.zeros(3)
        elif norm > reach:
            e = e * (reach / norm)
        w = c.mpc_position_weight
        p.H = 2 * (w * dt**2 * np.kron(L.T @ L, J.T @ J) + c.mpc_input_weight * np.eye(self._n))
        p.f[:] = 2 * w * dt * np.kron(L.T @ np.ones(N), J.T @ e)
        p.clear_rows()
        near = np.flatnonzero(~pairs.predicted)
        near = near[np.argsort(pairs.distance[near])][:MAX_PAIRS]
        P = len(near)
        if P:
            G = grad[near]
            closing = (pairs.nhat_W[near] * v_pairs[near]).sum(axis=1)
            steps = np.arange(1, N + 1)[:, None]
            rows = P * N
            p.A[:rows] = np.kron(L, dt * G)
            p.lower[:rows] = (c.safety_margin_m - pairs.distance[near][None, :]
                              + steps * dt * closing[None, :]).reshape(-1)
        r0 = MAX_PAIRS * N
        p.A[r0:] = self._joint_A
        q = kin.q[3:]
        p.lower[r0:] = np.tile(self.limits.q_lower - q, N)
        p.upper[r0:] = np.tile(self.limits.q_upper - q, N)
        return p

    def __call__(self, kin: Kinematics, target: np.ndarray, pairs: PairSet, grad: np.ndarray,
                 v_pairs: np.ndarray) -> tuple[np.ndarray, bool]:
        p = self.build_qp(kin, target, pairs, grad, v_pairs)
        try:
            return solve_checked(self._solver, p, tol=1e-5)[:NU], True
        except NoSolutionFound:
            pass
        p.f[:] = 0.0
        try:
            return self._soft.solve(p)[:NU], False
        except NoSolutionFound:
            return np.zeros(NU), False
