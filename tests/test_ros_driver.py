"""The ROS station against real ROS: a real rosmaster, rospy's transport, and the fake
robot node (sewb_drake.drivers.fake_robot) as a separate process standing in for the robot
and motion capture. Commands are also watched by a probe subscriber in this process.

The master is the one at ROS_MASTER_URI when it answers (CI starts one), else one that the
``ros_master`` fixture starts on a free loopback port. Without rospy or rosmaster the
tests skip, saying what to install. Waits poll for a condition with generous timeouts.
"""

import csv
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource
from ros_rig import EXP1, ROOT, FakeRobotProcess, wait_for

from sewb_drake.app.hardware_run import HardwareMonitor, run_hardware
from sewb_drake.drivers.ros_link import ROS_PACKAGES, ensure_node
from sewb_drake.drivers.ros_messages import wrap_angle
from sewb_drake.drivers.ros_station import DRIVER_STATUS_FIELDS, make_ros_station, ros_link_of
from sewb_drake.scene.scenario import draw_start_pose, load_scenario

# rospy 1.15 still calls threading.Condition.notifyAll
pytestmark = pytest.mark.filterwarnings("ignore:notifyAll:DeprecationWarning")
ROS = "{driver: !RosDriver {}, controller: {rate_hz: 100}}"


def _master_online() -> bool:
    import rosgraph

    return bool(os.environ.get("ROS_MASTER_URI")) and rosgraph.is_master_online()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ros_master(tmp_path_factory):
    """A reachable ROS master: the environment's, or our own on a free loopback port."""
    try:
        import rosgraph  # noqa: F401
        import rospy  # noqa: F401
    except ImportError as e:
        pytest.skip(f"rospy is not importable ({e}): apt-get install {ROS_PACKAGES} "
                    "(.ci/run does) and `make test` (its .pth makes them importable)")
    os.environ.setdefault("ROS_LOG_DIR", str(tmp_path_factory.mktemp("ros_log")))
    if not (os.environ.get("ROS_IP") or os.environ.get("ROS_HOSTNAME")):
        os.environ["ROS_IP"] = "127.0.0.1"
    if _master_online():
        yield os.environ["ROS_MASTER_URI"]
        return
    rosmaster = shutil.which("rosmaster")
    if rosmaster is None:
        pytest.skip("no ROS master at ROS_MASTER_URI and no rosmaster to start: "
                    "apt-get install python3-rosmaster")
    port = _free_port()
    os.environ["ROS_MASTER_URI"] = f"http://127.0.0.1:{port}"
    proc = subprocess.Popen([rosmaster, "--core", "-p", str(port)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
    try:
        wait_for(_master_online, 30.0, f"rosmaster on port {port}", poll_s=0.1)
        yield os.environ["ROS_MASTER_URI"]
    finally:
        proc.terminate()
        proc.wait(timeout=10)


class Probe:
    """Records every Twist and arm command seen on the command topics (this process)."""

    def __init__(self, driver):
        import rospy
        from geometry_msgs.msg import Twist
        from std_msgs.msg import Float64MultiArray

        ensure_node("sewb_test")
        self._lock = threading.Lock()
        self.base: list[tuple[float, float, float]] = []  # (time.time(), v, omega)
        self.arm: list[tuple[float, np.ndarray]] = []
        self._subs = [
            rospy.Subscriber(driver.base_command_topic, Twist, self._on_twist, queue_size=100),
            rospy.Subscriber(driver.arm_command_topic, Float64MultiArray, self._on_arm,
                             queue_size=100)]

    def _on_twist(self, m):
        with self._lock:
            self.base.append((time.time(), m.linear.x, m.angular.z))

    def _on_arm(self, m):
        with self._lock:
            self.arm.append((time.time(), np.asarray(m.data)))

    def twists(self) -> np.ndarray:
        with self._lock:
            return np.array(self.base).reshape(-1, 3)

    def connected(self) -> bool:
        return all(s.get_num_connections() > 0 for s in self._subs)

    def close(self):
        for s in self._subs:
            s.unregister()


@pytest.fixture
def fake_robot(ros_master, tmp_path):
    robots = []

    def start(overrides: str = ROS) -> FakeRobotProcess:
        robots.append(FakeRobotProcess(tmp_path, overrides, ()))
        return robots[-1]

    yield start
    for r in robots:
        r.kill()


def _station_loop(scenario, u: np.ndarray):
    """The ROS station commanded by a constant u (no controller): (simulator, link)."""
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", make_ros_station(scenario, scenario.driver,
                                                                 hardware=True))
    source = builder.AddSystem(ConstantVectorSource(u))
    builder.Connect(source.get_output_port(), station.GetInputPort("mm.velocity_commanded"))
    simulator = Simulator(builder.Build())
    simulator.set_target_realtime_rate(1.0)
    simulator.Initialize()
    return simulator, ros_link_of(station)


