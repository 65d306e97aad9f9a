"""Constraint families of SEWB's primary QP (paper Eq. inequa), each a row block G u >= h.

One sign convention for the whole project: a row is ``G u >= h``. Each family is a small
object with a frozen config and one method, ``compute_qp_inequalities(tick) -> Rows``;
the barrier values and gradients they share are evaluated once per tick into
:class:`Barriers` by :func:`sewb_drake.control.scene_barriers.evaluate_barriers`.

========================  ==========================================  ===============
family                    row                                         paper
========================  ==========================================  ===============
BaseCbf                   grad h_b . u >= -a h_b (+ n . v_obs)        Eq. cbf, §5.1
BaseLanding               grad h_L . u >= s - a (h_L + s tau_P),      (ours, landing.py)
                          and then |omega| <= omega_L
BaseAci                   l*_b . u >= k_b (d_b - h_b)                 Eq. aci, d_b
ArmCbf                    grad h_m . u >= -a h_m (- dh_m/dt)          Eq. cbf, §5.1
ArmAci                    l*_m . u >= k_m (d_m - h_m)                 Eq. aci, d_m
JointLimits               db_jl/dq_i u_i >= -gamma_jl b_jl            Eq. jl
SelfCollisionReach        grad b_sc . u >= -gamma_sc b_sc             Eq. sc
========================  ==========================================  ===============

The "arm_only" form puts the arm rows on the arm inputs only, (0, grad h_m), as the paper
prints them; "whole_body" keeps the base columns too (base motion also moves the arm).

A family writes its rows into arrays it owns (:class:`RowBuffer`), not into new ones at
every tick: the rows it returns are valid until its next call (the tick's QP copies them).
"""

from __future__ import annotations

import dataclasses as dc
import math
import typing

import numba
import numpy as np

from sewb_drake.control import aci, barriers
from sewb_drake.control.drive_plan import DrivePlan, braking_rhs, separation_rhs
from sewb_drake.control.methods import plugins_of
from sewb_drake.control.scene_barriers import Barriers, BaseBarrier
from sewb_drake.model.kinematics import Kinematics
from sewb_drake.model.robot import NU, RobotLimits
from sewb_drake.scene.scenario import ControllerConfig, PredictorConfig

_GRAD_EPS = 1e-6
RELEASE_MARGIN_M = 0.05  # the base side lock is released at h_b > d_b + this [m]
URGENCY_FLOOR_M = 0.02  # distances below this weigh as this in the braking fallback [m]


class Rows(typing.NamedTuple):
    """A family's rows G u >= h (a named tuple: several are made per tick, and a tuple is
    made in half the time of a frozen dataclass). The arrays are views of the family's
    own (:class:`RowBuffer`): valid until its next call; copy them to keep them."""

    G: np.ndarray  # (k, 9)
    h: np.ndarray  # (k,)
    family: str
    # per row, what one unit of its violation costs in the braking fallback relative to
    # others (None: 1); see SewbPolicy's soft brake
    urgency: np.ndarray | None = None

    @staticmethod
    def empty(family: str) -> Rows:
        return Rows(np.zeros((0, NU)), np.zeros(0), family)


class RowBuffer:
    """A family's own arrays for its rows (G, h and the urgency), grown when a tick needs
    more rows than they hold; ``rows(k, ...)`` returns views of the first k. They are made
    zero, and a family writes the same entries of a row at every call: the entries it
    never writes (the arm's columns of a base ACI row, a joint-limit row's other joints)
    stay zero."""

    def __init__(self, capacity: int = 1) -> None:
        self._grow(capacity)

    def _grow(self, capacity: int) -> None:
        self.G = np.zeros((capacity, NU))
        self.h = np.zeros(capacity)
        self.urgency = np.ones(capacity)

    def reserve(self, k: int) -> RowBuffer:
        """Room for k rows (what was written before is lost when it grows)."""
        if k > len(self.h):
            self._grow(k)
        return self

    def rows(self, k: int, family: str, urgency: bool = False) -> Rows:
        return Rows(self.G[:k], self.h[:k], family, self.urgency[:k] if urgency else None)


