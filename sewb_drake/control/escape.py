"""The brake's escape and the nominal's steering (not in the paper): which arc the base
drives while the soft brake steers against a moving obstacle at the base, and while a
pole's sweep would hit it where it stands.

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

The nominal's steering (``escape_steer_kinds``, by default poles and their shafts) reads
a pole as a rigid body: its marker at the hands moves at its own velocity, and the shaft
r = tip - marker turns at omega = r x (v_tip - v_marker) / |r|^2 about it and grows at
r_hat . (v_tip - v_marker); a stab is the pole growing, a swing the pole turning. The CBF
rows see a swung shaft by its normal, across the sweep, and the ACI circulates about its
nearest point: on Exp 3b they drove the base along the sweep or back into it (seeds 23,
34, 99, -0.10 to -0.11 m). A sweep is left only outwards, past the tip's reach, and it has
to be started about a second ahead. So every tick the base standing is scored against the
steered obstacles (C_0, one arc's work); while C_0 < 0 the ten arcs are scored and the
nominal's (v, omega) is set to the best one's (kept while no other is SENSE_SWITCH_M
better), the arm's nominal untouched. The primary QP then filters that nominal as any
other: every CBF, ACI, joint-limit and reach row still holds.

With drives (the realistic robot, the hardware) filtering the steered nominal through
the rows was not enough: the base reaches an arc's speed only after half a second, and
meanwhile the pole's CBF rows, normal to the shaft, asked for the separating velocity
now and turned the base at its yaw limit into the sweep (Exp 3b seed 0: +2 rad/s against
the arc's -1 rad/s, hit at -0.066 m). With ``steer_commit`` (the default) the steered arc
is a backup maneuver the base keeps to: its (v, omega) within STEER_BAND of the
steering's command, the base's CBF and ACI rows of the steered obstacles left out (the
arc was scored against them, from the base's velocity now under its accelerations),
everything else in force (sewb.SewbPolicy). The arcs are scored with the arm carried
along them (``escape_arm``: the arm's capsules as spheres, model/arm_outline.py, rigid
with the base), so that the way out of one pole does not drive the arm into another;
standing (C_0, whether to steer at all) is the deck's alone. On Exp 3b (realistic robot,
100 seeds) the runs with a collision went from 23 to 11 (docs/results.md).

A ball that rolls can turn back: at the end of its line, off a wall, by a kick. The
steering reads the obstacles of ``separation_kinds`` (the rolling balls, the same
hypothesis as the separation bound's, drive_plan.py) twice with ``steer_turnback``: as
estimated, and turning back now at their speed (velocity reversed, no acceleration), and
standing and each arc count the worse of the two. So the base does not drive into a
sweep that the ball, rolling away now, takes back before the base is through it: the
separation bound lets the base close on a ball as long as it can still stop in time, and
stopped in the ball's line it is hit (clutter seed 35: the ball turned at its line's end
1.2 m up the line while the base drove into its sweep at 1 m/s; steered only once the
filter saw the ball coming, the base backed out 1 mm too late).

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

from sewb_drake.control.landing import SENSE_SWITCH_M, StaticFootprints
from sewb_drake.model.arm_outline import ArmOutline
from sewb_drake.model.kinematics import Kinematics
from sewb_drake.model.primitive_distances import _sdf_rect
from sewb_drake.model.robot import arc_step
from sewb_drake.model.world_model import BaseFootprint

ACCEL_CAP_M_S2 = 12.0  # the estimate's acceleration is capped at this [m/s^2] (g fits)
SAMPLES = 20  # times in (0, T] where the clearance is read
ARC_TURNS = (-1.0, -0.5, 0.0, 0.5, 1.0)  # omega / omega_max of the arcs, each way
DRIVE_SUBSTEPS = 2  # steps per sample of a path under the drives' accelerations
AT_ONCE = np.array([0.0, 0.0, np.inf, np.inf, 0.0])  # drives that reach any arc at once
# The steering drives its arc at the least of these fractions of its speed (the same
# path, v and omega scaled alike) that keeps the deck this clear over the horizon [m]
STEER_FRACTIONS = (1.0 / 3.0, 2.0 / 3.0)
STEER_CLEAR_M = 0.1
# With steer_commit, the base's (v [m/s], omega [rad/s]) are held this close to the
# steering's command (omega as the brake's escape, landing_turn_max's default)
STEER_BAND = (0.05, 0.5)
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
    # (n,) bool: a pole (its shaft and its tip) read as a rigid body turning about its
    # marker (the hands) rather than by each end's constant acceleration; None: none
    rigid: np.ndarray | None = None
    # the base's drives (control/drive_plan.py): (a_v [m/s^2], a_omega [rad/s^2]) and the
    # delay before a command acts [s]; None: every arc is driven at once (the ideal robot)
    base_acceleration: tuple[float, float] | None = None
    delay_s: float = 0.0
    # the arm's capsules as spheres (model/arm_outline.py), carried along each arc it
    # scores; None: the deck alone
    arm_outline: ArmOutline | None = None
    standing_arm: bool = False  # standing (C_0 of :meth:`standing`) with the arm too
    # a pole's hands (its marker) move at most this far from where they are now [m]
    # (controller.pole_lunge_m; inf: without end)
    lunge_m: float = math.inf
    arcs: np.ndarray = dc.field(init=False)  # (A, 2) (v, omega) of each arc
    reach: np.ndarray = dc.field(init=False)  # (n,) each radius plus the margin [m]
    # scratch of the standing check (a box's distance gradient), not allocated per tick
    _grad: np.ndarray = dc.field(init=False, repr=False, compare=False)
    _drive: np.ndarray = dc.field(init=False, repr=False, compare=False)

    def set_base_velocity(self, v: float, omega: float) -> None:
        """The base's (v [m/s], omega [rad/s]) now, where the arcs start from (with drives)."""
        self._drive[0], self._drive[1] = v, omega

    def __post_init__(self):
        object.__setattr__(self, "_grad", np.empty(2))
        # (v0, omega0, a_v, a_omega, delay): the arcs start from the base's velocity now
        drive = AT_ONCE.copy()
        if self.base_acceleration is not None:
            drive[2:] = (*self.base_acceleration, self.delay_s)
        object.__setattr__(self, "_drive", drive)
        arcs = [(sense * self.v_max, k * self.omega_max) for sense in (1.0, -1.0)
                for k in ARC_TURNS]
        object.__setattr__(self, "arcs", np.array(arcs))
        object.__setattr__(self, "reach", self.radius + self.margin_m)
        if self.rigid is None:
            object.__setattr__(self, "rigid", np.zeros(len(self.radius), bool))

    def clearances(self, kin: Kinematics, p: np.ndarray, v: np.ndarray, a: np.ndarray,
                   skip: np.ndarray, out: np.ndarray) -> float:
        """C of each arc into ``out`` (A,) [m]; returns C_0, standing, of the moving
        obstacles alone (standing near a wall is no threat). ``skip`` (n,) bool: obstacles
        left out."""
        return self.clearances_of(self.arcs, kin, p, v, a, skip, out)

    def clearances_of(self, arcs: np.ndarray, kin: Kinematics, p: np.ndarray, v: np.ndarray,
                      a: np.ndarray, skip: np.ndarray, out: np.ndarray) -> float:
        """:meth:`clearances` of other constant commands ``arcs`` (k, 2) (v, omega)."""
        if not (arcs.ndim == 2 and arcs.shape[1] == 2 and out.shape == (len(arcs),)):
            raise ValueError(f"EscapeModel.clearances: arcs {arcs.shape}, out {out.shape}: "
                             "expected (k, 2) and (k,)")  # the compiled loop reads them
        arm = (_NO_ARM if self.arm_outline is None
               else self.arm_outline.spheres(kin.q))
        return _clearances(arcs, out, *self._scene(kin, p, v, a, skip), self._drive, arm,
                           self.lunge_m)

    def standing(self, kin: Kinematics, p: np.ndarray, v: np.ndarray, a: np.ndarray,
                 skip: np.ndarray) -> float:
        """C_0 alone (the base standing, the moving obstacles), as :meth:`clearances`
        returns it: one arc's work instead of eleven; inf without that work when no
        obstacle can come within its reach of the robot's floor plan over the horizon
        (:func:`_none_near`: most ticks)."""
        arm = (self.arm_outline.spheres(kin.q) if self.standing_arm
               and self.arm_outline is not None else _NO_ARM)
        scene = self._scene(kin, p, v, a, skip)
        fp = self.footprint
        if _none_near(p, v, a, skip, self.reach, self.shaft_tip, float(kin.p_axle[0]),
                      float(kin.p_axle[1]), fp.offset_m + fp.radius_m, arm, self.horizon_s):
            return math.inf
        return _arc_clearance(0.0, 0.0, *scene, False, self._grad, self._drive, arm,
                              self.lunge_m)

    def _scene(self, kin: Kinematics, p: np.ndarray, v: np.ndarray, a: np.ndarray,
               skip: np.ndarray) -> tuple:
        """The arguments of ``_arc_clearance`` after the arc's (v, omega): the base's pose
        and deck, the obstacles (shapes checked: the compiled loop reads them unchecked)
        and the statics."""
        n = len(self.radius)
        if not (p.shape == v.shape == a.shape == (n, 3) and skip.shape == (n,)):
            raise ValueError(f"EscapeModel: p, v, a {p.shape}, {v.shape}, {a.shape}, skip "
                             f"{skip.shape}: expected ({n}, 3) each and ({n},)")
        fp = self.footprint
        return (float(kin.p_axle[0]), float(kin.p_axle[1]), kin.phi, fp.offset_m,
                fp.radius_m, fp.top_m, p, v, a, self.reach, self.shaft_tip, self.rigid,
                skip, self.statics.cylinders, self.statics.boxes, fp.radius_m + self.margin_m,
                self.horizon_s)