def test_exp1_closes_the_loop_through_ros(fake_robot, tmp_path):
    """Exp 1 for 6 s real time: the commands arrive at 100 Hz, the base heads for the first
    target, and the fake robot's true distance to every obstacle stays positive."""
    robot = fake_robot()
    scenario = load_scenario(EXP1, overrides=ROS)
    metrics = run_hardware(scenario, tmp_path / "run", duration_s=6.0, hardware=True)
    record = robot.finish()

    assert metrics["stopped_by"] == "end" and metrics["run_s"] == pytest.approx(6.0)
    assert metrics["host"]["cpus"] >= 1  # what the tick times were measured on
    driver = metrics["driver"]
    sent = driver["commands_sent"]
    assert sent == pytest.approx(600, abs=2)  # one per 10 ms of simulated (= real) time
    t = record["twist_t"]
    run = t[: len(t) - driver["stop_zero_commands"]]  # the stop's zeros come last
    assert len(run) >= 0.97 * sent  # delivered (queue_size 1 may drop one under load)
    assert (len(run) - 1) / (run[-1] - run[0]) == pytest.approx(100.0, rel=0.1)
    assert len(record["arm_t"]) == pytest.approx(len(t), rel=0.03)
    # a loaded machine may stall the loop a few times (each stall > 20 ms trips the watchdog)
    assert driver["watchdog_trips"] <= 5

    target = np.array(scenario.task.targets[0][:2])
    start, end = record["q"][0, :2], record["q"][-1, :2]
    assert np.linalg.norm(target - start) - np.linalg.norm(target - end) > 1.5  # [m] in 6 s
    assert float(record["true_min_distance_m"]) > 0.0
    assert np.all(record["twist"][-1] == 0) and np.all(record["arm"][-1] == 0)

    written = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert written["min_distance_measured_obstacles_m"] > 0
    assert written["monitor_distances"] == "analytic"  # the closed forms in the loop
    assert written["driver"]["command_rate_hz"] == pytest.approx(100.0, rel=0.1)
    with open(tmp_path / "run" / "log.csv", newline="") as f:
        table = list(csv.reader(f))
    assert table[0] == HardwareMonitor.columns(len(scenario.obstacles), DRIVER_STATUS_FIELDS)
    assert len(table) > 250 and all(len(row) == len(table[0]) for row in table[1:])  # 50 Hz
    unix = np.array([float(row[1]) for row in table[1:]])
    assert abs(unix[0] - record["twist_t"][0]) < 5.0 and np.all(np.diff(unix) > 0)


