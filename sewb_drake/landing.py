"""Where a falling ball will come down around the base: the landing barrier (not in the paper).

Why: the base's CBF (Eq. d_b) reads the distance from the ball to the base as it is now.
A ball that drops onto the deck from above has its normal pointing up the whole time, so
the distance's gradient in the base's inputs (v, omega) is near zero: no command that
moves the base seems to help, and the base stays under the ball until the ball reaches
the deck's rim. The base could have driven out from under it, had it started when the
ball was thrown. This barrier reads where the ball will come down instead.

A ball in free flight (an obstacle of kind "airborne": a pole's tip is held, and a ball on
the ground rolls; centre p, velocity v, vertical acceleration a_z, estimated by the
predictor; W frame) follows p(tau) = p + v tau + (0, 0, a_z tau^2 / 2): horizontally a
falling ball has no acceleration, and the filter's estimate of it is noise for its first
0.1 s (tens of m/s^2), which would throw the landing point about by metres. Its centre
comes down through the deck plane

    z_L = z_top + r + margin      (deck top of the base cylinder, ball radius, margin)

at tau_1 (a ball thrown from below z_L, still rising: after its apex) and the floor
(z = r) at tau_2 (capped at the horizon): below z_L the ball can
meet the base cylinder, on its deck or its side. Seen from the base (x ahead, y left, from
the cylinder's centre c: the axle p_axle plus the cylinder's offset o along the heading),
that part of the path is the segment l(tau) = l(tau_1) + (tau - tau_1) v_l.

A differential-drive base gets out of the way only by driving along its heading. So the
clearance of a point l = (l_x, l_y) is measured along it: with rho = R + r + margin (R the
cylinder's radius), a point inside the band |l_y| < rho is cleared after driving
w + sense l_x, w = sqrt(rho^2 - l_y^2), in the direction ``sense`` (+1 ahead, -1 back):

    h(l) = -sense l_x - w          (inside the band; outside it, the distance to (0, ±rho))

(The Euclidean distance |l| - rho would do for a base that moves any way; for a point
straight beside the centre its gradient in (v, omega) is zero, and the base would not
move.) ``sense`` is chosen when the ball first gives a barrier (away from the point along
the heading; within 5 cm of the centre, the way the base is driving) and kept while the
ball has one, unless the other way falls clearly less short of the drive it needs, short
of time or of room before a static obstacle (:func:`escape_sense`). The path's worst
point l_P (at tau_P) is the least h along the segment (its ends, or inside the band its
one minimum: h is convex along a straight path). The barrier is

    h_L = h(l_P) [m],   H = h_L + s tau_P

with s an escape speed [m/s] below the base's top speed: H >= 0 says "at speed s the base
can still be clear of the path before the ball gets there"; at tau_P = 0 it is h_L >= 0.
Under the model the path does not move and tau_P counts down (d tau_P / dt = -1; the
shift of the worst point along the path is second order), so dH/dt = grad_u h_L . u - s
and the row is

    grad_u h_L . u >= s - alpha H                                          (landing row)

with grad_u h_L from d l_x/dt = omega l_y - v, d l_y/dt = -omega (l_x + o)
(:func:`along_track_clearance`). A ball below z_L that will not rise above it, or that
does not come down to it within the horizon, adds no row: what is level with the base is
the CBF rows' job.
"""

from __future__ import annotations

import dataclasses as dc
import math
import typing

import numpy as np

from sewb_drake.kinematics import Kinematics
from sewb_drake.robot import NU

_EPS_M = 1e-6
_W_FLOOR_FRACTION = 0.2  # the band's half-width floors at this fraction of rho in dh/domega
SENSE_HYSTERESIS_M = 0.05  # escape_sense keeps the way it is going within this of the centre
SENSE_SWITCH_M = 0.05  # escape_sense turns when the other way falls this much less short [m]


@dc.dataclass(frozen=True)
class BaseFootprint:
    """The base's collision cylinder (vertical axis), in the base frame."""

    offset_m: float  # cylinder axis ahead of the axle along the heading [m]
    radius_m: float  # [m]
    top_m: float  # deck height above the floor [m]


@dc.dataclass
class LandingBarrier:
    obstacle: int
    H: float  # h_L + s tau_P [m]
    h_L: float  # along-track clearance of the path below the deck plane [m]
    tau_P: float  # time until the ball is at P, the path's worst point [s]
    grad: np.ndarray  # (9,) grad_u h_L
    p_P: np.ndarray  # (2,) P in W [m]


