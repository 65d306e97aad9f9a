"""The arm through libfranka: a 1 kHz joint-velocity loop on its own thread.

Pure pieces, testable without a robot:

- :class:`VelocityShaper`: the last line of safety. Each 1 ms cycle it moves the sent
  joint velocity towards the target with |dq| <= v_max, |ddq| <= a_max and
  |dddq| <= j_max (so libfranka's velocity/acceleration discontinuity checks never
  fire), the target first cut to what can still brake before a joint position limit
  (:func:`position_velocity_bounds`), counting the cycles each limit shaped the command.
  A non-finite target is zero (counted).
- :class:`CommandSchedule`: what the target is at a given time: the controller's last
  command held, or ramped linearly over one controller period; zero when the watchdog
  says the controller has missed its ticks or the state is stale.

:class:`FciArm` runs libfranka's joint-velocity control (``start_joint_velocity_control``,
``readOnce``/``writeOnce``) on a background thread that owns the ``pylibfranka.Robot``;
the Drake side only takes the latest state and posts the latest command under a lock.
libfranka errors (reflexes, ``communication_constraints_violation``, ...) end the motion:
the robot stops itself, the arm reports :attr:`ArmStatus.ERROR` with libfranka's message,
and :meth:`FciArm.recover` runs the automatic error recovery and resumes at zero.

Units: rad, rad/s, rad/s^2, rad/s^3, s (``time.monotonic``).
"""

from __future__ import annotations

import dataclasses as dc
import enum
import logging
import sys
import threading
import time

import numpy as np

from sewb_drake.model.drives import RATE_HIT, VELOCITY_HIT, shape_velocity
from sewb_drake.scene.fci_driver import ARM_JOINTS, FCI_PERIOD_S, FciDriver

log = logging.getLogger(__name__)


@dc.dataclass
class LimitCounters:
    """How often the driver's last line fired (1 kHz cycles)."""

    velocity_clamped: int = 0  # cycles with a target beyond joint_velocity_limits
    position_limited: int = 0  # cycles where the position guard cut the target
    acceleration_limited: int = 0  # cycles where a_max or j_max shaped the command
    nonfinite_targets: int = 0  # cycles whose target had NaN/inf (sent towards zero)