def choose_arc(stay: float, clearance: np.ndarray, locked: int) -> int:
    """The escape's arc (index into EscapeModel.arcs), or -1: none (standing is clear).
    ``locked``: last tick's, -1 if none."""
    if not stay < 0.0:
        return -1
    best = int(np.argmax(clearance))
    if locked >= 0 and not clearance[best] > clearance[locked] + SENSE_SWITCH_M:
        return locked
    return best


# What _obstacle_track makes of each obstacle
_NONE = 0  # not read: skipped, not in the scene, or a rigid pole's tip (its shaft's)
_BALL = 1  # a ball: its centre at each sample
_RIGID = 2  # a pole read as a rigid body (the marker): its marker and marker-to-tip
_SHAFT = 3  # a shaft read end to end (the marker): from p, v, a at each sample and arc


@numba.njit(cache=True)
def _clearances(arcs, out, x0, y0, phi0, offset, R, top, p, v, a, radius, shaft_tip, rigid,
                skip, cylinders, boxes, grown, horizon, drive, arm, lunge=math.inf):
    """Every arc's C into ``out``, and C_0 (standing, the moving obstacles alone): one
    compiled call, not one per arc (each call unboxes sixteen arguments); the obstacles'
    motion, the same for every arc, once (_obstacle_track)."""
    grad = np.empty(2)  # scratch of the distance to a box
    kind, track = _obstacle_track(p, v, a, radius, shaft_tip, rigid, skip, horizon, lunge)
    for i in range(arcs.shape[0]):
        out[i] = _arc_clearance_on(arcs[i, 0], arcs[i, 1], x0, y0, phi0, offset, R, top, p,
                                   v, a, radius, shaft_tip, cylinders, boxes, grown, horizon,
                                   True, grad, kind, track, drive, arm)
    return _arc_clearance_on(0.0, 0.0, x0, y0, phi0, offset, R, top, p, v, a, radius,
                             shaft_tip, cylinders, boxes, grown, horizon, False, grad, kind,
                             track, drive, arm[:0])


