"""Obstacle predictor of the SEWB controller.

This module produces the obstacle prediction ξ̂_ob that the adaptive control
input (ACI) uses in its adaptive function M (Eq. M of the paper): the position
of every obstacle Δt = ``PredictorConfig.horizon_s`` = 0.25 s ahead, estimated
by a "second-order Kalman filter that accounts for acceleration", i.e. one
constant-acceleration (white-jerk) Kalman filter per obstacle, fed by noisy
position measurements.

Bad measurements are rejected and reported, never passed on:

* non-finite measurements (inf, or a row that is only partly NaN);
* measurements farther than ``max_jump_m`` from the filter's one-step
  prediction (innovation gate);
* tracks without an accepted measurement for longer than ``stale_after_s``
  become invalid (and are re-initialized by the next finite measurement);
* optionally (thrown balls), a track whose estimated height falls below
  ``drop_below_height_m`` is dropped until it is re-acquired above it.

Contents:

* :class:`PredictorConfig`: YAML-loadable parameters.
* :class:`ConstantAccelerationFilter`: numpy/filterpy filter for one obstacle,
  no Drake.
* :class:`ObstaclePredictor`: Drake ``LeafSystem`` running N filters, with all
  its state in the Context.
"""

import dataclasses
import math
import time
import typing

import numba
import numpy as np
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    BasicVector,
    Context,
    DiscreteValues,
    LeafSystem,
    ValueProducer,
)

from sewb_drake.scene.scenario import PredictorConfig

__all__ = [
    "FILTER_STATE_SIZE",
    "INVALID_POSITION",
    "TRACK_STATE_SIZE",
    "VERDICTS",
    "ConstantAccelerationFilter",
    "ObstaclePredictor",
    "PredictorConfig",
]

#: Verdicts returned by :meth:`ConstantAccelerationFilter.step`.
VERDICTS = (
    "accepted",
    "no_measurement",
    "rejected_nonfinite",
    "rejected_jump",
    "initialized",
)

#: Position reported for invalid tracks, far below the floor [m].
INVALID_POSITION = (0.0, 0.0, -1000.0)

#: Size of :meth:`ConstantAccelerationFilter.get_state`: x (9) + P (9x9, row-major) +
#: [steady, schedule step] + K (9x3, row-major).
FILTER_STATE_SIZE = 9 + 81 + 2 + 27
_STEADY = 90  # offsets in the filter state
_STEP = 91
_GAIN = 92
#: At most this many updates of a track's gain schedule (precomputed from its reset).
MAX_SCHEDULED_UPDATES = 2000

#: Per-obstacle block of the ObstaclePredictor discrete state: filter state
#: (119) + [initialized, time of last accepted measurement, dropped].
TRACK_STATE_SIZE = FILTER_STATE_SIZE + 3

# Offsets inside one per-obstacle block of the ObstaclePredictor state.
_INITIALIZED = FILTER_STATE_SIZE
_T_LAST_ACCEPT = FILTER_STATE_SIZE + 1
_DROPPED = FILTER_STATE_SIZE + 2
# Global tail of the ObstaclePredictor state: 4 counters + last update time.
_NUM_COUNTERS = 4
_TAIL_SIZE = _NUM_COUNTERS + 1

# Initial standard deviations of velocity and acceleration at a reset.
_INITIAL_VELOCITY_STD = 10.0  # [m/s]
_INITIAL_ACCELERATION_STD = 20.0  # [m/s^2]
# A dropped track is re-acquired only by a measurement this many measurement
# standard deviations above drop_below_height_m (hysteresis against
# re-acquire/drop chatter of a ball at the threshold).
_REACQUIRE_MARGIN_STD = 3.0


