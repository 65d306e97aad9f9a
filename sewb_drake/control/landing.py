"""Where a falling ball will come down around the base: the landing barrier (not in the paper).

Why: the base's CBF (Eq. d_b) reads the distance from the ball to the base as it is now.
A ball that drops onto the deck from above has its normal pointing up the whole time, so
the distance's gradient in the base's inputs (v, omega) is near zero: no command that
moves the base seems to help, and the base stays under the ball until the ball reaches
the deck's rim. The base could have driven out from under it, had it started when the
ball was thrown. This barrier reads where the ball will come down instead.

A ball in free fall (an obstacle of kind "airborne" whose estimated vertical acceleration
is below -g/2: a pole's tip is held, a ball on the ground rolls, and one carried through
the air does not fall; centre p and velocity v estimated by the predictor; W frame)
follows p(tau) = p + v tau - (0, 0, g tau^2 / 2): horizontally a falling ball has no
acceleration, and the filter's estimate of it is noise for its first 0.1 s (tens of
m/s^2), which would throw the landing point about by metres; vertically the filter's
estimate starts from zero and settles over 0.1-0.2 s, so once it says "falling" the path
takes g itself. Its centre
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
move.) ``sense`` is chosen when the ball first gives a barrier, by the clearance that
driving each way at top speed keeps from the path in time (the ball is at l(tau) when
the base has driven that far), as far as the room before a static obstacle allows
(:class:`StaticFootprints`): for a ball travelling along the heading the retreat (the
way it travels) if that keeps the deck clear, else the way that keeps more; it is kept
while it still makes it, also through ticks without a barrier while the ball is in the
air (:func:`escape_sense`). The path's worst point l_P (at tau_P) is the least h along
the segment (its ends, or inside the band its one minimum: h is convex along a straight
path). The barrier is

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

import numba
import numpy as np

from sewb_drake.control.qp import all_finite
from sewb_drake.model.kinematics import Kinematics
from sewb_drake.model.robot import NU
from sewb_drake.model.world_model import BaseFootprint
from sewb_drake.scene.obstacles import GRAVITY, Box, Cylinder

_EPS_M = 1e-6
_W_FLOOR_FRACTION = 0.2  # the band's half-width floors at this fraction of rho in dh/domega
FREE_FALL_MIN_M_S2 = 0.5 * GRAVITY  # a ball is falling if it accelerates down at least this
SENSE_SWITCH_M = 0.05  # escape_sense turns when the other way keeps this much more clearance [m]
ESCAPE_SAMPLES = 13  # points along the path where escape_clearance reads it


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


def escape_sense(l1: tuple[float, float], vl: tuple[float, float], tau1: float, tau2: float,
                 rho: float, v_max: float,
                 room: tuple[float, float] = (math.inf, math.inf), locked: float = 0.0,
                 drive: tuple[float, float] = (0.0, math.inf)) -> float:
    """Which way (+1 ahead, -1 back) to drive out from under the ball's path below the deck
    plane, l(tau) = l1 + (tau - tau1) vl for tau in [tau1, tau2] (from the deck centre, in
    the base frame, as the path of :func:`landing_barriers`).

    A way makes it if driving it at the top speed ``v_max`` [m/s], as far as ``room``
    (back, ahead) [m] lets it (how far it can drive before a static obstacle's CBF row
    stops it), keeps the deck clear of the path in time (:func:`escape_clearance` >= 0:
    the ball is at l(tau) when the base has driven that far).

    A ball that comes at the robot along the heading from beyond the deck (now more than
    rho ahead of the deck centre and travelling back, or behind it and travelling ahead):
    the retreat, the way it travels, whether or not the deck clears its path in this
    model, unless a static obstacle cuts that way short of clearing it (then as below).
    This model sees the deck only: driving towards such a ball may clear the deck, but
    takes the robot's front and arm through the ball's path above it (Exp 2 seeds 145 and
    147: the way flipped to ahead, and the arm was hit, then the deck).

    Any other ball that travels more along the heading than across it: the retreat if that
    makes it; otherwise the way that keeps more clearance. Last tick's way (``locked``) is
    kept while it makes it, or while the other does no SENSE_SWITCH_M better: the estimate
    of the path wanders by a decimetre or two from tick to tick while the filter
    settles."""
    v0, accel = drive
    ahead = escape_clearance(l1, vl, tau1, tau2, rho, v_max, 1.0, room[1], v0, accel)
    back = escape_clearance(l1, vl, tau1, tau2, rho, v_max, -1.0, room[0], v0, accel)
    along = abs(vl[0]) > abs(vl[1])
    retreat = 1.0 if vl[0] > 0.0 else -1.0
    x_now = l1[0] - tau1 * vl[0]  # the ball's place along the heading now
    if along and x_now * vl[0] < 0.0 and abs(x_now) > rho:  # coming at the robot
        kept = ahead if retreat > 0 else back
        if kept >= 0.0 or kept >= escape_clearance(l1, vl, tau1, tau2, rho, v_max, retreat,
                                                   math.inf, v0, accel):  # no wall cut it short
            return retreat
    if locked != 0.0:
        kept, other = (ahead, back) if locked > 0 else (back, ahead)
        return -locked if kept < 0.0 and other > kept + SENSE_SWITCH_M else locked
    best = 1.0 if ahead > back else -1.0
    if not along:  # a ball crossing the heading: no way is a retreat
        return best
    return retreat if (ahead if retreat > 0 else back) >= 0.0 else best


@numba.njit(cache=True)
def escape_clearance(l1: tuple[float, float], vl: tuple[float, float], tau1: float,
                     tau2: float, rho: float, v_max: float, sense: float,
                     room: float, v0: float = 0.0, accel: float = math.inf) -> float:
    """The least of |l(tau) - (d(tau), 0)| - rho [m] for tau in [tau1, tau2], with
    d(tau) = sense min(reach(tau), room) the drive of the deck centre ahead (sense +1) or
    back (-1) towards top speed until the room runs out; read at ESCAPE_SAMPLES points.
    reach(tau) is :func:`escape_reach` from the base's speed ``v0`` [m/s] now at
    ``accel`` [m/s^2] (inf, the ideal robot: v_max tau); with drives a base driving one
    way reaches the other only after braking."""
    best = math.inf
    for i in range(ESCAPE_SAMPLES):
        tau = tau1 + (tau2 - tau1) * i / (ESCAPE_SAMPLES - 1)
        d = sense * min(escape_reach(sense * v0, v_max, accel, tau), room)
        x = l1[0] + (tau - tau1) * vl[0] - d
        y = l1[1] + (tau - tau1) * vl[1]
        best = min(best, math.hypot(x, y) - rho)
    return best


def deck_obstacles(statics: typing.Sequence, deck_top_m: float) -> list:
    """The static obstacles the deck meets: cylinders (from the floor up) and the boxes
    whose bottom is below the deck's top [m]."""
    return [o for o in statics if isinstance(o, Cylinder)
            or (isinstance(o, Box) and float(o.center[2]) - 0.5 * float(o.size[2]) < deck_top_m)]


