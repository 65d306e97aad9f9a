"""The driver's last line of safety: limits, the command sender and the watchdog.

Plain Python and numpy (no ROS, no Drake), so each piece is tested alone:

- :func:`limit_command`: a non-finite command becomes zero; then |u_i| <= v_max_i and
  |u_i - u_prev_i| <= a_max_i dt, reporting which limit fired on which input.
- :class:`CommandSender`: everything that goes on the wire passes through it (thread-safe):
  the control tick's commands (limited; zero while the measurements are stale), the
  watchdog's zeros, and the zeros of a stop. It counts what it did.
- :class:`Watchdog`: a thread that sends zero when no control tick has come for
  ``timeout_s`` (the controller stalled: the diagram is not being stepped).

u (9) = (v [m/s], omega [rad/s], 7 arm joint velocities [rad/s]).
"""

from __future__ import annotations

import dataclasses as dc
import math
import threading
import time
import typing

import numpy as np

from sewb_drake.model.drives import RATE_HIT, VELOCITY_HIT, shape_velocity

NU = 9
_NO_JERK = np.full(NU, np.inf)


@dc.dataclass
class LimitResult:
    u: np.ndarray  # the command to send (9), finite and within the limits
    nonfinite: bool  # the request had NaN or inf (then the target was zero)
    velocity_hits: np.ndarray  # (9) bool: |u_i| was clamped to v_max_i
    acceleration_hits: np.ndarray  # (9) bool: the change was clamped to a_max_i dt


def limit_command(u: np.ndarray, u_prev: np.ndarray, dt: float, v_max: np.ndarray,
                  a_max: np.ndarray) -> LimitResult:
    """Clamps ``u`` to |u| <= v_max, then its change from ``u_prev`` to a_max * dt: the
    drives' limiter (:func:`sewb_drake.model.drives.shape_velocity`, no jerk limit), the
    same code the realistic sim robot runs.

    ``dt`` [s] is the time since ``u_prev`` was sent. A non-finite ``u`` is replaced by zero
    (then ramped down within the acceleration limit, like any other target).
    """
    u = np.asarray(u, dtype=float)
    nonfinite = not bool(np.all(np.isfinite(u)))
    target = np.zeros(NU) if nonfinite else u
    velocity = np.array(u_prev, dtype=float)
    hits = np.zeros(NU, np.int64)
    shape_velocity(target, np.asarray(v_max, dtype=float), np.asarray(a_max, dtype=float),
                   _NO_JERK, float(dt), velocity, np.zeros(NU), hits)
    return LimitResult(velocity, nonfinite, (hits & VELOCITY_HIT) != 0,
                       (hits & RATE_HIT) != 0)


@dc.dataclass
class SenderCounters:
    """What the sender did; ``metrics.json`` reports these under ``driver``."""

    commands_sent: int = 0  # messages sent by control ticks (both topics count as one)
    nonfinite_commands: int = 0  # ticks whose requested command was not finite
    velocity_limited: int = 0  # ticks where a velocity limit fired
    acceleration_limited: int = 0  # ticks where an acceleration limit fired
    velocity_limit_hits: list[int] = dc.field(default_factory=lambda: [0] * NU)  # per input
    acceleration_limit_hits: list[int] = dc.field(default_factory=lambda: [0] * NU)
    stale_zero_commands: int = 0  # ticks that sent zero because measurements were stale
    watchdog_trips: int = 0  # stalls the watchdog caught
    watchdog_zero_commands: int = 0  # zeros it sent while stalled
    stop_zero_commands: int = 0  # zeros sent by stop()
    first_tick_wall_s: float | None = None  # time.monotonic() of the first tick [s]
    last_tick_wall_s: float | None = None  # ... and of the last one [s]