def _buffer(capacity: int = 1):
    """A frozen family's RowBuffer field: its own, outside equality and repr."""
    return dc.field(default_factory=lambda: RowBuffer(capacity), init=False, repr=False,
                    compare=False)


@dc.dataclass
class Memory:
    """What the ACI and the landing barrier carry from one tick to the next (kept in the
    system's Context)."""

    base_side: np.ndarray  # (num_obstacles,) locked circulation sense, 0 = none
    arm_l_prev: np.ndarray  # (9,) previous l*_m, zeros when the arm ACI was off
    # (num_obstacles,) the way the base drives out from under each ball's path (+1 ahead,
    # -1 back), 0 = none (landing.escape_sense); None: zeros
    landing_sense: np.ndarray | None = None
    # (1,) the arc of the brake's escape (escape.py): its index + 1, 0 none; None: 0
    escape_arc: np.ndarray | None = None
    # (1,) consecutive ticks the soft brake has steered, this one included; None: 0
    brake_ticks: np.ndarray | None = None
    # (1,) the arc the nominal's base command is set to (escape.BrakeEscape.steer): its
    # index + 1, 0 none; None: 0
    steer_arc: np.ndarray | None = None

    def __post_init__(self):
        if self.landing_sense is None:
            self.landing_sense = np.zeros(len(self.base_side))
        if self.escape_arc is None:
            self.escape_arc = np.zeros(1)
        if self.brake_ticks is None:
            self.brake_ticks = np.zeros(1)
        if self.steer_arc is None:
            self.steer_arc = np.zeros(1)

    @staticmethod
    def size(num_obstacles: int) -> int:
        return 2 * num_obstacles + NU + 3

    @staticmethod
    def view(x: np.ndarray, num_obstacles: int) -> Memory:
        """The memory whose fields are views into x (2 num_obstacles + 12): writing them
        writes x."""
        n, k = num_obstacles, 2 * num_obstacles + NU
        return Memory(x[:n], x[n:n + NU], x[n + NU:k], x[k:k + 1], x[k + 1:k + 2],
                      x[k + 2:k + 3])


@dc.dataclass
class Tick:
    """Everything the families read in one tick."""

    kin: Kinematics
    barriers: Barriers
    u_d: np.ndarray  # (9,) nominal command
    memory: Memory  # read last tick's, write this tick's
    # the obstacles' estimates (p, v, pred), each (n, 3) in W, for the brake's escape and
    # the nominal's steering (escape.py); None: not given (neither acts)
    threats: tuple | None = None


def _arm_mask(inputs: str, g: np.ndarray) -> np.ndarray:
    if inputs == "arm_only":
        g = g.copy()
        g[:2] = 0.0
    return g


@dc.dataclass(frozen=True)
class BaseCbf:
    """grad h_b . u >= -a h_b (+ n . v_obs); with a drive plan, the closing speed also
    within the braking bound, and for the obstacles of ``separation`` within the
    speed-and-separation bound (control/drive_plan.py)."""

    config: ControllerConfig
    plan: DrivePlan | None = None
    # per obstacle index (spheres and statics), whether its row keeps the
    # speed-and-separation bound (controller.separation_kinds, with the drive plan), or
    # None for none
    separation: np.ndarray | None = None
    _out: RowBuffer = _buffer()

    def compute_qp_inequalities(self, tick: Tick) -> Rows:
        base = tick.barriers.base
        if not base:
            return _NO_BASE_CBF
        out = self._out.reserve(len(base))
        G, rhs, urgency = out.G, out.h, out.urgency
        alpha, time_varying = self.config.cbf_alpha, self.config.time_varying
        plan, separation = self.plan, self.separation
        k = 0
        for b in base:
            if float(b.grad.dot(b.grad)) < _GRAD_EPS**2:
                continue
            h = -alpha * b.h
            if plan is not None:
                h = braking_rhs(h, b.h, b.grad, plan.a_max, plan.brake_fraction, plan.tau_s,
                                1.0)
            if time_varying:
                h += float(b.nhat_W.dot(b.v_obstacle))
            if separation is not None and separation[b.obstacle]:
                v = b.v_obstacle
                speed = math.sqrt(float(v[0] * v[0] + v[1] * v[1]))
                h = max(h, separation_rhs(b.h, b.grad, plan.a_max, plan.brake_fraction,
                                          plan.tau_s, speed))
            G[k] = b.grad
            rhs[k] = h
            urgency[k] = 1.0 / max(b.h, URGENCY_FLOOR_M)
            k += 1
        if not k:
            return _NO_BASE_CBF
        return out.rows(k, "base_cbf", urgency=True)