@dc.dataclass(frozen=True)
class StaticFootprints:
    """The static obstacles as the deck meets them: their outlines on the floor (W frame),
    of those whose bottom is below the deck's top. Upright cylinders (x, y, r) and boxes
    turned about z (x, y, cos yaw, sin yaw, half sizes hx, hy), one row each [m]."""

    cylinders: np.ndarray = dc.field(default_factory=lambda: np.zeros((0, 3)))
    boxes: np.ndarray = dc.field(default_factory=lambda: np.zeros((0, 6)))

    @staticmethod
    def from_statics(statics: typing.Sequence, deck_top_m: float) -> StaticFootprints:
        cylinders, boxes = [], []
        for o in deck_obstacles(statics, deck_top_m):
            if isinstance(o, Cylinder):
                cylinders.append((o.center_xy[0], o.center_xy[1], o.radius))
            else:
                boxes.append((o.center[0], o.center[1], math.cos(o.yaw), math.sin(o.yaw),
                              0.5 * o.size[0], 0.5 * o.size[1]))
        return StaticFootprints(np.array(cylinders, float).reshape(-1, 3),
                                np.array(boxes, float).reshape(-1, 6))

    def room(self, c: np.ndarray, heading: np.ndarray, rho: float) -> tuple[float, float]:
        """(back, ahead) [m]: how far a disc of radius ``rho`` centred at ``c`` (2,) can
        slide along -``heading`` and +``heading`` (unit, 2,) before it touches an outline
        (0 if it touches one now; inf if none is in the way): a ray cast against each
        outline grown by rho (a circle; a box with rounded corners)."""
        cx, cy, ex, ey = float(c[0]), float(c[1]), float(heading[0]), float(heading[1])
        return (_cast(self.cylinders, self.boxes, cx, cy, -ex, -ey, rho),
                _cast(self.cylinders, self.boxes, cx, cy, ex, ey, rho))