class ConstantAccelerationFilter:
    """Constant-acceleration Kalman filter of one obstacle (numpy/filterpy, no Drake).

    State order is ``x = [p(3), v(3), a(3)]`` = [px, py, pz, vx, vy, vz, ax, ay, az]
    (world frame; m, m/s, m/s^2); the measurement is ``z = p`` (3) [m]. The model
    is a white-jerk constant-acceleration model with period ``dt = 1/rate_hz``:
    ``F = kron([[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]], I3)``, ``Q`` its exact
    discretization for jerk spectral density ``process_noise``
    (``filterpy.common.Q_continuous_white_noise``), ``H = [I3 0 0]``,
    ``R = measurement_noise_m^2 I3``.

    Each :meth:`step` predicts one period, then updates with the measurement
    unless it is missing (``None``), non-finite or farther than ``max_jump_m``
    from the predicted position (innovation gate). The filter does not track
    time; staleness is handled by the caller (see :class:`ObstaclePredictor`).

    Gain schedule and steady state (``steady_state``, the default): P's evolution does
    not depend on the measurements, only on which periods have one. So the gains K and
    posteriors P of the updates after a reset, one every period, are the same for every
    track: they are computed once per configuration, with filterpy's ``predict`` and
    ``update`` from P0 (:func:`gain_schedule`), until they converge: by default until an
    update leaves P as it was, to the bit (after 139-177 updates, 1.4-1.8 s, for the
    scenarios' settings and the defaults), from which on every later P and K are the same. A track's
    update k after its reset is the arithmetic of filterpy's ``predict_steadystate`` and
    ``update_steadystate`` on x (x = F x, then x + K (z - H x), with the schedule's K;
    the same numpy calls, without their copies of what else they keep): the same
    arithmetic on x as the full filter's, so the same numbers to the bit (a step in the
    tick here: 22 us, against 45 us with filterpy's two calls); after the schedule, its
    last K (the steady state, also the full filter to the bit).
    A period without an accepted measurement (missing, non-finite, or gated out) leaves
    the schedule: the full ``predict`` from the schedule's P, and the full filter until
    it converges again (then :attr:`steady`) or the next reset. ``steady_state_tol`` > 0
    also takes a K that changes by at most that, relative to its largest entry, as
    converged: sooner, and no longer the full filter's numbers to the bit.

    The whole state (x, P, the steady flag, the schedule step and K) can be
    stored/restored as :data:`FILTER_STATE_SIZE` numbers with :meth:`get_state` /
    :meth:`set_state`.
    """

    def __init__(self, config: PredictorConfig):
        config.validate()
        self._config = config
        self._dt = 1.0 / float(config.rate_hz)
        self._max_jump_sq = float(config.max_jump_m) ** 2
        dt = self._dt
        kf = KalmanFilter(dim_x=9, dim_z=3)
        f1 = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        kf.F = np.kron(f1, np.eye(3))
        kf.Q = Q_continuous_white_noise(
            dim=3,
            dt=dt,
            spectral_density=float(config.process_noise),
            block_size=3,
            order_by_dim=False,
        )
        kf.H = np.hstack([np.eye(3), np.zeros((3, 6))])
        kf.R = np.eye(3) * float(config.measurement_noise_m) ** 2
        # S = H P H^T + R is 3 x 3 and positive definite (R = sigma^2 I, sigma > 0): its
        # inverse in closed form, compiled, instead of LAPACK's (4 us -> 0.7 us a call).
        kf.inv = inverse_3x3
        self._kf = kf
        self._initialized = False
        self._steady = False
        # Cached initial covariance of reset() and scratch buffers.
        sigma = float(config.measurement_noise_m)
        self._P0 = np.diag(
            [sigma**2] * 3 + [_INITIAL_VELOCITY_STD**2] * 3 + [_INITIAL_ACCELERATION_STD**2] * 3
        )
        self._P0.flags.writeable = False
        self._K0 = np.zeros((9, 3))
        self._K0.flags.writeable = False
        self._z = np.zeros((3, 1))
        # the gain schedule (None: the full filter) and the updates on it since the reset
        # (-1: off it)
        self._schedule = gain_schedule(config) if config.steady_state else None
        self._step = -1

    @property
    def config(self) -> PredictorConfig:
        return self._config

    @property
    def dt(self) -> float:
        """Filter period 1/rate_hz [s]."""
        return self._dt

    @property
    def kalman_filter(self) -> KalmanFilter:
        """The underlying filterpy filter (x has shape (9, 1)). Its x, P and K are the
        track's; on the schedule and in the steady state its other attributes (y, z,
        x_prior, x_post, ...) are not kept up to date."""
        return self._kf

    @property
    def initialized(self) -> bool:
        """True once reset() or set_state() has been called."""
        return self._initialized

    @property
    def position(self) -> np.ndarray:
        """Estimated position (3,) [m]."""
        return self._kf.x[0:3, 0].copy()

    @property
    def velocity(self) -> np.ndarray:
        """Estimated velocity (3,) [m/s]."""
        return self._kf.x[3:6, 0].copy()

    @property
    def acceleration(self) -> np.ndarray:
        """Estimated acceleration (3,) [m/s^2]."""
        return self._kf.x[6:9, 0].copy()

    @property
    def covariance(self) -> np.ndarray:
        """State covariance P (9, 9)."""
        return self._kf.P.copy()

    @property
    def steady(self) -> bool:
        """True while the gain has converged: measured periods skip P's update."""
        return self._steady

    @property
    def schedule(self) -> "GainSchedule | None":
        """The gain schedule its updates take after a reset (None: the full filter)."""
        return self._schedule

    @property
    def scheduled(self) -> bool:
        """True while the updates since the reset take the gain schedule's K and P."""
        return self._step >= 0

    def reset(self, p: np.ndarray) -> None:
        """Initializes at position ``p`` (3,) [m], with zero velocity and acceleration and a
        large initial covariance on them."""
        p = np.asarray(p, dtype=float).reshape(3)
        if not np.all(np.isfinite(p)):
            raise ValueError(f"ConstantAccelerationFilter.reset: p = {p}: expected finite")
        x = self._kf.x
        x[:, 0] = 0.0
        x[0:3, 0] = p
        self._kf.P, self._kf.K = self._P0, self._K0  # read-only: filterpy assigns anew
        self._steady = False
        self._step = 0 if self._schedule is not None else -1
        self._initialized = True

    def step(self, z: np.ndarray | None) -> str:
        """Advances one period ``dt`` and incorporates measurement ``z`` (3,) [m] or None.

        Returns one of :data:`VERDICTS`:

        * "initialized": first finite measurement; the filter was reset at it
          (no prediction).
        * "accepted": predicted and updated with ``z``.
        * "no_measurement": ``z`` is None (predicted only; also returned, without
          any change, while not initialized).
        * "rejected_nonfinite": ``z`` contains NaN or inf (predicted only if
          initialized).
        * "rejected_jump": ``|z - predicted position| > max_jump_m`` (predicted only).
        """
        if z is None:
            finite = False
        else:
            z0, z1, z2 = np.asarray(z, dtype=float).reshape(3).tolist()
            finite = math.isfinite(z0) and math.isfinite(z1) and math.isfinite(z2)
        if not self._initialized:
            if z is None:
                return "no_measurement"
            if not finite:
                return "rejected_nonfinite"
            self.reset(z)
            return "initialized"
        kf = self._kf
        if not finite:  # missing or non-finite: P grows, off the schedule and steady state
            self._step = -1
            kf.predict()
            self._steady = False
            return "no_measurement" if z is None else "rejected_nonfinite"
        x_before, P_before = kf.x, kf.P
        x_only = self._steady or self._step >= 0  # P is the schedule's, or converged
        if x_only:  # filterpy's predict_steadystate (no control input): x only
            kf.x = np.dot(kf.F, x_before)  # a new array: x_before is kept
        else:
            kf.predict()
        px, py, pz = kf.x[0:3, 0].tolist()
        if (z0 - px) ** 2 + (z1 - py) ** 2 + (z2 - pz) ** 2 > self._max_jump_sq:
            if x_only:  # a period without an update: P's prediction too
                kf.x = x_before
                kf.predict()
                self._steady = False
                self._step = -1
            return "rejected_jump"
        zc = self._z
        zc[0, 0] = z0
        zc[1, 0] = z1
        zc[2, 0] = z2
        if self._steady:
            self._update_x(zc)
            return "accepted"
        if self._step >= 0:  # update k + 1 since the reset: the schedule's K and P
            k, schedule = self._step, self._schedule
            kf.K, kf.P = schedule.K[k], schedule.P[k]
            self._update_x(zc)
            self._step = k + 1
            if self._step == len(schedule.K):  # its end: steady, or the full filter
                self._steady = schedule.converged
                self._step = self._step if schedule.converged else -1
            return "accepted"
        K_before = kf.K
        kf.update(zc)  # a new K and P (K_before and P_before are kept)
        if self._schedule is not None:  # steady_state: converged again, after a gap?
            self._steady = converged(P_before, kf.P, K_before, kf.K,
                                     self._config.steady_state_tol)
        return "accepted"

    def _update_x(self, z: np.ndarray) -> None:
        """filterpy's ``update_steadystate`` of x with measurement z (3, 1): x + K (z - H x),
        the same numpy calls in the same order (so the same bits), without what it keeps
        besides x (y, a deep copy of z, x_post, P_post): 9 instead of 25 us in the tick here."""
        kf = self._kf
        kf.x = kf.x + np.dot(kf.K, z - np.dot(kf.H, kf.x))

    def predict_position(self, tau_s: float) -> np.ndarray:
        """Closed-form constant-acceleration extrapolation p + v tau + a tau^2 / 2 [m]."""
        x = self._kf.x[:, 0]
        return x[0:3] + x[3:6] * tau_s + x[6:9] * (0.5 * tau_s * tau_s)

    def get_state(self, out: np.ndarray | None = None) -> np.ndarray:
        """Returns [x (9), P (81, row-major), steady (1 or 0), the schedule step (-1: off
        it), K (27, row-major)] (FILTER_STATE_SIZE,); written into ``out`` if given."""
        if out is None:
            out = np.empty(FILTER_STATE_SIZE)
        out[0:9] = self._kf.x[:, 0]
        out[9:_STEADY] = self._kf.P.reshape(81)
        out[_STEADY] = 1.0 if self._steady else 0.0
        out[_STEP] = self._step
        out[_GAIN:FILTER_STATE_SIZE] = self._kf.K.reshape(27)
        return out

    def set_state(self, arr: np.ndarray) -> None:
        """Restores the state from the numbers of :meth:`get_state` (marks initialized)."""
        if len(arr) != FILTER_STATE_SIZE:
            raise ValueError(
                f"ConstantAccelerationFilter.set_state: size {len(arr)}: "
                f"expected {FILTER_STATE_SIZE}"
            )
        kf = self._kf
        kf.x[:, 0] = arr[0:9]
        self._steady = arr[_STEADY] > 0.5
        step = int(arr[_STEP]) if self._schedule is not None else -1
        if step == 0:  # just reset: P0
            kf.P, kf.K = self._P0, self._K0
        elif step > 0:  # the schedule's, as it stored them
            kf.P, kf.K = self._schedule.P[step - 1], self._schedule.K[step - 1]
        else:  # copies: filterpy assigns new arrays, never into these
            kf.P = np.reshape(arr[9:_STEADY], (9, 9)).copy()
            kf.K = np.reshape(arr[_GAIN:FILTER_STATE_SIZE], (9, 3)).copy()
        self._step = step
        self._initialized = True


