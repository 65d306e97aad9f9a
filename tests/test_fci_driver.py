"""The FCI driver: its pure pieces, its config, and the arm against a real FCI peer.

The peer is franka-sim (its own venv, ``.venv-franka-sim``, made by ``make``), a server
speaking libfranka's wire protocol, with the local model ``models/fr3_sim.xml``. It binds
0.0.0.0, so each server case runs inside a private network namespace (``unshare -n``,
loopback up) holding the server and the client (``tests/fci_client.py``), and the
namespace ends with the case. The server enforces the FCI's motion limits
(``--enforce-motion-limits``): a discontinuity the driver let through would abort the
motion. Its lost-cycle rule (``--enforce-comm-constraints``) is left off: on a loaded
2-core CI machine the Python loop can miss 20 cycles in a row without any fault of the
driver's logic.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from sewb_drake.drivers.base_source import FixedBase
from sewb_drake.drivers.fci_arm import (
    ArmState,
    ArmStatus,
    CommandSchedule,
    FciArm,
    VelocityShaper,
    position_velocity_bounds,
)
from sewb_drake.drivers.fci_station import FciStation, make_base_source, make_fci_station
from sewb_drake.drivers.ros_link import RosConnectionError
from sewb_drake.errors import HardwareNotEnabled, ScenarioError
from sewb_drake.scene.fci_driver import FciDriver, validate_fci_driver
from sewb_drake.scene.ros_driver import MocapObstacle as RosMocapObstacle
from sewb_drake.scene.ros_driver import RosDriver
from sewb_drake.scene.scenario import Scenario, SimDriver, dump_scenario, load_scenario
from sewb_drake.sim.station import MakeStation

ROOT = Path(__file__).resolve().parent.parent
SIM_SERVER = Path(os.environ.get("FRANKA_SIM_SERVER",
                                 ROOT / ".venv-franka-sim" / "bin" / "run-franka-sim-server"))
SIM_MODEL = ROOT / "models" / "fr3_sim.xml"
EXP1 = ROOT / "diagrams" / "exp1_dynamic.yaml"
CASE_TIMEOUT_S = 240.0  # one server case, start to end, on a loaded machine [s]

DT = 0.001
V_MAX = np.array([1.0] * 7)
A_MAX = np.array([5.0] * 7)
J_MAX = np.array([1000.0] * 7)


# -- pure pieces ------------------------------------------------------------------------

def _run_shaper(targets: np.ndarray) -> tuple[VelocityShaper, np.ndarray]:
    shaper = VelocityShaper(v_max=V_MAX, a_max=A_MAX, j_max=J_MAX, dt=DT)
    return shaper, np.array([shaper.step(t) for t in targets])


def test_shaper_keeps_velocity_acceleration_and_jerk_within_limits():
    rng = np.random.default_rng(0)
    # Steps between random targets, some beyond v_max, held 50-300 cycles each.
    targets = np.concatenate([np.tile(rng.uniform(-2, 2, 7), (rng.integers(50, 300), 1))
                              for _ in range(40)])
    shaper, sent = _run_shaper(targets)
    velocity = np.vstack([np.zeros(7), sent])
    accel = np.diff(velocity, axis=0) / DT
    jerk = np.diff(np.vstack([np.zeros(7), accel]), axis=0) / DT
    assert np.all(np.abs(sent) <= V_MAX + 1e-12)
    assert np.all(np.abs(accel) <= A_MAX * (1 + 1e-9))
    assert np.all(np.abs(jerk) <= J_MAX * (1 + 1e-6))
    assert shaper.counters.velocity_clamped > 0 and shaper.counters.acceleration_limited > 0


def test_shaper_reaches_a_held_target_and_counts_only_while_shaping():
    target = np.array([0.5, -0.3, 0, 0, 0.2, 0, 0])
    shaper, sent = _run_shaper(np.tile(target, (1000, 1)))
    # 0.5 rad/s at 5 rad/s^2 with a 5 ms jerk phase: about 0.105 s.
    np.testing.assert_allclose(sent[-1], target, atol=1e-9)
    assert shaper.counters.acceleration_limited < 200
    assert shaper.counters.velocity_clamped == 0


def test_shaper_turns_a_nonfinite_target_into_a_ramp_to_zero():
    targets = np.tile(np.full(7, 0.4), (300, 1))
    targets = np.vstack([targets, np.tile(np.full(7, np.nan), (300, 1))])
    shaper, sent = _run_shaper(targets)
    assert np.all(np.isfinite(sent))
    assert np.all(np.abs(np.diff(sent, axis=0)) <= A_MAX * DT * (1 + 1e-9))
    np.testing.assert_allclose(sent[-1], 0.0, atol=1e-9)
    assert shaper.counters.nonfinite_targets == 300
    assert shaper.at_rest()


def test_position_bounds_allow_braking_before_the_limits():
    lower, upper, decel = np.full(7, -1.0), np.full(7, 1.0), np.full(7, 2.0)
    q = np.array([0.0, 0.5, 0.99, 1.2, -0.5, -1.0, -1.5])
    down, up = position_velocity_bounds(q, lower, upper, decel)
    np.testing.assert_allclose(up, np.sqrt(4.0 * np.maximum(1.0 - q, 0.0)))
    np.testing.assert_allclose(down, -np.sqrt(4.0 * np.maximum(q + 1.0, 0.0)))
    assert up[3] == 0.0 and down[6] == 0.0  # beyond a limit: only back inside


def test_position_guard_stops_a_joint_short_of_its_limit():
    shaper = VelocityShaper(v_max=V_MAX, a_max=A_MAX, j_max=J_MAX, dt=DT)
    lower, upper = np.full(7, -0.5), np.full(7, 0.5)
    q, q_max = np.zeros(7), np.zeros(7)
    for _ in range(3000):  # push every joint at 1 rad/s for 3 s
        q += shaper.step(np.full(7, 1.0), position_velocity_bounds(q, lower, upper,
                                                                   0.5 * A_MAX)) * DT
        q_max = np.maximum(q_max, q)
    assert np.all(q_max <= 0.5 + 1e-3) and np.all(q > 0.49)
    assert shaper.counters.position_limited > 0


def test_schedule_holds_the_command_and_the_watchdog_zeroes_after_missed_ticks():
    schedule = CommandSchedule(controller_period_s=0.002, missed_ticks=2,
                               interpolation="hold")
    u = np.arange(1.0, 8.0)
    assert schedule.stale(0.0)  # no command yet: zero
    np.testing.assert_array_equal(schedule.target(0.0), 0.0)
    schedule.post(u, now=0.0)
    np.testing.assert_array_equal(schedule.target(0.0035), u)  # held between ticks
    for now in (0.0041, 0.005, 0.1):  # two ticks missed: zero, one trip per stall
        np.testing.assert_array_equal(schedule.target(now), 0.0)
    assert schedule.watchdog_trips == 1
    schedule.post(2 * u, now=0.2)
    np.testing.assert_array_equal(schedule.target(0.201), 2 * u)
    schedule.target(0.3)
    assert schedule.watchdog_trips == 2


def test_schedule_ramps_linearly_over_one_controller_period():
    schedule = CommandSchedule(controller_period_s=0.01, missed_ticks=2,
                               interpolation="ramp")
    a, b = np.zeros(7), np.full(7, 1.0)
    schedule.post(a, now=0.0)
    schedule.post(b, now=0.01)
    np.testing.assert_allclose(schedule.target(0.01), a)
    np.testing.assert_allclose(schedule.target(0.0125), 0.25 * b)
    np.testing.assert_allclose(schedule.target(0.02), b)
    np.testing.assert_allclose(schedule.target(0.029), b)  # held once the ramp ends


class _FakeFranka:
    """Just what FciArm._motion uses of pylibfranka: a control whose readOnce hands out a
    robot state and the period since the last one, from a list, then raises as libfranka
    does when a motion ends in an error; every JointVelocities written is kept."""

    class ControllerMode:
        JointImpedance, CartesianImpedance = "joint", "cartesian"

    class JointVelocities(list):
        motion_finished = False

    class _Period:
        def __init__(self, s):
            self.s = s

        def to_sec(self):
            return self.s

    def __init__(self, periods_s):
        self.periods_s = list(periods_s)
        self.written: list[list[float]] = []
        state = type("State", (), {})()
        state.q, state.dq = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785], [0.0] * 7
        state.control_command_success_rate = 1.0
        self.state = state

    def start_joint_velocity_control(self, mode):
        return self

    def readOnce(self):
        if not self.periods_s:
            raise RuntimeError("the fake's motion ends here")
        return self.state, self._Period(self.periods_s.pop(0))

    def writeOnce(self, command):
        self.written.append(list(command))


def test_a_late_robot_state_zeroes_the_arms_target_cycle_by_cycle():
    """FciArm's 1 kHz loop against a fake libfranka: while the robot state comes later
    than state_timeout_s the target is zero, so the arm ramps down (within its limits) and
    each late cycle is counted; on time again, it ramps back up to the held command."""
    driver = FciDriver(state_timeout_s=0.01)
    arm = FciArm(driver=driver, controller_period_s=10.0)  # no watchdog within the test
    arm.post_command(np.full(7, 0.5))
    on_time, late = [0.001] * 600, [0.011] * 600
    franka = _FakeFranka(on_time + late + on_time)
    arm._motion(franka, franka)
    sent = np.array(franka.written)
    assert len(sent) == 1800 and arm.stale_state_cycles == 600
    assert np.allclose(sent[599], 0.5)  # the command reached on time
    assert np.all(np.diff(sent[600:1200, 0]) <= 1e-12)  # late: only down
    assert np.allclose(sent[1199], 0.0)  # and at rest
    assert np.allclose(sent[-1], 0.5)  # on time again: back to the command
    assert arm.status() == ArmStatus.ERROR  # the fake's end, as a libfranka error


def test_fixed_base_reports_its_pose_and_sees_no_obstacle():
    base = FixedBase(pose=[1.0, 2.0, 0.5], num_obstacles=2)
    reading = base.read()
    np.testing.assert_array_equal(reading.pose, [1.0, 2.0, 0.5])
    np.testing.assert_array_equal(reading.velocity, 0.0)
    assert reading.obstacles.shape == (2, 3) and np.all(np.isnan(reading.obstacles))
    assert time.monotonic() - reading.stamp_s < 1.0
    base.command(0.0, 0.0)
    base.command(0.3, 0.0)
    assert base.dropped_commands == 1


# -- config -----------------------------------------------------------------------------

@pytest.mark.parametrize("path", sorted((ROOT / "diagrams").glob("*.yaml")))
def test_untagged_driver_in_scenario_files_is_a_sim_driver(path):
    assert isinstance(load_scenario(path).driver, SimDriver)


def test_driver_tags_load_and_round_trip():
    s = load_scenario(overrides="task: {targets: [[0.5, 0, 0.8]]}\n"
                                "driver: {time_step_s: 0.001}")
    assert isinstance(s.driver, SimDriver) and s.driver.time_step_s == 0.001
    s = load_scenario(overrides="task: {targets: [[0.5, 0, 0.8]]}\n"
                                "driver: !FciDriver {robot_ip: 10.0.0.2, realtime: ignore}")
    assert isinstance(s.driver, FciDriver)
    assert (s.driver.robot_ip, s.driver.realtime) == ("10.0.0.2", "ignore")
    dumped = dump_scenario(s)
    assert "!FciDriver" in dumped
    again = load_scenario(overrides=dumped)
    assert again.driver == s.driver


@pytest.mark.parametrize("field, value, expected", [
    ("realtime", "maybe", "'enforce' or 'ignore'"),
    ("command_interpolation", "cubic", "'hold' or 'ramp'"),
    ("watchdog_missed_ticks", 0.5, ">= 1"),
    ("state_timeout_s", 0.0005, ">= 0.002"),
    ("joint_velocity_limits", [1.0] * 6, "7 finite values > 0 [rad/s]"),
    ("joint_jerk_limits", [1.0, -1, 1, 1, 1, 1, 1], "7 finite values > 0 [rad/s^3]"),
    ("upper_torque_thresholds", [1.0] * 7, "each >= lower_torque_thresholds"),
    ("base_source", "gps", "'fixed' or 'ros'"),
    ("base_pose", [0.0, float("nan"), 0.0], "[x, y, phi] finite"),
    ("joint_position_upper", [0.0] * 7, "each > joint_position_lower + 2"),
])
def test_bad_driver_values_name_the_field_and_the_expectation(field, value, expected):
    with pytest.raises(ScenarioError) as e:
        validate_fci_driver(FciDriver(**{field: value}))
    assert f"driver.{field} = {value!r}" in str(e.value) and expected in str(e.value)


def test_ros_base_source_config_loads_and_round_trips():
    s = load_scenario(EXP1, overrides="driver: !FciDriver {base_source: ros, ros: "
                                      "{base_source: mocap, base_command_topic: /base/cmd}}")
    assert s.driver.base_source == "ros" and isinstance(s.driver.ros, RosDriver)
    assert (s.driver.ros.base_source, s.driver.ros.base_command_topic) == ("mocap", "/base/cmd")
    assert load_scenario(overrides=dump_scenario(s)).driver == s.driver


@pytest.mark.parametrize("ros, field, expected", [
    ({"base_command_topic": "cmd_vel"}, "driver.ros.base_command_topic",
     "a ROS topic name starting with '/'"),
    ({"base_source": "gps"}, "driver.ros.base_source", "'odometry' or 'mocap'"),
    ({"base_v_max": -1.0}, "driver.ros.base_v_max", "> 0"),
    ({"obstacles": [RosMocapObstacle(name="ball")]}, "driver.ros.obstacles",
     "one entry per scenario sphere (['air_ball', 'ground_ball'])"),
    ({"obstacles": [RosMocapObstacle(name="air_ball", radius=0.5),
                    RosMocapObstacle(name="ground_ball")]},
     "driver.ros.obstacles[0].radius", "0.1 (the radius of the scenario's 'air_ball')"),
])
def test_bad_ros_base_values_name_the_field_and_the_expectation(ros, field, expected):
    spheres = load_scenario(EXP1).obstacles
    with pytest.raises(ScenarioError) as e:
        validate_fci_driver(FciDriver(base_source="ros", ros=RosDriver(**ros)), spheres)
    assert str(e.value).startswith(f"{field} = ") and expected in str(e.value)


def test_ros_fields_are_not_checked_with_a_fixed_base():
    validate_fci_driver(FciDriver(ros=RosDriver(base_command_topic="bad")), ())


def test_make_base_source_dispatches_on_base_source(monkeypatch):
    spheres = load_scenario(EXP1).obstacles
    fixed = make_base_source(FciDriver(base_pose=[1.0, 0.0, 0.0]), spheres=spheres,
                             controller_period_s=0.01)
    assert isinstance(fixed, FixedBase) and fixed.read().obstacles.shape == (2, 3)
    assert fixed.metrics() == {"source": "fixed", "dropped_commands": 0}
    pytest.importorskip("rospy")
    # No master (or, when this process's node is up already, no odometry): a named refusal.
    monkeypatch.delenv("ROS_MASTER_URI", raising=False)
    driver = FciDriver(base_source="ros", ros=RosDriver(connect_timeout_s=0.5))
    with pytest.raises(RosConnectionError, match="ROS_MASTER_URI|no message on /odom"):
        make_base_source(driver, spheres=spheres, controller_period_s=0.01)


def _fci_scenario(**driver) -> Scenario:
    return Scenario(driver=FciDriver(robot_ip="127.0.0.1", realtime="ignore", **driver))


def test_fci_station_refuses_without_hardware_and_names_the_flag():
    scenario = _fci_scenario()
    with pytest.raises(HardwareNotEnabled, match="--hardware"):
        MakeStation(scenario)
    with pytest.raises(HardwareNotEnabled, match=r"^refusing to command .* --hardware"):
        make_fci_station(scenario, scenario.driver, hardware=False)


def test_sewb_run_refuses_an_fci_scenario_in_one_line(tmp_path, capsys):
    from sewb_drake.app.cli import main

    path = tmp_path / "fci.yaml"
    path.write_text("task: {targets: [[0.5, 0.0, 0.8]]}\n"
                    "driver: !FciDriver {robot_ip: 127.0.0.1, realtime: ignore}\n")
    code = main(["run", str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err[-1].startswith("sewb: error: refusing to command the Franka arm at 127.0.0.1")
    assert "--hardware" in err[-1]


def test_fci_station_has_the_station_ports():
    scenario = _fci_scenario()
    station = make_fci_station(scenario, scenario.driver, hardware=True)  # no connection yet
    sizes = {station.get_output_port(i).get_name(): station.get_output_port(i).size()
             for i in range(station.num_output_ports())}
    assert sizes == {"mm.state_measured": 20, "obstacles.measured": 0, "fci.status": 7}
    assert station.GetInputPort("mm.velocity_commanded").size() == 9


class _RecordingArm:
    """Stands in for FciArm at the station's side: a fresh state, the commands it got."""

    def __init__(self):
        self.posted, self.started = [], False
        self.shaper = VelocityShaper(v_max=V_MAX, a_max=A_MAX, j_max=J_MAX)
        self.schedule = CommandSchedule(controller_period_s=0.01, missed_ticks=2,
                                        interpolation="hold")

    def start(self):
        self.started = True

    def state(self) -> ArmState:
        return ArmState(q=np.full(7, 0.1), dq=np.zeros(7), dq_sent=np.zeros(7),
                        q_commanded=np.full(7, 0.1), stamp_s=time.monotonic(),
                        status=ArmStatus.RUNNING, message="", command_success_rate=1.0)

    def status(self) -> ArmStatus:
        return ArmStatus.RUNNING

    def post_command(self, dq, now):
        self.posted.append(np.array(dq))