def time_to_height(z: float, vz: float, az: float, z_L: float, horizon_s: float) -> float | None:
    """The first tau in (0, horizon_s] at which z + vz tau + az tau^2 / 2 comes *down*
    through z_L (vz + az tau < 0 there): for a body above z_L now its first crossing, for
    one below it (a ball thrown from low, still rising) the crossing after its apex; None
    if it does not come down to z_L by then."""
    dz = z_L - z
    if abs(az) < 1e-9:
        tau = dz / vz if (vz < 0.0 and dz < 0.0) else math.inf
    else:
        disc = vz * vz + 2.0 * az * dz
        if disc < 0.0:
            return None  # never at z_L: below its apex, or rising with upward acceleration
        root = math.sqrt(disc)
        taus = [t for t in ((-vz - root) / az, (-vz + root) / az)
                if t > 0.0 and vz + az * t < 0.0]
        tau = min(taus, default=math.inf)
    return tau if tau <= horizon_s else None


def along_track_clearance(lx: float, ly: float, offset: float, rho: float,
                          sense: float) -> tuple[float, float, float]:
    """(h, dh/dv, dh/domega) of a point at (lx, ly) [m] from the deck centre, in the base
    frame (x ahead, y left), for a disc of radius ``rho`` that can only move along x.

    Inside the band |ly| < rho the disc clears the point after driving w + sense lx
    in the direction ``sense`` (+1 ahead, -1 back), w = sqrt(rho^2 - ly^2), so
    h = -sense lx - w. Outside it h is the distance to the band's nearest corner point
    (0, ±rho), continuous with the inside at |ly| = rho. With the deck centre ``offset``
    ahead of the axle: d lx/dt = omega ly - v, d ly/dt = -omega (lx + offset).
    """
    dlx_dv, dlx_dw = -1.0, ly
    dly_dw = -(lx + offset)
    if abs(ly) < rho:
        w = math.sqrt(rho * rho - ly * ly)
        dw_dly = -ly / max(w, _W_FLOOR_FRACTION * rho)
        return (-sense * lx - w, -sense * dlx_dv, -sense * dlx_dw - dw_dly * dly_dw)
    qx, qy = lx, ly - math.copysign(rho, ly)
    h = math.hypot(qx, qy)
    if h < _EPS_M:
        return 0.0, 0.0, 0.0
    return h, qx * dlx_dv / h, (qx * dlx_dw + qy * dly_dw) / h


def escape_sense(lx: float, ly: float, rho: float, reach: float, v_prev: float,
                 room: tuple[float, float] = (math.inf, math.inf), locked: float = 0.0) -> float:
    """Which way (+1 ahead, -1 back) to drive out from under a point (lx, ly) from the deck
    centre, which the ball reaches in the time the base can drive ``reach`` [m].

    Each way needs w + sense lx of driving; it falls short by what exceeds ``reach`` or
    ``room`` (back, ahead) [m], how far the base can drive that way before a static
    obstacle's CBF row stops it. The way kept is: last tick's (``locked``), else away from
    the point, else (within SENSE_HYSTERESIS_M of the centre) the way the base is driving,
    since turning back would cost the way made. It turns to the other way only if that
    falls short by SENSE_SWITCH_M less: the estimate of where the ball comes down wanders
    by a decimetre or two from tick to tick while the filter settles."""
    if locked != 0.0:
        sense = locked
    else:
        sense = -1.0 if lx > 0 else 1.0
        if abs(lx) < SENSE_HYSTERESIS_M and abs(v_prev) > 1e-3:
            sense = math.copysign(1.0, v_prev)
    if abs(ly) >= rho:
        return sense
    w = math.sqrt(rho * rho - ly * ly)

    def short(s: float) -> float:
        return max(0.0, w + s * lx - min(reach, room[0 if s < 0 else 1]))

    return -sense if short(-sense) + SENSE_SWITCH_M < short(sense) else sense


def static_room(base_barriers, num_spheres: int) -> tuple[float, float]:
    """(back, ahead) [m]: how far the base can drive along its heading before the first
    static obstacle's h_b reaches zero, to first order (h_b / |dh_b/dv|); inf if none."""
    back = ahead = math.inf
    for b in base_barriers:
        if b.obstacle < num_spheres:
            continue
        g = float(b.grad[0])
        if g > 1e-6:
            back = min(back, max(b.h, 0.0) / g)
        elif g < -1e-6:
            ahead = min(ahead, max(b.h, 0.0) / -g)
    return back, ahead