class ObstaclePredictor(LeafSystem):
    """Tracks N obstacles with one constant-acceleration Kalman filter each and predicts
    their positions ``horizon_s`` ahead (ξ̂_ob of the ACI adaptive function M).

    .. pydrake_system::

        name: ObstaclePredictor
        input_ports:
        - obstacles.measured
        output_ports:
        - obstacles.position_estimated
        - obstacles.velocity_estimated
        - obstacles.position_predicted
        - obstacles.valid
        - obstacles.estimate
        - predictor.status

    Notation: all positions are in the world frame W [m], velocities [m/s],
    times [s]. Vectors of N obstacles are stacked per obstacle:
    ``[x_0, y_0, z_0, x_1, ...]`` (3N). ``obstacles.measured`` holds the measured
    positions; a row that is entirely NaN means "no measurement this time"; a row
    with inf or only partly NaN is rejected as non-finite (and counted).
    ``obstacles.position_estimated`` / ``obstacles.velocity_estimated`` are the
    filter estimate extrapolated (closed-form CA model) from the last update to
    the context time t; ``obstacles.position_predicted`` is the position at
    ``t + horizon_s``. ``obstacles.estimate`` (9N) is those three stacked
    (position, velocity, predicted position), for a reader of all three: one port
    read instead of three. ``obstacles.valid`` (N) is 1.0 if the track is
    initialized, not stale (last accepted measurement at most ``stale_after_s``
    before t) and not dropped, else 0.0; invalid tracks output position and
    prediction (0, 0, -1000) and velocity 0 (never NaN). ``predictor.status``
    (4) = counters [accepted, rejected_nonfinite, rejected_jump, dropped]
    accumulated since the start (a (re-)initialization counts as accepted;
    measurements below ``drop_below_height_m`` that cannot (re-)acquire a track
    are ignored, not counted).

    The filters run in a periodic discrete update (period 1/rate_hz, offset 0)
    that reads the input; outputs depend only on state and time (no direct
    feedthrough). The updates that take the gain schedule's K (or the steady
    state's) and accept their measurement, most of them, run in one compiled loop
    over the tracks on the state itself (:func:`_accept_on_schedule`), with the
    numbers the filterpy filters give (the tests compare them bit for bit); the
    others go through the filters. Exp 1's update of two tracks, in the tick:
    p50 96 us through the filters, 29 us so.
    A stale track is re-initialized by the next finite measurement
    (this is also how a track recovers after a real jump larger than the gate).
    A dropped track is re-acquired by a measurement at least 3 measurement stds
    above ``drop_below_height_m``.

    State (one discrete group, size ``122 N + 5``): for obstacle i, the block
    ``[122 i, 122 i + 122)`` = [x (9: p, v, a), P (81, row-major), steady, the gain
    schedule's step, K (27, row-major), initialized, t_last_accepted, dropped]; then
    [accepted, rejected_nonfinite, rejected_jump, dropped] counters and t_last_update.

    The filterpy objects kept as members are scratch (loaded from and written back
    to the Context at each update), so a single instance must not be updated from
    several threads at once.
    """

    def __init__(self, *, num_obstacles: int, config: PredictorConfig,
                 on_update_ns: typing.Callable[[float, int], None] | None = None,
                 compiled_schedule: bool = True):
        """``compiled_schedule``: the updates on the gain schedule (and in the steady state)
        in one compiled loop over the tracks (:func:`_accept_on_schedule`; the same
        numbers); False: every update through the tracks' filterpy filters."""
        super().__init__()
        self._on_update_ns = on_update_ns  # called with (t [s], wall time of the update [ns])
        if (
            isinstance(num_obstacles, bool)
            or not isinstance(num_obstacles, (int, np.integer))
            or num_obstacles < 0
        ):
            raise ValueError(
                f"ObstaclePredictor: num_obstacles = {num_obstacles!r}: expected an int >= 0"
            )
        if not isinstance(config, PredictorConfig):
            raise TypeError(f"ObstaclePredictor: config = {config!r}: expected a PredictorConfig")
        if not isinstance(compiled_schedule, bool):
            raise TypeError(f"ObstaclePredictor: compiled_schedule = {compiled_schedule!r}: "
                            "expected True or False")
        config.validate()
        n = int(num_obstacles)
        self._n = n
        self._config = config
        self._period = 1.0 / float(config.rate_hz)
        self._horizon = float(config.horizon_s)
        self._stale = float(config.stale_after_s)
        self._drop_h = (
            None if config.drop_below_height_m is None else float(config.drop_below_height_m)
        )
        self._reacquire_h = (
            None
            if self._drop_h is None
            else self._drop_h + _REACQUIRE_MARGIN_STD * float(config.measurement_noise_m)
        )
        self._filters = [ConstantAccelerationFilter(config) for _ in range(n)]
        self._state_size = TRACK_STATE_SIZE * n + _TAIL_SIZE
        self._counters_index = TRACK_STATE_SIZE * n
        self._t_update_index = self._counters_index + _NUM_COUNTERS

        self._state_index = self.DeclareDiscreteState(np.zeros(self._state_size))
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self._period, offset_sec=0.0, update=self._timed_update
        )
        self._input = self.DeclareVectorInputPort("obstacles.measured", 3 * n)
        prereq = {self.time_ticket(), self.xd_ticket()}
        # One extrapolation per (time, state) serves the four outputs: rows of the cached
        # array are [position (3N), velocity (3N), predicted (3N), valid (N)].
        self._estimate = self.DeclareCacheEntry(
            "estimate",
            ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(10 * n)),
                          calc=self._calc_estimate),
            prerequisites_of_calc=prereq,
        )
        cached = {self._estimate.ticket()}
        for k, name in enumerate(("obstacles.position_estimated",
                                  "obstacles.velocity_estimated",
                                  "obstacles.position_predicted")):
            self.DeclareVectorOutputPort(name, 3 * n, self._slice_output(3 * n * k, 3 * n),
                                         cached)
        self.DeclareVectorOutputPort("obstacles.valid", n, self._slice_output(9 * n, n),
                                     cached)
        # The SEWB system reads this one every tick: extrapolated straight into the port's
        # value, without the cache entry and a copy out of it.
        self._valid_scratch = np.zeros(n)
        self.DeclareVectorOutputPort("obstacles.estimate", 9 * n, self._calc_stacked, prereq)
        self.DeclareVectorOutputPort(
            "predictor.status", _NUM_COUNTERS, self._calc_status, {self.xd_ticket()}
        )
        # Compiled (or loaded from numba's cache) here, not in the first control tick; for
        # a read-only state, as an output's calc sees it.
        xd = np.zeros(self._state_size)
        xd.flags.writeable = False
        value = np.zeros(10 * n)
        _extrapolate(xd, 0.0, n, self._t_update_index, self._stale, self._horizon,
                     value[:9 * n], value[9 * n:])
        inverse_3x3(np.eye(3))
        # The compiled loop's model and schedule (None: every update through the filters)
        self._left = np.ones(n, bool)  # per track: its update is left to its filter
        schedule = self._filters[0].schedule if n > 0 else None
        self._batch = None
        if compiled_schedule and schedule is not None:
            kf = self._filters[0].kalman_filter
            self._batch = (kf.F, kf.H, schedule.K, schedule.P, schedule.converged,
                           float(config.max_jump_m) ** 2, self._stale,
                           math.nan if self._drop_h is None else self._drop_h)
            # compiled here, not in the first update; as the input port's Eval gives the
            # measurements: writable
            _accept_on_schedule(np.zeros(self._state_size), np.zeros(3 * n), 0.0, n,
                                self._counters_index, *self._batch, self._left)


    # ----------------------------------------------------------------- accessors
    @property
    def num_obstacles(self) -> int:
        return self._n

    @property
    def config(self) -> PredictorConfig:
        return self._config

    @property
    def state_size(self) -> int:
        """Size of the discrete state group: 122 N + 5."""
        return self._state_size

    def get_filter_state(self, context: Context, i: int) -> np.ndarray:
        """The FILTER_STATE_SIZE filter numbers of obstacle i stored in ``context``
        (copy)."""
        xd = context.get_discrete_state(self._state_index).get_value()
        b = TRACK_STATE_SIZE * i
        return np.array(xd[b : b + FILTER_STATE_SIZE])

    # -------------------------------------------------------------------- update
    def _timed_update(self, context: Context, discrete_state: DiscreteValues) -> None:
        start = time.perf_counter_ns()
        self._do_update(context, discrete_state)
        if self._on_update_ns is not None:
            self._on_update_ns(context.get_time(), time.perf_counter_ns() - start)

    def _do_update(self, context: Context, discrete_state: DiscreteValues) -> None:
        t = context.get_time()
        # Drake hands the update the current state (LeafSystem's discrete update handler
        # copies it in first): it is updated in place.
        xd = discrete_state.get_mutable_value(self._state_index)
        n = self._n
        if n > 0:
            meas = self._input.Eval(context)
            # the compiled loop takes the updates on the schedule and marks the others in
            # self._left (without it, all of them stay marked)
            if self._batch is None or _accept_on_schedule(
                    xd, meas, t, n, self._counters_index, *self._batch, self._left) > 0:
                for i in np.flatnonzero(self._left).tolist():
                    self._update_track(i, t, xd, meas)
        xd[self._t_update_index] = t

    def _update_track(self, i: int, t: float, xd: np.ndarray, meas: np.ndarray) -> None:
        """Track i's update through its filterpy filter (loaded from and written back to
        its block of the state ``xd``), with measurement row i of ``meas``."""
        b = TRACK_STATE_SIZE * i
        c = self._counters_index
        z = meas[3 * i : 3 * i + 3]
        z0, z1, z2 = z.tolist()
        finite = math.isfinite(z0) and math.isfinite(z1) and math.isfinite(z2)
        none = (not finite) and math.isnan(z0) and math.isnan(z1) and math.isnan(z2)
        initialized = xd[b + _INITIALIZED] > 0.5
        if initialized and t - xd[b + _T_LAST_ACCEPT] > self._stale:
            xd[b + _INITIALIZED] = 0.0  # stale: lost track
            initialized = False
        drop_h = self._drop_h
        if not initialized:
            if none:
                return
            if not finite:
                xd[c + 1] += 1.0
                return
            if drop_h is not None:
                threshold = self._reacquire_h if xd[b + _DROPPED] > 0.5 else drop_h
                if z2 < threshold:
                    return  # cannot (re-)acquire below the height
            f = self._filters[i]
            f.reset(z)
            f.get_state(out=xd[b : b + FILTER_STATE_SIZE])
            xd[b + _INITIALIZED] = 1.0
            xd[b + _T_LAST_ACCEPT] = t
            xd[b + _DROPPED] = 0.0
            xd[c + 0] += 1.0
            return
        f = self._filters[i]
        f.set_state(xd[b : b + FILTER_STATE_SIZE])
        verdict = f.step(None if none else z)
        f.get_state(out=xd[b : b + FILTER_STATE_SIZE])
        if verdict == "accepted":
            xd[b + _T_LAST_ACCEPT] = t
            xd[c + 0] += 1.0
        elif verdict == "rejected_nonfinite":
            xd[c + 1] += 1.0
        elif verdict == "rejected_jump":
            xd[c + 2] += 1.0
        if drop_h is not None and xd[b + 2] < drop_h:
            xd[b + _INITIALIZED] = 0.0
            xd[b + _DROPPED] = 1.0
            xd[c + 3] += 1.0

    # ------------------------------------------------------------------- outputs
    def _extrapolate_at(self, context: Context, out: np.ndarray, valid: np.ndarray) -> None:
        """Position, velocity and prediction (9N) into ``out``, validity (N) into
        ``valid``, at the context time, in one pass."""
        _extrapolate(context.get_discrete_state(self._state_index).get_value(),
                     context.get_time(), self._n, self._t_update_index, self._stale,
                     self._horizon, out, valid)

    def _calc_estimate(self, context: Context, value: AbstractValue) -> None:
        out, n = value.get_mutable_value(), self._n  # the four outputs' rows, see above
        self._extrapolate_at(context, out[:9 * n], out[9 * n:])

    def _calc_stacked(self, context: Context, output: BasicVector) -> None:
        """``obstacles.estimate`` straight into the port's value."""
        self._extrapolate_at(context, output.get_mutable_value(), self._valid_scratch)

    def _slice_output(self, start: int, size: int):
        def calc(context: Context, output: BasicVector) -> None:
            output.SetFromVector(self._estimate.Eval(context)[start : start + size])

        return calc

    def _calc_status(self, context: Context, output: BasicVector) -> None:
        xd = context.get_discrete_state(self._state_index).get_value()
        c = self._counters_index
        output.get_mutable_value()[:] = xd[c : c + _NUM_COUNTERS]