@numba.njit(cache=True)
def _arc_clearance(v_base, w_base, x0, y0, phi0, offset, R, top, p, v, a, radius, shaft_tip,
                   rigid, skip, cylinders, boxes, grown, horizon, with_statics, grad,
                   drive=None, arm=None, lunge=math.inf):
    """C of one arc (v_base, w_base) [m]: the least distance of the deck, driven along it,
    to the obstacles (and, ``with_statics``, the statics' outlines) over the horizon.
    ``drive`` (v0, omega0, a_v, a_omega, delay): the base's drives (None: the arc at once);
    ``lunge`` [m]: how far a rigid pole's hands move at most (:func:`_rigid_pose`)."""
    kind, track = _obstacle_track(p, v, a, radius, shaft_tip, rigid, skip, horizon, lunge)
    if arm is None:
        arm = _NO_ARM
    if drive is None:
        return _arc_clearance_on(v_base, w_base, x0, y0, phi0, offset, R, top, p, v, a,
                                 radius, shaft_tip, cylinders, boxes, grown, horizon,
                                 with_statics, grad, kind, track, AT_ONCE, arm)
    return _arc_clearance_on(v_base, w_base, x0, y0, phi0, offset, R, top, p, v, a, radius,
                             shaft_tip, cylinders, boxes, grown, horizon, with_statics, grad,
                             kind, track, drive, arm)


