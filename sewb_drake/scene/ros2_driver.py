"""The ROS 2 driver's config: the ROS 1 driver's fields, ROS 2's topic conventions, QoS.

A scenario selects it with ``driver: !Ros2Driver {...}``; the station is the ROS 1
station's (:func:`sewb_drake.drivers.ros_station.make_ros_station`: the same measurement
cache, command sender, limits, watchdog and stale-state zeroing) over an rclpy transport
(:mod:`sewb_drake.drivers.ros2_transport`). This module imports no ROS.

Topic map (defaults; every topic is a field):

======================================== ============================ ==== =================
topic                                    type                         dir. field
======================================== ============================ ==== =================
/joint_states                            sensor_msgs/JointState       in   joint_state_topic
/diff_drive_controller/odom              nav_msgs/Odometry            in   odometry_topic
/mocap/base/pose                         geometry_msgs/PoseStamped    in   base_pose_topic
/mocap/<name>/pose (one per obstacle)    geometry_msgs/PoseStamped    in   obstacle_topic
/diff_drive_controller/cmd_vel           geometry_msgs/TwistStamped   out  base_command_topic
                                         (or Twist)                        base_command_type
/forward_velocity_controller/commands    std_msgs/Float64MultiArray   out  arm_command_topic
======================================== ============================ ==== =================

``/joint_states`` is what franka_ros2's joint_state_broadcaster publishes, the arm command
a ros2_control forward command controller's (``forward_command_controller``, velocity
interfaces), the base's the diff_drive_controller's (Jazzy's takes TwistStamped). QoS per
topic group (``state_qos`` for the joint state and odometry, ``mocap_qos``,
``command_qos``): best-effort for what is sampled (a best-effort subscription hears a
reliable publisher too; the newest sample is the one that counts), reliable for the
commands. Units SI: m, rad, s.
"""


import dataclasses as dc
import typing

from sewb_drake.errors import ScenarioError
from sewb_drake.scene.ros_driver import RosDriver, validate_ros_driver

RELIABILITIES = ("reliable", "best_effort")
DURABILITIES = ("volatile", "transient_local")
DISCOVERY_RANGES = ("LOCALHOST", "SUBNET", "OFF", "SYSTEM_DEFAULT")
BASE_COMMAND_TYPES = ("TwistStamped", "Twist")


@dc.dataclass
class Ros2Qos:
    """One topic group's QoS profile (history keep-last ``depth``)."""

    reliability: str = "best_effort"  # "reliable" or "best_effort"
    durability: str = "volatile"  # "volatile" or "transient_local"
    depth: int = 1  # samples kept

    def describe(self) -> str:
        return f"{self.reliability}, {self.durability}, depth {self.depth}"


@dc.dataclass
class Ros2Driver(RosDriver):
    """The robot and motion capture over ROS 2 (rclpy), with ROS 2's conventions."""

    joint_state_topic: str = "/joint_states"  # sensor_msgs/JointState
    odometry_topic: str = "/diff_drive_controller/odom"  # nav_msgs/Odometry
    base_command_topic: str = "/diff_drive_controller/cmd_vel"
    base_command_type: str = "TwistStamped"  # "TwistStamped" (Jazzy's) or "Twist"
    base_command_frame_id: str = "base_link"  # the TwistStamped's header.frame_id
    arm_command_topic: str = "/forward_velocity_controller/commands"  # Float64MultiArray (7)
    # None: ROS_DOMAIN_ID from the environment (else 0); ROS_AUTOMATIC_DISCOVERY_RANGE
    # likewise (else ROS 2's default, SUBNET)
    domain_id: int | None = None
    discovery_range: str | None = None  # LOCALHOST, SUBNET, OFF or SYSTEM_DEFAULT
    state_qos: Ros2Qos = dc.field(default_factory=Ros2Qos)
    mocap_qos: Ros2Qos = dc.field(default_factory=Ros2Qos)
    command_qos: Ros2Qos = dc.field(default_factory=lambda: Ros2Qos(reliability="reliable"))


def _check(cond: bool, field: str, value: typing.Any, expected: str) -> None:
    if not cond:
        raise ScenarioError(f"{field} = {value!r}: expected {expected}")


def validate_ros2_driver(d: Ros2Driver, spheres: typing.Sequence, where: str = "driver") -> None:
    """The ROS 1 driver's checks, then ROS 2's fields; raises ScenarioError naming the
    first bad one."""
    validate_ros_driver(d, spheres, where)
    _check(d.base_command_type in BASE_COMMAND_TYPES, f"{where}.base_command_type",
           d.base_command_type, "'TwistStamped' or 'Twist'")
    _check(d.domain_id is None or (isinstance(d.domain_id, int) and 0 <= d.domain_id <= 232),
           f"{where}.domain_id", d.domain_id, "null or an integer in [0, 232]")
    _check(d.discovery_range is None or d.discovery_range in DISCOVERY_RANGES,
           f"{where}.discovery_range", d.discovery_range, f"null or one of {DISCOVERY_RANGES}")
    for key in ("state_qos", "mocap_qos", "command_qos"):
        q = getattr(d, key)
        _check(q.reliability in RELIABILITIES, f"{where}.{key}.reliability", q.reliability,
               "'reliable' or 'best_effort'")
        _check(q.durability in DURABILITIES, f"{where}.{key}.durability", q.durability,
               "'volatile' or 'transient_local'")
        _check(isinstance(q.depth, int) and not isinstance(q.depth, bool) and q.depth >= 1,
               f"{where}.{key}.depth", q.depth, "an integer >= 1")
