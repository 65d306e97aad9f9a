"""The brake's escape (not in the paper): which arc the base drives while the soft brake
steers against a moving obstacle at the base.

Why: the soft brake (sewb.py) is the least violation of the CBF rows *now*. The base's
rows are first order in omega wherever the base's part nearest the obstacle is off its
axle, so the brake spins the base at its yaw limit for the few per cent of the rows'
violation that a turn relieves at once; half a second of that turns the heading, and the
base drives into what it was turning from (Exp 3b seed 23: a pole swung at the base from
the side, +2 rad/s for 0.8 s and v flipped from -1.5 to +1.5 m/s; Exp 2 seed 98: a flat
throw at the deck with the crate behind). The rows cannot see where a turn leads; a
short look ahead can. The escape scores a few constant commands over a horizon, as a
dynamic window does, and holds the brake to the best one.

Model (W frame). Each obstacle's estimate p, v and the acceleration read back from its
prediction, a = 2 (p_pred - p - v dt) / dt^2 (its magnitude capped at ACCEL_CAP_M_S2),
puts it at p + v tau + a tau^2 / 2 (not below the floor); a pole's shaft is the segment
between its tip's and its marker's, read at its point nearest the deck's axis on the
floor plan and at its ends. The base drives each arc of ARC_TURNS:
constant (v, omega) = (sense v_max, k omega_max), sense = +1 (ahead) or -1 (back), k in
ARC_TURNS, from its pose now. The deck is the base's collision cylinder (centre c(tau)
ahead of the axle, radius R, top z_top). An arc's clearance is

    C = min over tau in [0, T] of min( dist(deck, obstacle points) - r,  static outlines )

with dist a point's distance to the upright cylinder (its side below the top, its rim
above it), r the point's radius plus the safety margin, and the statics' outlines on the
floor (landing.StaticFootprints) grown by R and the margin. C_0 is the base standing
still, against the moving obstacles alone (a wall near a base that stands is no threat:
Exp 2 seed 148 at the crate). The escape engages when C_0 < 0 (standing, the base is hit
within the horizon) and takes the arc with the largest C (last tick's is kept while no
other is SENSE_SWITCH_M better). The brake's command is then bounded to the arc (sense, omega*):

    s <= sense v <= v_max                              (s = landing_escape_speed)
    omega* - omega_L <= omega <= omega* + omega_L      (omega_L = landing_turn_max)

as hard bounds: the brake's rows are all soft, and these only narrow the boxes of v and
omega, so the brake keeps a solution; the rows' least violation is sought along the arc,
not by turning away from it.

It reads the obstacles of the kinds in ``escape_kinds``: by default thrown and rolled
balls, whose paths the constant-acceleration model follows. A hand-held pole's next
second is a guess (a stab stops at its aim, a swing turns): on Exp 3b, reading the poles
too cleared seed 23 (above) and seed 99 but had seeds 0 and 65 hit, and fewer attacks
were recovered from; so they are out by default.

A ball the landing barrier has taken (landing.py: a landing row this tick, or a way it
keeps while the ball is in the air) is left out: the escape would otherwise take it over
as it drops below the deck plane and its row ends, and could turn the way round in the
last tenth of a second (Exp 2 seed 148). While the landing barrier drives the deck out
of a path (h_L < 0) the escape gives no bounds.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numba
import numpy as np

from sewb_drake.kinematics import Kinematics
from sewb_drake.landing import SENSE_SWITCH_M, BaseFootprint, StaticFootprints
from sewb_drake.primitive_distances import _sdf_rect

ACCEL_CAP_M_S2 = 12.0  # the estimate's acceleration is capped at this [m/s^2] (g fits)
SAMPLES = 20  # times in (0, T] where the clearance is read
ARC_TURNS = (-1.0, -0.5, 0.0, 0.5, 1.0)  # omega / omega_max of the arcs, each way
PARKED_BELOW_M = -10.0  # an estimate below this height is parked: not in the scene [m]


@dc.dataclass(frozen=True)
class EscapeModel:
    """What the escape knows of the robot and the scene, fixed for a controller."""

    footprint: BaseFootprint
    statics: StaticFootprints
    radius: np.ndarray  # (n,) each obstacle's radius [m] (a shaft: its capsule's)
    shaft_tip: np.ndarray  # (n,) int: a shaft's pole (tip) index, -1 for a sphere
    v_max: float  # the base's top speed [m/s]
    omega_max: float  # the base's top yaw rate [rad/s]
    margin_m: float  # safety margin [m]
    horizon_s: float  # T [s]
    arcs: np.ndarray = dc.field(init=False)  # (A, 2) (v, omega) of each arc
    reach: np.ndarray = dc.field(init=False)  # (n,) each radius plus the margin [m]

    def __post_init__(self):
        arcs = [(sense * self.v_max, k * self.omega_max) for sense in (1.0, -1.0)
                for k in ARC_TURNS]
        object.__setattr__(self, "arcs", np.array(arcs))
        object.__setattr__(self, "reach", self.radius + self.margin_m)

    def clearances(self, kin: Kinematics, p: np.ndarray, v: np.ndarray, a: np.ndarray,
                   skip: np.ndarray, out: np.ndarray) -> float:
        """C of each arc into ``out`` (A,) [m]; returns C_0, standing, of the moving
        obstacles alone (standing near a wall is no threat). ``skip`` (n,) bool: obstacles
        left out."""
        n = len(self.radius)
        if not (p.shape == v.shape == a.shape == (n, 3) and skip.shape == (n,)
                and out.shape == (len(self.arcs),)):  # the compiled loop reads them unchecked
            raise ValueError(f"EscapeModel.clearances: p, v, a {p.shape}, {v.shape}, "
                             f"{a.shape}, skip {skip.shape}, out {out.shape}: expected "
                             f"({n}, 3) each, ({n},) and ({len(self.arcs)},)")
        fp = self.footprint
        args = (float(kin.p_axle[0]), float(kin.p_axle[1]), kin.phi, fp.offset_m,
                fp.radius_m, fp.top_m, p, v, a, self.reach, self.shaft_tip,
                skip, self.statics.cylinders, self.statics.boxes, fp.radius_m + self.margin_m,
                self.horizon_s)
        return _clearances(self.arcs, out, *args)


def choose_arc(stay: float, clearance: np.ndarray, locked: int) -> int:
    """The escape's arc (index into EscapeModel.arcs), or -1: none (standing is clear).
    ``locked``: last tick's, -1 if none."""
    if not stay < 0.0:
        return -1
    best = int(np.argmax(clearance))
    if locked >= 0 and not clearance[best] > clearance[locked] + SENSE_SWITCH_M:
        return locked
    return best