@numba.njit(cache=True)
def _obstacle_track(p, v, a, radius, shaft_tip, rigid, skip, horizon, lunge=math.inf):
    """(kind (n,), track (SAMPLES, n, 6)): what the clearance reads of each obstacle k
    (_NONE, _BALL, _RIGID, _SHAFT) and, at sample i (tau = horizon (i + 1) / SAMPLES), a
    ball's centre (x, y, z; z not below its radius), a rigid pole's marker m and
    marker-to-tip e (m, e). The obstacles move the same whatever the deck does: this is
    worked out once for every arc."""
    n = p.shape[0]
    kind = np.zeros(n, np.int64)
    track = np.zeros((SAMPLES, n, 6))
    for k in range(n):
        tip = shaft_tip[k]
        if skip[k] or (tip < 0 and rigid[k]):  # a rigid pole's tip is its shaft's
            continue
        if tip < 0:
            if p[k, 2] > PARKED_BELOW_M:  # else not in the scene (parked), or not finite
                kind[k] = _BALL
        elif not rigid[k]:
            kind[k] = _SHAFT
        elif _rigid_pose(p[tip], v[tip], p[k], v[k], 0.0, track[0, k]):  # else not in it
            kind[k] = _RIGID
    for i in range(1, SAMPLES + 1):  # from the first sample on: tau = 0 is the same for all
        tau = horizon * i / SAMPLES
        h = 0.5 * tau * tau
        for k in range(n):
            g = track[i - 1, k]
            if kind[k] == _BALL:  # as _point
                g[0] = p[k, 0] + v[k, 0] * tau + a[k, 0] * h
                g[1] = p[k, 1] + v[k, 1] * tau + a[k, 1] * h
                g[2] = max(p[k, 2] + v[k, 2] * tau + a[k, 2] * h, radius[k])
            elif kind[k] == _RIGID:
                tip = shaft_tip[k]
                _rigid_pose(p[tip], v[tip], p[k], v[k], tau, g, lunge)
    return kind, track


@numba.njit(cache=True)
def _arc_clearance_on(v_base, w_base, x0, y0, phi0, offset, R, top, p, v, a, radius,
                      shaft_tip, cylinders, boxes, grown, horizon, with_statics, grad, kind,
                      track, drive, arm):
    """:func:`_arc_clearance` with the obstacles' track (:func:`_obstacle_track`) given.
    ``arm`` (m, 4): the arm's spheres in the base frame (model/arm_outline.py), carried
    rigidly along the arc (none: the deck alone).
    With finite accelerations in ``drive`` the base reaches the arc's (v, omega) from
    (v0, omega0) at them, after the delay (the drives' latency and lag), its path
    integrated in DRIVE_SUBSTEPS steps per sample at each step's mid velocity."""
    best = math.inf
    n = p.shape[0]
    at_once = math.isinf(drive[2]) and math.isinf(drive[3]) and drive[4] == 0.0
    xs, ys, ps = x0, y0, phi0  # the accelerating path's pose so far
    for i in range(1, SAMPLES + 1):  # from the first sample on: tau = 0 is the same for all
        tau = horizon * i / SAMPLES
        if at_once:
            phi = phi0 + w_base * tau
            if abs(w_base) > 1e-9:
                r_turn = v_base / w_base
                x = x0 + r_turn * (math.sin(phi) - math.sin(phi0))
                y = y0 - r_turn * (math.cos(phi) - math.cos(phi0))
            else:
                x = x0 + v_base * tau * math.cos(phi0)
                y = y0 + v_base * tau * math.sin(phi0)
        else:
            dt = horizon / SAMPLES / DRIVE_SUBSTEPS
            for j in range(DRIVE_SUBSTEPS):
                mid = horizon * (i - 1) / SAMPLES + (j + 0.5) * dt
                vm = _ramp(drive[0], v_base, drive[2], mid - drive[4])
                wm = _ramp(drive[1], w_base, drive[3], mid - drive[4])
                xs, ys, ps = arc_step(xs, ys, ps, vm, wm, dt)
            x, y, phi = xs, ys, ps
        bx, by = x + offset * math.cos(phi), y + offset * math.sin(phi)
        if with_statics:
            best = min(best, _static_distance(bx, by, cylinders, boxes, grown, grad))
        if arm.shape[0]:
            best = min(best, _arm_distance(arm, x, y, phi, tau, i - 1, kind, track, p, v, a,
                                           radius, shaft_tip))
        for k in range(n):
            c = kind[k]
            if c == _NONE:
                continue
            if c == _BALL:
                best = min(best, _at(track[i - 1, k, 0], track[i - 1, k, 1],
                                     track[i - 1, k, 2], bx, by, R, top, radius[k]))
                continue
            tip = shaft_tip[k]
            if c == _RIGID:
                best = min(best, _rigid_distance(track, i - 1, k, bx, by, R, top, radius[tip],
                                                 radius[k]))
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
            s = _nearest_fraction(bx, by, tx, ty, ex, ey)
            for f in (0.0, s, 1.0):
                best = min(best, _point(pt + f * (pe - pt), vt + f * (ve - vt),
                                        at + f * (ae - at), tau, bx, by, R, top, radius[k]))
    return best


_NO_ARM = np.zeros((0, 4))  # no arm spheres: the deck alone


