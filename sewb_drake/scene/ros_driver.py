"""The ROS 1 driver's config: topics, rates, timeouts and the driver's own limits.

A scenario selects it with ``driver: !RosDriver {...}``; the station is built by
:func:`sewb_drake.drivers.ros_station.make_ros_station`. This module imports neither
rospy nor the scenario (the scenario imports it), so scenario files load without ROS.

Topic map (defaults; every topic is a field):

======================================== ========================== ====== ==================
topic                                    type                       dir.   field
======================================== ========================== ====== ==================
/franka_state_controller/joint_states    sensor_msgs/JointState     in     joint_state_topic
/odom                                    nav_msgs/Odometry          in     odometry_topic
/mocap/base/pose                         geometry_msgs/PoseStamped  in     base_pose_topic
/mocap/<name>/pose (one per obstacle)    geometry_msgs/PoseStamped  in     obstacle_topic
/cmd_vel                                 geometry_msgs/Twist        out    base_command_topic
/joint_velocity_controller/command       std_msgs/Float64MultiArray out    arm_command_topic
======================================== ========================== ====== ==================

The base comes from odometry (``base_source: odometry``, the odom frame placed in W by
``odom_in_world``) or from motion capture (``base_source: mocap``, a PoseStamped of the
base_link frame in W). Obstacle poses are sphere centres in W. Units SI: m, rad, s.
"""


import dataclasses as dc
import math
import typing

from sewb_drake.errors import ScenarioError
from sewb_drake.scene.timing import StationTiming

PANDA_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
# The Panda's limits (Franka's datasheet): joint velocity [rad/s], joint acceleration [rad/s^2].
PANDA_VELOCITY_LIMITS = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]
PANDA_ACCELERATION_LIMITS = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]
BASE_SOURCES = ("odometry", "mocap")


@dc.dataclass
class MocapObstacle:
    """One tracked sphere: its PoseStamped topic and radius.

    ``name`` must be the name of the scenario's sphere at the same index; ``radius`` [m],
    when given, must equal that sphere's radius (the controller's model uses the scenario's).
    """

    name: str = "ball"
    topic: str = ""  # "" = obstacle_topic with {name} filled in
    radius: float | None = None  # [m]; None = the scenario sphere's radius


@dc.dataclass
class TrackedObstacle:
    """A resolved :class:`MocapObstacle` (what the station subscribes to)."""

    name: str
    topic: str
    radius: float  # [m]


@dc.dataclass
class RosDriver:
    """The robot and motion capture over ROS 1 (rospy), as in the paper's ROS Noetic set-up."""

    node_name: str = "sewb"  # the ROS node's name (made unique with a suffix)
    # -- measurements in ------------------------------------------------------------
    joint_state_topic: str = "/franka_state_controller/joint_states"  # sensor_msgs/JointState
    arm_joint_names: list[str] = dc.field(default_factory=lambda: list(PANDA_JOINTS))
    base_source: str = "odometry"  # "odometry" (nav_msgs/Odometry) or "mocap" (PoseStamped)
    odometry_topic: str = "/odom"  # nav_msgs/Odometry, pose in the odom frame
    # the odom frame's pose in W: (x [m], y [m], yaw [rad])
    odom_in_world: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    base_pose_topic: str = "/mocap/base/pose"  # geometry_msgs/PoseStamped of base_link in W
    obstacle_topic: str = "/mocap/{name}/pose"  # PoseStamped per sphere; {name} = its name
    # empty: one per scenario sphere, topic from obstacle_topic, radius from the scenario
    obstacles: list[MocapObstacle] = dc.field(default_factory=list)
    mocap_frame_id: str = ""  # frame_id the mocap poses must carry ("" accepts any)
    # -- commands out ---------------------------------------------------------------
    base_command_topic: str = "/cmd_vel"  # geometry_msgs/Twist: linear.x = v, angular.z = omega
    arm_command_topic: str = "/joint_velocity_controller/command"  # Float64MultiArray (7) [rad/s]
    command_rate_hz: float = 100.0  # commands published per second [Hz]
    # -- timeouts -------------------------------------------------------------------
    state_timeout_s: float = 0.1  # joint state or base pose older than this: zero command [s]
    obstacle_timeout_s: float = 0.1  # an obstacle pose older than this is "not seen" (NaN) [s]
    watchdog_missed_ticks: int = 2  # zero command when this many command ticks are missed
    connect_timeout_s: float = 10.0  # wait this long for first messages and subscribers [s]
    stop_duration_s: float = 0.3  # on stop, zero commands are sent for this long [s]
    # -- the driver's own limits (a last line; each firing is counted) ---------------
    base_v_max: float = 1.5  # |v| [m/s]
    base_omega_max: float = 2.0  # |omega| [rad/s]
    arm_velocity_max: list[float] = dc.field(default_factory=lambda: list(PANDA_VELOCITY_LIMITS))
    base_acceleration_max: float = 3.0  # |dv/dt| [m/s^2]
    base_angular_acceleration_max: float = 6.0  # |domega/dt| [rad/s^2]
    # |d qdot_i / dt| [rad/s^2]
    arm_acceleration_max: list[float] = dc.field(
        default_factory=lambda: list(PANDA_ACCELERATION_LIMITS))
    # -- the station's lags and latencies, which the controller plans with ------------
    timing: StationTiming = dc.field(default_factory=StationTiming)

    @property
    def command_period_s(self) -> float:
        return 1.0 / self.command_rate_hz

    @property
    def watchdog_timeout_s(self) -> float:
        """No command for this long [s] = ``watchdog_missed_ticks`` ticks missed."""
        return self.watchdog_missed_ticks * self.command_period_s

    def velocity_limits(self) -> list[float]:
        """|u_i| limits (9): v [m/s], omega [rad/s], 7 arm joints [rad/s]."""
        return [self.base_v_max, self.base_omega_max, *self.arm_velocity_max]

    def acceleration_limits(self) -> list[float]:
        """|du_i/dt| limits (9) [m/s^2, rad/s^2]."""
        return [self.base_acceleration_max, self.base_angular_acceleration_max,
                *self.arm_acceleration_max]

    def tracked_obstacles(self, spheres: typing.Sequence) -> list[TrackedObstacle]:
        """One topic and radius per scenario sphere (``spheres``: names and radii)."""
        if not self.obstacles:
            return [TrackedObstacle(s.name, self.obstacle_topic.format(name=s.name), s.radius)
                    for s in spheres]
        return [TrackedObstacle(o.name, o.topic or self.obstacle_topic.format(name=o.name),
                                s.radius) for o, s in zip(self.obstacles, spheres, strict=True)]