_NO_BASE_CBF = Rows.empty("base_cbf")  # shared, never written to (no rows)
_NO_LANDING = Rows.empty("base_landing")  # shared, never written to
_TURN_ROWS = np.zeros((2, NU))  # omega >= -omega_L, -omega >= -omega_L
_TURN_ROWS[0, 1], _TURN_ROWS[1, 1] = 1.0, -1.0
_TURN_ROWS.flags.writeable = False


@dc.dataclass(frozen=True)
class BaseLanding:
    """The landing rows grad_u h_L . u >= s - alpha H (sewb_drake/control/landing.py), one per ball
    coming down on the deck plane, and while one of them needs the deck to drive out of
    its path (h_L < 0) the escape's turn rows omega >= -omega_L and -omega >= -omega_L
    (omega_L = ``landing_turn_max``).

    Why the turn rows: h_L is the drive needed along the heading, and the way out and its
    room are chosen along it (landing.escape_sense); h_L and the static CBF rows are first
    order in omega. The least-violation brake
    (every row soft, its rows weighed by urgency) spins the base at its yaw limit for the
    few per cent of a static row's violation that a turn relieves now, and half a second
    of that swings the way out into the obstacle behind (Exp 2: the crate). With |omega|
    <= omega_L the heading turns by at most omega_L tau_P over the escape. u = 0 satisfies
    them, so they make no problem infeasible; in the brake they weigh as the nearest
    obstacle (1 / URGENCY_FLOOR_M)."""

    config: ControllerConfig

    def compute_qp_inequalities(self, tick: Tick) -> Rows:
        c = self.config
        bars = tick.barriers.landing
        if not bars:
            return _NO_LANDING
        n = len(bars)
        escaping = any(b.h_L < 0.0 for b in bars)  # a path the deck must drive out of
        m = n + 2 if escaping else n
        G = np.empty((m, NU))
        h = np.empty(m)
        urgency = np.empty(m)
        for i, b in enumerate(bars):
            G[i] = b.grad
            h[i] = c.landing_escape_speed - c.cbf_alpha * b.H
            urgency[i] = 1.0 / max(b.H, URGENCY_FLOOR_M)
        if escaping:
            G[n:] = _TURN_ROWS
            h[n:] = -c.landing_turn_max
            urgency[n:] = 1.0 / URGENCY_FLOOR_M
        return Rows(G, h, "base_landing", urgency)


