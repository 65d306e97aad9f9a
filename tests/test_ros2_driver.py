"""The ROS 2 station against real ROS 2: rclpy and Fast DDS from the ros2 extra's wheels,
the fake robot (``sewb-fake-robot --ros2``) as a separate process, a probe subscriber on
the command topics in the test's process.

Every check runs inside a private network namespace (``unshare -n``, loopback up) with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: DDS discovery multicasts on every interface
otherwise, and no test traffic may leave the machine. The ``check_*`` functions are the
tests; ``test_in_a_private_network[<check>]`` runs each of them there, in ``.venv-ros2``
(``make ros2``: the wheels cannot share an interpreter with Debian's ROS 1 packages). They
skip, saying why, without root, ``unshare``, ``ip`` or ``.venv-ros2``.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from ros_rig import EXP1, ROOT, FakeRobotProcess, wait_for

ROS2 = "{driver: !Ros2Driver {}, controller: {rate_hz: 100}}"
VENV_PYTHON = ROOT / ".venv-ros2" / "bin" / "python"
INNER = os.environ.get("SEWB_ROS2_INNER") == "1"
CHECKS = ["exp1_closes_the_loop", "watchdog_on_a_stalled_loop", "stale_measurements",
          "limits_on_the_wire", "ctrl_c_stops_the_robot", "qos_mismatch_is_named",
          "nan_message_is_dropped", "twist_unstamped"]


def _why_not() -> str | None:
    if os.geteuid() != 0:
        return "needs root for unshare -n (a private network namespace)"
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            return f"needs {tool} (util-linux, iproute2)"
    if not VENV_PYTHON.exists():
        return "needs .venv-ros2 with the ros2 extra (make ros2)"
    return None


@pytest.mark.parametrize("check", CHECKS)
def test_in_a_private_network(check, tmp_path):
    if INNER:
        pytest.skip("the outer run's")
    why = _why_not()
    if why:
        pytest.skip(why)
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "_ROS_WHEELS_BOOTSTRAP_COMPLETE", "LD_LIBRARY_PATH")
           and not k.startswith("ROS_")}
    env.update(SEWB_ROS2_INNER="1", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_DOMAIN_ID="0", ROS_LOG_DIR=str(tmp_path / "ros_log"))
    inner = (f"ip link set lo up && exec {VENV_PYTHON} -m pytest {Path(__file__)} -x "
             f"-p no:cacheprovider -o python_functions=check_* -k {check} "
             f"--basetemp={tmp_path / 'inner'}")
    proc = subprocess.run(["unshare", "-n", "bash", "-c", inner], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0 and " passed" in proc.stdout, proc.stdout + proc.stderr


# -- the checks (in the namespace, in .venv-ros2) -----------------------------------------


class Probe:
    """Records every base and arm command on the command topics (its own node)."""

    def __init__(self, driver):
        from sewb_drake.drivers.ros2_transport import RclpyTransport
        from sewb_drake.scene.ros2_driver import Ros2Qos

        self._lock = threading.Lock()
        self.base: list[tuple[float, float, float]] = []  # (time.time(), v, omega)
        self.arm: list[tuple[float, np.ndarray]] = []
        self._stamped = driver.base_command_type == "TwistStamped"
        heard = Ros2Qos("reliable", depth=100)
        self.t = RclpyTransport(driver, groups={"command": heard}, node_name="probe")
        self.t.subscribe(driver.base_command_topic, driver.base_command_type, self._on_twist,
                         "command")
        self.t.subscribe(driver.arm_command_topic, "Float64MultiArray", self._on_arm, "command")
        self._topics = (driver.base_command_topic, driver.arm_command_topic)

    def _on_twist(self, m):
        m = m.twist if self._stamped else m
        with self._lock:
            self.base.append((time.time(), m.linear.x, m.angular.z))

    def _on_arm(self, m):
        with self._lock:
            self.arm.append((time.time(), np.asarray(m.data)))

    def twists(self) -> np.ndarray:
        with self._lock:
            return np.array(self.base).reshape(-1, 3)

    def connected(self, link=None) -> bool:
        """The probe sees both command publishers, and (given the station's ``link``)
        they see it and the fake robot: DDS has matched both ends."""
        if not all(self.t.node.count_publishers(t) > 0 for t in self._topics):
            return False
        if link is None:
            return True
        t = link.transport
        return all(t.subscribers(p) >= 2 for p in (link._base_pub, link._arm_pub))

    def close(self):
        self.t.close()


@pytest.fixture
def fake_robot(tmp_path):
    robots = []

    def start(overrides: str = ROS2) -> FakeRobotProcess:
        robots.append(FakeRobotProcess(tmp_path, overrides, ("--ros2",)))
        return robots[-1]

    yield start
    for r in robots:
        r.kill()


def _station_loop(scenario, u: np.ndarray):
    """The ROS 2 station commanded by a constant u (no controller): (simulator, link)."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from sewb_drake.drivers.ros_station import make_ros_station, ros_link_of

    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", make_ros_station(scenario, scenario.driver,
                                                                 hardware=True))
    source = builder.AddSystem(ConstantVectorSource(u))
    builder.Connect(source.get_output_port(), station.GetInputPort("mm.velocity_commanded"))
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    return simulator, ros_link_of(station)


