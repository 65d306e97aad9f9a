"""What both ROS transports share: the message types by name, the connection error.

The message modules are the same in ROS 1 and ROS 2 (``geometry_msgs.msg``, ...): the
interpreter's own (Debian's ROS 1 packages, or the ROS 2 wheels in ``.venv-ros2``) is used.
"""

from __future__ import annotations

import importlib

from sewb_drake.errors import SewbError

# The message types the links and the fake robot use: name -> module
MESSAGES = {"JointState": "sensor_msgs.msg", "Odometry": "nav_msgs.msg",
            "PoseStamped": "geometry_msgs.msg", "Twist": "geometry_msgs.msg",
            "TwistStamped": "geometry_msgs.msg", "Float64MultiArray": "std_msgs.msg"}


class RosConnectionError(SewbError):
    """No ROS master, rospy or rclpy missing, a QoS mismatch, or the robot's topics are
    silent."""


def message_class(kind: str):
    """The message class named ``kind`` (a key of MESSAGES)."""
    return getattr(importlib.import_module(MESSAGES[kind]), kind)
