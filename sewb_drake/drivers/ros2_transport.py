"""The ROS 2 transport (rclpy) of the ROS driver's link (:mod:`~sewb_drake.drivers.ros_link`).

One rclpy context per transport (its own domain id and discovery range), one node, a
single-threaded executor spinning on a daemon thread: the subscription callbacks run there.
rclpy's signal handlers are not installed (Ctrl-C is the caller's, as with rospy).

QoS per topic group (the driver's ``state_qos``, ``mocap_qos``, ``command_qos``). A peer
with an incompatible profile fires the endpoint's incompatible-QoS event: its text (the
topic, the policy, both profiles) goes into :attr:`RclpyTransport.incompatible` and the
log at once; the link's ``wait_until_ready`` raises it, and during a run it is an error in
the log and a rejected message in the counts. A topic is never left unheard silently.

The wheels (the ``ros2`` extra) must not share an interpreter with Debian's ROS 1 Python
packages: both are named ``geometry_msgs``, ``std_msgs``, ... (``make ros2`` makes
``.venv-ros2`` without them).
"""

from __future__ import annotations

import logging
import os
import threading
import typing

from sewb_drake.drivers.topics import RosConnectionError, message_class
from sewb_drake.scene.ros2_driver import Ros2Driver, Ros2Qos

log = logging.getLogger(__name__)

ROS2_INSTALL = ("make ros2 (a venv .venv-ros2 with the ros2 extra's ROS 2 Jazzy wheels, "
                "then run .venv-ros2/bin/sewb), or source a system ROS 2 (source "
                "/opt/ros/<distro>/setup.bash) in a Python without ROS 1's packages")


def import_rclpy():
    """rclpy, or a RosConnectionError saying how to get it (and why not beside ROS 1)."""
    try:
        import rclpy
        from rclpy.node import Node  # noqa: F401 - the wheels' libraries load here
    except ImportError as e:
        raise RosConnectionError(f"rclpy is not importable ({e}): {ROS2_INSTALL}") from e
    return rclpy


def qos_profile(q: Ros2Qos):
    """rclpy's QoSProfile of a Ros2Qos (history keep-last)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=q.depth,
                      reliability=ReliabilityPolicy[q.reliability.upper()],
                      durability=DurabilityPolicy[q.durability.upper()])


def describe_qos(profile) -> str:
    """'best_effort, volatile, depth 1' of an rclpy QoSProfile."""
    return (f"{profile.reliability.name.lower()}, {profile.durability.name.lower()}, "
            f"depth {profile.depth}")


class RclpyTransport:
    """ROS 2: subscriptions and publishers with the driver's QoS, on the node's executor."""

    def __init__(self, driver: Ros2Driver, *, groups: dict[str, Ros2Qos] | None = None,
                 node_name: str | None = None):
        """``groups``: QoS by topic group (default the driver's: ``state``, ``mocap``,
        ``command``); ``node_name`` (default the driver's, with the process id)."""
        rclpy = import_rclpy()
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        if driver.discovery_range is not None:  # read when the context is made
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = driver.discovery_range
        self._rclpy = rclpy
        self._groups = groups or {"state": driver.state_qos, "mocap": driver.mocap_qos,
                                  "command": driver.command_qos}
        self.incompatible: list[str] = []
        self.report: typing.Callable[[str], None] | None = None  # told each, as it comes
        self.context = rclpy.Context()
        kwargs = {} if driver.domain_id is None else {"domain_id": driver.domain_id}
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO,
                   **kwargs)
        try:
            self.node = rclpy.create_node(node_name or f"{driver.node_name}_{os.getpid()}",
                                          context=self.context)
            self._executor = SingleThreadedExecutor(context=self.context)
            self._executor.add_node(self.node)
        except Exception:
            self.context.try_shutdown()
            raise
        self._thread = threading.Thread(target=self._spin, name="rclpy", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self._executor.spin()
        except Exception as e:  # noqa: BLE001 - the context shut down under it
            if self.context.ok():
                log.error("ros2: the executor stopped: %s", e)

    def _profile(self, group: str):
        return qos_profile(self._groups.get(group) or Ros2Qos())

    def _on_incompatible(self, topic: str, side: str, profile) -> typing.Callable:
        def callback(info) -> None:
            from rclpy.qos import qos_policy_name_from_kind

            policy = qos_policy_name_from_kind(info.last_policy_kind)
            if side == "subscription":
                peers = self.node.get_publishers_info_by_topic(topic)
                mine, theirs = "this subscription requests", "the publisher offers"
            else:
                peers = self.node.get_subscriptions_info_by_topic(topic)
                mine, theirs = "this publisher offers", "the subscription requests"
            others = "; ".join(describe_qos(p.qos_profile) for p in peers) or "unknown"
            text = (f"{topic}: incompatible QoS ({policy}): {mine} {describe_qos(profile)}, "
                    f"{theirs} {others}; set the driver's QoS to match")
            if text not in self.incompatible:
                self.incompatible.append(text)
                log.error("ros2: %s", text)
                if self.report is not None:
                    self.report(text)
        return callback

    def message(self, kind: str):
        return message_class(kind)()

    def subscribe(self, topic: str, kind: str, callback: typing.Callable, group: str = ""):
        from rclpy.event_handler import SubscriptionEventCallbacks

        profile = self._profile(group)
        events = SubscriptionEventCallbacks(
            incompatible_qos=self._on_incompatible(topic, "subscription", profile))
        self.node.create_subscription(message_class(kind), topic, callback, profile,
                                      event_callbacks=events)

    def publisher(self, topic: str, kind: str, group: str = ""):
        from rclpy.event_handler import PublisherEventCallbacks

        profile = self._profile(group)
        events = PublisherEventCallbacks(
            incompatible_qos=self._on_incompatible(topic, "publisher", profile))
        return self.node.create_publisher(message_class(kind), topic, profile,
                                          event_callbacks=events)

    @staticmethod
    def subscribers(pub) -> int:
        return pub.get_subscription_count()

    def stamp(self, msg, frame_id: str):
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = frame_id
        return msg

    def close(self) -> None:
        """Stops the executor, destroys the node, shuts the context down."""
        try:
            self._executor.shutdown(timeout_sec=1.0)
            self._thread.join(timeout=2.0)
            self.node.destroy_node()
        finally:
            self.context.try_shutdown()