def _advance(simulator, t_end: float, step_s: float = 0.01) -> None:
    """Advances to ``t_end`` [s] in real time, a tick at a time. Behind real time (a busy
    host), it paces from there on rather than catching up: a burst of ticks would be a
    burst of commands a wall-clock millisecond apart, which the limiter holds back."""
    context = simulator.get_context()
    wall, t0 = time.monotonic(), context.get_time()
    while context.get_time() < t_end - 1e-9:
        t = min(context.get_time() + step_s, t_end)
        simulator.AdvanceTo(t)
        ahead = (t - t0) - (time.monotonic() - wall)
        if ahead > 0:
            time.sleep(ahead)
        elif ahead < -2 * step_s:
            wall, t0 = time.monotonic(), t


def _load(overrides: str = ROS2):
    from sewb_drake.scene.scenario import load_scenario

    return load_scenario(EXP1, overrides=overrides)


def check_exp1_closes_the_loop(fake_robot, tmp_path):
    """Exp 1 for 5 s real time over ROS 2: the commands arrive at 100 Hz, the base heads
    for the first target, the fake robot's true distance stays positive."""
    from sewb_drake.app.hardware_run import run_hardware

    robot = fake_robot()
    scenario = _load()
    metrics = run_hardware(scenario, tmp_path / "run", duration_s=5.0, hardware=True)
    record = robot.finish()
    assert metrics["stopped_by"] == "end"
    driver = metrics["driver"]
    sent = driver["commands_sent"]
    assert sent == pytest.approx(500, abs=3)
    t = record["twist_t"]
    assert len(t) >= 0.97 * sent  # reliable QoS: delivered
    run = t[: len(t) - driver["stop_zero_commands"]]
    assert (len(run) - 1) / (run[-1] - run[0]) == pytest.approx(100.0, rel=0.1)
    assert driver["watchdog_trips"] <= 10  # a loaded host's stalls beyond 20 ms trip it
    target = np.array(scenario.task.targets[0][:2])
    start, end = record["q"][0, :2], record["q"][-1, :2]
    assert np.linalg.norm(target - start) - np.linalg.norm(target - end) > 1.0  # [m] in 5 s
    assert float(record["true_min_distance_m"]) > 0.0
    assert np.all(record["twist"][-1] == 0) and np.all(record["arm"][-1] == 0)
    written = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert written["driver"]["command_rate_hz"] == pytest.approx(100.0, rel=0.1)
    latency = np.asarray(record["command_latency_s"])
    assert len(latency) > 100 and np.median(latency) < 0.02  # stamped at send, on loopback


def check_watchdog_on_a_stalled_loop(fake_robot):
    fake_robot()
    scenario = _load()
    probe = Probe(scenario.driver)
    simulator, link = _station_loop(scenario, np.array([0.2, 0.0, *[0.0] * 7]))
    try:
        wait_for(lambda: probe.connected(link), 30.0, "the probe's connections")
        time.sleep(0.2)  # matched in the graph: the data path follows
        link.start()
        _advance(simulator, 1.0)
        assert np.any(np.isclose(probe.twists()[:, 1], 0.2))
        trips_before = link.sender.counters.watchdog_trips
        stalled_at = time.time()  # the diagram is no longer stepped from here
        zero = wait_for(lambda: [r for r in probe.twists() if r[0] > stalled_at and r[1] == 0.0],
                     10.0, "a zero command after the stall")[0]
        assert zero[0] - stalled_at < scenario.driver.watchdog_timeout_s + 0.5
        assert link.sender.counters.watchdog_trips == trips_before + 1
        resumed_at = time.time()
        _advance(simulator, 2.0)
        again = probe.twists()
        assert np.any(np.isclose(again[again[:, 0] > resumed_at, 1], 0.2))
    finally:
        link.stop()
        link.close()
        probe.close()


