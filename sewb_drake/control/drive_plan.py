"""Planning within the drives: what SEWB adds when the robot's velocity cannot jump.

A real robot's drives take a command late (command latency), change velocity at a
bounded rate (acceleration, jerk) and follow through a lag; its measurements are late
too. Four terms, each from the drives' numbers (:class:`~sewb_drake.scene.scenario.
Drives`, the station's):

1. **Prediction by the known delays.** A command sent now moves the robot from about
   t + D on, D = command latency + lag (the lag read as a delay, as it is for a ramp);
   the measured state is the robot's at t - L (L = the measurement latency plus half its
   jitter). So the barriers are evaluated at the state predicted for t + D: the measured
   q integrated over the commands of the last L + D (:func:`predict_state`, per input
   its own L + D: the base's and the arm's differ), and every obstacle moved on by its
   estimated velocity over the motion capture's latency plus the base's D.
2. **Reachable bounds.** The QP's bounds are the commands the drives can follow within
   one control period T from the last command: u_prev +- a_max T, inside +-u_max. The
   drives' limiter then passes the command through unshaped.
3. **A braking-distance bound on the CBF rows** (a stopping-distance form of the CBF,
   as in speed-and-separation monitoring): besides grad h . u >= -alpha h, the closing
   speed must be one the robot can still cancel before h = 0 at the deceleration the
   row's inputs give, a_d = f sum_i |g_i| a_max_i (f = ``brake_fraction``: the rest is
   left to the other rows and to the gradient's turning), after a reaction time tau
   (one period plus the lag): s >= -v_stop(h), v_stop(h) = a_d (sqrt(tau^2 + 2 h / a_d)
   - tau), the speed from which reaction then braking covers exactly h. The row takes the
   tighter of the two (:func:`braking_rhs`); for the arm's h_m ~ d^2 / 2 the bound is
   d v_stop(d).
4. **Speed and separation** (``separation_kinds``: the balls that roll): a base row of
   those also holds the closing speed to one the robot could still cancel before the
   obstacle arrived if it turned straight at the robot now at its speed, as ISO/TS
   15066's speed-and-separation monitoring does for a person (:func:`separation_rhs`): a
   ball rolling away along a line can turn back at its end.

Why a braking bound and not a higher-order CBF: the QP's variable is a velocity, the
drives' limits are on its rate; the stopping distance turns the acceleration limit into
a velocity-level row (linear in u, one per barrier, no new variables), which is what a
velocity-level CBF-QP can hold, and with the reachable bounds every row it adds can be
met by braking alone against a static obstacle (docs/how-it-works.md, "Planning within
the drives").

Units: SI; u (9) = (v, omega, 7 joint rates); q (10) = (x, y, phi, 7 joints).
"""

from __future__ import annotations

import dataclasses as dc
import math

import numba
import numpy as np

from sewb_drake.model.robot import NQ, NU, arc_step
from sewb_drake.scene.scenario import Drives


@dc.dataclass(frozen=True)
class DrivePlan:
    """The drives' numbers as the controller plans with them, at control period
    ``period_s`` [s]; see the module docstring."""

    a_max: np.ndarray  # (9,) acceleration limits [SI]
    u_max: np.ndarray  # (9,) velocity limits [SI]
    period_s: float  # T [s]
    window_s: np.ndarray  # (9,) L + D per input: the commands the prediction integrates [s]
    lead_s: float  # the obstacles' shift: motion capture latency + jitter / 2 + the base's D
    tau_s: float  # the braking bound's reaction time [s]
    brake_fraction: float  # f
    history: int  # commands kept (the longest window in periods, plus one)

    @staticmethod
    def make(drives: Drives, u_max: np.ndarray, period_s: float,
             brake_fraction: float) -> DrivePlan:
        d = drives
        delay_base = d.base_command_latency_s + d.base_lag_s
        delay_arm = d.arm_command_latency_s + d.arm_lag_s
        base = d.base_state_latency_s + 0.5 * d.base_state_jitter_s + delay_base
        arm = d.arm_state_latency_s + 0.5 * d.arm_state_jitter_s + delay_arm
        window = np.array([base] * 2 + [arm] * 7)
        return DrivePlan(
            a_max=np.asarray(d.acceleration_limits(), dtype=float),
            u_max=np.asarray(u_max, dtype=float), period_s=float(period_s), window_s=window,
            lead_s=d.mocap_latency_s + 0.5 * d.mocap_jitter_s + delay_base,
            tau_s=float(period_s) + max(d.base_lag_s, d.arm_lag_s),
            brake_fraction=float(brake_fraction),
            history=int(math.ceil(window.max() / period_s)) + 1)


@numba.njit(cache=True)
def _reachable(u_prev, a_max, u_max, period, lb, ub):
    for i in range(len(u_prev)):
        step = a_max[i] * period
        lb[i] = max(-u_max[i], min(u_max[i], u_prev[i] - step))
        ub[i] = min(u_max[i], max(-u_max[i], u_prev[i] + step))


