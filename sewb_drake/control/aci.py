"""The Adaptive Cyclic Inequality (paper §4.1, Eq. L, sub-opti, M, aci).

l* maximizes M(l) = zeta l . grad h(q, xi_hat) + (1 - zeta) l . u_d over unit l with
l . n = 0, n = grad h / |grad h|. With w = zeta grad h(q, xi_hat) + (1 - zeta) u_d and
P = I - n n^T the maximum is l* = P w / |P w| (Cauchy-Schwarz over the subspace n-perp).
The paper samples the set L finitely; ``sampled_l_star`` keeps that for comparison.

Two additions, both switchable (docs/how-it-works.md, "The ACI's two additions"):

- base, side lock: in 2-D, L has two members. At a head-on static obstacle both score
  l . u_d ~ 0 and a fresh choice each tick flips side and stalls. The sense of circulation
  around the obstacle (in W) is chosen when the ACI switches on and held until it switches
  off, re-opened only when the other side scores ``switch_margin * |w|`` better;
- arm, continuity: M(l) + kappa |w| l . l*_prev, still in closed form (w += kappa |w| l_prev).
"""

from __future__ import annotations

import math

import numba
import numpy as np

_EPS = 1e-9


def closed_form_l_star(n: np.ndarray, w: np.ndarray, l_prev: np.ndarray | None = None
                       ) -> np.ndarray | None:
    """argmax over unit l, l . n = 0 of l . w. ``n`` is a unit vector.

    When P w vanishes (w parallel to n), keeps the direction of ``l_prev`` projected onto
    n-perp, else the coordinate axis least aligned with n; None if n-perp is empty (1-D).
    """
    n, w = np.asarray(n, float), np.asarray(w, float)
    out = np.empty(len(n))
    has_prev = l_prev is not None
    prev = np.asarray(l_prev, float) if has_prev else out  # (not read without one)
    return out if _l_star_into(n, w, prev, has_prev, 0, out) else None


@numba.njit(cache=True)
def _l_star_into(n, w, l_prev, has_prev, first, out):
    """closed_form_l_star into ``out``; False where it is None. The fallback axis is one
    of those from ``first`` on (the arm-only form's l* has no base inputs)."""
    dim = n.shape[0]
    if dim < 2:
        return False
    nw = ww = 0.0
    for i in range(dim):
        nw += n[i] * w[i]
        ww += w[i] * w[i]
    norm2 = 0.0
    for i in range(dim):
        out[i] = w[i] - nw * n[i]
        norm2 += out[i] * out[i]
    norm = math.sqrt(norm2)
    if norm > _EPS * max(1.0, math.sqrt(ww)):
        for i in range(dim):
            out[i] /= norm
        return True
    # P w vanishes: l_prev projected onto n-perp, else the axis least aligned with n
    axis = first
    for i in range(first, dim):
        if abs(n[i]) < abs(n[axis]):
            axis = i
    for attempt in range(2):
        if attempt == 0 and not has_prev:
            continue
        nc = 0.0
        for i in range(dim):
            out[i] = l_prev[i] if attempt == 0 else (1.0 if i == axis else 0.0)
            nc += n[i] * out[i]
        norm2 = 0.0
        for i in range(dim):
            out[i] -= nc * n[i]
            norm2 += out[i] * out[i]
        norm = math.sqrt(norm2)
        if norm > 1e-6:
            for i in range(dim):
                out[i] /= norm
            return True
    return False


@numba.njit(cache=True)
def arm_l_star(grad, grad_predicted, u_d, zeta, kappa, base_columns, l_prev, out):
    """The arm's l*_m into ``out`` (paper Eq. L, sub-opti, M, with the continuity term);
    False when there is none (grad h_m vanishes). ``grad`` is grad h_m (9), ``grad_predicted``
    grad h_m(q, xi_hat), ``u_d`` the nominal; ``base_columns`` False zeroes the base's two
    inputs of both (the paper's arm-only form); ``l_prev`` the previous l*_m, zeros when
    there is none."""
    nu = grad.shape[0]
    start = 0 if base_columns else 2
    norm2 = 0.0
    for i in range(start, nu):
        norm2 += grad[i] * grad[i]
    norm = math.sqrt(norm2)
    if norm < 1e-6:
        return False
    n = np.zeros(nu)
    w = np.zeros(nu)
    ww = 0.0
    has_prev = False
    for i in range(start, nu):
        n[i] = grad[i] / norm
        w[i] = zeta * grad_predicted[i] + (1.0 - zeta) * u_d[i]
        ww += w[i] * w[i]
    for i in range(nu):
        has_prev |= l_prev[i] != 0.0
    if has_prev and kappa > 0:  # M(l) + kappa |w| l . l*_prev
        scale = kappa * math.sqrt(ww)
        for i in range(nu):
            w[i] += scale * l_prev[i]
    return _l_star_into(n, w, l_prev, has_prev, start, out)


