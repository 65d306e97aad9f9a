"""The FCI driver's config (``!FciDriver``): the arm's address, limits and watchdog.

The arm is a Franka arm through the official ``pylibfranka`` bindings in joint-velocity
control at 1 kHz (:mod:`sewb_drake.drivers.fci_arm`); the Drake side is
:mod:`sewb_drake.drivers.fci_station`. This module imports neither pylibfranka nor
Drake: the scenario loads without them.

The base and the obstacles do not come through the FCI: ``base_source`` names where they
come from (:mod:`sewb_drake.drivers.base_source`): ``fixed`` (the base stands at
``base_pose``, no obstacles are seen) or ``ros`` (base odometry or motion capture,
obstacle poses and the base's Twist over ROS 1, set by the ``ros`` sub-config, a
:class:`~sewb_drake.scene.ros_driver.RosDriver`).

Units: SI (m, rad, s, rad/s, rad/s^2, rad/s^3, N, N m).
"""

# No ``from __future__ import annotations``: yaml_load_typed reads the field types.
import dataclasses as dc
import math
import typing

from sewb_drake.errors import ScenarioError
from sewb_drake.scene.ros_driver import RosDriver, validate_ros_driver
from sewb_drake.scene.timing import StationTiming

ARM_JOINTS = 7
BASE_SOURCES = ("fixed", "ros")
FCI_PERIOD_S = 0.001  # the FCI's control cycle (1 kHz, set by the robot) [s]
# Panda (FER) joint velocity limits [rad/s]; the FR3's are higher (2.62, ..., 5.26).
PANDA_VELOCITY_LIMITS = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]
# Panda (FER) joint position limits [rad]. The FR3's are narrower at joints 1, 4, 5, 6, 7
# (e.g. joint 4 <= -0.1458, joint 6 >= 0.5409): set them for an FR3.
PANDA_POSITION_LOWER = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
PANDA_POSITION_UPPER = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
# libfranka's default collision thresholds (its examples' setDefaultBehavior).
DEFAULT_TORQUE_THRESHOLDS = [20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0]  # [N m]
DEFAULT_FORCE_THRESHOLDS = [20.0, 20.0, 20.0, 25.0, 25.0, 25.0]  # [N, N, N, N m, N m, N m]


@dc.dataclass
class FciDriver:
    """The arm through libfranka (FCI), the base and obstacles from a base source.

    The SEWB command (9) arrives once per controller tick; its arm part (7) is sent to the
    robot every 1 ms (the FCI cycle, paced by the robot), shaped as the last line of
    safety: clamped to ``joint_velocity_limits`` and rate limited by
    ``joint_acceleration_limits`` and ``joint_jerk_limits`` (so libfranka's
    discontinuity checks never fire), each with a counter. The watchdog ramps the arm to
    zero when the controller misses ``watchdog_missed_ticks`` ticks or the robot state
    is older than ``state_timeout_s``.
    """

    robot_ip: str = "172.16.0.2"  # the FCI address of the arm (Franka's default)
    # "enforce": libfranka requires a real-time kernel (the robot's PC); "ignore": run
    # without one (franka-sim, a desktop), at the risk of lost cycles.
    realtime: str = "enforce"
    # libfranka's internal controller under the velocity command: "joint_impedance" or
    # "cartesian_impedance".
    controller_mode: str = "joint_impedance"
    # Between controller ticks the command is "hold" (the last one, a step at each
    # tick) or "ramp" (linear from the previous command to the new one over one
    # controller period: one period of extra delay, no steps). The limits below apply
    # after either.
    command_interpolation: str = "hold"
    watchdog_missed_ticks: float = 2.0  # zero when no command came for this many ticks
    state_timeout_s: float = 0.01  # zero when the robot state is older than this [s]
    base_timeout_s: float = 0.1  # zero when the base source's reading is older [s]
    joint_velocity_limits: list[float] = dc.field(
        default_factory=lambda: list(PANDA_VELOCITY_LIMITS))  # |dq_i| [rad/s]
    # |ddq_i| [rad/s^2]. Far below the FER's (7.5 at joint 2) and the FR3's (10) limits
    # on purpose: when one 1 ms command is lost or late, the robot sees the velocity
    # stand still for a cycle and then jump by 2 a dt, a jerk of 2 a / dt, which must
    # stay under the FER's 3750 rad/s^3 (joint 2) and the FR3's 5000: a <= 1.875.
    joint_acceleration_limits: list[float] = dc.field(default_factory=lambda: [1.5] * 7)
    # |dddq_i| [rad/s^3]: below the FER's (3750 at joint 2) and the FR3's (5000).
    joint_jerk_limits: list[float] = dc.field(default_factory=lambda: [1000.0] * 7)
    # Position guard: towards a limit, |dq_i| <= sqrt(a_i d), d the distance to the limit
    # less the margin (braking at half the acceleration limit stops short of it).
    joint_position_lower: list[float] = dc.field(
        default_factory=lambda: list(PANDA_POSITION_LOWER))  # [rad] (7)
    joint_position_upper: list[float] = dc.field(
        default_factory=lambda: list(PANDA_POSITION_UPPER))  # [rad] (7)
    joint_position_margin: float = 0.05  # stop this far inside the limits [rad]
    # Collision behaviour (libfranka set_collision_behavior): a reflex stops the arm
    # when an external torque or force exceeds the upper threshold.
    lower_torque_thresholds: list[float] = dc.field(
        default_factory=lambda: list(DEFAULT_TORQUE_THRESHOLDS))  # [N m] (7)
    upper_torque_thresholds: list[float] = dc.field(
        default_factory=lambda: list(DEFAULT_TORQUE_THRESHOLDS))  # [N m] (7)
    lower_force_thresholds: list[float] = dc.field(
        default_factory=lambda: list(DEFAULT_FORCE_THRESHOLDS))  # [N, N m] (6)
    upper_force_thresholds: list[float] = dc.field(
        default_factory=lambda: list(DEFAULT_FORCE_THRESHOLDS))  # [N, N m] (6)
    recover_on_start: bool = False  # run libfranka's automatic error recovery on connect
    stop_timeout_s: float = 3.0  # stop(): longest wait for the ramp to zero [s]
    # Where the base pose and the obstacles come from: "fixed" (the base stands at
    # base_pose, the obstacles are never seen: NaN rows) or "ros" (from the ros fields).
    base_source: str = "fixed"
    base_pose: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])  # x, y [m], phi
    # base_source "ros": the RosDriver's fields for the base and the obstacles. Used:
    # node_name, base_source (odometry or mocap), odometry_topic, odom_in_world,
    # base_pose_topic, obstacle_topic, obstacles, mocap_frame_id, base_command_topic
    # (the Twist, one per controller tick), state_timeout_s (the Twist is zero when the
    # base pose is older), obstacle_timeout_s, connect_timeout_s, stop_duration_s,
    # base_v_max, base_omega_max, base_acceleration_max, base_angular_acceleration_max.
    # The arm's topics and limits and command_rate_hz are not used (the arm is on FCI,
    # the Twist goes out at the controller's rate); the base's watchdog is
    # watchdog_missed_ticks above; its timing is not read (this driver's is).
    ros: RosDriver = dc.field(default_factory=RosDriver)
    # the station's lags and latencies, the base's too, which the controller plans with
    timing: StationTiming = dc.field(default_factory=StationTiming)