def check_stale_measurements(fake_robot):
    robot = fake_robot()
    scenario = _load()
    probe = Probe(scenario.driver)
    simulator, link = _station_loop(scenario, np.array([0.2, 0.0, *[0.0] * 7]))
    station = simulator.get_system().GetSubsystemByName("station")
    context = station.GetMyContextFromRoot(simulator.get_context())
    try:
        wait_for(lambda: probe.connected(link), 30.0, "the probe's connections")
        time.sleep(0.2)  # matched in the graph: the data path follows
        link.start()
        _advance(simulator, 0.5)
        assert np.any(np.isclose(probe.twists()[:, 1], 0.2))
        robot.proc.send_signal(signal.SIGSTOP)  # the robot's driver hangs: no more state
        sent_before = link.sender.counters.commands_sent
        _advance(simulator, 1.5)
        # every command sent since (one a tick, 100), as they arrive: the last 50 are
        # zeros (the state is older than state_timeout_s, 0.1 s, by then)
        sent = link.sender.counters.commands_sent
        wait_for(lambda: len(probe.twists()) >= sent - 2, 10.0, "the commands sent so far")
        assert sent - sent_before >= 90
        late = probe.twists()[-40:]  # the last 0.4 s
        assert np.all(late[:, 1] == 0.0)
        assert link.sender.counters.stale_zero_commands >= 40
        assert np.all(np.isnan(station.GetOutputPort("obstacles.measured").Eval(context)))
        robot.proc.send_signal(signal.SIGCONT)
        resumed = len(probe.twists())
        _advance(simulator, 2.5)
        wait_for(lambda: np.any(np.isclose(probe.twists()[resumed:, 1], 0.2)), 10.0,
              "commands again once the state is fresh")
    finally:
        robot.proc.send_signal(signal.SIGCONT)
        link.stop()
        link.close()
        probe.close()


def check_limits_on_the_wire(fake_robot):
    limits = ("{driver: !Ros2Driver {base_v_max: 0.5, base_acceleration_max: 1.0, "
              "arm_velocity_max: [0.3, 2, 2, 2, 2, 2, 2]}, controller: {rate_hz: 100}}")
    fake_robot(limits)
    scenario = _load(limits)
    probe = Probe(scenario.driver)
    simulator, link = _station_loop(scenario, np.array([5.0, 0.0, -1.0, *[0.0] * 6]))
    try:
        wait_for(lambda: probe.connected(link), 30.0, "the probe's connections")
        time.sleep(0.2)  # matched in the graph: the data path follows
        link.start()
        _advance(simulator, 1.2)
        sent = link.sender.counters.commands_sent
        wait_for(lambda: len(probe.twists()) >= sent, 10.0, "every command sent")
        v = probe.twists()[:, 1]
        assert v.max() == pytest.approx(0.5) and np.all(v <= 0.5 + 1e-12)
        assert int(np.argmax(v >= 0.5 - 1e-9)) >= 40  # a ramp of 0.5 s at 1 m/s^2
        assert np.max(np.diff(v)) <= 1.0 * 0.05
        wait_for(lambda: probe.arm and probe.arm[-1][1][0] == pytest.approx(-0.3), 5.0,
              "the arm command at its limit")
        c = link.sender.counters
        assert c.velocity_limited == c.commands_sent
    finally:
        link.stop()
        link.close()
        probe.close()