class _AgingBase(FixedBase):
    """A fixed base whose readings can be made old (a stalled base/mocap source)."""

    age_s = 0.0
    commands: list = []

    def read(self):
        reading = super().read()
        return dataclasses.replace(reading, stamp_s=reading.stamp_s - self.age_s)

    def command(self, v, omega):
        self.commands.append((v, omega))


def test_station_hands_over_fresh_ticks_and_withholds_stale_ones():
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    arm, base = _RecordingArm(), _AgingBase(pose=[1.0, 2.0, 0.3], num_obstacles=1)
    base.commands = []
    builder = DiagramBuilder()
    station = builder.AddSystem(FciStation(arm=arm, base=base, num_obstacles=1,
                                           period_s=0.01, q0=np.zeros(10),
                                           state_timeout_s=0.01, base_timeout_s=0.1))
    u = np.arange(9) * 0.1
    source = builder.AddSystem(ConstantVectorSource(u))
    builder.Connect(source.get_output_port(), station.GetInputPort("mm.velocity_commanded"))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.045)  # 5 ticks (t = 0, ..., 0.04)
    assert arm.started and len(arm.posted) == 5
    np.testing.assert_allclose(arm.posted[-1], u[2:])
    assert base.commands[-1] == pytest.approx((0.0, 0.1))
    context = station.GetMyContextFromRoot(simulator.get_context())
    state = station.GetOutputPort("mm.state_measured").Eval(context)
    np.testing.assert_allclose(state[:3], [1.0, 2.0, 0.3])  # the base source's pose
    np.testing.assert_allclose(state[3:10], 0.1)  # the arm's q
    assert np.all(np.isnan(station.GetOutputPort("obstacles.measured").Eval(context)))
    base.age_s = 0.5  # the base reading goes stale: nothing more reaches the arm
    simulator.AdvanceTo(0.095)
    assert len(arm.posted) == 5 and station.withheld_ticks == 5
    assert base.commands[-1] == (0.0, 0.0)
    assert station.GetOutputPort("fci.status").Eval(context)[6] == 5


