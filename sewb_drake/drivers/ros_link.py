"""The rospy side of the ROS driver: one node, its subscribers, publishers and watchdog.

Subscriber callbacks (rospy's own threads) convert a message with
:mod:`~sewb_drake.drivers.ros_messages` and store it in a
:class:`~sewb_drake.drivers.measurements.MeasurementCache`; a bad message is dropped and
counted, never raised into rospy. Commands leave only through the
:class:`~sewb_drake.drivers.safety.CommandSender` (publishers with ``queue_size=1``:
``publish`` does not wait for the network, and the newest command wins). The
:class:`~sewb_drake.drivers.safety.Watchdog` runs on its own thread.

rospy allows one node per process: the first link initializes it (``disable_signals``:
Ctrl-C is the caller's), later links in the same process reuse it.
"""

from __future__ import annotations

import logging
import os
import time
import typing

import numpy as np

from sewb_drake.drivers.measurements import MeasurementCache
from sewb_drake.drivers.ros_messages import (
    MessageError,
    arm_command,
    arm_from_joint_state,
    base_from_odometry,
    base_from_pose,
    fill_twist,
    point_from_pose,
)
from sewb_drake.drivers.safety import CommandSender, Watchdog
from sewb_drake.errors import SewbError
from sewb_drake.scene.ros_driver import RosDriver, TrackedObstacle

ROS_PACKAGES = ("python3-rospy python3-rosmaster python3-sensor-msgs python3-geometry-msgs "
                "python3-std-msgs python3-nav-msgs")


class RosConnectionError(SewbError):
    """No ROS master, rospy missing, or the robot's topics are silent."""


def import_rospy():
    """rospy, or a RosConnectionError saying how to get it."""
    try:
        import rospy
    except ImportError as e:
        raise RosConnectionError(
            f"rospy is not importable ({e}): apt-get install {ROS_PACKAGES}, and make "
            "/usr/lib/python3/dist-packages visible to this Python (make test writes a .pth "
            "into .venv)") from e
    return rospy


def ensure_node(name: str) -> None:
    """Initializes this process's rospy node unless it is; checks the master first (rospy
    would otherwise wait for it forever)."""
    rospy = import_rospy()
    if rospy.core.is_initialized():
        return
    import rosgraph

    uri = os.environ.get("ROS_MASTER_URI", "")
    if not uri:
        raise RosConnectionError("ROS_MASTER_URI is not set: expected e.g. "
                                 "http://127.0.0.1:11311 (the robot's roscore)")
    if not rosgraph.is_master_online():
        raise RosConnectionError(f"no ROS master at ROS_MASTER_URI={uri}: start roscore (or "
                                 "rosmaster --core) there, or point ROS_MASTER_URI at it")
    # rospy configures logging from its own file (fileConfig): it replaces the root logger's
    # handlers (the console, run.log) and disables existing loggers. Put ours back.
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    enabled = [lg for lg in logging.Logger.manager.loggerDict.values()
               if isinstance(lg, logging.Logger) and not lg.disabled]
    rospy.init_node(name, anonymous=True, disable_signals=True)
    root.handlers[:] = handlers
    root.setLevel(level)
    for lg in enabled:
        lg.disabled = False
    logging.getLogger("rospy").setLevel(logging.WARNING)  # not every connection at INFO


def subscribe(topic: str, msg_type, cache: MeasurementCache, store: typing.Callable):
    """A rospy Subscriber (queue_size 1) calling ``store(msg)``; a message ``store``
    rejects (MessageError) is dropped and counted in ``cache``, never raised into rospy."""
    rospy = import_rospy()

    def callback(msg) -> None:
        try:
            store(msg)
        except MessageError as e:
            cache.reject(f"{topic}: {e}")

    return rospy.Subscriber(topic, msg_type, callback, queue_size=1, tcp_nodelay=True)


def base_topic(driver: RosDriver) -> str:
    """The topic the base pose comes from (odometry or motion capture)."""
    return driver.odometry_topic if driver.base_source == "odometry" else driver.base_pose_topic