def _check(cond: bool, field: str, value: typing.Any, expected: str) -> None:
    if not cond:
        raise ScenarioError(f"{field} = {value!r}: expected {expected}")


def _positive(x: float) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def _topic(name: str) -> bool:
    return isinstance(name, str) and name.startswith("/") and " " not in name and len(name) > 1


def validate_ros_driver(d: RosDriver, spheres: typing.Sequence, where: str = "driver") -> None:
    """Raises ScenarioError naming the first bad field; ``spheres``: the scenario's."""
    _check(isinstance(d.node_name, str) and d.node_name.isidentifier(), f"{where}.node_name",
           d.node_name, "a ROS node name (letters, digits, '_')")
    for key in ("joint_state_topic", "odometry_topic", "base_pose_topic", "base_command_topic",
                "arm_command_topic"):
        _check(_topic(getattr(d, key)), f"{where}.{key}", getattr(d, key),
               "a ROS topic name starting with '/'")
    _check("{name}" in d.obstacle_topic and _topic(d.obstacle_topic.format(name="x")),
           f"{where}.obstacle_topic", d.obstacle_topic, "a topic containing '{name}'")
    _check(len(d.arm_joint_names) == 7 and len(set(d.arm_joint_names)) == 7,
           f"{where}.arm_joint_names", d.arm_joint_names, "7 distinct joint names")
    _check(d.base_source in BASE_SOURCES, f"{where}.base_source", d.base_source,
           "'odometry' or 'mocap'")
    _check(len(d.odom_in_world) == 3 and all(map(math.isfinite, d.odom_in_world)),
           f"{where}.odom_in_world", d.odom_in_world, "[x, y, yaw] [m, m, rad]")
    for key in ("command_rate_hz", "state_timeout_s", "obstacle_timeout_s", "connect_timeout_s",
                "stop_duration_s", "base_v_max", "base_omega_max", "base_acceleration_max",
                "base_angular_acceleration_max"):
        _check(_positive(getattr(d, key)), f"{where}.{key}", getattr(d, key), "> 0")
    _check(isinstance(d.watchdog_missed_ticks, int) and d.watchdog_missed_ticks >= 1,
           f"{where}.watchdog_missed_ticks", d.watchdog_missed_ticks, "an integer >= 1")
    for key in ("arm_velocity_max", "arm_acceleration_max"):
        v = getattr(d, key)
        _check(len(v) == 7 and all(map(_positive, v)), f"{where}.{key}", v,
               "7 numbers > 0 (one per arm joint)")
    _check(not d.obstacles or len(d.obstacles) == len(spheres), f"{where}.obstacles",
           [o.name for o in d.obstacles],
           f"one entry per scenario sphere ({[s.name for s in spheres]}) or none")
    for k, (o, s) in enumerate(zip(d.obstacles, spheres[:len(d.obstacles)], strict=True)):
        _check(o.name == s.name, f"{where}.obstacles[{k}].name", o.name,
               f"{s.name!r} (obstacles[{k}] of the scenario)")
        _check(o.radius is None or abs(o.radius - s.radius) < 1e-9,
               f"{where}.obstacles[{k}].radius", o.radius,
               f"{s.radius} (the radius of the scenario's {s.name!r}) or null")
        _check(not o.topic or _topic(o.topic), f"{where}.obstacles[{k}].topic", o.topic,
               "'' or a topic name starting with '/'")
    topics = [t.topic for t in d.tracked_obstacles(spheres)]
    dupes = sorted({t for t in topics if topics.count(t) > 1})
    _check(not dupes, f"{where}.obstacles[].topic", dupes, "one topic per obstacle")