_INVALID = np.asarray(INVALID_POSITION)


@numba.njit(cache=True)
def inverse_3x3(S: np.ndarray) -> np.ndarray:
    """S^-1 of an invertible 3 x 3 matrix by its cofactors (the filter's innovation
    covariance; filterpy's ``KalmanFilter.inv``)."""
    a, b, c = S[0, 0], S[0, 1], S[0, 2]
    d, e, f = S[1, 0], S[1, 1], S[1, 2]
    g, h, i = S[2, 0], S[2, 1], S[2, 2]
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * A + b * B + c * C
    out = np.empty((3, 3))
    out[0, 0], out[1, 0], out[2, 0] = A / det, B / det, C / det
    out[0, 1], out[1, 1], out[2, 1] = (c * h - b * i) / det, (a * i - c * g) / det, (
        b * g - a * h) / det
    out[0, 2], out[1, 2], out[2, 2] = (b * f - c * e) / det, (c * d - a * f) / det, (
        a * e - b * d) / det
    return out


class GainSchedule(typing.NamedTuple):
    """The gains and posteriors of a track's updates after its reset, one every period."""

    K: np.ndarray  # (N, 9, 3) the gain of update k + 1 (read-only)
    P: np.ndarray  # (N, 9, 9) the posterior covariance after update k + 1 (read-only)
    converged: bool  # the last update converged (:func:`converged`): the steady state


