"""The ROS driver's link: one node, its subscribers, publishers and watchdog, over a
transport: rospy (ROS 1, :class:`RospyTransport`) or rclpy (ROS 2,
:class:`~sewb_drake.drivers.ros2_transport.RclpyTransport`). The safety parts (the
measurement cache, the command sender's limits, the watchdog, the stale-state zeroing in
the station) are the same code for both; a transport only moves messages.

Subscriber callbacks (the transport's own threads) convert a message with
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
from sewb_drake.drivers.topics import RosConnectionError, message_class
from sewb_drake.scene.ros_driver import RosDriver, TrackedObstacle

ROS_PACKAGES = ("python3-rospy python3-rosmaster python3-sensor-msgs python3-geometry-msgs "
                "python3-std-msgs python3-nav-msgs")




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


class RospyTransport:
    """ROS 1: rospy subscribers (queue size 1), publishers (queue size 1: ``publish`` does
    not wait for the network, the newest command wins), TCP_NODELAY. rospy has no QoS:
    ``group`` is ignored."""

    incompatible: tuple = ()  # no QoS, no incompatibility

    def __init__(self, node_name: str):
        self._rospy = import_rospy()
        ensure_node(node_name)
        self._handles: list = []

    def message(self, kind: str):
        return message_class(kind)()

    def subscribe(self, topic: str, kind: str, callback: typing.Callable, group: str = ""):
        self._handles.append(self._rospy.Subscriber(topic, message_class(kind), callback,
                                                    queue_size=1, tcp_nodelay=True))

    def publisher(self, topic: str, kind: str, group: str = ""):
        pub = self._rospy.Publisher(topic, message_class(kind), queue_size=1, tcp_nodelay=True)
        self._handles.append(pub)
        return pub

    @staticmethod
    def subscribers(pub) -> int:
        return pub.get_num_connections()

    def stamp(self, msg, frame_id: str):
        msg.header.stamp = self._rospy.Time.now()
        msg.header.frame_id = frame_id
        return msg

    def close(self) -> None:
        for h in self._handles:
            h.unregister()
        self._handles = []


def transport_for(driver: RosDriver):
    """The driver's transport: rclpy for a Ros2Driver, rospy otherwise."""
    from sewb_drake.scene.ros2_driver import Ros2Driver

    if isinstance(driver, Ros2Driver):
        from sewb_drake.drivers.ros2_transport import RclpyTransport

        return RclpyTransport(driver)
    return RospyTransport(driver.node_name)


def subscribe(transport, topic: str, kind: str, cache: MeasurementCache,
              store: typing.Callable, group: str = "") -> None:
    """A subscription calling ``store(msg)``; a message ``store`` rejects (MessageError)
    is dropped and counted in ``cache``, never raised into the transport's thread."""

    def callback(msg) -> None:
        try:
            store(msg)
        except MessageError as e:
            cache.reject(f"{topic}: {e}")

    transport.subscribe(topic, kind, callback, group)


def base_topic(driver: RosDriver) -> str:
    """The topic the base pose comes from (odometry or motion capture)."""
    return driver.odometry_topic if driver.base_source == "odometry" else driver.base_pose_topic


def subscribe_base_and_obstacles(transport, driver: RosDriver,
                                 obstacles: typing.Sequence[TrackedObstacle],
                                 cache: MeasurementCache) -> None:
    """Subscriptions storing the base pose (odometry or mocap) and each obstacle's centre."""
    d, frame = driver, driver.mocap_frame_id
    if d.base_source == "odometry":
        subscribe(transport, d.odometry_topic, "Odometry", cache, lambda m: cache.put_base(
            base_from_odometry(m, d.odom_in_world)), "state")
    else:
        subscribe(transport, d.base_pose_topic, "PoseStamped", cache, lambda m: cache.put_base(
            base_from_pose(m, frame)), "mocap")
    for k, o in enumerate(obstacles):
        subscribe(transport, o.topic, "PoseStamped", cache, lambda m, k=k: cache.put_obstacle(
            k, point_from_pose(m, frame)), "mocap")