def check_ctrl_c_stops_the_robot(fake_robot, tmp_path):
    from sewb_drake.scene.scenario import load_scenario

    robot = fake_robot()
    scenario = _load()
    probe = Probe(scenario.driver)
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sewb_drake.app.cli", "run", str(EXP1), "--set", ROS2,
         "--hardware", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL, text=True, cwd=ROOT)
    try:
        wait_for(lambda: len(probe.twists()) > 0 and np.any(probe.twists()[:, 1] != 0), 180.0,
              "the run's first non-zero commands", poll_s=0.05)
        time.sleep(1.0)
        interrupted_at = time.time()
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=120)
        assert proc.returncode == 130, output
        assert "stopped (zero velocity sent)" in output
        after = probe.twists()
        after = after[after[:, 0] > interrupted_at]
        assert len(after) > 0 and np.all(after[-5:, 1:] == 0)
        record = robot.finish()
        assert np.all(record["twist"][-1] == 0) and np.all(record["arm"][-1] == 0)
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["stopped_by"] == "interrupt"
        assert load_scenario(out / "scenario.yaml") == scenario
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
        probe.close()


def check_qos_mismatch_is_named(fake_robot):
    """A station asking reliable motion capture of best-effort publishers (the fake
    robot's, as mocap clients publish) is refused with one line naming the topic and both
    profiles, not left waiting for poses that never come."""
    from sewb_drake.drivers.ros_link import RosConnectionError
    from sewb_drake.drivers.ros_station import make_ros_station

    fake_robot()
    strict = "{driver: !Ros2Driver {mocap_qos: {reliability: reliable}}}"
    scenario = _load(strict)
    started = time.monotonic()
    with pytest.raises(RosConnectionError) as e:
        make_ros_station(scenario, scenario.driver, hardware=True)
    message = str(e.value)
    assert "\n" not in message and "incompatible QoS (RELIABILITY)" in message
    assert "/mocap/" in message
    assert "this subscription requests reliable, volatile, depth 1" in message
    assert "the publisher offers best_effort" in message
    assert time.monotonic() - started < scenario.driver.connect_timeout_s


def check_nan_message_is_dropped(fake_robot):
    """A joint state with a NaN is dropped and counted; the measured state stays the last
    good one, and the command sent stays finite."""
    from sewb_drake.drivers.ros2_transport import RclpyTransport
    from sewb_drake.drivers.ros_station import make_ros_station, ros_link_of
    from sewb_drake.scene.ros2_driver import Ros2Qos

    robot = fake_robot()
    scenario = _load()
    station = make_ros_station(scenario, scenario.driver, hardware=True)
    link = ros_link_of(station)
    robot.proc.send_signal(signal.SIGSTOP)  # only the bad publisher talks from here
    bad = RclpyTransport(scenario.driver, groups={"state": Ros2Qos("reliable", depth=10)},
                         node_name="bad_driver")
    try:
        pub = bad.publisher(scenario.driver.joint_state_topic, "JointState", "state")
        wait_for(lambda: bad.subscribers(pub) > 0, 10.0, "the station's subscription")
        before = link.cache.counts.rejected
        msg = bad.stamp(bad.message("JointState"), "")
        msg.name = list(scenario.driver.arm_joint_names)
        msg.position = [0.0, float("nan"), 0.0, -1.0, 0.0, 1.0, 0.0]
        msg.velocity = [0.0] * 7
        for _ in range(5):
            pub.publish(msg)
            time.sleep(0.02)
        wait_for(lambda: link.cache.counts.rejected > before, 5.0, "the NaN message dropped")
        assert "not finite" in link.cache.counts.last_rejection or "nan" in \
            link.cache.counts.last_rejection.lower()
        state = station.GetOutputPort("mm.state_measured").Eval(station.CreateDefaultContext())
        assert np.all(np.isfinite(state))
    finally:
        robot.proc.send_signal(signal.SIGCONT)
        bad.close()
        link.close()


def check_twist_unstamped(fake_robot):
    """``base_command_type: Twist`` publishes plain Twists the fake robot takes."""
    overrides = "{driver: !Ros2Driver {base_command_type: Twist}, controller: {rate_hz: 100}}"
    robot = fake_robot(overrides)
    scenario = _load(overrides)
    simulator, link = _station_loop(scenario, np.array([0.2, 0.0, *[0.0] * 7]))
    try:
        link.start()
        _advance(simulator, 1.0)
    finally:
        link.stop()
        link.close()
    record = robot.finish()
    assert np.any(np.isclose(record["twist"][:, 0], 0.2))