@numba.njit(cache=True)
def _none_near(p, v, a, skip, reach, shaft_tip, x0, y0, deck_extent, arm, horizon):
    """True when no obstacle read (not ``skip``, in the scene) can come within its
    ``reach`` (radius + margin) of the robot standing over ``horizon``, on the floor plan:
    its horizontal distance now to the axle (a shaft: its segment's, tip to marker) less
    the most it travels, |v| T + |a| T^2 / 2 (a shaft: the faster end's), is beyond the
    robot's extent about the axle (the deck's, ``deck_extent``, or the arm spheres' (B
    frame), the larger). A bound: False says only that the clearance has to be worked
    out."""
    extent = deck_extent
    for j in range(arm.shape[0]):
        extent = max(extent, math.hypot(arm[j, 0], arm[j, 1]) + arm[j, 3])
    T = horizon
    for k in range(p.shape[0]):
        if skip[k] or not p[k, 2] > PARKED_BELOW_M:  # not read, parked or not finite
            continue
        travel = math.hypot(v[k, 0], v[k, 1]) * T + 0.5 * math.hypot(a[k, 0], a[k, 1]) * T * T
        tip = shaft_tip[k]
        if tip < 0:
            gap = math.hypot(p[k, 0] - x0, p[k, 1] - y0)
        else:
            travel = max(travel, math.hypot(v[tip, 0], v[tip, 1]) * T
                         + 0.5 * math.hypot(a[tip, 0], a[tip, 1]) * T * T)
            ex, ey = p[k, 0] - p[tip, 0], p[k, 1] - p[tip, 1]
            f = _nearest_fraction(x0, y0, p[tip, 0], p[tip, 1], ex, ey)
            gap = math.hypot(p[tip, 0] + f * ex - x0, p[tip, 1] + f * ey - y0)
        if not gap - travel - reach[k] > extent:  # near (or a velocity not finite)
            return False
    return True


@numba.njit(cache=True)
def _arm_distance(arm, x, y, phi, tau, i, kind, track, p, v, a, radius, shaft_tip):
    """The least distance [m] of the arm's spheres (``arm`` (m, 4) in the base frame: centre,
    radius), the base's axle at (x, y) with heading phi, to the obstacles at sample i
    (tau [s]): a ball's sphere, a pole's tip and its shaft's segment (its radius: ``radius``,
    each with the margin)."""
    c, s = math.cos(phi), math.sin(phi)
    best = math.inf
    for j in range(arm.shape[0]):
        px = x + c * arm[j, 0] - s * arm[j, 1]
        py = y + s * arm[j, 0] + c * arm[j, 1]
        pz = arm[j, 2]
        r = arm[j, 3]
        for k in range(p.shape[0]):
            g = track[i, k]
            if kind[k] == _BALL:
                d = math.sqrt((px - g[0])**2 + (py - g[1])**2 + (pz - g[2])**2)
                best = min(best, d - r - radius[k])
            elif kind[k] == _RIGID:  # marker m, marker-to-tip e
                tip = shaft_tip[k]
                best = min(best, _to_segment(px, py, pz, g[0], g[1], g[2], g[3], g[4], g[5])
                           - r - radius[k])
                best = min(best, math.sqrt((px - g[0] - g[3])**2 + (py - g[1] - g[4])**2
                                           + (pz - g[2] - g[5])**2) - r - radius[tip])
            elif kind[k] == _SHAFT:  # end to end, each end by its p, v, a
                tip = shaft_tip[k]
                h = 0.5 * tau * tau
                t0 = p[tip, 0] + v[tip, 0] * tau + a[tip, 0] * h
                t1 = p[tip, 1] + v[tip, 1] * tau + a[tip, 1] * h
                t2 = p[tip, 2] + v[tip, 2] * tau + a[tip, 2] * h
                e0 = p[k, 0] + v[k, 0] * tau + a[k, 0] * h - t0
                e1 = p[k, 1] + v[k, 1] * tau + a[k, 1] * h - t1
                e2 = p[k, 2] + v[k, 2] * tau + a[k, 2] * h - t2
                best = min(best, _to_segment(px, py, pz, t0, t1, t2, e0, e1, e2) - r
                           - radius[k])
    return best


@numba.njit(cache=True)
def _to_segment(px, py, pz, o0, o1, o2, e0, e1, e2):
    """Distance [m] of the point p to the segment o + f e, f in [0, 1] (inf if not finite)."""
    length2 = e0 * e0 + e1 * e1 + e2 * e2
    f = 0.0 if length2 < 1e-12 else ((px - o0) * e0 + (py - o1) * e1 + (pz - o2) * e2) / length2
    f = min(max(f, 0.0), 1.0)
    d = math.sqrt((px - o0 - f * e0)**2 + (py - o1 - f * e1)**2 + (pz - o2 - f * e2)**2)
    return d if math.isfinite(d) else math.inf


@numba.njit(cache=True)
def _ramp(u0, target, accel, t):
    """The velocity at t after the drives start from u0 towards target at accel (before
    t = 0: u0)."""
    if t <= 0.0:
        return u0
    step = accel * t
    if target > u0:
        return min(target, u0 + step)
    return max(target, u0 - step)