def _check(cond: bool, field: str, value: typing.Any, expected: str) -> None:
    if not cond:
        raise ScenarioError(f"driver.{field} = {value!r}: expected {expected}")


def _positive_vector(values: list[float], n: int) -> bool:
    return len(values) == n and all(math.isfinite(v) and v > 0 for v in values)


def validate_fci_driver(d: FciDriver, spheres: typing.Sequence = ()) -> None:
    """Raises ScenarioError naming the first bad field of ``d``; ``spheres``: the
    scenario's (their names and radii, checked against ``ros.obstacles``)."""
    _check(bool(d.robot_ip.strip()), "robot_ip", d.robot_ip, "an IP address or host name")
    _check(d.realtime in ("enforce", "ignore"), "realtime", d.realtime,
           "'enforce' or 'ignore'")
    _check(d.controller_mode in ("joint_impedance", "cartesian_impedance"),
           "controller_mode", d.controller_mode, "'joint_impedance' or 'cartesian_impedance'")
    _check(d.command_interpolation in ("hold", "ramp"), "command_interpolation",
           d.command_interpolation, "'hold' or 'ramp'")
    _check(math.isfinite(d.watchdog_missed_ticks) and d.watchdog_missed_ticks >= 1,
           "watchdog_missed_ticks", d.watchdog_missed_ticks, ">= 1 [ticks]")
    for key in ("state_timeout_s", "base_timeout_s", "stop_timeout_s"):
        value = getattr(d, key)
        _check(math.isfinite(value) and value > 0, key, value, "> 0 [s]")
    _check(d.state_timeout_s >= 2 * FCI_PERIOD_S, "state_timeout_s", d.state_timeout_s,
           f">= {2 * FCI_PERIOD_S} [s] (two FCI cycles)")
    units = {"joint_velocity_limits": "rad/s", "joint_acceleration_limits": "rad/s^2",
             "joint_jerk_limits": "rad/s^3", "lower_torque_thresholds": "N m",
             "upper_torque_thresholds": "N m"}
    for key, unit in units.items():
        _check(_positive_vector(getattr(d, key), ARM_JOINTS), key, getattr(d, key),
               f"7 finite values > 0 [{unit}]")
    for key in ("joint_position_lower", "joint_position_upper"):
        value = getattr(d, key)
        _check(len(value) == ARM_JOINTS and all(map(math.isfinite, value)), key, value,
               "7 finite joint angles [rad]")
    _check(math.isfinite(d.joint_position_margin) and d.joint_position_margin >= 0,
           "joint_position_margin", d.joint_position_margin, ">= 0 [rad]")
    _check(all(lo + 2 * d.joint_position_margin < hi for lo, hi in
               zip(d.joint_position_lower, d.joint_position_upper, strict=True)),
           "joint_position_upper", d.joint_position_upper,
           "each > joint_position_lower + 2 joint_position_margin")
    for key in ("lower_force_thresholds", "upper_force_thresholds"):
        _check(_positive_vector(getattr(d, key), 6), key, getattr(d, key),
               "6 finite values > 0 [N, N, N, N m, N m, N m]")
    for lower, upper in (("lower_torque_thresholds", "upper_torque_thresholds"),
                         ("lower_force_thresholds", "upper_force_thresholds")):
        pairs = zip(getattr(d, lower), getattr(d, upper), strict=True)
        _check(all(a <= b for a, b in pairs), upper, getattr(d, upper), f"each >= {lower}")
    _check(d.base_source in BASE_SOURCES, "base_source", d.base_source, "'fixed' or 'ros'")
    _check(len(d.base_pose) == 3 and all(map(math.isfinite, d.base_pose)), "base_pose",
           d.base_pose, "[x, y, phi] finite [m, m, rad]")
    if d.base_source == "ros":
        validate_ros_driver(d.ros, spheres, "driver.ros")