@pytest.mark.parametrize("driver", [
    "{base_source: odometry, odom_in_world: [1.0, -2.0, 0.5]}",
    "{base_source: mocap, mocap_frame_id: world}",
], ids=["odometry", "mocap"])
def test_measured_state_is_the_robots_state(fake_robot, driver):
    """Both base sources give the fake robot's pose in W, the arm its joints, the balls
    their scripted start (the fake robot is not commanded: it stays at q0)."""
    overrides = f"{{driver: !RosDriver {driver}}}"
    fake_robot(overrides)
    scenario = load_scenario(EXP1, overrides=overrides)
    station = make_ros_station(scenario, scenario.driver, hardware=True)
    try:
        context = station.CreateDefaultContext()
        state = station.GetOutputPort("mm.state_measured").Eval(context)
        q0 = draw_start_pose(scenario)
        assert np.allclose(state[[0, 1, *range(3, 10)]], q0[[0, 1, *range(3, 10)]], atol=1e-9)
        assert abs(wrap_angle(state[2] - q0[2])) < 1e-9  # yaw from a quaternion: (-pi, pi]
        assert np.allclose(state[10:], 0.0)
        obstacles = wait_for(lambda: _fresh_obstacles(station), 10.0, "both obstacles seen")
        assert np.allclose(np.reshape(obstacles, (-1, 3)),
                           [o.motion.position_at(0.0) for o in scenario.obstacles])
    finally:
        ros_link_of(station).close()


def _fresh_obstacles(station):
    context = station.CreateDefaultContext()  # a new context: a new snapshot
    p = np.asarray(station.GetOutputPort("obstacles.measured").Eval(context))
    return p.tolist() if np.all(np.isfinite(p)) else None


def test_watchdog_zeroes_the_command_when_the_loop_stalls(fake_robot):
    fake_robot()
    scenario = load_scenario(EXP1, overrides=ROS)
    probe = Probe(scenario.driver)
    u = np.array([0.2, 0.0, *[0.0] * 7])
    simulator, link = _station_loop(scenario, u)
    try:
        wait_for(probe.connected, 30.0, "the probe's connections")
        link.start()
        simulator.AdvanceTo(1.0)
        assert np.any(np.isclose(probe.twists()[:, 1], 0.2))
        # a hiccup of the paced loop beyond 20 ms on a busy machine trips it too: count
        # from here
        trips_before = link.sender.counters.watchdog_trips
        stalled_at = time.time()  # the diagram is no longer stepped from here
        zero = wait_for(lambda: [r for r in probe.twists() if r[0] > stalled_at and r[1] == 0.0],
                     10.0, "a zero command after the stall")[0]
        timeout = scenario.driver.watchdog_timeout_s
        assert zero[0] - stalled_at < timeout + 0.5  # 20 ms, plus a busy machine's latency
        assert link.sender.counters.watchdog_trips == trips_before + 1  # once per stall
        simulator.ResetStatistics()  # pace from now on, rather than catch up on the stall
        resumed_at = time.time()
        simulator.AdvanceTo(2.0)  # ticking again: the command ramps back up
        again = probe.twists()
        assert np.any(np.isclose(again[again[:, 0] > resumed_at, 1], 0.2))
    finally:
        link.stop()
        link.close()
        probe.close()


def test_stale_measurements_zero_the_command(fake_robot):
    robot = fake_robot()
    scenario = load_scenario(EXP1, overrides=ROS)
    probe = Probe(scenario.driver)
    simulator, link = _station_loop(scenario, np.array([0.2, 0.0, *[0.0] * 7]))
    station = simulator.get_system().GetSubsystemByName("station")
    context = station.GetMyContextFromRoot(simulator.get_context())
    try:
        wait_for(probe.connected, 30.0, "the probe's connections")
        link.start()
        simulator.AdvanceTo(0.5)
        # (not the very last Twist: once the loop stops, the watchdog's zero may follow)
        assert np.any(np.isclose(probe.twists()[:, 1], 0.2))
        robot.proc.send_signal(signal.SIGSTOP)  # the robot's driver hangs: no more state
        frozen_at = time.time()
        simulator.AdvanceTo(1.5)
        late = probe.twists()
        late = late[late[:, 0] > frozen_at + 0.5]  # well past the 0.1 s state timeout
        assert len(late) > 20 and np.all(late[:, 1] == 0.0)
        assert link.sender.counters.stale_zero_commands > 0
        assert np.all(np.isnan(station.GetOutputPort("obstacles.measured").Eval(context)))
        robot.proc.send_signal(signal.SIGCONT)
        resumed_at = time.time()
        simulator.AdvanceTo(2.5)
        again = probe.twists()
        again = again[again[:, 0] > resumed_at]
        assert np.any(np.isclose(again[:, 1], 0.2))  # fresh again: commands resume
        assert np.all(np.isfinite(station.GetOutputPort("obstacles.measured").Eval(context)))
    finally:
        robot.proc.send_signal(signal.SIGCONT)
        link.stop()
        link.close()
        probe.close()