@numba.njit(cache=True)
def _rigid_pose(pt, vt, pe, ve, tau, out, lunge=math.inf):
    """A pole read as a rigid body at tau: its marker (the hands) at pe + ve tau, but no
    farther than ``lunge`` [m] from pe (a person's hands reach only so far: then they
    hold), the shaft
    r = pt - pe turning at omega = r x (vt - ve) / |r|^2 about it and growing at
    r_hat . (vt - ve). Writes (marker m, marker-to-tip e) into ``out`` (6); False (out not
    written) for a pole not in the scene: an end parked far below, or not finite, or its
    velocity."""
    if not (pt[2] > PARKED_BELOW_M and pe[2] > PARKED_BELOW_M):
        return False
    r0, r1, r2 = pt[0] - pe[0], pt[1] - pe[1], pt[2] - pe[2]
    u0, u1, u2 = vt[0] - ve[0], vt[1] - ve[1], vt[2] - ve[2]
    length2 = r0 * r0 + r1 * r1 + r2 * r2
    if not length2 > 1e-6:
        return False
    length = math.sqrt(length2)
    w0 = (r1 * u2 - r2 * u1) / length2
    w1 = (r2 * u0 - r0 * u2) / length2
    w2 = (r0 * u1 - r1 * u0) / length2
    grow = (r0 * u0 + r1 * u1 + r2 * u2) / length
    w = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    if not (math.isfinite(w) and math.isfinite(grow) and math.isfinite(ve[0])
            and math.isfinite(ve[1]) and math.isfinite(ve[2])):
        return False  # a velocity not known: not in the scene, as a ball's (_point)
    if w > 1e-9:  # Rodrigues: r turned by w tau about w_hat
        k0, k1, k2 = w0 / w, w1 / w, w2 / w
        c, sn = math.cos(w * tau), math.sin(w * tau)
        kr = k0 * r0 + k1 * r1 + k2 * r2
        x0 = r0 * c + (k1 * r2 - k2 * r1) * sn + k0 * kr * (1.0 - c)
        x1 = r1 * c + (k2 * r0 - k0 * r2) * sn + k1 * kr * (1.0 - c)
        x2 = r2 * c + (k0 * r1 - k1 * r0) * sn + k2 * kr * (1.0 - c)
    else:
        x0, x1, x2 = r0, r1, r2
    scale = max(length + grow * tau, 0.0) / length
    speed = math.sqrt(ve[0] * ve[0] + ve[1] * ve[1] + ve[2] * ve[2])
    t_hands = lunge / speed if speed * tau > lunge else tau
    out[0] = pe[0] + ve[0] * t_hands
    out[1] = pe[1] + ve[1] * t_hands
    out[2] = pe[2] + ve[2] * t_hands
    out[3], out[4], out[5] = x0 * scale, x1 * scale, x2 * scale
    return True


@numba.njit(cache=True)
def _rigid_distance(track, i, k, bx, by, R, top, r_tip, r_shaft):
    """Distance [m] of a rigid pole posed at track[i, k] = (m, e) (:func:`_rigid_pose`) to
    the deck: the tip a ball of radius r_tip, the shaft's point nearest the deck's axis on
    the floor plan and the marker r_shaft ones."""
    m0, m1, m2 = track[i, k, 0], track[i, k, 1], track[i, k, 2]
    e0, e1, e2 = track[i, k, 3], track[i, k, 4], track[i, k, 5]
    best = _at(m0 + e0, m1 + e1, max(m2 + e2, r_tip), bx, by, R, top, r_tip)
    best = min(best, _at(m0, m1, max(m2, r_shaft), bx, by, R, top, r_shaft))
    f = _nearest_fraction(bx, by, m0, m1, e0, e1)
    return min(best, _at(m0 + f * e0, m1 + f * e1, max(m2 + f * e2, r_shaft), bx, by, R, top,
                         r_shaft))


@numba.njit(cache=True)
def _nearest_fraction(bx, by, ox, oy, ex, ey):
    """f in [0, 1] of the point o + f e of a segment nearest (bx, by) on the floor plan (0
    for a segment upright or not finite)."""
    length2 = ex * ex + ey * ey
    f = 0.0 if length2 < 1e-12 else ((bx - ox) * ex + (by - oy) * ey) / length2
    return min(max(f, 0.0), 1.0) if math.isfinite(f) else 0.0