_SCHEDULES: dict[tuple, GainSchedule] = {}


def gain_schedule(config: PredictorConfig) -> GainSchedule:
    """The gain schedule of ``config``'s filter (computed once per model and kept): from
    P0, filterpy's ``predict`` and ``update`` with a measurement every period until an
    update has :func:`converged`, or for MAX_SCHEDULED_UPDATES updates."""
    key = (float(config.rate_hz), float(config.process_noise),
           float(config.measurement_noise_m), float(config.steady_state_tol))
    if key not in _SCHEDULES:
        filt = ConstantAccelerationFilter(dataclasses.replace(config, steady_state=False))
        filt.reset(np.zeros(3))
        kf, z = filt.kalman_filter, np.zeros((3, 1))
        gains, posteriors = [], []
        done = False
        while not done and len(gains) < MAX_SCHEDULED_UPDATES:
            K_before, P_before = kf.K, kf.P
            kf.predict()
            kf.update(z)  # P and K do not depend on z
            gains.append(kf.K)
            posteriors.append(kf.P)
            done = converged(P_before, kf.P, K_before, kf.K, config.steady_state_tol)
        K, P = np.array(gains), np.array(posteriors)
        K.flags.writeable = P.flags.writeable = False
        _SCHEDULES[key] = GainSchedule(K, P, done)
    return _SCHEDULES[key]


