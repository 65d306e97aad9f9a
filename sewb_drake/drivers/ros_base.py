"""The FCI driver's ROS base source: the base and the obstacles over ROS 1, the arm on FCI.

``driver: !FciDriver {base_source: ros, ros: {...}}``: the base pose comes from odometry
or motion capture, the obstacle centres from motion capture, and the base's (v, omega)
goes out as a ``geometry_msgs/Twist``, all on the topics of the ``ros`` sub-config (a
:class:`~sewb_drake.scene.ros_driver.RosDriver`; its arm topics are not used).

The pieces are the ROS station's: subscriber callbacks (rospy's threads) fill a
:class:`~sewb_drake.drivers.measurements.MeasurementCache`; the Twist leaves only through
a :class:`~sewb_drake.drivers.safety.CommandSender` (limits, counters; the arm part of its
command is always zero) with a :class:`~sewb_drake.drivers.safety.Watchdog` on its own
thread. ``read`` and ``command`` take the cache's or the sender's lock for a few numbers
and ``publish`` (``queue_size=1``) does not wait for the network: neither blocks.

Units: SI (m, rad, s, m/s, rad/s).
"""

from __future__ import annotations

import dataclasses as dc
import time
import typing

import numpy as np

from sewb_drake.drivers.base_source import BaseReading
from sewb_drake.drivers.measurements import MeasurementCache
from sewb_drake.drivers.ros_link import (
    RospyTransport,
    base_topic,
    subscribe_base_and_obstacles,
    wait_until_ready,
)
from sewb_drake.drivers.ros_messages import fill_twist
from sewb_drake.drivers.safety import NU, CommandSender, Watchdog
from sewb_drake.scene.ros_driver import RosDriver, TrackedObstacle


class RosBaseSource:
    """The base pose and the obstacles from ROS topics; the base command to a Twist topic.

    Args:
        driver: topics, timeouts and the base's limits (``base_v_max``, ...).
        obstacles: the tracked spheres, in the scenario's order.
        watchdog_timeout_s: zero Twist when no ``command`` came for this long [s].
        period_s: the control tick's period [s]: the watchdog checks at half of it, and
            ``close`` sends zero at this period for ``stop_duration_s``.

    ``command`` sends zero while the base pose is older than ``state_timeout_s``; ``read``
    gives NaN for an obstacle older than ``obstacle_timeout_s``.
    """

    def __init__(self, *, driver: RosDriver, obstacles: typing.Sequence[TrackedObstacle],
                 watchdog_timeout_s: float, period_s: float):
        self._transport = RospyTransport(driver.node_name)
        self._driver = driver
        self._period = period_s
        self.obstacles = list(obstacles)
        self.cache = MeasurementCache(num_obstacles=len(self.obstacles))
        subscribe_base_and_obstacles(self._transport, driver, self.obstacles, self.cache)
        self._pub = self._transport.publisher(driver.base_command_topic, "Twist")
        self.sender = CommandSender(publish=self._publish, velocity_max=driver.velocity_limits(),
                                    acceleration_max=driver.acceleration_limits(), armed=True,
                                    max_step_s=2 * period_s)
        self.watchdog = Watchdog(sender=self.sender, timeout_s=watchdog_timeout_s,
                                 period_s=period_s / 2)
        self._closed = False

    def _publish(self, u: np.ndarray) -> None:
        self._pub.publish(fill_twist(self._transport.message("Twist"), u))

    def read(self) -> BaseReading:
        """The latest base pose and velocity in W, the obstacles (NaN rows: stale) and the
        base pose's reception time (``time.monotonic``; -inf before the first)."""
        d = self._driver
        s = self.cache.snapshot(state_timeout_s=d.state_timeout_s,
                                obstacle_timeout_s=d.obstacle_timeout_s)
        return BaseReading(pose=s.state[:3].copy(), velocity=s.state[10:13].copy(),
                           obstacles=s.obstacles.reshape(-1, 3),
                           stamp_s=time.monotonic() - s.base_age_s)

    def command(self, v: float, omega: float) -> None:
        """Sends (v [m/s], omega [rad/s]) limited, or zero while the base pose is stale."""
        d = self._driver
        s = self.cache.snapshot(state_timeout_s=d.state_timeout_s,
                                obstacle_timeout_s=d.obstacle_timeout_s)
        u = np.zeros(NU)
        u[:2] = v, omega
        self.sender.tick(u, bool(s.base_age_s <= d.state_timeout_s))

    def wait_until_ready(self, timeout_s: float) -> None:
        """Waits for the first base pose and a subscriber on the Twist topic; raises
        RosConnectionError naming what is missing (obstacles may be unseen at first)."""
        def missing() -> list[str]:
            out = ([f"no message on {base_topic(self._driver)}"]
                   if self.cache.counts.base == 0 else [])
            if self._pub.get_num_connections() == 0:
                out.append(f"no subscriber on {self._pub.resolved_name}")
            return out

        wait_until_ready("ROS base source", missing, self.cache, timeout_s)

    def start(self) -> None:
        """Starts the watchdog (with the first control tick)."""
        self.watchdog.start()

    def latch_stop(self) -> None:
        """Every later command is zero (no lock: safe from a signal handler)."""
        self.sender.latch_stop()

    def close(self) -> None:
        """Zero Twist for ``stop_duration_s``, then stops the watchdog and unregisters the
        topics (the node stays up). A second call does nothing."""
        if self._closed:
            return
        self._closed = True
        try:
            self.sender.stop(self._driver.stop_duration_s, self._period)
        finally:
            self.watchdog.close()
            self._transport.close()

    def metrics(self) -> dict:
        """The sender's counters and the messages received, for metrics.json."""
        c = self.sender.counters
        out = {k: v for k, v in dc.asdict(c).items()
               if k not in ("first_tick_wall_s", "last_tick_wall_s")}
        # Only v and omega are ever non-zero: per-input hits are those two.
        for key in ("velocity_limit_hits", "acceleration_limit_hits"):
            out[key] = out[key][:2]
        counts = self.cache.counts
        out.update(source="ros", messages={
            "base": counts.base,
            "obstacles": dict(zip((o.name for o in self.obstacles), counts.obstacles,
                                  strict=True)),
            "rejected": counts.rejected, "last_rejection": counts.last_rejection})
        return out