def position_velocity_bounds(q: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                             decel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds on dq [rad/s] at positions ``q`` [rad] from which braking at ``decel``
    [rad/s^2] stops inside [lower, upper] [rad]: +-sqrt(2 decel distance); 0 beyond."""
    up = np.sqrt(2.0 * decel * np.maximum(upper - q, 0.0))
    down = np.sqrt(2.0 * decel * np.maximum(q - lower, 0.0))
    return -down, up


class VelocityShaper:
    """Jerk- and acceleration-limited tracking of a joint-velocity target, per joint: the
    drives' limiter (:func:`sewb_drake.model.drives.shape_velocity`), the same code the
    realistic sim robot runs.

    Each :meth:`step` (one FCI cycle of ``dt`` [s]) picks the acceleration that moves the
    velocity to the target in one step, capped at a_max and at the value from which a
    run-out at j_max brings the acceleration back to zero just as the error does (about
    ``sqrt(2 j_max |e|)``: no overshoot), then changes the acceleration by at most
    ``j_max dt``. Starts at rest.
    """

    def __init__(self, *, v_max: np.ndarray, a_max: np.ndarray, j_max: np.ndarray,
                 dt: float = FCI_PERIOD_S):
        self._v_max = np.asarray(v_max, dtype=float)
        self._a_max = np.asarray(a_max, dtype=float)
        self._j_max = np.asarray(j_max, dtype=float)
        self._dt = dt
        self.velocity = np.zeros(len(self._v_max))  # the last sent dq [rad/s]
        self.acceleration = np.zeros(len(self._v_max))  # its last change / dt [rad/s^2]
        self.counters = LimitCounters()
        self._hits = np.zeros(len(self._v_max), np.int64)

    def step(self, target: np.ndarray,
             bounds: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """The next velocity to send [rad/s], from the wanted one ``target`` [rad/s];
        ``bounds`` (lower, upper) [rad/s] from :func:`position_velocity_bounds`."""
        target = np.asarray(target, dtype=float)
        if not np.all(np.isfinite(target)):
            self.counters.nonfinite_targets += 1
            target = np.zeros_like(self.velocity)
        if bounds is not None:
            guarded = np.clip(target, bounds[0], bounds[1])
            if np.any(guarded != target):
                self.counters.position_limited += 1
            target = guarded
        shape_velocity(target, self._v_max, self._a_max, self._j_max, self._dt,
                       self.velocity, self.acceleration, self._hits)
        if np.any(self._hits & VELOCITY_HIT):
            self.counters.velocity_clamped += 1
        if np.any(self._hits & RATE_HIT):
            self.counters.acceleration_limited += 1
        return self.velocity.copy()

    def at_rest(self, tolerance: float = 1e-6) -> bool:
        """True when the sent velocity and its rate of change are (about) zero."""
        return bool(np.all(np.abs(self.velocity) <= tolerance)
                    and np.all(np.abs(self.acceleration) <= self._j_max * self._dt))


class CommandSchedule:
    """The target velocity at time t from the controller's commands; thread-safe.

    Args:
        controller_period_s: the controller's tick period T [s].
        missed_ticks: the watchdog zeroes the target when no command came for this many
            periods.
        interpolation: "hold" (the last command) or "ramp" (linear from the target at the
            time of the new command to the new command over T).
    """

    def __init__(self, *, controller_period_s: float, missed_ticks: float,
                 interpolation: str):
        self._period = controller_period_s
        self._timeout = missed_ticks * controller_period_s
        self._ramp = interpolation == "ramp"
        self._lock = threading.Lock()
        self._start = np.zeros(ARM_JOINTS)
        self._goal = np.zeros(ARM_JOINTS)
        self._stamp: float | None = None
        self.watchdog_trips = 0  # times the watchdog started zeroing (once per stall)
        self._tripped = False

    def post(self, command: np.ndarray, now: float) -> None:
        """A controller tick's arm command (7) [rad/s] at ``now`` [s]."""
        command = np.asarray(command, dtype=float).copy()
        with self._lock:
            self._start = self._target_locked(now) if self._stamp is not None else self._goal
            self._goal = command
            self._stamp = now
            self._tripped = False

    def stale(self, now: float) -> bool:
        """True when the controller has missed its ticks (or never ticked)."""
        with self._lock:
            return self._stale_locked(now)

    def target(self, now: float) -> np.ndarray:
        """The wanted arm velocity (7) at ``now`` [rad/s]; zero when stale."""
        with self._lock:
            if self._stale_locked(now):
                if not self._tripped and self._stamp is not None:
                    self.watchdog_trips += 1
                self._tripped = True
                return np.zeros(ARM_JOINTS)
            return self._target_locked(now)

    def _stale_locked(self, now: float) -> bool:
        return self._stamp is None or now - self._stamp > self._timeout

    def _target_locked(self, now: float) -> np.ndarray:
        if not self._ramp or self._stamp is None:
            return self._goal.copy()
        s = min(1.0, max(0.0, (now - self._stamp) / self._period))
        return self._start + s * (self._goal - self._start)


class ArmStatus(enum.IntEnum):
    """The arm's state as the station reports it (``fci.status`` [0])."""

    DISCONNECTED = 0  # not started yet
    RUNNING = 1  # the velocity loop runs and follows the controller
    WATCHDOG = 2  # the velocity loop runs, ramping to or holding zero (stale input)
    STOPPED = 3  # the motion was finished by stop() (or close())
    ERROR = 4  # libfranka ended the motion (reflex, limits, communication): see message


@dc.dataclass(frozen=True)
class ArmState:
    """The latest arm reading."""

    q: np.ndarray  # measured joint positions (7) [rad]
    dq: np.ndarray  # measured joint velocities (7) [rad/s]
    dq_sent: np.ndarray  # the last velocity command sent (7) [rad/s]
    # q at the motion's start plus the sent velocities integrated over the robot's
    # cycles (7) [rad]: where the commands alone put the joints; q - q_commanded is the
    # tracking error.
    q_commanded: np.ndarray
    stamp_s: float  # time.monotonic() of the reading [s]
    status: ArmStatus
    message: str  # libfranka's error text when status is ERROR, else ""
    command_success_rate: float  # libfranka's control_command_success_rate, in [0, 1]


class FciArm:
    """The 1 kHz joint-velocity loop of one Franka arm through pylibfranka.

    ``start()`` connects, sets the collision behaviour and starts the motion;
    ``post_command()`` hands over each controller tick's arm command; ``state()`` is the
    latest reading; ``stop()`` ramps to zero within the limits and finishes the motion;
    ``recover()`` clears a libfranka error and resumes at zero. Only the loop thread
    touches the ``pylibfranka.Robot``.

    Args:
        driver: the config (limits, watchdog, collision behaviour, address).
        controller_period_s: the controller's tick period [s] (the watchdog's unit).
    """

    def __init__(self, *, driver: FciDriver, controller_period_s: float):
        self._driver = driver
        self.schedule = CommandSchedule(controller_period_s=controller_period_s,
                                        missed_ticks=driver.watchdog_missed_ticks,
                                        interpolation=driver.command_interpolation)
        self.shaper = VelocityShaper(v_max=np.array(driver.joint_velocity_limits),
                                     a_max=np.array(driver.joint_acceleration_limits),
                                     j_max=np.array(driver.joint_jerk_limits))
        margin = driver.joint_position_margin
        self._q_lower = np.array(driver.joint_position_lower) + margin
        self._q_upper = np.array(driver.joint_position_upper) - margin
        self._decel = 0.5 * np.array(driver.joint_acceleration_limits)
        self._lock = threading.Lock()
        self._state: ArmState | None = None
        self._status = ArmStatus.DISCONNECTED
        self._message = ""
        self._stop = threading.Event()
        self._close = threading.Event()
        self._recover = threading.Event()
        self._recovered = threading.Event()
        self._ready = threading.Event()
        self._motion_ended = threading.Event()
        self._motion_ended.set()
        self._thread: threading.Thread | None = None
        self._switch_interval: float | None = None
        self.stale_state_cycles = 0  # cycles zeroed because the robot state was late

    # -- the Drake side ----------------------------------------------------------------

    def start(self, timeout_s: float = 10.0) -> None:
        """Connects and starts the velocity loop; raises if it is not running in time."""
        if self._thread is not None:
            return
        for event in (self._stop, self._close, self._recover, self._ready):
            event.clear()  # a closed arm can be started again
        # The loop thread needs the GIL every millisecond: a shorter switch interval
        # (default 5 ms) keeps Python work on the Drake side from starving it.
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch_interval, 2e-4))
        self._thread = threading.Thread(target=self._run, name="fci-arm", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s) or self.status() == ArmStatus.ERROR:
            message = self._message or f"no robot state within {timeout_s} s"
            self.close()
            raise ConnectionError(f"FCI arm at {self._driver.robot_ip}: {message}")

    def post_command(self, dq: np.ndarray, now: float | None = None) -> None:
        """The controller's arm command (7) [rad/s]; held (or ramped) until the next."""
        self.schedule.post(dq, time.monotonic() if now is None else now)

    def state(self) -> ArmState | None:
        with self._lock:
            return self._state

    def status(self) -> ArmStatus:
        with self._lock:
            return self._status

    def stop(self) -> None:
        """Ramps to zero within the limits and finishes the motion (waits for it, at most
        ``stop_timeout_s``); the state stays fresh (read at 100 Hz) until close()."""
        self._stop.set()
        if self._thread is not None and not self._motion_ended.wait(self._driver.stop_timeout_s):
            log.error("FCI arm: the motion did not finish within %s s",
                      self._driver.stop_timeout_s)

    def recover(self, timeout_s: float = 10.0) -> bool:
        """After an ERROR: libfranka's automatic error recovery, then the loop resumes
        (at zero until the next command). Returns True when the loop runs again."""
        if self.status() != ArmStatus.ERROR:
            return self.status() in (ArmStatus.RUNNING, ArmStatus.WATCHDOG)
        self._recovered.clear()
        self._recover.set()
        self._recovered.wait(timeout_s)
        return self.status() in (ArmStatus.RUNNING, ArmStatus.WATCHDOG)

    def close(self) -> None:
        """stop(), then releases the robot and the thread."""
        self.stop()
        self._close.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        if self._switch_interval is not None:
            sys.setswitchinterval(self._switch_interval)
            self._switch_interval = None

    # -- the loop thread ---------------------------------------------------------------

    def _set_status(self, status: ArmStatus, message: str = "") -> None:
        with self._lock:
            self._status = status
            self._message = message
            if self._state is not None:
                self._state = dc.replace(self._state, status=status, message=message)

    def _publish(self, robot_state, sent: np.ndarray, status: ArmStatus,
                 q_commanded: np.ndarray | None = None) -> None:
        q = np.array(robot_state.q)
        state = ArmState(q=q, dq=np.array(robot_state.dq), dq_sent=sent.copy(),
                         q_commanded=q.copy() if q_commanded is None else q_commanded.copy(),
                         stamp_s=time.monotonic(), status=status,
                         message=self._message,
                         command_success_rate=float(robot_state.control_command_success_rate))
        with self._lock:
            self._state = state
            self._status = status

    def _run(self) -> None:
        import pylibfranka as franka  # the optional dependency, imported where used

        robot = None
        try:
            robot = self._connect(franka)
            while not self._close.is_set():
                if self.status() != ArmStatus.ERROR and not self._stop.is_set():
                    self._motion(franka, robot)
                    continue
                self._idle(robot)
        except Exception as e:  # connection or configuration failed: report, end
            log.error("FCI arm: %s", e)
            self._set_status(ArmStatus.ERROR, f"{type(e).__name__}: {e}")
        finally:
            self._ready.set()
            self._recovered.set()
            del robot

    def _connect(self, franka):
        d = self._driver
        realtime = (franka.RealtimeConfig.kEnforce if d.realtime == "enforce"
                    else franka.RealtimeConfig.kIgnore)
        robot = franka.Robot(d.robot_ip, realtime)
        if d.recover_on_start:
            robot.automatic_error_recovery()
        robot.set_collision_behavior(d.lower_torque_thresholds, d.upper_torque_thresholds,
                                     d.lower_force_thresholds, d.upper_force_thresholds)
        return robot

    def _motion(self, franka, robot) -> None:
        """One joint-velocity motion, from rest to rest (stop) or to a libfranka error."""
        mode = (franka.ControllerMode.JointImpedance
                if self._driver.controller_mode == "joint_impedance"
                else franka.ControllerMode.CartesianImpedance)
        self.shaper.velocity[:] = 0.0
        self.shaper.acceleration[:] = 0.0
        self._motion_ended.clear()
        try:
            control = robot.start_joint_velocity_control(mode)
            q_commanded = None
            while True:
                robot_state, period = control.readOnce()
                now = time.monotonic()
                if q_commanded is None:
                    q_commanded = np.array(robot_state.q)
                q_commanded += self.shaper.velocity * period.to_sec()
                late = period.to_sec() > self._driver.state_timeout_s
                self.stale_state_cycles += late
                stopping = self._stop.is_set() or self._close.is_set()
                stale = late or stopping or self.schedule.stale(now)
                target = self.schedule.target(now)  # zero when the controller stalled
                if late or stopping:
                    target = np.zeros(ARM_JOINTS)
                bounds = position_velocity_bounds(np.array(robot_state.q), self._q_lower,
                                                  self._q_upper, self._decel)
                sent = self.shaper.step(target, bounds)
                finished = stopping and self.shaper.at_rest()
                command = franka.JointVelocities(sent.tolist())
                command.motion_finished = finished
                control.writeOnce(command)
                status = ArmStatus.WATCHDOG if stale else ArmStatus.RUNNING
                self._publish(robot_state, sent, status, q_commanded)
                self._ready.set()
                if finished:
                    self._set_status(ArmStatus.STOPPED)
                    return
        except Exception as e:  # libfranka ended the motion: the robot stops itself
            message = f"{type(e).__name__}: {e}"
            log.error("FCI arm motion ended: %s", message)
            self._set_status(ArmStatus.ERROR, message)
            self._ready.set()
        finally:
            self._motion_ended.set()

    def _idle(self, robot) -> None:
        """Not moving (stopped or in error): keep the state fresh, serve recover()."""
        try:
            robot_state = robot.read_once()
            with self._lock:
                status = self._status
            self._publish(robot_state, np.zeros(ARM_JOINTS), status)
        except Exception as e:
            self._set_status(ArmStatus.ERROR, f"{type(e).__name__}: {e}")
        if self._recover.is_set():
            self._recover.clear()
            try:
                robot.automatic_error_recovery()
                self._set_status(ArmStatus.WATCHDOG)
                self._stop.clear()
            except Exception as e:
                self._set_status(ArmStatus.ERROR, f"recovery failed: {type(e).__name__}: {e}")
            self._recovered.set()
            return
        time.sleep(0.01)