@numba.njit(cache=True)
def _clearances(arcs, out, x0, y0, phi0, offset, R, top, p, v, a, radius, shaft_tip, skip,
                cylinders, boxes, grown, horizon):
    """Every arc's C into ``out``, and C_0 (standing, the moving obstacles alone): one
    compiled call, not one per arc (each call unboxes sixteen arguments)."""
    grad = np.empty(2)  # scratch of the distance to a box
    for i in range(arcs.shape[0]):
        out[i] = _arc_clearance(arcs[i, 0], arcs[i, 1], x0, y0, phi0, offset, R, top, p, v,
                                a, radius, shaft_tip, skip, cylinders, boxes, grown, horizon,
                                True, grad)
    return _arc_clearance(0.0, 0.0, x0, y0, phi0, offset, R, top, p, v, a, radius, shaft_tip,
                          skip, cylinders, boxes, grown, horizon, False, grad)


@numba.njit(cache=True)
def _arc_clearance(v_base, w_base, x0, y0, phi0, offset, R, top, p, v, a, radius, shaft_tip,
                   skip, cylinders, boxes, grown, horizon, with_statics, grad):
    best = math.inf
    n = p.shape[0]
    for i in range(1, SAMPLES + 1):  # from the first sample on: tau = 0 is the same for all
        tau = horizon * i / SAMPLES
        phi = phi0 + w_base * tau
        if abs(w_base) > 1e-9:
            r_turn = v_base / w_base
            x = x0 + r_turn * (math.sin(phi) - math.sin(phi0))
            y = y0 - r_turn * (math.cos(phi) - math.cos(phi0))
        else:
            x = x0 + v_base * tau * math.cos(phi0)
            y = y0 + v_base * tau * math.sin(phi0)
        bx, by = x + offset * math.cos(phi), y + offset * math.sin(phi)
        if with_statics:
            best = min(best, _static_distance(bx, by, cylinders, boxes, grown, grad))
        for k in range(n):
            if skip[k]:
                continue
            tip = shaft_tip[k]
            if tip < 0:
                best = min(best, _point(p[k], v[k], a[k], tau, bx, by, R, top, radius[k]))
                continue
            # a shaft (tip to marker): its point nearest the deck's axis on the floor plan,
            # and its two ends (a steep shaft's lower end can be nearer the deck's top)
            pt, vt, at = p[tip], v[tip], a[tip]
            pe, ve, ae = p[k], v[k], a[k]
            h = 0.5 * tau * tau
            ex = (pe[0] - pt[0]) + (ve[0] - vt[0]) * tau + (ae[0] - at[0]) * h
            ey = (pe[1] - pt[1]) + (ve[1] - vt[1]) * tau + (ae[1] - at[1]) * h
            tx = pt[0] + vt[0] * tau + at[0] * h
            ty = pt[1] + vt[1] * tau + at[1] * h
            length2 = ex * ex + ey * ey
            s = 0.0 if length2 < 1e-12 else ((bx - tx) * ex + (by - ty) * ey) / length2
            s = min(max(s, 0.0), 1.0) if math.isfinite(s) else 0.0
            for f in (0.0, s, 1.0):
                best = min(best, _point(pt + f * (pe - pt), vt + f * (ve - vt),
                                        at + f * (ae - at), tau, bx, by, R, top, radius[k]))
    return best