@dc.dataclass(frozen=True)
class BaseAci:
    config: ControllerConfig
    lookahead_m: float = 0.35  # control point ahead of the axle for the circulation sense [m]
    # "lookahead" point: the obstacle's point this far ahead, p_WO + horizon_s v_obstacle (the
    # predictor's Δt, make_families) [s]
    horizon_s: float = PredictorConfig.horizon_s
    # obstacles from this index on (the map's static ones) get no row: with the route on,
    # the route leads the base round them (diagram/route.py) and the rows would fight it;
    # None: every obstacle gets one (the paper)
    first_skipped: int | None = None
    _out: RowBuffer = _buffer()

    def compute_qp_inequalities(self, tick: Tick) -> Rows:
        c = self.config
        k = 0  # rows written
        sides = tick.memory.base_side
        engaged = []
        source = tick.barriers.closest if c.base_aci_distance == "closest_part" else \
            tick.barriers.base
        kin = tick.kin
        lookahead = self.lookahead_m
        p_control = (float(kin.p_axle[0] + lookahead * kin.heading[0]),
                     float(kin.p_axle[1] + lookahead * kin.heading[1]))
        u_v, u_omega = float(tick.u_d[0]), float(tick.u_d[1])
        out = self._out.reserve(len(source))
        skipped = self.first_skipped
        for b in source:
            T = c.aci_gain_base * (c.d_b - b.h)
            if b.h > c.d_b + RELEASE_MARGIN_M or (skipped is not None
                                                  and b.obstacle >= skipped):
                continue
            engaged.append(b.obstacle)
            frame = self._direction_space(kin, b, p_control)
            if T <= 0 or frame is None:
                continue
            n, g_pred, scale = frame
            w = (c.zeta * g_pred[0] + (1 - c.zeta) * u_v * scale[0],
                 c.zeta * g_pred[1] + (1 - c.zeta) * u_omega * scale[1])

            def sense_of(candidate, b=b, phi=kin.phi, scale=scale):
                return aci.circulation_sense((candidate[0] / scale[0], candidate[1] / scale[1]),
                                             phi, p_control, b.p_WO, lookahead)

            l_b, side = aci.base_l_star(n, w, grad_predicted=g_pred,
                                        locked_side=float(sides[b.obstacle]),
                                        sense_of=sense_of, switch_margin=c.side_switch_margin,
                                        use_lock=c.side_lock)
            sides[b.obstacle] = side
            row = out.G[k]  # l . s >= T in u = (v, omega); the arm's inputs stay 0
            row[0], row[1] = l_b[0] * scale[0], l_b[1] * scale[1]
            out.h[k] = T
            k += 1
        if len(engaged) < len(sides):  # the sense is held only while engaged
            for i in sides.nonzero()[0].tolist():
                if i not in engaged:
                    sides[i] = 0.0
        if not k:
            return _NO_BASE_ACI
        return out.rows(k, "base_aci")

    def _direction_space(self, kin: Kinematics, b: BaseBarrier, p_control: tuple):
        """(n, grad_pred, scale): where l* is chosen. ``n`` is the unit normal and
        ``grad_pred`` the predicted obstacle's gradient in coordinates s = scale * (v, omega),
        as 2-tuples.

        "witness" (the paper): s = (v, omega), n = grad h_b / |grad h_b|. "lookahead": s =
        (v, L omega), the velocity of the control point P = axle + L heading in the base
        frame (heading, left); n is the unit vector from the obstacle to P there, and
        grad_pred the same from the obstacle's point ``horizon_s`` ahead. None when n is
        undefined.
        """
        if self.config.base_aci_point == "witness":
            g0, g1 = float(b.grad[0]), float(b.grad[1])
            norm = math.hypot(g0, g1)
            return None if norm < _GRAD_EPS else (
                (g0 / norm, g1 / norm), (float(b.grad_predicted[0]), float(b.grad_predicted[1])),
                (1.0, 1.0))
        h0, h1 = float(kin.heading[0]), float(kin.heading[1])  # heading; left = (-h1, h0)
        r0, r1 = p_control[0] - float(b.p_WO[0]), p_control[1] - float(b.p_WO[1])
        q0 = r0 - self.horizon_s * float(b.v_obstacle[0])
        q1 = r1 - self.horizon_s * float(b.v_obstacle[1])
        norm, norm_pred = math.hypot(r0, r1), math.hypot(q0, q1)
        if norm < _GRAD_EPS or norm_pred < _GRAD_EPS:
            return None
        n = ((r0 * h0 + r1 * h1) / norm, (-r0 * h1 + r1 * h0) / norm)
        n_pred = ((q0 * h0 + q1 * h1) / norm_pred, (-q0 * h1 + q1 * h0) / norm_pred)
        return n, n_pred, (1.0, self.lookahead_m)


_NO_BASE_ACI = Rows.empty("base_aci")  # shared, never written to (no rows)