def subscribe_base_and_obstacles(driver: RosDriver, obstacles: typing.Sequence[TrackedObstacle],
                                 cache: MeasurementCache) -> list:
    """Subscribers storing the base pose (odometry or mocap) and each obstacle's centre."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry

    d, frame = driver, driver.mocap_frame_id
    if d.base_source == "odometry":
        subs = [subscribe(d.odometry_topic, Odometry, cache, lambda m: cache.put_base(
            base_from_odometry(m, d.odom_in_world)))]
    else:
        subs = [subscribe(d.base_pose_topic, PoseStamped, cache, lambda m: cache.put_base(
            base_from_pose(m, frame)))]
    for k, o in enumerate(obstacles):
        subs.append(subscribe(o.topic, PoseStamped, cache, lambda m, k=k: cache.put_obstacle(
            k, point_from_pose(m, frame))))
    return subs


def wait_until_ready(what: str, missing: typing.Callable[[], list[str]],
                     cache: MeasurementCache, timeout_s: float) -> None:
    """Polls ``missing()`` (what has not come yet) until it is empty; after ``timeout_s``
    [s] raises RosConnectionError naming ``what``, what is missing and the last message
    ``cache`` dropped."""
    end = time.monotonic() + timeout_s
    while True:
        lacking = missing()
        if not lacking:
            return
        if time.monotonic() > end:
            c = cache.counts
            why = f" (last dropped message: {c.last_rejection})" if c.rejected else ""
            raise RosConnectionError(f"{what} not ready after {timeout_s} s: "
                                     f"{'; '.join(lacking)}{why}")
        time.sleep(0.02)


class RosLink:
    """Subscribes to the robot's state and the tracked obstacles; publishes commands.

    Args:
        driver: topics, timeouts and limits.
        obstacles: the tracked spheres, in the scenario's order.
        armed: allow commands out (``--hardware``); the sender refuses otherwise.
    """

    def __init__(self, *, driver: RosDriver, obstacles: typing.Sequence[TrackedObstacle],
                 armed: bool):
        rospy = import_rospy()
        from geometry_msgs.msg import Twist
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        ensure_node(driver.node_name)
        self._rospy = rospy
        self._driver = driver
        self._twist, self._array = Twist, Float64MultiArray
        self.obstacles = list(obstacles)
        self.cache = MeasurementCache(num_obstacles=len(obstacles))
        d = driver
        names = d.arm_joint_names
        self._subs = [subscribe(d.joint_state_topic, JointState, self.cache,
                                lambda m: self.cache.put_arm(*arm_from_joint_state(m, names)))]
        self._subs += subscribe_base_and_obstacles(d, self.obstacles, self.cache)
        self._base_pub = rospy.Publisher(d.base_command_topic, Twist, queue_size=1,
                                         tcp_nodelay=True)
        self._arm_pub = rospy.Publisher(d.arm_command_topic, Float64MultiArray, queue_size=1,
                                        tcp_nodelay=True)
        self.sender = CommandSender(publish=self._publish, velocity_max=d.velocity_limits(),
                                    acceleration_max=d.acceleration_limits(), armed=armed)
        self.watchdog = Watchdog(sender=self.sender, timeout_s=d.watchdog_timeout_s,
                                 period_s=d.command_period_s / 2)

    def _publish(self, u: np.ndarray) -> None:
        self._base_pub.publish(fill_twist(self._twist(), u))
        self._arm_pub.publish(self._array(data=arm_command(u)))

    def wait_until_ready(self, timeout_s: float) -> None:
        """Waits for the first joint state and base pose and for a subscriber on both
        command topics; raises RosConnectionError naming what is missing."""
        d = self._driver

        def missing() -> list[str]:
            c = self.cache.counts
            out = [f"no message on {t}" for t, n in
                   ((d.joint_state_topic, c.arm), (base_topic(d), c.base)) if n == 0]
            return out + [f"no subscriber on {p.resolved_name}" for p in
                          (self._base_pub, self._arm_pub) if p.get_num_connections() == 0]

        wait_until_ready("ROS driver", missing, self.cache, timeout_s)

    def start(self) -> None:
        """Starts the watchdog (call just before the first control tick)."""
        self.watchdog.start()

    def stop(self) -> None:
        """Zero velocity for ``stop_duration_s``; every later tick sends zero too."""
        self.sender.stop(self._driver.stop_duration_s, self._driver.command_period_s)

    def close(self) -> None:
        """Stops the watchdog and unregisters the topics (the node stays up)."""
        self.watchdog.close()
        for s in self._subs:
            s.unregister()
        self._base_pub.unregister()
        self._arm_pub.unregister()