@numba.njit(cache=True)
def _cast(cylinders, boxes, cx, cy, ex, ey, rho):
    """The least slide t >= 0 of a disc (centre (cx, cy), radius rho) along the unit
    (ex, ey) until it touches an outline of :class:`StaticFootprints` (inf if none)."""
    best = math.inf
    for i in range(cylinders.shape[0]):
        best = min(best, _ray_circle(cx - cylinders[i, 0], cy - cylinders[i, 1], ex, ey,
                                     cylinders[i, 2] + rho))
    for i in range(boxes.shape[0]):
        x, y, cs, sn, hx, hy = boxes[i]
        px, py = cs * (cx - x) + sn * (cy - y), -sn * (cx - x) + cs * (cy - y)  # box frame
        dx, dy = cs * ex + sn * ey, -sn * ex + cs * ey
        t = min(_ray_box(px, py, dx, dy, hx + rho, hy), _ray_box(px, py, dx, dy, hx, hy + rho))
        for sx in (-hx, hx):
            for sy in (-hy, hy):
                t = min(t, _ray_circle(px - sx, py - sy, dx, dy, rho))
        best = min(best, t)
    return best


@numba.njit(cache=True)
def _ray_circle(px, py, dx, dy, r):
    """The least t >= 0 with |p + t d| = r (d unit), 0 if |p| <= r, inf if none."""
    b = px * dx + py * dy
    q = px * px + py * py - r * r
    if q <= 0.0:
        return 0.0
    disc = b * b - q
    if b >= 0.0 or disc < 0.0:
        return math.inf
    return -b - math.sqrt(disc)


@numba.njit(cache=True)
def _ray_box(px, py, dx, dy, hx, hy):
    """The least t >= 0 with p + t d in [-hx, hx] x [-hy, hy], 0 inside, inf if none."""
    t0, t1 = 0.0, math.inf
    for p_, d_, h_ in ((px, dx, hx), (py, dy, hy)):
        if abs(d_) < 1e-12:
            if abs(p_) > h_:
                return math.inf
            continue
        a, b = (-h_ - p_) / d_, (h_ - p_) / d_
        t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
    return t0 if t0 <= t1 else math.inf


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
    """The ball (centre ``p``, velocity ``v``, estimated vertical acceleration ``a_z``:
    the free-fall test; its path then takes g) if it comes down through the deck plane
    within ``horizon_s`` (from above it now, or after rising above it); else None (a
    position, velocity or acceleration that is not finite, or a radius of 0, gives None
    too, and so does a vertical acceleration above -FREE_FALL_MIN_M_S2: a ball carried
    through the air, like Exp 1's, is in no free fall, and the noise of its estimate
    would bring it down). The per-tick test of every ball: a few floats."""
    z, vz = float(p[2]), float(v[2])
    z_L = footprint.top_m + radius + margin_m
    if not (radius > 0.0 and math.isfinite(a_z) and a_z < -FREE_FALL_MIN_M_S2
            and all_finite(p) and all_finite(v)):
        return None  # not finite, or not falling: a ball flown at a height, say
    # In free fall a ball accelerates down at g. The filter's estimate of it starts from 0
    # and settles over the first 0.1-0.2 s of the flight, which put the ball's way down
    # later and farther: its path is g's, once the estimate says it is falling.
    a_z = -GRAVITY
    tau1 = time_to_height(z, vz, a_z, z_L, horizon_s)
    if tau1 is None:
        return None
    tau2 = time_to_height(z, vz, a_z, radius, horizon_s)
    return FallingBall(obstacle, p, v, radius, tau1, horizon_s if tau2 is None else tau2)