def sample_directions(dim: int, count: int, seed: int = 0) -> np.ndarray:
    """A fixed set of ``count`` unit vectors in R^dim (deterministic)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(count, dim))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def sampled_l_star(n: np.ndarray, w: np.ndarray, directions: np.ndarray) -> np.ndarray | None:
    """The paper's finite L: project fixed directions onto n-perp, keep the best by l . w.

    In 2-D, L is exactly the two unit vectors perpendicular to n.
    """
    if len(n) == 2:
        perp = np.array([-n[1], n[0]])
        candidates = np.vstack([perp, -perp])
    else:
        proj = directions - np.outer(directions @ n, n)
        norms = np.linalg.norm(proj, axis=1)
        keep = norms > 1e-6
        if not keep.any():
            return None
        candidates = proj[keep] / norms[keep, None]
    return candidates[int(np.argmax(candidates @ w))]


def circulation_sense(l_base, phi: float, p_control, p_obstacle, lookahead: float) -> float:
    """Sense (+1 CCW, -1 CW about z, 0 undecided) in which base input l = (v, omega) moves
    a control point ``lookahead`` [m] ahead of the axle around the obstacle, in W.

    Scalar arithmetic on the 2-D vectors (numpy's per-call cost is most of the tick's)."""
    c, s = math.cos(phi), math.sin(phi)
    v, omega_l = float(l_base[0]), float(l_base[1]) * lookahead
    velocity_x, velocity_y = v * c - omega_l * s, v * s + omega_l * c  # heading, left
    r_x, r_y = float(p_control[0] - p_obstacle[0]), float(p_control[1] - p_obstacle[1])
    cross = r_x * velocity_y - r_y * velocity_x
    return (1.0 if cross > 0.0 else -1.0) if abs(cross) > 1e-9 else 0.0


def base_l_star(n, w, *, grad_predicted, locked_side: float, sense_of, switch_margin: float,
                use_lock: bool) -> tuple[np.ndarray, float]:
    """l* for the 2-D base inputs and the side to remember.

    ``sense_of(l)`` gives the circulation sense of a candidate (see circulation_sense).
    Without the lock this is the paper's argmax over the two members of L. With it, a
    locked side changes only when the predicted-obstacle term alone, l . grad h(q, xi_hat),
    favours the other side by ``switch_margin * |grad h(q, xi_hat)|`` (a moving obstacle
    coming round that side); the nominal's pull never flips it. ``n``, ``w`` and
    ``grad_predicted`` are 2-vectors (arrays or tuples).
    """
    perp = (-float(n[1]), float(n[0]))
    candidates = (np.array(perp), np.array((-perp[0], -perp[1])))
    w0, w1 = float(w[0]), float(w[1])
    score = perp[0] * w0 + perp[1] * w1
    scores = (score, -score)
    best = 0 if scores[0] >= scores[1] else 1
    if not use_lock:
        return candidates[best], 0.0
    senses = (sense_of(candidates[0]), sense_of(candidates[1]))
    if locked_side == 0.0:
        if abs(scores[0] - scores[1]) <= 1e-9 * max(1.0, math.hypot(w0, w1)):
            best = 0 if senses[0] >= senses[1] else 1  # a tie: circulate counter-clockwise
        return candidates[best], senses[best]
    keep = 0 if senses[0] == locked_side else 1 if senses[1] == locked_side else best
    other = 1 - keep
    g0, g1 = float(grad_predicted[0]), float(grad_predicted[1])
    obstacle = perp[0] * g0 + perp[1] * g1
    obstacle_score = (obstacle, -obstacle)
    if obstacle_score[other] - obstacle_score[keep] > switch_margin * math.hypot(g0, g1):
        keep = other
    side = senses[keep] if senses[keep] != 0.0 else locked_side
    return candidates[keep], side