def test_velocity_and_acceleration_limits_on_the_wire(fake_robot):
    limits = ("{driver: !RosDriver {base_v_max: 0.5, base_acceleration_max: 1.0, "
              "arm_velocity_max: [0.3, 2, 2, 2, 2, 2, 2]}, controller: {rate_hz: 100}}")
    fake_robot(limits)
    scenario = load_scenario(EXP1, overrides=limits)
    probe = Probe(scenario.driver)
    u = np.array([5.0, 0.0, -1.0, *[0.0] * 6])  # beyond the limits
    simulator, link = _station_loop(scenario, u)
    try:
        wait_for(probe.connected, 30.0, "the probe's connections")
        link.start()
        simulator.AdvanceTo(1.2)
        v = probe.twists()[:, 1]
        assert v.max() == pytest.approx(0.5)  # held at base_v_max ...
        assert np.all(v <= 0.5 + 1e-12)
        reached = int(np.argmax(v >= 0.5 - 1e-9))
        assert reached >= 40  # ... after a ramp of about 0.5 s at 1 m/s^2 (10 ms a command)
        assert np.max(np.diff(v)) <= 1.0 * 0.05  # no step bigger than 50 ms of acceleration
        wait_for(lambda: probe.arm and probe.arm[-1][1][0] == pytest.approx(-0.3), 5.0,
              "the arm command at its limit")
        c = link.sender.counters
        assert c.velocity_limited == c.commands_sent  # every tick asked too much
        assert c.velocity_limit_hits[0] == c.velocity_limit_hits[2] == c.commands_sent
        assert c.acceleration_limit_hits[0] >= 40 and c.acceleration_limited >= 40
    finally:
        link.stop()
        link.close()
        probe.close()


def test_ctrl_c_stops_the_robot_and_leaves_the_run_folder(fake_robot, tmp_path):
    robot = fake_robot()
    scenario = load_scenario(EXP1, overrides=ROS)
    probe = Probe(scenario.driver)
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sewb_drake.app.cli", "run", str(EXP1), "--set", ROS, "--hardware",
         "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL, text=True, cwd=ROOT)
    try:
        wait_for(lambda: len(probe.twists()) > 0 and np.any(probe.twists()[:, 1] != 0), 180.0,
              "the run's first non-zero commands", poll_s=0.05)
        time.sleep(1.0)  # moving
        interrupted_at = time.time()
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=120)
        assert proc.returncode == 130, output
        assert "commanding the robot" in output and "stopped (zero velocity sent)" in output
        after = probe.twists()
        after = after[after[:, 0] > interrupted_at]
        assert len(after) > 0 and np.all(after[-5:, 1:] == 0)
        record = robot.finish()
        assert np.all(record["twist"][-1] == 0) and np.all(record["arm"][-1] == 0)
        assert record["twist_t"][-1] > interrupted_at
        assert {"scenario.yaml", "log.csv", "metrics.json", "run.log"} <= {
            p.name for p in out.iterdir()}
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["stopped_by"] == "interrupt"
        assert metrics["driver"]["stop_zero_commands"] >= 1
        assert load_scenario(out / "scenario.yaml") == scenario
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
        probe.close()