@numba.njit(cache=True)
def _at(x, y, z, bx, by, R, top, r):
    """Distance [m] of a ball of radius r at (x, y, z) to the upright cylinder of radius R
    from the floor to ``top`` at (bx, by)."""
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return math.inf
    radial = math.hypot(x - bx, y - by) - R
    above = z - top
    if above <= 0.0:
        return radial - r
    return math.hypot(max(radial, 0.0), above) - r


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
    return _at(x, y, z, bx, by, R, top, r)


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
    into ``out`` (one compiled loop: the steering reads it every tick)."""
    if not (p.shape == v.shape == pred.shape == out.shape and p.ndim == 2
            and p.shape[1] == 3):
        raise ValueError(f"accelerations: p, v, pred, out {p.shape}, {v.shape}, "
                         f"{pred.shape}, {out.shape}: expected (n, 3) each")
    _accelerations(p, v, pred, float(dt), out)
    return out


@numba.njit(cache=True)
def _accelerations(p, v, pred, dt, out):
    scale = 2.0 / (dt * dt)
    for k in range(p.shape[0]):
        total = 0.0
        for c in range(3):
            out[k, c] = ((pred[k, c] - p[k, c]) - v[k, c] * dt) * scale
            total += out[k, c] * out[k, c]
        norm = math.sqrt(total)
        if norm > ACCEL_CAP_M_S2:
            for c in range(3):
                out[k, c] *= ACCEL_CAP_M_S2 / norm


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
    # (n,) bool: the obstacles the nominal's steering does not read (None: no steering)
    steer_ignored: np.ndarray | None = None
    # (n,) bool: the obstacles the steering also reads as turning back now, their
    # velocity reversed (controller.steer_turnback: the separation_kinds; None: none)
    turnback: np.ndarray | None = None
    # the obstacles' accelerations (n, 3), written by each tick that reads them
    _a: np.ndarray = dc.field(init=False, repr=False, compare=False)
    _skip: np.ndarray = dc.field(init=False, repr=False, compare=False)
    # the turned-back hypothesis: velocities, accelerations (zero), what it leaves out,
    # and its clearances (of the arcs, or of the slower paths: the first entries)
    _back_v: np.ndarray = dc.field(init=False, repr=False, compare=False)
    _back_a: np.ndarray = dc.field(init=False, repr=False, compare=False)
    _back_skip: np.ndarray = dc.field(init=False, repr=False, compare=False)
    _back_out: np.ndarray = dc.field(init=False, repr=False, compare=False)
    steered: np.ndarray = dc.field(init=False, repr=False, compare=False)

    def __post_init__(self):
        n = len(self.model.radius)
        object.__setattr__(self, "_a", np.empty((n, 3)))
        object.__setattr__(self, "_skip", np.zeros(n, bool))
        object.__setattr__(self, "_back_v", np.empty((n, 3)))
        object.__setattr__(self, "_back_a", np.zeros((n, 3)))
        object.__setattr__(self, "_back_skip", np.ones(n, bool))
        object.__setattr__(self, "_back_out",
                           np.empty(max(len(self.model.arcs), len(STEER_FRACTIONS))))
        if self.turnback is not None and self.turnback.shape != (n,):
            raise ValueError(f"BrakeEscape: turnback {self.turnback.shape}: expected ({n},)")
        # (n,) bool: the obstacles the last steer() read (its own array, rewritten per call)
        object.__setattr__(self, "steered", np.zeros(n, bool))

    def steer(self, tick) -> tuple[int, float, float]:
        """(arc, v, omega): the arc (index into the model's arcs; -1 none) the base's
        nominal drives while standing would be hit within the horizon by an obstacle of
        ``escape_steer_kinds``, and its command [m/s, rad/s]: the arc's, or the same path
        at the least of STEER_FRACTIONS of its speed that keeps the deck STEER_CLEAR_M
        clear (a full-speed arc drove the base 1.5 m out of a sweep and the EE was not
        back before the run's end: Exp 3b, 158 attacks recovered from against 166). The
        arc is kept in ``tick.memory.steer_arc`` (index + 1; 0 none) until another is
        SENSE_SWITCH_M better, as the brake's. A ball with a landing row this tick is
        left to the landing barrier; not one whose way the barrier only keeps in the air
        (as :meth:`bounds` does): a ball that flies level at the arm keeps a way from one
        tick whose noisy estimate brought it down, for as long as it flies (Exp 1's air
        ball, on the realistic robot: hit in 3 runs of 50 with it skipped, 0 steered).
        The obstacles of :attr:`turnback` are read twice: as estimated, and as turning
        back now (their velocity reversed, no acceleration); standing and each arc count
        the worse of the two (:meth:`_turned_back`).
        :attr:`steered` says which obstacles this tick read."""
        memory = tick.memory.steer_arc
        if self.steer_ignored is None or tick.threats is None:
            return -1, 0.0, 0.0
        p, v, pred = tick.threats
        a = accelerations(p, v, pred, self.predictor_dt, self._a)
        skip = self._skip
        skip[:] = self.steer_ignored
        for b in tick.barriers.landing:
            skip[b.obstacle] = True
        np.logical_not(skip, out=self.steered)
        stay = self.model.standing(tick.kin, p, v, a, skip)
        # none near as estimated: none near turned back either (the same speeds, no
        # acceleration, no more obstacles), so most ticks skip the second look
        back = self._turned_back(v, skip) if stay < math.inf else None
        if back is not None:
            stay = min(stay, self.model.standing(tick.kin, p, *back))
        arc = -1
        if stay < 0.0:  # most ticks are clear standing: the arcs are scored only then
            clearance = np.empty(len(self.model.arcs))
            self._scored(self.model.arcs, tick.kin, p, v, a, skip, back, clearance)
            arc = choose_arc(stay, clearance, int(memory[0]) - 1)
        memory[0] = arc + 1
        if arc < 0:
            return -1, 0.0, 0.0
        v_arc, w_arc = self.model.arcs[arc]
        if clearance[arc] > STEER_CLEAR_M:  # the same path slower, if it is clear too
            slower = np.outer(STEER_FRACTIONS, self.model.arcs[arc])
            out = np.empty(len(slower))
            self._scored(slower, tick.kin, p, v, a, skip, back, out)
            for i in range(len(slower)):
                if out[i] >= STEER_CLEAR_M:
                    return arc, float(slower[i, 0]), float(slower[i, 1])
        return arc, float(v_arc), float(w_arc)

    def _scored(self, arcs: np.ndarray, kin: Kinematics, p: np.ndarray, v: np.ndarray,
                a: np.ndarray, skip: np.ndarray, back: tuple | None, out: np.ndarray) -> None:
        """Each of ``arcs``' clearance into ``out``: as estimated, or the worse of that and
        the turned-back hypothesis ``back`` (:meth:`_turned_back`; None: none)."""
        self.model.clearances_of(arcs, kin, p, v, a, skip, out)
        if back is not None:
            other = self._back_out[:len(arcs)]
            self.model.clearances_of(arcs, kin, p, *back, other)
            np.minimum(out, other, out=out)

    def _turned_back(self, v: np.ndarray, skip: np.ndarray) -> tuple | None:
        """(v, a, skip) of the turned-back hypothesis: the :attr:`turnback` obstacles
        that this tick reads, coming back at their speed (velocity -v, acceleration 0),
        everything else left out (read once, as estimated); None when there are none."""
        if self.turnback is None:
            return None
        back_skip = self._back_skip
        np.logical_not(self.turnback, out=back_skip)
        back_skip |= skip
        if back_skip.all():
            return None
        np.negative(v, out=self._back_v)
        return self._back_v, self._back_a, back_skip

    def bounds(self, tick) -> tuple[float, float, float, float] | None:
        """(v_lo, v_hi, omega_lo, omega_hi) [m/s, rad/s] of the arc, within the base's
        limits; None: no escape."""
        memory = tick.memory.escape_arc
        landing = tick.barriers.landing
        if self.ignored is not None and self.ignored.all():
            return None  # the steering's alone (brake_escape off, or none of its kinds)
        if tick.memory.brake_ticks[0] < self.after_ticks:
            return None  # the brake has only just taken over (its arc, if any, kept)
        if tick.threats is None or any(b.h_L < 0.0 for b in landing):
            memory[0] = 0.0
            return None
        p, v, pred = tick.threats
        a = accelerations(p, v, pred, self.predictor_dt, self._a)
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
    # the calls a tick makes (EscapeModel.standing, .clearances_of): drives, arm, lunge
    _arc_clearance(1.0, 1.0, 0.0, 0.0, 0.0, 0.1, 0.3, 0.4, z, z, z, np.ones(1),
                   np.full(1, -1, np.int64), np.zeros(1, bool), np.zeros(1, bool),
                   np.zeros((1, 3)),
                   np.zeros((1, 6)), 0.3, 1.0, False, np.zeros(2), AT_ONCE.copy(),
                   np.zeros((1, 4)), 1.0)
    _accelerations(z, z, z, 0.25, np.zeros((1, 3)))
    _none_near(z, z, z, np.zeros(1, bool), np.ones(1), np.full(1, -1, np.int64), 0.0, 0.0,
               0.45, np.zeros((1, 4)), 1.0)
    _clearances(np.ones((1, 2)), np.zeros(1), 0.0, 0.0, 0.0, 0.1, 0.3, 0.4, z, z, z,
                np.ones(1), np.full(1, -1, np.int64), np.zeros(1, bool), np.zeros(1, bool),
                np.zeros((1, 3)),
                np.zeros((1, 6)), 0.3, 1.0, AT_ONCE.copy(), np.zeros((1, 4)), 1.0)
