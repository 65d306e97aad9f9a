"""Double CBF (Reis, Aguiar & Tabuada 2021), the baseline ``double_cbf`` of Table 1.

Source formulation (CLF-CBF QP): boundary equilibria appear where the CLF's gradient and
the CBF's gradient are antiparallel. Their remedy shapes the Lyapunov function near the
obstacle: inside a proximity region, bounded by a second barrier h_D, the CLF is rotated
(V(x, Q)), so that its descent direction is never antiparallel to grad h there; outside
it, the original CLF. The QP keeps the obstacle's CBF row.

What we derived for this robot, whose QP tracks a nominal u_d instead of a CLF row: u_d
plays the CLF's descent direction, and the rotation acts on it. Within the proximity
region h < d_D of an obstacle, with n = grad h / |grad h| (base: over (v, omega); arm:
over the arm joints) and u_d = a n + b t (t a unit vector orthogonal to n),

    u_ref = u_d + k_D (1 - h / d_D) |u_d| s t,      s = sign(b)   (kept while b ~ 0),

which turns the reference away from the obstacle by an angle that grows from zero at the
region's edge (continuous, like the source's Q dynamics) towards the boundary. For the base
(2-D inputs) s is chosen when the base enters the region and held until it leaves: a
fresh sign each tick (or one that follows u_d) chatters at the head-on tie, the heading
term flipping u_d's yaw rate as the base turns. The QP then
tracks u_ref with the unchanged CBF rows, so at the boundary u_d antiparallel to n no
longer gives u* = 0. The base's sense is kept in the controller's memory.
"""

from __future__ import annotations

import math

import numpy as np

from sewb_drake.control.constraints import Tick
from sewb_drake.scene.scenario import ControllerConfig

_EPS = 1e-9


def rotate_towards_tangent(u: np.ndarray, g: np.ndarray, gain: float, side: float
                           ) -> tuple[np.ndarray, float]:
    """u + gain |u| s t with t the unit part of u orthogonal to g; returns it and s."""
    norm_g = float(np.linalg.norm(g))
    norm_u = float(np.linalg.norm(u))
    if not (math.isfinite(norm_g) and math.isfinite(norm_u)):
        return u, side  # nothing to rotate by: the primary QP's bounds take what is not finite
    if norm_g < _EPS or norm_u < _EPS or gain <= 0:
        return u, side
    n = g / norm_g
    if len(u) == 2:  # the base: the two tangents are +-perp(n); the side is chosen on
        t = np.array([-n[1], n[0]])  # entering the region and held while inside it
        s = side if side != 0 else (1.0 if float(t @ u) >= 0 else -1.0)
        return u + gain * norm_u * s * t, s
    tangential = u - (n @ u) * n
    size = float(np.linalg.norm(tangential))
    if size < 1e-6 * norm_u:
        return u, side
    return u + gain * norm_u * tangential / size, 1.0


def shape_nominal(tick: Tick, config: ControllerConfig) -> np.ndarray:
    """u_ref for the primary QP: u_d rotated inside each obstacle's proximity region."""
    u = tick.u_d.copy()
    d_D, k = config.double_cbf_distance, config.double_cbf_gain
    sides = tick.memory.base_side
    inside = set()
    for b in tick.barriers.base:
        if b.h < d_D:
            inside.add(b.obstacle)
            u[:2], sides[b.obstacle] = rotate_towards_tangent(
                u[:2], b.grad[:2], k * (1 - max(b.h, 0.0) / d_D), float(sides[b.obstacle]))
    for k_obstacle in range(len(sides)):
        if k_obstacle not in inside:
            sides[k_obstacle] = 0.0
    arm = tick.barriers.arm
    d_Dm = 0.5 * d_D**2  # h_m is a half squared distance
    if arm is not None and arm.h < d_Dm:
        u[2:], _ = rotate_towards_tangent(u[2:], arm.grad[2:],
                                          k * (1 - max(arm.h, 0.0) / d_Dm), 1.0)
    return u
