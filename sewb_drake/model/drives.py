"""The robot's drives: how a velocity command becomes the velocity the robot moves at.

One limiter for every station: :func:`shape_velocity` moves a sent velocity towards a
target with |u_i| <= v_max_i, |du_i/dt| <= a_max_i and, where j_max_i is finite,
|d2u_i/dt2| <= j_max_i (a jerk-limited run-out that never overshoots). The ROS driver's
last line (``drivers/safety.limit_command``), the FCI arm's 1 kHz shaper
(``drivers/fci_arm.VelocityShaper``) and the realistic sim robot (:class:`DriveModel`)
all call it: the simulator's drives are the hardware drivers' code.

:class:`DriveModel` is the realistic sim robot's drives, per input: the command waits
its latency (a delay line of whole steps), is shaped by the limiter, then followed
through a first-order lag (time constant T: the step's exact discretization, the output
moves by (1 - exp(-dt / T)) of the way).

u (9) = (v [m/s], omega [rad/s], 7 joint velocities [rad/s]); limits in the same units
per second (acceleration) and per second squared (jerk); times in s.
"""

from __future__ import annotations

import math

import numba
import numpy as np

VELOCITY_HIT = 1  # bits of shape_velocity's hits: the target was beyond v_max
RATE_HIT = 2  # the acceleration (or jerk) limit shaped the step


@numba.njit(cache=True)
def shape_velocity(target: np.ndarray, v_max: np.ndarray, a_max: np.ndarray,
                   j_max: np.ndarray, dt: float, velocity: np.ndarray,
                   acceleration: np.ndarray, hits: np.ndarray) -> None:
    """One step of ``dt`` [s] of the limiter, in place on ``velocity`` (the last sent u)
    and ``acceleration`` (its last change / dt); ``hits`` gets VELOCITY_HIT | RATE_HIT
    per input. ``target`` must be finite (the callers replace a non-finite one by zero).

    Without a jerk limit (j_max_i = inf) the target is clamped to +-v_max_i, then the
    change to +-a_max_i dt: what a diff-drive controller's velocity smoother does. With
    one, the step takes the acceleration that reaches the target in one step, capped at
    a_max_i and at the value from which a run-out at j_max_i brings the acceleration back
    to zero just as the error does (about sqrt(2 j |e|): no overshoot), changed by at most
    j_max_i dt from the last step's; aiming j dt^2 inside v_max keeps the last clip from
    cutting the jerk limit (what libfranka's rate limiter guards against)."""
    step_dt = max(dt, 0.0)
    for i in range(len(target)):
        vm, a, j = v_max[i], a_max[i], j_max[i]
        hit = VELOCITY_HIT if abs(target[i]) > vm * (1 + 1e-12) else 0
        v = velocity[i]
        if math.isinf(j):
            clamped = min(max(target[i], -vm), vm)
            step = a * step_dt
            change = min(max(clamped - v, -step), step)
            if abs(clamped - v) > step * (1 + 1e-12) + 1e-15:
                hit |= RATE_HIT
            new = v + change
        else:
            j_step = j * step_dt
            aim = vm - j_step * step_dt
            goal = min(max(target[i], -aim), aim)
            error = goal - v
            if step_dt > 0:
                run_out = j * (math.sqrt(step_dt * step_dt / 4.0 + 2.0 * abs(error) / j)
                               - step_dt / 2.0)
                cap = min(a, run_out)
                wanted = min(max(error / step_dt, -cap), cap)
                accel = min(max(wanted, acceleration[i] - j_step), acceleration[i] + j_step)
                accel = min(max(accel, -a), a)
                new = min(max(v + accel * step_dt, -vm), vm)
            else:
                new = v
            if abs(goal - new) > 1e-12:
                hit |= RATE_HIT
        acceleration[i] = (new - v) / step_dt if step_dt > 0 else 0.0
        velocity[i] = new
        hits[i] = hit


