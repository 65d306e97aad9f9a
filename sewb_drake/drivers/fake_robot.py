"""A fake robot and motion capture: a ROS node that stands in for the robot, not for ROS.

    python -m sewb_drake.drivers.fake_robot SCENARIO [--set YAML] [--seed N] [--rate HZ]
        [--mocap-rate HZ] [--record FILE.npz] [--duration S]

It subscribes to the RosDriver's command topics (Twist, Float64MultiArray), integrates
q' = N(phi) u at ``--rate`` with the robot's velocity limits (as the sim station does),
and publishes the JointState, the base Odometry (in the odom frame of ``odom_in_world``)
and the base's motion-capture PoseStamped; at ``--mocap-rate`` it publishes each scenario
sphere's scripted position (``motion.position_at(t)``) as a PoseStamped. The scripted clock
starts with the first command received, as the sim's starts with the controller.

The master and the transport are the real ones. With ``--record`` it writes, on exit
(SIGINT/SIGTERM or ``--duration``), the true states at the mocap rate and every command
received (see :class:`Record`), and ``true_min_distance_m`` from :class:`TruthDistance`.
Topics come from the scenario's RosDriver, or an FciDriver's ``ros`` (then the JointState
is published but unused and no arm command comes: the arm is on FCI), else the defaults.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses as dc
import math
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
from pydrake.systems.framework import DiagramBuilder

from sewb_drake.drivers.ros_link import ensure_node, import_rospy
from sewb_drake.drivers.ros_messages import compose_planar, invert_planar, quaternion_from_yaw
from sewb_drake.model import robot as robot_model
from sewb_drake.model.robot import NQ, NU, RobotLimits
from sewb_drake.model.world_model import WorldModel
from sewb_drake.scene.fci_driver import FciDriver
from sewb_drake.scene.ros_driver import RosDriver
from sewb_drake.scene.scenario import Scenario, draw_start_pose, draw_statics, load_scenario


@dc.dataclass
class Record:
    """What the fake robot saw and did; times are ``time.time()`` [s] (comparable across
    processes)."""

    t: list[float] = dc.field(default_factory=list)  # samples at the mocap rate
    q: list[np.ndarray] = dc.field(default_factory=list)  # true q (10)
    obstacles: list[np.ndarray] = dc.field(default_factory=list)  # true centres (n, 3) [m]
    twist_t: list[float] = dc.field(default_factory=list)  # each Twist received
    twist: list[tuple[float, float]] = dc.field(default_factory=list)  # (v, omega)
    arm_t: list[float] = dc.field(default_factory=list)  # each arm command received
    arm: list[np.ndarray] = dc.field(default_factory=list)  # (7) [rad/s]
    rejected_arm_commands: int = 0  # arm commands without exactly 7 finite values

    def save(self, path: Path, extra: dict) -> None:
        n = len(self.obstacles[0]) if self.obstacles else 0
        np.savez(path, t=np.array(self.t), q=np.array(self.q).reshape(-1, NQ),
                 obstacles=np.array(self.obstacles).reshape(-1, n, 3),
                 twist_t=np.array(self.twist_t), twist=np.array(self.twist).reshape(-1, 2),
                 arm_t=np.array(self.arm_t), arm=np.array(self.arm).reshape(-1, 7),
                 rejected_arm_commands=self.rejected_arm_commands, **extra)


class TruthDistance:
    """The true minimum signed distance [m] between the robot at q and the scene (spheres
    at their true centres, the static obstacles), from a SceneGraph world model."""

    def __init__(self, scenario: Scenario):
        self._world = WorldModel(robot=scenario.robot, spheres=scenario.obstacles,
                                 statics=scenario.static_obstacles, with_predicted=False)
        builder = DiagramBuilder()
        self._sg, self._to_pose = self._world.add_to_builder(builder, "truth")
        self._diagram = builder.Build()
        self._context = self._diagram.CreateDefaultContext()
        self._q = self._world.default_positions()

    def __call__(self, q: np.ndarray, p_spheres: np.ndarray, cutoff_m: float = 3.0) -> float:
        self._world.write_positions(self._q, q, p_spheres)
        self._to_pose.get_input_port().FixValue(
            self._to_pose.GetMyMutableContextFromRoot(self._context), self._q)
        query = self._sg.get_query_output_port().Eval(
            self._sg.GetMyContextFromRoot(self._context))
        return float(self._world.read_distances(query, cutoff_m)[2].min(initial=cutoff_m))


class FakeRobot:
    """The node: command subscribers, state and mocap publishers, the integration loop."""

    def __init__(self, scenario: Scenario, *, rate_hz: float, mocap_rate_hz: float):
        rospy = import_rospy()
        from geometry_msgs.msg import PoseStamped, Twist
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        d = _ros_topics(scenario)
        ensure_node("fake_robot")
        self._rospy, self._driver, self._scenario = rospy, d, scenario
        self._msg = dict(pose=PoseStamped, odom=Odometry, joints=JointState)
        self._limits = RobotLimits.from_config(scenario.robot)
        self._period, self._mocap_period = 1.0 / rate_hz, 1.0 / mocap_rate_hz
        self.q = draw_start_pose(scenario)
        self.record = Record()
        self._u = np.zeros(NU)
        self._lock = threading.Lock()
        self._scene_start: float | None = None
        self._tracked = d.tracked_obstacles(scenario.obstacles)
        self._subs = [rospy.Subscriber(d.base_command_topic, Twist, self._on_twist,
                                       queue_size=10, tcp_nodelay=True),
                      rospy.Subscriber(d.arm_command_topic, Float64MultiArray, self._on_arm,
                                       queue_size=10, tcp_nodelay=True)]
        pub = rospy.Publisher
        self._joints_pub = pub(d.joint_state_topic, JointState, queue_size=1, tcp_nodelay=True)
        self._odom_pub = pub(d.odometry_topic, Odometry, queue_size=1, tcp_nodelay=True)
        self._base_pub = pub(d.base_pose_topic, PoseStamped, queue_size=1, tcp_nodelay=True)
        self._obstacle_pubs = [pub(o.topic, PoseStamped, queue_size=1, tcp_nodelay=True)
                               for o in self._tracked]

    def _start_scene(self) -> None:
        if self._scene_start is None:
            self._scene_start = time.monotonic()

    def _on_twist(self, msg) -> None:
        with self._lock:
            self._u[:2] = msg.linear.x, msg.angular.z
            self.record.twist_t.append(time.time())
            self.record.twist.append((msg.linear.x, msg.angular.z))
            self._start_scene()

    def _on_arm(self, msg) -> None:
        data = np.asarray(msg.data, dtype=float)
        with self._lock:
            if data.shape != (7,) or not np.all(np.isfinite(data)):
                self.record.rejected_arm_commands += 1
                return
            self._u[2:] = data
            self.record.arm_t.append(time.time())
            self.record.arm.append(data)
            self._start_scene()

    def scene_time(self) -> float:
        """The scripted obstacles' clock [s]: 0 until the first command."""
        return 0.0 if self._scene_start is None else time.monotonic() - self._scene_start

    def obstacle_positions(self) -> np.ndarray:
        t = self.scene_time()
        return np.array([s.motion.position_at(t) for s in self._scenario.obstacles]).reshape(-1, 3)

    def _stamped(self, msg, frame_id: str):
        msg.header.stamp = self._rospy.Time.now()
        msg.header.frame_id = frame_id
        return msg

    def _pose_msg(self, x: float, y: float, z: float, yaw: float, frame_id: str):
        msg = self._stamped(self._msg["pose"](), frame_id)
        _set_pose(msg.pose, x, y, z, yaw)
        return msg

    def publish_state(self, u: np.ndarray) -> None:
        d, q = self._driver, self.q
        joints = self._stamped(self._msg["joints"](), "")
        joints.name = list(d.arm_joint_names)
        joints.position, joints.velocity = list(q[3:]), list(u[2:])
        joints.effort = []
        self._joints_pub.publish(joints)
        odom = self._stamped(self._msg["odom"](), "odom")
        odom.child_frame_id = "base_link"
        x, y, yaw = compose_planar(invert_planar(d.odom_in_world), q[:3])
        _set_pose(odom.pose.pose, x, y, 0.0, yaw)
        odom.twist.twist.linear.x, odom.twist.twist.angular.z = u[0], u[1]
        self._odom_pub.publish(odom)
        self._base_pub.publish(self._pose_msg(q[0], q[1], 0.0, q[2], d.mocap_frame_id or "world"))

    def publish_mocap(self, p: np.ndarray) -> None:
        frame = self._driver.mocap_frame_id or "world"
        for pub, c in zip(self._obstacle_pubs, p, strict=True):
            pub.publish(self._pose_msg(c[0], c[1], c[2], 0.0, frame))

    def run(self, stop: threading.Event, duration_s: float | None) -> None:
        """Integrates and publishes until ``stop`` is set or ``duration_s`` [s] passed."""
        start = last = next_mocap = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            if duration_s is not None and now - start > duration_s:
                return
            with self._lock:
                u = np.clip(self._u, -self._limits.u_max, self._limits.u_max)
            self.q = robot_model.integrate(self.q, u, min(now - last, 0.1), self._limits)
            last = now
            self.publish_state(u)
            if now >= next_mocap:
                next_mocap += self._mocap_period
                p = self.obstacle_positions()
                self.publish_mocap(p)
                with self._lock:
                    self.record.t.append(time.time())
                    self.record.q.append(self.q.copy())
                    self.record.obstacles.append(p)
            stop.wait(max(0.0, self._period - (time.monotonic() - now)))

    def take_record(self) -> Record:
        """A copy of the record so far."""
        with self._lock:
            return copy.deepcopy(self.record)

    def close(self) -> None:
        for s in self._subs:
            s.unregister()