@numba.njit(cache=True)
def predict_state(x: np.ndarray, history: np.ndarray, head: int, period: float,
                  window: np.ndarray, out: np.ndarray) -> None:
    """The state (q (10), v (10)) predicted from the measured ``x``: per input i, the
    commands of the last ``window[i]`` seconds (``history`` (K, 9), a ring whose newest
    row is ``head``, one row per period) integrated onto q, the base on unicycle arcs
    taken oldest first; v = N(phi) u of the newest command. Into ``out``."""
    k = history.shape[0]
    out[:] = x
    # the arm: each joint's own window, whole periods then the part of one
    for j in range(2, NU):
        left = window[j]
        r = 0
        while left > 1e-12 and r < k:
            dt = min(period, left)
            out[j + 1] += history[(head - r) % k, j] * dt
            left -= dt
            r += 1
    # the base: the window's commands from the oldest on
    steps = 0
    left = window[0]
    while left > 1e-12 and steps < k:
        left -= period
        steps += 1
    left = window[0]
    px, py, phi = out[0], out[1], out[2]
    for s in range(steps - 1, -1, -1):
        dt = min(period, left - s * period) if s == steps - 1 else period
        if dt <= 0:
            continue
        px, py, phi = arc_step(px, py, phi, history[(head - s) % k, 0],
                               history[(head - s) % k, 1], dt)
    out[0], out[1], out[2] = px, py, phi
    u = history[head % k]
    out[NQ] = math.cos(phi) * u[0]
    out[NQ + 1] = math.sin(phi) * u[0]
    out[NQ + 2] = u[1]
    for j in range(2, NU):
        out[NQ + j + 1] = u[j]


@numba.njit(cache=True)
def plan_tick(state, ring, period, window, a_max, u_max, u_prev, x_pred, lb, ub, soft_ub):
    """One tick's planning in one compiled call: the state predicted (``ring``: the
    history's rows flat, then the head's index) into ``x_pred``, and the reachable bounds
    from ``u_prev`` into the QP's ``lb``, ``ub`` and the soft brake's ``soft_ub``."""
    k = (ring.shape[0] - 1) // NU
    predict_state(state, ring[:k * NU].reshape(k, NU), int(ring[-1]), period, window, x_pred)
    _reachable(u_prev, a_max, u_max, period, lb, ub)
    for i in range(NU):
        soft_ub[i] = ub[i]


@numba.njit(cache=True)
def _deceleration(grad: np.ndarray, a_max: np.ndarray, fraction: float) -> float:
    """a_d = fraction sum |grad_i| a_max_i: the deceleration a row's inputs give."""
    a_d = 0.0
    for i in range(len(grad)):
        a_d += abs(grad[i]) * a_max[i]
    return a_d * fraction


@numba.njit(cache=True)
def _stop_speed(h: float, a_d: float, tau: float) -> float:
    """v_stop = a_d (sqrt(tau^2 + 2 h / a_d) - tau): the speed from which reacting for tau,
    then braking at a_d, covers h (negative where h < 0 leaves too little room)."""
    return a_d * (math.sqrt(max(tau * tau + 2.0 * h / a_d, 0.0)) - tau)


@numba.njit(cache=True)
def braking_rhs(alpha_rhs: float, h: float, grad: np.ndarray, a_max: np.ndarray,
                fraction: float, tau: float, scale: float) -> float:
    """The tighter of a CBF row's -alpha h (``alpha_rhs``) and the braking bound -scale
    v_stop(h / scale) (item 3; ``scale`` = 1 for a distance barrier, d for h_m ~ d^2 / 2
    where h is then the distance d itself), a_d = fraction sum |grad_i| a_max_i / scale."""
    a_d = _deceleration(grad, a_max, fraction / scale)
    if a_d <= 0.0 or h <= 0.0:
        return alpha_rhs
    return max(alpha_rhs, -scale * _stop_speed(h, a_d, tau))


@numba.njit(cache=True)
def separation_rhs(h: float, grad: np.ndarray, a_max: np.ndarray, fraction: float,
                   tau: float, speed: float) -> float:
    """The speed-and-separation bound of a base row (the module docstring's item 4): the
    robot's closing speed c = -grad h . u must be one it can still cancel before h = 0
    while the obstacle comes straight at it at ``speed`` [m/s] all along, whatever its
    heading now: c tau + c^2 / (2 a_d) + speed (tau + c / a_d) <= h, so c <= a_d
    (sqrt(tau'^2 + 2 (h - speed tau) / a_d) - tau'), tau' = tau + speed / a_d,
    a_d = fraction sum |grad_i| a_max_i: the braking bound's v_stop of h - speed tau after
    tau'. Returns -that c (the row's right side); below h = speed tau the robot must
    recede."""
    a_d = _deceleration(grad, a_max, fraction)
    if a_d <= 0.0:
        return -math.inf
    return -_stop_speed(h - speed * tau, a_d, tau + speed / a_d)


def compile_drive_plan() -> None:
    """Compiles (or loads from numba's cache) the plan's loops, outside a tick."""
    history = np.zeros((3, NU))
    predict_state(np.zeros(2 * NQ), history, 0, 0.002, np.full(NU, 0.003), np.zeros(2 * NQ))
    _reachable(np.zeros(NU), np.ones(NU), np.ones(NU), 0.002, np.zeros(NU), np.zeros(NU))
    braking_rhs(-1.0, 0.5, np.ones(NU), np.ones(NU), 0.5, 0.05, 1.0)
    separation_rhs(0.5, np.ones(NU), np.ones(NU), 0.5, 0.05, 1.0)
    plan_tick(np.zeros(2 * NQ), np.zeros(3 * NU + 1), 0.002, np.full(NU, 0.003), np.ones(NU),
              np.ones(NU), np.zeros(NU), np.zeros(2 * NQ), np.zeros(NU), np.zeros(NU),
              np.zeros(NU))