@numba.njit(cache=True)
def _point(p, v, a, tau, bx, by, R, top, r):
    """Distance [m] of a ball of radius r at p + v tau + a tau^2 / 2 (not below the floor)
    to the upright cylinder of radius R from the floor to ``top`` at (bx, by); inf for an
    obstacle not in the scene: an estimate that is not finite, or one parked far below
    the floor (world_model.FAR_BELOW: a ball not thrown yet, or dropped)."""
    if not p[2] > PARKED_BELOW_M:  # not in the scene (parked far below), or not finite
        return math.inf
    h = 0.5 * tau * tau
    x = p[0] + v[0] * tau + a[0] * h
    y = p[1] + v[1] * tau + a[1] * h
    z = max(p[2] + v[2] * tau + a[2] * h, r)
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return math.inf
    radial = math.hypot(x - bx, y - by) - R
    above = z - top
    if above <= 0.0:
        return radial - r
    return math.hypot(max(radial, 0.0), above) - r


@numba.njit(cache=True)
def _static_distance(bx, by, cylinders, boxes, grown, grad):
    """Signed distance [m] of the point (bx, by) to the nearest outline grown by ``grown``
    (upright cylinders (x, y, r), boxes (x, y, cos, sin, hx, hy); inf if none). ``grad``
    (2,): scratch for _sdf_rect's gradient, not read."""
    best = math.inf
    for i in range(cylinders.shape[0]):
        best = min(best, math.hypot(bx - cylinders[i, 0], by - cylinders[i, 1])
                   - cylinders[i, 2] - grown)
    for i in range(boxes.shape[0]):
        x, y, cs, sn, hx, hy = boxes[i]
        d = _sdf_rect(cs * (bx - x) + sn * (by - y), -sn * (bx - x) + cs * (by - y), hx, hy,
                      grad)
        best = min(best, d - grown)
    return best