@dc.dataclass(frozen=True)
class FallingBall:
    """A ball on its way down to the deck plane (W frame)."""

    obstacle: int
    p: np.ndarray  # (3,) centre [m]
    v: np.ndarray  # (3,) velocity [m/s]
    radius: float  # [m]
    tau_deck: float  # until its centre crosses the deck plane z_L [s]
    tau_floor: float  # until it reaches the floor (z = r), at most the horizon [s]


def falling_ball(obstacle: int, p: np.ndarray, v: np.ndarray, a_z: float, radius: float,
                 footprint: BaseFootprint, margin_m: float,
                 horizon_s: float) -> FallingBall | None:
    """The ball (centre ``p``, velocity ``v``, vertical acceleration ``a_z``) if it
    comes down through the deck plane within ``horizon_s`` (from above it now, or after
    rising above it); else None (a position or acceleration that is not finite, or a
    radius of 0, gives None too). The per-tick
    test of every ball: a few floats."""
    z, vz = float(p[2]), float(v[2])
    z_L = footprint.top_m + radius + margin_m
    if not (radius > 0.0 and math.isfinite(z) and math.isfinite(a_z)):
        return None
    tau1 = time_to_height(z, vz, a_z, z_L, horizon_s)
    if tau1 is None:
        return None
    tau2 = time_to_height(z, vz, a_z, radius, horizon_s)
    return FallingBall(obstacle, p, v, radius, tau1, horizon_s if tau2 is None else tau2)


def landing_barriers(kin: Kinematics, balls: typing.Sequence[FallingBall],
                     footprint: BaseFootprint, margin_m: float, escape_speed: float,
                     v_max: float, v_prev: float = 0.0,
                     room: tuple[float, float] = (math.inf, math.inf),
                     senses: np.ndarray | None = None) -> list[LandingBarrier]:
    """One barrier per falling ball. ``v_max`` [m/s]: the base's top speed; ``v_prev``
    [m/s]: its last forward speed command; ``room``: see :func:`escape_sense`; ``senses``
    (by obstacle index): each ball's way, last tick's in, this tick's out (0 for a ball
    with no barrier now)."""
    out: list[LandingBarrier] = []
    heading = kin.heading[:2]
    perp = np.array([-heading[1], heading[0]])
    c = kin.p_axle[:2] + footprint.offset_m * heading
    o = footprint.offset_m
    locked = np.zeros(0) if senses is None else senses.copy()
    if senses is not None:
        senses[:] = 0.0
    for ball in balls:
        tau1, tau2 = ball.tau_deck, ball.tau_floor
        rho = footprint.radius_m + ball.radius + margin_m
        # The path below the deck plane, in the base frame: l(tau) = l1 + (tau - tau1) v_l.
        d1 = ball.p[:2] + ball.v[:2] * tau1 - c
        l1 = (float(d1 @ heading), float(d1 @ perp))
        vl = (float(ball.v[:2] @ heading), float(ball.v[:2] @ perp))
        k = ball.obstacle
        sense = escape_sense(l1[0], l1[1], rho, v_max * tau1, v_prev, room,
                             float(locked[k]) if senses is not None else 0.0)
        if senses is not None:
            senses[k] = sense
        best = None
        for tau in _path_points(l1, vl, tau1, tau2, rho, sense):
            lx, ly = l1[0] + (tau - tau1) * vl[0], l1[1] + (tau - tau1) * vl[1]
            h, g_v, g_w = along_track_clearance(lx, ly, o, rho, sense)
            if best is None or h < best[0]:
                best = (h, g_v, g_w, tau, lx, ly)
        h, g_v, g_w, tau, lx, ly = best
        grad = np.zeros(NU)
        grad[0], grad[1] = g_v, g_w
        P = c + lx * heading + ly * perp
        out.append(LandingBarrier(k, h + escape_speed * tau, h, tau, grad, P))
    return out


def _path_points(l1, vl, tau1: float, tau2: float, rho: float,
                 sense: float) -> tuple[float, ...]:
    """When to read the clearance along the path: its ends, and inside the band its
    minimum, where d/dtau (-sense lx - w(ly)) = 0: ly = sense rho vx sign(vy) / |v|
    (the clearance is convex along a straight path, so that is the only one)."""
    vx, vy = vl
    speed = math.hypot(vx, vy)
    if abs(vy) > _EPS_M:
        ly = sense * rho * vx * math.copysign(1.0, vy) / speed
        t = tau1 + (ly - l1[1]) / vy
        if tau1 < t < tau2:
            return tau1, t, tau2
    return tau1, tau2