def converged(P_before: np.ndarray, P: np.ndarray, K_before: np.ndarray, K: np.ndarray,
              tol: float) -> bool:
    """Whether an update from posterior ``P_before`` to ``P`` (gains ``K_before`` to ``K``)
    has converged: P is a fixed point of the update, to the bit (then every later P and
    K are these), or, with ``tol`` > 0, K changed by at most tol relative to its largest
    entry."""
    if np.array_equal(P, P_before):
        return True
    return tol > 0.0 and float(np.max(np.abs(K - K_before))) <= tol * float(np.max(np.abs(K)))


@numba.njit(cache=True)
def _accept_on_schedule(xd, meas, t, n, c, F, H, schedule_K, schedule_P, converged,
                        max_jump_sq, stale, drop_h, left):
    """The tracks' updates that take the gain schedule's K (or the steady state's) and
    accept their measurement, in one compiled loop over the state ``xd`` (the
    ObstaclePredictor's layout) with measurements ``meas`` (3 n) at time t: what
    :meth:`ConstantAccelerationFilter.step` (x = F x, the gate, x + K (z - H x), the
    schedule's step) and the system's bookkeeping (the counters c.., the time of the last
    accepted measurement, the drop below ``drop_h``, NaN: none) do with them, with the same
    ``np.dot`` calls (numba's call the same BLAS as numpy's: the same bits). Every other
    track (not initialized, stale, no finite measurement, off the schedule, or gated out)
    is left as it was and marked in ``left``; returns how many."""
    num_left = 0
    x = np.empty(9)
    z = np.empty(3)
    K = np.empty((9, 3))
    for i in range(n):
        b = TRACK_STATE_SIZE * i
        z[0], z[1], z[2] = meas[3 * i], meas[3 * i + 1], meas[3 * i + 2]
        steady = xd[b + _STEADY] > 0.5
        step = int(xd[b + _STEP])
        left[i] = not (math.isfinite(z[0]) and math.isfinite(z[1]) and math.isfinite(z[2])
                       and xd[b + _INITIALIZED] > 0.5 and not t - xd[b + _T_LAST_ACCEPT] > stale
                       and (steady or step >= 0))
        if left[i]:
            num_left += 1
            continue
        for k in range(9):
            x[k] = xd[b + k]
        prior = np.dot(F, x)
        if ((z[0] - prior[0]) ** 2 + (z[1] - prior[1]) ** 2 + (z[2] - prior[2]) ** 2
                > max_jump_sq):
            left[i] = True  # gated out: the filter's full predict, off the schedule
            num_left += 1
            continue
        if steady:  # the track's own K (the schedule's last, or the full filter's)
            for k in range(27):
                K[k // 3, k % 3] = xd[b + _GAIN + k]
        else:
            K[:, :] = schedule_K[step]
        x_post = prior + np.dot(K, z - np.dot(H, prior))
        for k in range(9):
            xd[b + k] = x_post[k]
        if not steady:  # update step + 1 of the schedule: its P and K
            for r in range(9):
                for k in range(9):
                    xd[b + 9 + 9 * r + k] = schedule_P[step, r, k]
                for k in range(3):
                    xd[b + _GAIN + 3 * r + k] = schedule_K[step, r, k]
            step += 1
            if step == schedule_K.shape[0]:  # its end: steady, or the full filter
                steady = converged
                step = step if converged else -1
            xd[b + _STEADY] = 1.0 if steady else 0.0
            xd[b + _STEP] = step
        xd[b + _T_LAST_ACCEPT] = t
        xd[c] += 1.0
        if x_post[2] < drop_h:
            xd[b + _INITIALIZED] = 0.0
            xd[b + _DROPPED] = 1.0
            xd[c + 3] += 1.0
    return num_left


@numba.njit(cache=True)
def _extrapolate(xd, t, n, t_update_index, stale, horizon, out, valid):
    """The closed-form CA extrapolation of every track from its last update to time t
    [s], into ``out`` (9 N): positions p + v tau + a tau^2 / 2 (3 N), velocities v + a tau
    (3 N), predictions at tau + horizon (3 N); and into ``valid`` (N) 1 or 0. A track is
    invalid when not initialized or stale (last accepted measurement more than ``stale``
    [s] before t; the update clears "initialized" when a track is dropped): its position
    and prediction are INVALID_POSITION, its velocity zero."""
    tau = max(0.0, t - xd[t_update_index])
    ahead = tau + horizon
    c_now, c_ahead = 0.5 * tau * tau, 0.5 * ahead * ahead
    for i in range(n):
        b = TRACK_STATE_SIZE * i
        invalid = t - xd[b + _T_LAST_ACCEPT] > stale or xd[b + _INITIALIZED] < 0.5
        valid[i] = 0.0 if invalid else 1.0
        for k in range(3):
            p, v, a = xd[b + k], xd[b + 3 + k], xd[b + 6 + k]
            j = 3 * i + k
            if invalid:
                out[j] = out[6 * n + j] = _INVALID[k]
                out[3 * n + j] = 0.0
            else:
                out[j] = p + tau * v + c_now * a
                out[3 * n + j] = v + tau * a
                out[6 * n + j] = p + ahead * v + c_ahead * a