def wait_until_ready(what: str, missing: typing.Callable[[], list[str]],
                     cache: MeasurementCache, timeout_s: float,
                     incompatible: typing.Sequence[str] = ()) -> None:
    """Polls ``missing()`` (what has not come yet) until it is empty; after ``timeout_s``
    [s] raises RosConnectionError naming ``what``, what is missing and the last message
    ``cache`` dropped. A QoS incompatibility the transport reports (``incompatible``, a
    list it fills) raises at once: a topic never heard is no topic to wait for."""
    end = time.monotonic() + timeout_s
    while True:
        if incompatible:
            raise RosConnectionError(f"{what}: {incompatible[0]}")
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
        driver: topics, timeouts and limits (a Ros2Driver: over ROS 2, with its QoS).
        obstacles: the tracked spheres, in the scenario's order.
        armed: allow commands out (``--hardware``); the sender refuses otherwise.
        transport: the transport (default: :func:`transport_for` the driver).
    """

    def __init__(self, *, driver: RosDriver, obstacles: typing.Sequence[TrackedObstacle],
                 armed: bool, transport=None):
        self.transport = transport if transport is not None else transport_for(driver)
        self._driver = driver
        self._stamped = getattr(driver, "base_command_type", "Twist") == "TwistStamped"
        self.obstacles = list(obstacles)
        self.cache = MeasurementCache(num_obstacles=len(obstacles))
        d, t = driver, self.transport
        if hasattr(t, "report"):  # a QoS incompatibility during the run: a rejection
            t.report = self.cache.reject
        names = d.arm_joint_names
        subscribe(t, d.joint_state_topic, "JointState", self.cache,
                  lambda m: self.cache.put_arm(*arm_from_joint_state(m, names)), "state")
        subscribe_base_and_obstacles(t, d, self.obstacles, self.cache)
        self._base_pub = t.publisher(d.base_command_topic,
                                     "TwistStamped" if self._stamped else "Twist", "command")
        self._arm_pub = t.publisher(d.arm_command_topic, "Float64MultiArray", "command")
        # a stall's gap counts as two periods: the command ramps again after it
        self.sender = CommandSender(publish=self._publish, velocity_max=d.velocity_limits(),
                                    acceleration_max=d.acceleration_limits(), armed=armed,
                                    max_step_s=2 * d.command_period_s)
        self.watchdog = Watchdog(sender=self.sender, timeout_s=d.watchdog_timeout_s,
                                 period_s=d.command_period_s / 2)

    def _publish(self, u: np.ndarray) -> None:
        t = self.transport
        if self._stamped:
            msg = t.stamp(t.message("TwistStamped"), self._driver.base_command_frame_id)
            fill_twist(msg.twist, u)
        else:
            msg = fill_twist(t.message("Twist"), u)
        self._base_pub.publish(msg)
        arm = t.message("Float64MultiArray")
        arm.data = arm_command(u)
        self._arm_pub.publish(arm)

    def wait_until_ready(self, timeout_s: float) -> None:
        """Waits for the first joint state and base pose and for a subscriber on both
        command topics; raises RosConnectionError naming what is missing, or at once a
        QoS incompatibility."""
        d, t = self._driver, self.transport

        def missing() -> list[str]:
            c = self.cache.counts
            out = [f"no message on {topic}" for topic, n in
                   ((d.joint_state_topic, c.arm), (base_topic(d), c.base)) if n == 0]
            return out + [f"no subscriber on {topic}" for topic, p in
                          ((d.base_command_topic, self._base_pub),
                           (d.arm_command_topic, self._arm_pub)) if t.subscribers(p) == 0]

        wait_until_ready("ROS driver", missing, self.cache, timeout_s, t.incompatible)

    def start(self) -> None:
        """Starts the watchdog (call just before the first control tick)."""
        self.watchdog.start()

    def stop(self) -> None:
        """Zero velocity for ``stop_duration_s``; every later tick sends zero too."""
        self.sender.stop(self._driver.stop_duration_s, self._driver.command_period_s)

    def close(self) -> None:
        """Stops the watchdog and closes the topics (a ROS 1 node stays up; a ROS 2 node
        is destroyed with its context)."""
        self.watchdog.close()
        self.transport.close()
