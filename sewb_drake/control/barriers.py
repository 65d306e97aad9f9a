"""Safety functions h and their gradients along u (paper §4, §5).

- Base (Eq. d_b): h_b = the signed distance base-obstacle [m].
- Arm: G_i = 1/2 d_i |d_i| per link-obstacle pair (the paper's 1/2 d^2, kept signed so
  that a penetration lowers it), h_m = softmin_z(G_i) - delta_s [m^2], with
  softmin_z(G) = -z ln((1/m) sum_i exp(-G_i / z)). The paper prints the softmin without the
  leading minus sign; with it, softmin lies in [min G, min G + z ln m], so delta_s >= z ln m
  makes h_m >= 0 imply every G_i >= 0.
- Joint limits (Eq. jl): b_jl = (q+ - q)(q - q-) / (q+ - q-).
- Self collision (Eq. sc): b_sc = p_max^2 - (p_e - p_b)^T P (p_e - p_b), P = diag(1, 1, 0).

Every function returns the value and its gradient; the gradients are analytic and are
checked against finite differences in tests/test_barriers.py.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from sewb_drake.model.robot import NU


def softmin(G: np.ndarray, z: float, m: int) -> tuple[float, np.ndarray]:
    """softmin_z over G (k,) counting ``m >= k`` terms (the others at +inf); value, weights.

    The weights are d softmin / d G_i (they sum to 1 over the k given terms).
    """
    if len(G) == 0:
        return math.inf, np.zeros(0)
    if m < len(G):
        raise ValueError(f"softmin: m = {m} < {len(G)} terms; expected m >= the number of terms")
    weights = np.empty(len(G))
    return _softmin(np.asarray(G, float), float(z), int(m), weights), weights


@numba.njit(cache=True)
def _softmin(G, z, m, weights):
    """-z ln((1/m) sum_i exp(-G_i / z)), shifted by min G for range; weights into
    ``weights``."""
    g_min = G.min()
    total = 0.0
    for i in range(G.shape[0]):
        weights[i] = math.exp(-(G[i] - g_min) / z)
        total += weights[i]
    for i in range(G.shape[0]):
        weights[i] /= total
    return g_min - z * math.log(total / m)


def softmin_margin(z: float, m: int) -> float:
    """The smallest delta_s for which h_m >= 0 implies every G_i >= 0: z ln m."""
    return z * math.log(max(m, 1))


def arm_barrier(distance: np.ndarray, grad_distance: np.ndarray, z: float, m: int,
                delta_s: float) -> tuple[float, np.ndarray, np.ndarray]:
    """h_m and its gradient (9,) from pair distances (k,) and their gradients (k, 9).

    h_m = softmin_z(G) - delta_s with G_i = d_i |d_i| / 2 (dG_i/dd_i = |d_i|). Also
    returns dh_m/dd_i (k,), for the time-varying term.
    """
    if m < len(distance):
        raise ValueError(f"arm_barrier: m = {m} < {len(distance)} pairs; expected m >= the "
                         "number of pairs")
    grad, dh_dd = np.empty(NU), np.empty(len(distance))
    h = arm_barrier_into(np.asarray(distance, float), np.asarray(grad_distance, float),
                         float(z), int(m), float(delta_s), grad, dh_dd)
    return h, grad, dh_dd


@numba.njit(cache=True)
def arm_barrier_into(distance, grad_distance, z, m, delta_s, grad, dh_dd):
    """:func:`arm_barrier` compiled, for compiled callers: returns h_m; grad h_m (9,) and
    dh_m/dd_i (k,) into ``grad`` and ``dh_dd``."""
    k = distance.shape[0]
    G = np.empty(k)
    for i in range(k):
        G[i] = 0.5 * distance[i] * abs(distance[i])
    value = _softmin(G, z, m, dh_dd)  # the weights dsoftmin/dG_i
    for i in range(k):
        dh_dd[i] *= abs(distance[i])
    for j in range(grad_distance.shape[1]):
        total = 0.0
        for i in range(k):
            total += dh_dd[i] * grad_distance[i, j]
        grad[j] = total
    return value - delta_s


@numba.njit(cache=True)
def joint_limit_barrier(q: np.ndarray, lower: np.ndarray, upper: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """b_jl (7,) and db/dq_i (7,) per arm joint."""
    span = upper - lower
    b = (upper - q) * (q - lower) / span
    db = (upper + lower - 2 * q) / span
    return b, db


@numba.njit(cache=True)
def reach_barrier(p_WE: np.ndarray, J_E: np.ndarray, p_WB: np.ndarray, J_B: np.ndarray,
                  p_max: float) -> tuple[float, np.ndarray]:
    """b_sc and its gradient (9,): EE position p_WE with Jacobian J_E (3 x 9), base p_WB, J_B."""
    r0, r1 = p_WE[0] - p_WB[0], p_WE[1] - p_WB[1]  # the z row is dropped: P = diag(1, 1, 0)
    grad = np.empty(J_E.shape[1])
    for j in range(J_E.shape[1]):
        grad[j] = -2.0 * (r0 * (J_E[0, j] - J_B[0, j]) + r1 * (J_E[1, j] - J_B[1, j]))
    return p_max**2 - (r0 * r0 + r1 * r1), grad


@numba.njit(cache=True)
def base_point_jacobian(phi: float) -> np.ndarray:
    """d p_axle / du (3 x 9): the axle's midpoint (base_link; p_b of the reach barrier) moves
    with v along its heading."""
    J = np.zeros((3, NU))
    J[0, 0], J[1, 0] = math.cos(phi), math.sin(phi)
    return J