# -- against franka-sim -----------------------------------------------------------------

def _namespace_problem() -> str | None:
    try:
        r = subprocess.run(["unshare", "-n", "ip", "link", "set", "lo", "up"],
                           capture_output=True, text=True, timeout=30, stdin=subprocess.DEVNULL)
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"cannot create a network namespace (unshare -n): {e}"
    if r.returncode != 0:
        return f"cannot create a network namespace (unshare -n): {r.stderr.strip()}"
    return None


ROS_CASES = ("ros_base", "ros_ctrl_c")  # run by tests/fci_ros_client.py beside a rosmaster
ROS_PORT = 11311  # free: the namespace is new


def _ros_script(log_dir: Path) -> str:
    """Shell lines starting a rosmaster in the namespace (killed with it), or a skip."""
    rosmaster = shutil.which("rosmaster")
    if rosmaster is None:
        pytest.skip("no rosmaster to start: apt-get install python3-rosmaster")
    pytest.importorskip("rospy", reason="rospy is not importable: apt-get install "
                                        "python3-rospy (and `make test` for its .pth)")
    return f"""
export ROS_MASTER_URI=http://127.0.0.1:{ROS_PORT} ROS_IP=127.0.0.1 ROS_LOG_DIR={log_dir}
{rosmaster} --core -p {ROS_PORT} >{log_dir / 'rosmaster.log'} 2>&1 &
master=$!
for i in $(seq 600); do (: </dev/tcp/127.0.0.1/{ROS_PORT}) 2>/dev/null && break; sleep 0.1; done
"""