def landing_barriers(kin: Kinematics, balls: typing.Sequence[FallingBall],
                     footprint: BaseFootprint, margin_m: float, escape_speed: float,
                     v_max: float, statics: StaticFootprints | None = None,
                     senses: np.ndarray | None = None,
                     drive: tuple[float, float] | None = None) -> list[LandingBarrier]:
    """One barrier per falling ball. ``v_max`` [m/s]: the base's top speed; ``statics``:
    the map, for the room each way (:func:`escape_sense`; None: no obstacle); ``senses``
    (by obstacle index): each ball's way, last tick's in (0: none yet), this tick's out.
    ``drive`` (v0 [m/s], a [m/s^2]): the base's speed now and its acceleration limit: H
    then counts the distance the base covers by tau_P getting to the escape speed from v0
    (:func:`escape_reach`) instead of s tau_P (None: at s at once, the ideal robot)."""
    out: list[LandingBarrier] = []
    heading = kin.heading[:2]
    perp = np.array([-heading[1], heading[0]])
    c = kin.p_axle[:2] + footprint.offset_m * heading
    o = footprint.offset_m
    room = ((math.inf, math.inf) if statics is None or not balls
            else statics.room(c, heading, footprint.radius_m + margin_m))
    for ball in balls:
        tau1, tau2 = ball.tau_deck, ball.tau_floor
        rho = footprint.radius_m + ball.radius + margin_m
        # The path below the deck plane, in the base frame: l(tau) = l1 + (tau - tau1) v_l.
        d1 = ball.p[:2] + ball.v[:2] * tau1 - c
        l1 = (float(d1 @ heading), float(d1 @ perp))
        vl = (float(ball.v[:2] @ heading), float(ball.v[:2] @ perp))
        k = ball.obstacle
        sense = escape_sense(l1, vl, tau1, tau2, rho, v_max, room,
                             float(senses[k]) if senses is not None else 0.0,
                             drive or (0.0, math.inf))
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
        reach = (escape_speed * tau if drive is None
                 else escape_reach(sense * drive[0], float(escape_speed), drive[1], tau))
        out.append(LandingBarrier(k, h + reach, h, tau, grad, P))
    return out


@numba.njit(cache=True)
def escape_reach(v0: float, speed: float, accel: float, tau: float) -> float:
    """The distance [m] driven in ``tau`` [s] from ``v0`` [m/s] along the escape, getting
    to ``speed`` [m/s] at ``accel`` [m/s^2] and holding it (above it, or with ``accel``
    inf: at speed)."""
    if tau <= 0.0:
        return 0.0
    if v0 >= speed or accel == math.inf:
        return speed * tau
    t_r = (speed - v0) / accel
    if tau <= t_r:
        return v0 * tau + 0.5 * accel * tau * tau
    return v0 * t_r + 0.5 * accel * t_r * t_r + speed * (tau - t_r)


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


def compile_landing() -> None:
    """Compiles (or loads from numba's cache) the compiled loops, so that no tick does."""
    StaticFootprints(np.zeros((1, 3)), np.zeros((1, 6))).room(np.zeros(2), np.ones(2), 0.1)
    escape_clearance((0.0, 0.0), (0.0, 0.0), 0.0, 1.0, 0.1, 1.0, 1.0, 1.0, 0.5, 3.0)
    escape_reach(0.5, 1.0, 3.0, 0.2)