@numba.njit(cache=True)
def drive_step(command: np.ndarray, delays: np.ndarray, line: np.ndarray, head: np.ndarray,
                v_max: np.ndarray, a_max: np.ndarray, j_max: np.ndarray, keep: np.ndarray,
                dt: float, shaped: np.ndarray, acceleration: np.ndarray, out: np.ndarray,
                hits: np.ndarray, delayed: np.ndarray) -> None:
    """The delay line (``line`` (K, n), ``head`` (1,)), the limiter, the lag (``keep`` =
    exp(-dt / T) per input), in place; ``out`` is the velocity the robot moves at."""
    k = line.shape[0]
    h = (int(head[0]) + 1) % k
    head[0] = h
    line[h] = command
    for i in range(len(command)):
        delayed[i] = line[(h - delays[i]) % k, i]
    shape_velocity(delayed, v_max, a_max, j_max, dt, shaped, acceleration, hits)
    for i in range(len(command)):
        out[i] = keep[i] * out[i] + (1.0 - keep[i]) * shaped[i]


class DriveModel:
    """The realistic drives of ``n`` inputs at a fixed step ``dt`` [s] (module docstring).

    Args: v_max, a_max, j_max (inf: none), lag_s (0: none), latency_s: per input.
    The latency is rounded to whole steps. Starts at rest.
    """

    def __init__(self, *, v_max, a_max, j_max, lag_s, latency_s, dt: float):
        self.v_max = np.asarray(v_max, dtype=float)
        self.a_max = np.asarray(a_max, dtype=float)
        self.j_max = np.asarray(j_max, dtype=float)
        n = len(self.v_max)
        lag = np.asarray(lag_s, dtype=float)
        latency = np.asarray(latency_s, dtype=float)
        for name, x in (("a_max", self.a_max), ("j_max", self.j_max), ("lag_s", lag),
                        ("latency_s", latency)):
            if x.shape != (n,):
                raise ValueError(f"DriveModel.{name}: {x.shape} values, expected ({n},)")
        if not dt > 0:
            raise ValueError(f"DriveModel.dt = {dt!r}: expected > 0 [s]")
        self.dt = float(dt)
        self.delays = np.rint(latency / dt).astype(np.int64)
        self.keep = np.where(lag > 0, np.exp(-dt / np.maximum(lag, 1e-300)), 0.0)
        self._line = np.zeros((int(self.delays.max(initial=0)) + 1, n))
        self._head = np.zeros(1, np.int64)
        self.shaped = np.zeros(n)  # the limiter's output [SI]
        self.acceleration = np.zeros(n)  # its last change / dt
        self.velocity = np.zeros(n)  # what the robot moves at, after the lag
        self.hits = np.zeros(n, np.int64)
        self._delayed = np.zeros(n)

    @staticmethod
    def of(drives, u_max: np.ndarray, dt: float, latency: bool = True) -> DriveModel:
        """The drives of a ``scene.scenario.Drives`` config for inputs limited to ``u_max``
        at step ``dt`` [s]; ``latency``: with its command latencies (False: none, where a
        real transport brings its own)."""
        lag = [drives.base_lag_s] * 2 + [drives.arm_lag_s] * 7
        delay = ([drives.base_command_latency_s] * 2 + [drives.arm_command_latency_s] * 7
                 if latency else [0.0] * 9)
        return DriveModel(v_max=u_max, a_max=drives.acceleration_limits(),
                          j_max=drives.jerk_limits(), lag_s=lag, latency_s=delay, dt=dt)

    def step(self, command: np.ndarray) -> np.ndarray:
        """One step with ``command`` (finite) sent now; the velocity after it (a view)."""
        drive_step(command, self.delays, self._line, self._head, self.v_max, self.a_max,
                    self.j_max, self.keep, self.dt, self.shaped, self.acceleration,
                    self.velocity, self.hits, self._delayed)
        return self.velocity

    def state(self) -> tuple:
        """The arrays of the model's state, for a compiled step (sim/station.py)."""
        return (self.delays, self._line, self._head, self.v_max, self.a_max, self.j_max,
                self.keep, self.shaped, self.acceleration, self.velocity, self.hits,
                self._delayed)