@dc.dataclass(frozen=True)
class ArmCbf:
    """grad h_m . u >= -a h_m (- dh_m/dt); with a drive plan, the closing speed also
    within the braking bound, d v_stop(d) for h_m ~ d^2 / 2 (control/drive_plan.py)."""

    config: ControllerConfig
    plan: DrivePlan | None = None
    _out: RowBuffer = _buffer()

    def compute_qp_inequalities(self, tick: Tick) -> Rows:
        arm = tick.barriers.arm
        if arm is None:
            return _NO_ARM_CBF
        g = _arm_mask(self.config.arm_cbf_inputs, arm.grad)
        if float(g.dot(g)) < _GRAD_EPS**2:
            return _NO_ARM_CBF
        h = -self.config.cbf_alpha * arm.h
        # h_m ~ d^2 / 2, so its row is about d (grad d . u): per unit of closing speed
        # relative to the distance, 1 / d^2
        d = max(arm.min_distance - self.config.safety_margin_m, URGENCY_FLOOR_M)
        plan = self.plan
        if plan is not None:
            h = braking_rhs(h, d, g, plan.a_max, plan.brake_fraction, plan.tau_s, d)
        if self.config.time_varying:
            h -= arm.dh_dt
        out = self._out
        out.G[0], out.h[0], out.urgency[0] = g, h, 1.0 / (d * d)
        return out.rows(1, "arm_cbf", urgency=True)


_NO_ARM_CBF = Rows.empty("arm_cbf")  # shared, never written to (no rows)


@dc.dataclass(frozen=True)
class ArmAci:
    config: ControllerConfig
    directions: np.ndarray | None = None  # fixed samples for l_star = "sampling"
    _out: RowBuffer = _buffer()

    def compute_qp_inequalities(self, tick: Tick) -> Rows:
        c = self.config
        arm = tick.barriers.arm
        memory = tick.memory
        if arm is None or arm.h >= c.d_m:
            memory.arm_l_prev[:] = 0.0
            return _NO_ARM_ACI
        out = self._out
        if c.l_star == "sampling":
            l_m = self._sampled(tick)
            found = l_m is not None
            if found:
                out.G[0] = l_m[0]
        else:  # closed form, in one compiled call
            found = aci.arm_l_star(arm.grad, arm.grad_predicted, tick.u_d, c.zeta,
                                   c.continuity_kappa, c.arm_aci_inputs != "arm_only",
                                   memory.arm_l_prev, out.G[0])
        if not found:
            return _NO_ARM_ACI
        memory.arm_l_prev[:] = out.G[0]
        out.h[0] = c.aci_gain_arm * (c.d_m - arm.h)
        return out.rows(1, "arm_aci")

    def _sampled(self, tick: Tick) -> np.ndarray | None:
        """The paper's l*_m over a finite set of directions (1 x 9), or None."""
        c, arm = self.config, tick.barriers.arm
        g = _arm_mask(c.arm_aci_inputs, arm.grad)
        norm = math.sqrt(float(g @ g))
        if norm < _GRAD_EPS:
            return None
        w = _arm_mask(c.arm_aci_inputs, c.zeta * arm.grad_predicted + (1 - c.zeta) * tick.u_d)
        dirs = self.directions if self.directions is not None else aci.sample_directions(
            NU, c.l_star_samples)
        l_m = aci.sampled_l_star(g / norm, w, _mask_rows(c.arm_aci_inputs, dirs))
        return None if l_m is None else l_m[None, :]


_NO_ARM_ACI = Rows.empty("arm_aci")  # shared, never written to (no rows)


def _mask_rows(inputs: str, dirs: np.ndarray) -> np.ndarray:
    if inputs == "arm_only":
        dirs = dirs.copy()
        dirs[:, :2] = 0.0
    return dirs


@dc.dataclass(frozen=True)
class JointLimits:
    gamma: float
    limits: RobotLimits
    _out: RowBuffer = _buffer(7)

    def compute_qp_inequalities(self, tick: Tick) -> Rows:
        out = self._out
        _joint_limit_rows(tick.kin.q, self.limits.q_lower, self.limits.q_upper, self.gamma,
                          out.G, out.h)
        return out.rows(7, "joint_limits")


@numba.njit(cache=True)
def _joint_limit_rows(q, lower, upper, gamma, G, h):
    """db_jl/dq_i u_i >= -gamma b_jl per arm joint i (input 2 + i, position 3 + i), into
    the first 7 rows of G and h; G's other entries are left as they are (zero: the
    family's RowBuffer)."""
    b, db = barriers.joint_limit_barrier(q[3:], lower, upper)
    for i in range(7):
        G[i, 2 + i] = db[i]
        h[i] = -gamma * b[i]