def accelerations(p: np.ndarray, v: np.ndarray, pred: np.ndarray, dt: float,
                  out: np.ndarray) -> np.ndarray:
    """a = 2 (pred - p - v dt) / dt^2 per row of (n, 3), its norm capped at ACCEL_CAP_M_S2,
    into ``out``."""
    np.subtract(pred, p, out=out)
    out -= v * dt
    out *= 2.0 / (dt * dt)
    norm = np.sqrt((out * out).sum(axis=1))
    big = norm > ACCEL_CAP_M_S2
    if big.any():
        out[big] *= (ACCEL_CAP_M_S2 / norm[big])[:, None]
    return out


@dc.dataclass(frozen=True)
class BrakeEscape:
    """The escape's bounds (module docstring) for the soft brake; none while the base is
    clear standing. Writes the arc to ``tick.memory.escape_arc`` (index + 1; 0 none)."""

    model: EscapeModel
    speed: float  # s [m/s]
    turn_band: float  # omega_L [rad/s]
    predictor_dt: float  # the predictor's horizon [s], to read a back from its prediction
    after_ticks: int = 1  # the brake has steered this many ticks in a row before it acts
    ignored: np.ndarray | None = None  # (n,) bool: obstacles it never reads (None: none)

    def bounds(self, tick) -> tuple[float, float, float, float] | None:
        """(v_lo, v_hi, omega_lo, omega_hi) [m/s, rad/s] of the arc, within the base's
        limits; None: no escape."""
        memory = tick.memory.escape_arc
        landing = tick.barriers.landing
        if tick.memory.brake_ticks[0] < self.after_ticks:
            return None  # the brake has only just taken over (its arc, if any, kept)
        if tick.threats is None or any(b.h_L < 0.0 for b in landing):
            memory[0] = 0.0
            return None
        p, v, pred = tick.threats
        a = accelerations(p, v, pred, self.predictor_dt, np.empty_like(p))
        # the balls the landing barrier has taken (a row now, or a way kept in the air)
        skip = tick.memory.landing_sense[:len(p)] != 0.0
        if self.ignored is not None:
            skip |= self.ignored
        for b in landing:
            skip[b.obstacle] = True
        clearance = np.empty(len(self.model.arcs))
        stay = self.model.clearances(tick.kin, p, v, a, skip, clearance)
        arc = choose_arc(stay, clearance, int(memory[0]) - 1)
        memory[0] = arc + 1
        if arc < 0:
            return None
        v_arc, w_arc = self.model.arcs[arc]
        m, w_max = self.model, self.model.omega_max
        v_lo, v_hi = (self.speed, m.v_max) if v_arc > 0 else (-m.v_max, -self.speed)
        return (v_lo, v_hi, max(w_arc - self.turn_band, -w_max),
                min(w_arc + self.turn_band, w_max))


def compile_escape() -> None:
    """Compiles (or loads from numba's cache) the compiled loops, so that no tick does."""
    z = np.zeros((1, 3))
    _arc_clearance(1.0, 1.0, 0.0, 0.0, 0.0, 0.1, 0.3, 0.4, z, z, z, np.ones(1),
                   np.full(1, -1, np.int64), np.zeros(1, bool), np.zeros((1, 3)),
                   np.zeros((1, 6)), 0.3, 1.0, True, np.zeros(2))
    _clearances(np.ones((1, 2)), np.zeros(1), 0.0, 0.0, 0.0, 0.1, 0.3, 0.4, z, z, z,
                np.ones(1), np.full(1, -1, np.int64), np.zeros(1, bool), np.zeros((1, 3)),
                np.zeros((1, 6)), 0.3, 1.0)