@functools.cache
def run_case(case: str) -> dict:
    """Runs ``tests/fci_client.py CASE`` beside a fresh franka-sim in a new namespace (a
    case of ROS_CASES: ``tests/fci_ros_client.py CASE``, a rosmaster there too)."""
    problem = _namespace_problem()
    if problem:
        pytest.skip(problem)
    if not SIM_SERVER.exists():
        pytest.fail(f"franka-sim is not installed at {SIM_SERVER}: run `make test` "
                    "(it makes .venv-franka-sim) or set FRANKA_SIM_SERVER")
    log = Path(tempfile.mkdtemp(prefix="franka-sim-")) / "server.log"
    ros = _ros_script(log.parent) if case in ROS_CASES else "master=\n"
    client = "fci_ros_client.py" if case in ROS_CASES else "fci_client.py"
    script = f"""
ip link set lo up
{ros}
FR3_MJCF={SIM_MODEL} {SIM_SERVER} --no-gripper --enforce-motion-limits >{log} 2>&1 &
sim=$!
trap 'kill $sim $master 2>/dev/null; wait $sim $master 2>/dev/null' EXIT
for i in $(seq 600); do (: </dev/tcp/127.0.0.1/1337) 2>/dev/null && break; sleep 0.1; done
{sys.executable} {ROOT / 'tests' / client} {case}
"""
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    proc = subprocess.Popen(["unshare", "-n", "bash", "-c", script], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
                            env=env, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=CASE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # the client and the server with it
        out, err = proc.communicate()
        pytest.fail(f"case {case} timed out after {CASE_TIMEOUT_S} s:\n{err[-3000:]}")
    lines = [line for line in out.splitlines() if line.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, (
        f"case {case} failed ({proc.returncode}):\n{err[-8000:]}\nserver log:\n"
        f"{log.read_text()[-3000:] if log.exists() else '(none)'}")
    return json.loads(lines[-1][len("RESULT "):])


def test_sewb_commands_move_the_arm_and_the_joints_follow_them():
    r = run_case("sewb")
    log = np.array(r["log"])
    q, q_commanded, dq, dq_sent = (log[:, 1 + 7 * k:8 + 7 * k] for k in range(4))
    moved = np.abs(q[-1] - np.array(r["q_start"]))
    assert moved.max() > 0.1, moved  # SEWB drove the arm towards its target
    # Velocities: measured vs sent at the same instant (the servo lags a few ms).
    assert np.abs(dq - dq_sent).max() < 0.1, np.abs(dq - dq_sent).max(axis=0)
    # Positions: measured vs the sent velocities integrated over the robot's cycles. On a
    # loaded machine the two clocks part: franka-sim's physics falls behind its own (it
    # logs "x real time"), and the client's 1 kHz callbacks, which count the cycles, come
    # late or merge. Measured against that integral the joints have travelled 0.7 to
    # 1.7 times as far, the same on every joint, by machine. So the check is the path's
    # shape: each joint that moves follows its commanded motion (correlation > 0.95) and
    # travels at least half as far (+ 0.02 rad); the speed itself is the velocity check's
    # above (measured against sent at the same instant).
    measured, commanded = q - q[0], q_commanded - q_commanded[0]
    travelled = np.abs(commanded).max(axis=0)
    went = np.abs(measured).max(axis=0)
    assert np.all(went >= 0.5 * travelled - 0.02), (went, travelled)
    for j in np.flatnonzero(travelled > 0.05):
        assert np.corrcoef(measured[:, j], commanded[:, j])[0, 1] > 0.95, j
    assert r["status_running"][0] in (ArmStatus.RUNNING, ArmStatus.WATCHDOG)


def test_a_stalled_controller_brings_the_arm_to_rest():
    r = run_case("sewb")
    assert r["at_rest"], r["dq_after_stall"]
    assert np.abs(r["dq_after_stall"]).max() < 1e-3
    assert r["status_after_stall"] == ArmStatus.WATCHDOG
    assert r["watchdog_trips"] >= 1
    assert r["status_closed"] == ArmStatus.STOPPED  # close(): ramp to zero, motion finished


def test_velocity_limit_clamps_and_counts_and_the_robot_accepts_the_ramps():
    r = run_case("limits")
    assert r["status_stopped"] == ArmStatus.STOPPED, r["message"]  # no libfranka error
    assert r["peak_dq"][0] <= 0.3 + 0.02, r["peak_dq"]
    assert r["peak_dq"][0] > 0.25, r["peak_dq"]
    assert r["velocity_clamped"] > 0 and r["acceleration_limited"] > 0
    assert np.abs(r["final_dq"]).max() < 0.01


def test_position_guard_with_the_fr3_limits_stops_short_of_the_robot_reflex():
    r = run_case("guard")
    assert r["status_pushing"] != ArmStatus.ERROR, r["message"]
    assert r["q4_max"] <= -0.1458, r["q4_max"]  # the FR3's joint 4 upper limit [rad]
    assert r["q4_max"] > -0.1458 - 0.05 - 0.01  # ... less the margin: stopped near it
    assert r["position_limited"] > 0 and abs(r["dq4_last"]) < 0.01
    assert r["status_stopped"] == ArmStatus.STOPPED


def test_libfranka_error_ends_in_a_clean_stop_and_recover_resumes():
    # The driver guards the Panda's joint 4 limit (-0.0698 rad); franka-sim is an FR3
    # (-0.1458 rad) and its reflex ends the motion first.
    r = run_case("error")
    assert r["status_error"] == ArmStatus.ERROR
    assert "ControlException" in r["message"] and "violation" in r["message"]
    assert r["recovered"] and r["status_after_recover"] in (ArmStatus.RUNNING,
                                                            ArmStatus.WATCHDOG)
    assert r["q4_after"] < r["q4_before"] - 0.1  # moving again, back from the limit
    # the velocity loop runs again (its watchdog may hold a stale tick on a loaded machine)
    assert r["status_moving"] in (ArmStatus.RUNNING, ArmStatus.WATCHDOG)
    assert r["status_closed"] == ArmStatus.STOPPED


def test_sewb_run_hardware_with_an_fci_driver_runs_stops_and_writes_its_folder():
    r = run_case("hardware_run")
    m = r["metrics"]
    assert {"scenario.yaml", "log.csv", "metrics.json"} <= set(r["files"])
    assert r["log_lines"] > 50  # 2 s at the 50 Hz log rate
    assert m["hardware"] and m["stopped_by"] == "end"
    assert m["run_s"] == pytest.approx(2.0, abs=0.05)
    assert m["driver"]["arm_status"] == "STOPPED"  # close() ramped down and ended the motion
    assert r["arm_moved"] > 0.05  # the SEWB commands reached the arm [rad]
    assert m["bad_inputs"] == 0


# -- the arm on franka-sim, the base and the obstacles on ROS (the fake robot) -----------

def _ros_phases(r: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(log rows, running rows (before the freeze), Twist rows, frozen Twist rows)."""
    log, twists = np.array(r["log"]), np.array(r["twists"]).reshape(-1, 3)
    running = log[log[:, 0] < r["frozen_at"]]
    # Well past the 0.1 s timeouts, and before the thaw.
    frozen = twists[(twists[:, 0] > r["frozen_at"] + 0.5) & (twists[:, 0] < r["thawed_at"])]
    return log, running, twists, frozen


def test_ros_base_moves_under_the_twist_and_is_measured_where_it_is():
    r = run_case("ros_base")
    _, running, _, _ = _ros_phases(r)
    truth_t, truth_q = np.array(r["truth"]["t"]), np.array(r["truth"]["q"])
    v = np.array(r["truth"]["twist"])[:, 0]
    assert np.abs(v).max() > 0.05  # the SEWB's base commands reached the fake robot [m/s]
    target = np.array(r["target"])
    before = truth_q[0, :2]
    after = truth_q[truth_t < r["frozen_at"]][-1, :2]
    assert np.linalg.norm(target - before) - np.linalg.norm(target - after) > 0.2  # [m]
    # The measured base pose (odometry placed in W by odom_in_world) is the true pose of
    # the last 0.2 s (delivery and the station's latch lag a little).
    for row in running[10::10]:
        near = np.abs(truth_t - row[0]) < 0.2
        error = np.linalg.norm(truth_q[near, :2] - row[2:4], axis=1).min()
        assert error < 0.05, (row[1], error)


def test_ros_base_the_arm_follows_the_sewb_commands():
    r = run_case("ros_base")
    _, running, _, _ = _ros_phases(r)
    q, dq, dq_sent = running[:, 5:12], running[:, 12:19], running[:, 19:26]
    assert np.abs(q[-1] - q[0]).max() > 0.05  # [rad]
    assert np.abs(dq - dq_sent).max() < 0.1


def test_ros_base_obstacles_from_ros_appear_in_obstacles_measured():
    r = run_case("ros_base")
    _, running, _, _ = _ros_phases(r)
    p = running[running[:, 1] > 0.5][:, 26:32].reshape(-1, 2, 3)
    assert np.all(np.isfinite(p))
    # Exp 1's balls sweep lines along y at constant x and z.
    np.testing.assert_allclose(p[:, 0, [0, 2]], np.tile([-1.0, 0.9], (len(p), 1)), atol=1e-6)
    np.testing.assert_allclose(p[:, 1, [0, 2]], np.tile([4.8, 0.2], (len(p), 1)), atol=1e-6)
    assert np.ptp(p[:, 0, 1]) > 1.0  # the air ball moved along y (2 m/s) [m]
    messages = r["metrics"]["base"]["messages"]
    assert messages["base"] > 100 and min(messages["obstacles"].values()) > 50
    assert messages["rejected"] == 0


def test_ros_base_gone_stale_sends_zero_twists_and_withholds_the_arm():
    r = run_case("ros_base")
    log, _, twists, frozen = _ros_phases(r)
    assert len(frozen) > 50 and np.all(frozen[:, 1:] == 0.0)  # 100 Hz for 1.5 s
    frozen_log = log[(log[:, 0] > r["frozen_at"] + 0.5) & (log[:, 0] < r["thawed_at"])]
    assert np.ptp(frozen_log[:, 32]) > 50  # withheld ticks kept counting
    assert np.all(np.isnan(frozen_log[:, 26:32]))  # the obstacles are no longer seen
    assert r["stale_arm"]["status"] == ArmStatus.WATCHDOG  # nothing reached the arm: zero
    assert np.abs(r["stale_arm"]["dq"]).max() < 1e-2
    thawed = twists[(twists[:, 0] > r["thawed_at"] + 0.5) & (twists[:, 0] < r["closed_at"])]
    assert np.any(thawed[:, 1:] != 0.0)  # fresh again: the base is commanded again
    assert r["metrics"]["base"]["stale_zero_commands"] > 50


def test_ros_base_close_sends_zero_twists_and_ends_the_motion():
    r = run_case("ros_base")
    _, _, twists, _ = _ros_phases(r)
    after = twists[twists[:, 0] > r["closed_at"] - 0.2]
    assert len(after) > 0 and np.all(twists[-5:, 1:] == 0.0)
    assert r["truth"]["twist"][-1] == [0.0, 0.0]  # the fake robot's last Twist
    assert r["base_closed"]["stop_zero_commands"] >= 1
    assert r["arm_closed"] == ArmStatus.STOPPED
    # The base's watchdog trips are not bounded here: how often a real-time loop on a
    # shared machine stalls for 0.1 s is timing, not behaviour (1-2 on an idle machine; 3-48
    # seen on a busier one, the tree before this check's change included). That a stall
    # zeroes the command is test_ros_driver's watchdog test.


def test_ros_base_ctrl_c_of_sewb_run_hardware_stops_the_base_and_the_arm():
    r = run_case("ros_ctrl_c")
    assert r["returncode"] == 130, r["output"]
    assert "stopped (zero velocity sent)" in r["output"]
    twists = np.array(r["twists"]).reshape(-1, 3)
    after = twists[twists[:, 0] > r["interrupted_at"]]
    assert len(after) > 0 and np.all(after[-5:, 1:] == 0.0)
    assert r["truth"]["twist"][-1] == [0.0, 0.0]
    assert r["truth"]["twist_t"][-1] > r["interrupted_at"]
    m = r["metrics"]
    assert m["stopped_by"] == "interrupt" and m["driver"]["arm_status"] == "STOPPED"
    assert m["driver"]["base"]["source"] == "ros"
    assert m["driver"]["base"]["stop_zero_commands"] >= 1