class CommandSender:
    """The single way out to the robot; thread-safe.

    Args:
        publish: sends one command u (9) to the robot (must not block for long).
        velocity_max, acceleration_max: the driver's limits (9 each) [SI].
        armed: False refuses to publish anything (no ``--hardware``): raises.
        clock: wall clock [s] (``time.monotonic``).
        max_step_s: the most time [s] one command's change is allowed for (None: the
            time since the last command, however long). After a stall the command then
            ramps again from what was sent last, at the acceleration limit, instead of
            stepping by a_max times the length of the stall.
    """

    def __init__(self, *, publish: typing.Callable[[np.ndarray], None],
                 velocity_max: typing.Sequence[float], acceleration_max: typing.Sequence[float],
                 armed: bool, clock: typing.Callable[[], float] = time.monotonic,
                 max_step_s: float | None = None):
        self._max_step = math.inf if max_step_s is None else float(max_step_s)
        self._publish = publish
        self._v_max = np.asarray(velocity_max, dtype=float)
        self._a_max = np.asarray(acceleration_max, dtype=float)
        self._armed = armed
        self._clock = clock
        self._lock = threading.Lock()
        self._last_u = np.zeros(NU)
        self._last_sent_s: float | None = None
        self._stalled = False
        self._stopped = False
        self.counters = SenderCounters()
        self.tick_times: list[float] = []  # wall clock of every control tick [s]

    @property
    def stopped(self) -> bool:
        return self._stopped

    def _send(self, u: np.ndarray, now: float) -> None:
        if not self._armed:
            raise PermissionError("refusing to command the robot: not armed (--hardware)")
        self._publish(u)
        self._last_u = u
        self._last_sent_s = now

    def tick(self, u: np.ndarray, fresh: bool) -> np.ndarray:
        """A control tick: sends ``u`` limited, or zero when not ``fresh``; returns it."""
        with self._lock:
            now = self._clock()
            c = self.counters
            if c.first_tick_wall_s is None:
                c.first_tick_wall_s = now
            c.last_tick_wall_s = now
            self.tick_times.append(now)
            self._stalled = False
            if self._stopped or not fresh:
                out = np.zeros(NU)
                if not self._stopped:
                    c.stale_zero_commands += 1
            else:
                dt = (min(now - self._last_sent_s, self._max_step)
                      if self._last_sent_s is not None else 0.0)
                r = limit_command(u, self._last_u, dt, self._v_max, self._a_max)
                out = r.u
                c.nonfinite_commands += r.nonfinite
                c.velocity_limited += bool(r.velocity_hits.any())
                c.acceleration_limited += bool(r.acceleration_hits.any())
                for i in np.flatnonzero(r.velocity_hits):
                    c.velocity_limit_hits[i] += 1
                for i in np.flatnonzero(r.acceleration_hits):
                    c.acceleration_limit_hits[i] += 1
            self._send(out, now)
            c.commands_sent += 1
            return out

    def seconds_since_tick(self) -> float | None:
        """Wall time since the last control tick [s]; None before the first one."""
        with self._lock:
            last = self.counters.last_tick_wall_s
            return None if last is None else self._clock() - last

    def watchdog_zero(self) -> None:
        """Sends zero on behalf of the watchdog (the controller has stalled)."""
        with self._lock:
            if not self._stalled:
                self._stalled = True
                self.counters.watchdog_trips += 1
            self._send(np.zeros(NU), self._clock())
            self.counters.watchdog_zero_commands += 1

    def latch_stop(self) -> None:
        """Every later tick sends zero. Takes no lock: safe from a signal handler."""
        self._stopped = True

    def stop(self, duration_s: float, period_s: float) -> None:
        """Latches the stop (every later tick sends zero) and sends zero for ``duration_s``."""
        self._stopped = True
        end = self._clock() + duration_s
        while True:
            with self._lock:
                self._send(np.zeros(NU), self._clock())
                self.counters.stop_zero_commands += 1
            if self._clock() >= end:
                return
            time.sleep(period_s)


class Watchdog:
    """Sends zero through ``sender`` while no control tick came for ``timeout_s`` [s].

    Checks every ``period_s`` [s] on its own thread; the first check that finds the ticks
    late trips it (counted once per stall), later ones keep sending zero until ticks resume.
    Ticks not yet started (before the first) are not a stall.
    """

    def __init__(self, *, sender: CommandSender, timeout_s: float, period_s: float):
        self._sender = sender
        self._timeout = timeout_s
        self._period = period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sewb-watchdog", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    def late(self) -> bool:
        """True when the last tick is older than the timeout."""
        age = self._sender.seconds_since_tick()
        return age is not None and age > self._timeout

    def _run(self) -> None:
        while not self._stop.wait(self._period):
            if self.late() and not self._sender.stopped:
                self._sender.watchdog_zero()
