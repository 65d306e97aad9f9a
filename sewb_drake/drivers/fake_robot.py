"""A fake robot and motion capture: a ROS node that stands in for the robot, not for ROS.

    sewb-fake-robot SCENARIO [--ros2] [--robot realistic|ideal] [--set YAML] [--seed N] [--rate HZ]
        [--mocap-rate HZ] [--record FILE.npz] [--duration S]

It subscribes to the RosDriver's command topics (Twist, Float64MultiArray; with ``--ros2``
the Ros2Driver's, over rclpy, TwistStamped or Twist, with the QoS of ROS2_ROBOT_QOS: what
the real ros2_control and motion-capture nodes use), passes them through the realistic
sim robot's drives (``--robot realistic``, the default: the drivers' limiter and lag,
model/drives.py; ``--robot ideal``: as they come), integrates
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

from sewb_drake.drivers.ros_link import RospyTransport
from sewb_drake.drivers.ros_messages import compose_planar, invert_planar, quaternion_from_yaw
from sewb_drake.model import robot as robot_model
from sewb_drake.model.drives import DriveModel
from sewb_drake.model.robot import NQ, NU, RobotLimits
from sewb_drake.model.world_model import WorldModel
from sewb_drake.scene.fci_driver import FciDriver
from sewb_drake.scene.ros2_driver import Ros2Driver, Ros2Qos
from sewb_drake.scene.ros_driver import RosDriver
from sewb_drake.scene.scenario import (
    Drives,
    Scenario,
    SimDriver,
    draw_start_pose,
    draw_statics,
    load_scenario,
)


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
    # a stamped base command's age when it came (its header's stamp to the receipt) [s]
    command_latency_s: list[float] = dc.field(default_factory=list)

    def save(self, path: Path, extra: dict) -> None:
        n = len(self.obstacles[0]) if self.obstacles else 0
        np.savez(path, t=np.array(self.t), q=np.array(self.q).reshape(-1, NQ),
                 obstacles=np.array(self.obstacles).reshape(-1, n, 3),
                 twist_t=np.array(self.twist_t), twist=np.array(self.twist).reshape(-1, 2),
                 arm_t=np.array(self.arm_t), arm=np.array(self.arm).reshape(-1, 7),
                 rejected_arm_commands=self.rejected_arm_commands,
                 command_latency_s=np.array(self.command_latency_s), **extra)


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

    def __init__(self, scenario: Scenario, *, rate_hz: float, mocap_rate_hz: float,
                 ros2: bool = False, robot: str = "realistic"):
        d = _ros_topics(scenario, ros2)
        if ros2:
            from sewb_drake.drivers.ros2_transport import RclpyTransport

            t = RclpyTransport(d, groups=ROS2_ROBOT_QOS, node_name="fake_robot")
        else:
            t = RospyTransport("fake_robot")
        self._t, self._driver, self._scenario = t, d, scenario
        self._limits = RobotLimits.from_config(scenario.robot)
        self._period, self._mocap_period = 1.0 / rate_hz, 1.0 / mocap_rate_hz
        self._drives = fake_drives(scenario, self._limits, self._period) \
            if robot == "realistic" else None
        self.q = draw_start_pose(scenario)
        self.record = Record()
        self._u = np.zeros(NU)
        self._lock = threading.Lock()
        self._scene_start: float | None = None
        self._tracked = d.tracked_obstacles(scenario.obstacles)
        self._stamped = getattr(d, "base_command_type", "Twist") == "TwistStamped"
        t.subscribe(d.base_command_topic, "TwistStamped" if self._stamped else "Twist",
                    self._on_twist, "command")
        t.subscribe(d.arm_command_topic, "Float64MultiArray", self._on_arm, "command")
        self._joints_pub = t.publisher(d.joint_state_topic, "JointState", "state")
        self._odom_pub = t.publisher(d.odometry_topic, "Odometry", "state")
        self._base_pub = t.publisher(d.base_pose_topic, "PoseStamped", "mocap")
        self._obstacle_pubs = [t.publisher(o.topic, "PoseStamped", "mocap")
                               for o in self._tracked]

    def _start_scene(self) -> None:
        if self._scene_start is None:
            self._scene_start = time.monotonic()

    def _on_twist(self, msg) -> None:
        now = time.time()
        age = None
        if self._stamped:
            stamp = msg.header.stamp
            age = now - (stamp.sec + 1e-9 * stamp.nanosec)
            msg = msg.twist
        with self._lock:
            if age is not None:
                self.record.command_latency_s.append(age)
            self._u[:2] = msg.linear.x, msg.angular.z
            self.record.twist_t.append(now)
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

    def _pose_msg(self, x: float, y: float, z: float, yaw: float, frame_id: str):
        msg = self._t.stamp(self._t.message("PoseStamped"), frame_id)
        _set_pose(msg.pose, x, y, z, yaw)
        return msg

    def publish_state(self, u: np.ndarray) -> None:
        d, q = self._driver, self.q
        joints = self._t.stamp(self._t.message("JointState"), "")
        joints.name = list(d.arm_joint_names)
        joints.position, joints.velocity = [float(x) for x in q[3:]], [float(x) for x in u[2:]]
        joints.effort = []
        self._joints_pub.publish(joints)
        odom = self._t.stamp(self._t.message("Odometry"), "odom")
        odom.child_frame_id = "base_link"
        x, y, yaw = compose_planar(invert_planar(d.odom_in_world), q[:3])
        _set_pose(odom.pose.pose, x, y, 0.0, yaw)
        odom.twist.twist.linear.x, odom.twist.twist.angular.z = float(u[0]), float(u[1])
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
            if self._drives is not None:  # the sim's drives: the limiter and the lag
                u = self._drives.step(u).copy()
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
        self._t.close()


# The fake robot's QoS over ROS 2, as the real nodes publish: the joint state broadcaster's
# and the diff drive controller's odometry at ROS 2's default (reliable, depth 10), the
# motion capture's at the sensor-data profile (best effort), commands heard reliable.
ROS2_ROBOT_QOS = {"state": Ros2Qos("reliable", depth=10), "mocap": Ros2Qos("best_effort"),
                  "command": Ros2Qos("reliable", depth=10)}


def fake_drives(scenario: Scenario, limits: RobotLimits, period_s: float) -> DriveModel:
    """The realistic sim robot's drives (model/drives.py: the drivers' limiter and the
    lag; the scenario's SimDriver drives, else their defaults) at the node's step. No
    command latency: the transport has its own, the real one."""
    d = scenario.driver.drives if isinstance(scenario.driver, SimDriver) else Drives()
    return DriveModel.of(d, limits.u_max, period_s, latency=False)


def _ros_topics(scenario: Scenario, ros2: bool = False) -> RosDriver:
    """The RosDriver whose topics the node serves: the scenario's, an FciDriver's ``ros``
    (the base and obstacles on ROS, the arm on FCI), else the defaults (a Ros2Driver's
    with ``ros2``)."""
    d = scenario.driver
    if isinstance(d, RosDriver) and isinstance(d, Ros2Driver) == ros2:
        return d
    if isinstance(d, FciDriver) and not ros2:
        return d.ros
    return Ros2Driver() if ros2 else RosDriver()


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
    parser.add_argument("--robot", choices=("realistic", "ideal"), default="realistic",
                        help="the sim robot's drives (limiter and lag; the default) or the "
                             "ideal robot (the command at once)")
    parser.add_argument("--ros2", action="store_true",
                        help="over ROS 2 (rclpy; the scenario's !Ros2Driver topics and QoS)")
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario, overrides=args.set)
    if args.seed is not None:
        scenario = dc.replace(scenario, random_seed=args.seed)
    scenario = draw_statics(scenario)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node = FakeRobot(scenario, rate_hz=args.rate, mocap_rate_hz=args.mocap_rate, ros2=args.ros2,
                     robot=args.robot)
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