def _ros_topics(scenario: Scenario) -> RosDriver:
    """The RosDriver whose topics the node serves: the scenario's, an FciDriver's ``ros``
    (the base and obstacles on ROS, the arm on FCI), else the defaults."""
    d = scenario.driver
    if isinstance(d, RosDriver):
        return d
    if isinstance(d, FciDriver):
        return d.ros
    return RosDriver()


def _set_pose(pose, x: float, y: float, z: float, yaw: float) -> None:
    pose.position.x, pose.position.y, pose.position.z = float(x), float(y), float(z)
    o = pose.orientation
    o.x, o.y, o.z, o.w = quaternion_from_yaw(float(yaw))


def true_min_distance(scenario: Scenario, record: Record) -> float:
    """The smallest true distance [m] over the recorded samples (inf without samples)."""
    if not record.t:
        return math.inf
    truth = TruthDistance(scenario)
    return min(truth(q, p) for q, p in zip(record.q, record.obstacles, strict=True))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sewb-fake-robot", description=__doc__.split("\n")[0])
    parser.add_argument("scenario")
    parser.add_argument("--set", default="", metavar="YAML", help="YAML overrides")
    parser.add_argument("--seed", type=int, default=None, help="start pose seed")
    parser.add_argument("--rate", type=float, default=200.0, help="state rate [Hz]")
    parser.add_argument("--mocap-rate", type=float, default=100.0, help="mocap rate [Hz]")
    parser.add_argument("--record", type=Path, default=None, help="write the record (.npz)")
    parser.add_argument("--duration", type=float, default=None, help="stop after S [s]")
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario, overrides=args.set)
    if args.seed is not None:
        scenario = dc.replace(scenario, random_seed=args.seed)
    scenario = draw_statics(scenario)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node = FakeRobot(scenario, rate_hz=args.rate, mocap_rate_hz=args.mocap_rate)
    print("fake_robot: ready", flush=True)
    try:
        node.run(stop, args.duration)
    finally:
        node.close()
    if args.record is not None:
        record = node.take_record()
        d = true_min_distance(scenario, record)
        record.save(args.record, {"true_min_distance_m": d})
        print(f"fake_robot: {len(record.twist_t)} base and {len(record.arm_t)} arm commands, "
              f"true min distance {d:.3f} m -> {args.record}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