@dc.dataclass(frozen=True)
class SelfCollisionReach:
    gamma: float
    p_max: float
    _out: RowBuffer = _buffer()

    def compute_qp_inequalities(self, tick: Tick) -> Rows:
        kin, out = tick.kin, self._out
        _reach_row(kin.p_WE, kin.J_u, kin.p_axle, kin.phi, self.p_max, self.gamma, out.G,
                   out.h)
        return out.rows(1, "self_collision")


@numba.njit(cache=True)
def _reach_row(p_WE, J_u, p_axle, phi, p_max, gamma, G, h):
    """grad b_sc . u >= -gamma b_sc (J_u's linear rows are the EE's point Jacobian), into
    the first row of G and h."""
    b, grad = barriers.reach_barrier(p_WE, J_u[3:], p_axle, barriers.base_point_jacobian(phi),
                                     p_max)
    G[0] = grad
    h[0] = -gamma * b


def make_families(config: ControllerConfig, limits: RobotLimits,
                  predictor_horizon_s: float = PredictorConfig.horizon_s,
                  plan: DrivePlan | None = None, num_spheres: int | None = None,
                  separation: np.ndarray | None = None) -> list:
    """The families of a controller configuration, in row order; the base ACI's predicted
    point is the obstacle's ``predictor_horizon_s`` (the predictor's Δt [s]) ahead; with a
    drive ``plan`` the CBF rows carry its braking bound. With ``config.route`` and the
    scene's ``num_spheres`` given, the base ACI leaves the static obstacles (those after
    the spheres) to the route; ``separation`` (per obstacle index) marks the obstacles
    whose base rows keep the speed-and-separation bound (with a ``plan`` only)."""
    families: list = [BaseCbf(config, plan, separation if plan is not None else None)]
    if config.base_landing:
        families.append(BaseLanding(config))
    if config.aci_base:
        families.append(BaseAci(config, horizon_s=predictor_horizon_s,
                                first_skipped=num_spheres if config.route else None))
    families.append(ArmCbf(config, plan))
    if config.aci_arm:
        directions = (aci.sample_directions(NU, config.l_star_samples)
                      if config.l_star == "sampling" else None)
        families.append(ArmAci(config, directions))
    for plugin in plugins_of(config):  # a baseline's rows (control.methods)
        families += plugin.families(config)
    families += [JointLimits(config.gamma_jl, limits),
                 SelfCollisionReach(config.gamma_sc, config.reach_max_m)]
    return families


# Directional rows (the ACI's and a plug-in's, control.methods.directional_families): soft
# with aci_soft_weight, dropped by the fallbacks. The ACI's own:
BASE_DIRECTIONAL = ("base_aci",)
ARM_DIRECTIONAL = ("arm_aci",)


def directional_rows(config: ControllerConfig, num_obstacles: int) -> int:
    """Directional rows at most: per obstacle for the base, one for the arm, per family."""
    base = int(config.aci_base) + sum(len(p.base_directional) for p in plugins_of(config))
    arm = int(config.aci_arm) + sum(len(p.arm_directional) for p in plugins_of(config))
    return base * num_obstacles + arm


def max_rows(config: ControllerConfig, num_obstacles: int) -> int:
    """Rows of the primary QP at most: the CBF rows (one per obstacle for the base, one for
    the arm), the landing rows (one per obstacle, and the escape's two turn rows), the
    directional rows, 7 joint limits and the reach barrier."""
    landing = num_obstacles + 2 if config.base_landing else 0
    return num_obstacles + landing + 1 + directional_rows(config, num_obstacles) + 7 + 1


def cutoff_distance(config: ControllerConfig) -> float:
    """The query cut-off [m]: at least where the ACI switches on, for base and arm."""
    arm_on = math.sqrt(2 * config.d_m) + 0.1
    return max(config.cutoff_m, config.d_b + RELEASE_MARGIN_M + 0.1, arm_on)
