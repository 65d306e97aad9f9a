"""The ROS driver's pure pieces, without ROS: config and validation, message conversion,
the measurement cache's staleness rules, the limits, the command sender, the watchdog
thread and the ``--hardware`` refusal."""

import math
import threading
import time
import types
from pathlib import Path

import numpy as np
import pytest

from sewb_drake.app.cli import main
from sewb_drake.drivers.measurements import MeasurementCache
from sewb_drake.drivers.ros_messages import (
    BaseSample,
    MessageError,
    arm_from_joint_state,
    base_from_odometry,
    compose_planar,
    fill_twist,
    invert_planar,
    point_from_pose,
    quaternion_from_yaw,
    yaw_from_quaternion,
)
from sewb_drake.drivers.ros_station import make_ros_station
from sewb_drake.drivers.safety import CommandSender, Watchdog, limit_command
from sewb_drake.errors import HardwareNotEnabled, ScenarioError
from sewb_drake.scene.ros_driver import RosDriver
from sewb_drake.scene.scenario import SimDriver, dump_scenario, load_scenario

ROOT = Path(__file__).resolve().parent.parent
EXP1 = ROOT / "diagrams" / "exp1_dynamic.yaml"
ROS = "{driver: !RosDriver {}, controller: {rate_hz: 100}}"
NS = types.SimpleNamespace


# -- scenario ---------------------------------------------------------------------------
@pytest.mark.parametrize("path", sorted((ROOT / "diagrams").glob("*.yaml")), ids=lambda p: p.name)
def test_untagged_driver_is_still_the_sim_driver(path):
    assert isinstance(load_scenario(path).driver, SimDriver)


def test_sim_driver_tag_and_ros_driver_tag(tmp_path):
    assert isinstance(load_scenario(EXP1, overrides="{driver: !SimDriver {}}").driver, SimDriver)
    s = load_scenario(EXP1, overrides="{driver: !RosDriver {command_rate_hz: 50}}")
    assert isinstance(s.driver, RosDriver) and s.driver.command_rate_hz == 50
    text = dump_scenario(s)
    assert "!RosDriver" in text
    (tmp_path / "s.yaml").write_text(text)
    assert load_scenario(tmp_path / "s.yaml") == s


def test_tracked_obstacles_follow_the_scenario():
    s = load_scenario(EXP1, overrides=ROS)
    tracked = s.driver.tracked_obstacles(s.obstacles)
    assert [(t.name, t.topic, t.radius) for t in tracked] == [
        ("air_ball", "/mocap/air_ball/pose", 0.1), ("ground_ball", "/mocap/ground_ball/pose", 0.2)]
    s = load_scenario(EXP1, overrides="{driver: !RosDriver {obstacles: [{name: air_ball}, "
                                      "{name: ground_ball, topic: /vicon/pole, radius: 0.2}]}}")
    assert s.driver.tracked_obstacles(s.obstacles)[1].topic == "/vicon/pole"


@pytest.mark.parametrize("fields, named", [
    ("command_rate_hz: 0", "driver.command_rate_hz"),
    ("state_timeout_s: -1", "driver.state_timeout_s"),
    ("watchdog_missed_ticks: 0", "driver.watchdog_missed_ticks"),
    ("base_source: gps", "driver.base_source"),
    ("joint_state_topic: joint_states", "driver.joint_state_topic"),
    ("obstacle_topic: /mocap/pose", "driver.obstacle_topic"),
    ("arm_velocity_max: [1, 1]", "driver.arm_velocity_max"),
    ("arm_joint_names: [a, a, b, c, d, e, f]", "driver.arm_joint_names"),
    ("odom_in_world: [0, 0]", "driver.odom_in_world"),
    ("obstacles: [{name: air_ball}]", "driver.obstacles"),
    ("obstacles: [{name: ground_ball}, {name: air_ball}]", "driver.obstacles[0].name"),
    ("obstacles: [{name: air_ball, radius: 0.3}, {name: ground_ball}]",
     "driver.obstacles[0].radius"),
    ("obstacles: [{name: air_ball, topic: /a}, {name: ground_ball, topic: /a}]",
     "driver.obstacles[].topic"),
])
def test_bad_ros_driver_values_name_the_field(fields, named):
    with pytest.raises(ScenarioError, match=r"^" + named.replace("[", r"\[").replace("]", r"\]")
                       + r" = .*: expected "):
        load_scenario(EXP1, overrides=f"{{driver: !RosDriver {{{fields}}}}}")


def test_typo_in_ros_driver_names_the_field():
    with pytest.raises(ScenarioError, match="comand_rate_hz"):
        load_scenario(EXP1, overrides="{driver: !RosDriver {comand_rate_hz: 10}}")


# -- messages ---------------------------------------------------------------------------
def _pose(x, y, z, yaw, scale=1.0, frame=""):
    qx, qy, qz, qw = (scale * c for c in quaternion_from_yaw(yaw))
    return NS(header=NS(frame_id=frame), pose=NS(position=NS(x=x, y=y, z=z),
                                                orientation=NS(x=qx, y=qy, z=qz, w=qw)))


@pytest.mark.parametrize("yaw", [0.0, 0.3, -1.2, 3.1, -3.1, math.pi / 2])
def test_yaw_round_trips_through_a_quaternion_of_any_scale(yaw):
    for scale in (1.0, 0.5, 3.0):
        o = _pose(0, 0, 0, yaw, scale).pose.orientation
        assert yaw_from_quaternion(o.x, o.y, o.z, o.w) == pytest.approx(yaw, abs=1e-12)


def test_yaw_ignores_roll_and_pitch_free_tilt_and_rejects_nan():
    # a pure rotation about x (roll) has zero yaw
    assert yaw_from_quaternion(math.sin(0.2), 0, 0, math.cos(0.2)) == pytest.approx(0.0)
    with pytest.raises(MessageError):
        yaw_from_quaternion(0, 0, 0, 0)
    with pytest.raises(MessageError):
        yaw_from_quaternion(math.nan, 0, 0, 1)


def test_planar_compose_and_invert():
    X = (1.0, -2.0, 0.7)
    assert np.allclose(compose_planar(X, invert_planar(X)), 0, atol=1e-12)
    assert np.allclose(compose_planar((1, 0, math.pi / 2), (1, 0, 0)), (1, 1, math.pi / 2))


def test_odometry_is_placed_in_world_by_odom_in_world():
    p = _pose(1.0, 0.0, 0.0, 0.0)
    msg = NS(pose=NS(pose=p.pose), twist=NS(twist=NS(linear=NS(x=0.4), angular=NS(z=-0.1))))
    b = base_from_odometry(msg, [2.0, 3.0, math.pi / 2])
    assert (b.x, b.y, b.phi, b.v, b.omega) == pytest.approx((2.0, 4.0, math.pi / 2, 0.4, -0.1))


def test_joint_state_by_name_in_any_order():
    names = [f"panda_joint{i}" for i in range(1, 8)]
    msg = NS(name=["panda_finger_joint1", *reversed(names)], position=[9.0, *range(7, 0, -1)],
             velocity=[])
    q, qdot = arm_from_joint_state(msg, names)
    assert np.array_equal(q, np.arange(1, 8)) and np.array_equal(qdot, np.zeros(7))
    with pytest.raises(MessageError, match="lacks"):
        arm_from_joint_state(NS(name=names[:6], position=[0] * 6, velocity=[]), names)
    with pytest.raises(MessageError, match="non-finite"):
        arm_from_joint_state(NS(name=names, position=[math.nan] * 7, velocity=[]), names)


def test_mocap_frame_is_checked_when_asked():
    assert np.array_equal(point_from_pose(_pose(1, 2, 3, 0, frame="world"), "world"), [1, 2, 3])
    with pytest.raises(MessageError, match="frame_id 'odom': expected 'world'"):
        point_from_pose(_pose(1, 2, 3, 0, frame="odom"), "world")


def test_a_message_with_nan_is_dropped_and_counted_never_passed_on(monkeypatch):
    """The route a rospy callback takes (ros_link.subscribe): a pose with a NaN position or
    odometry with a NaN twist is refused by its reader, counted in the cache with its
    topic, and the cache keeps what it had; rospy never sees the error."""
    from sewb_drake.drivers import ros_link

    callbacks = {}

    class FakeTransport:  # a transport that only keeps the callbacks (no ROS)
        @staticmethod
        def subscribe(topic, kind, callback, group=""):
            callbacks[topic] = callback

    clock = Clock()
    cache = MeasurementCache(num_obstacles=1, clock=clock)
    ros_link.subscribe(FakeTransport, "/mocap/ball/pose", "PoseStamped", cache,
                       lambda m: cache.put_obstacle(0, point_from_pose(m)))
    ros_link.subscribe(FakeTransport, "/odom", "Odometry", cache,
                       lambda m: cache.put_base(base_from_odometry(m, [0.0, 0.0, 0.0])))
    callbacks["/mocap/ball/pose"](_pose(1.0, 2.0, 0.5, 0.0))
    before = cache.snapshot(state_timeout_s=1, obstacle_timeout_s=1).obstacles.copy()
    np.testing.assert_array_equal(before, [1.0, 2.0, 0.5])
    callbacks["/mocap/ball/pose"](_pose(math.nan, 2.0, 0.5, 0.0))
    assert cache.counts.rejected == 1 and cache.counts.obstacles == [1]
    assert cache.counts.last_rejection.startswith("/mocap/ball/pose: pose position (nan")
    after = cache.snapshot(state_timeout_s=1, obstacle_timeout_s=1).obstacles
    np.testing.assert_array_equal(after, before)
    odom = NS(pose=NS(pose=_pose(0.0, 0.0, 0.0, 0.0).pose),
              twist=NS(twist=NS(linear=NS(x=math.nan), angular=NS(z=0.0))))
    callbacks["/odom"](odom)
    assert cache.counts.rejected == 2 and cache.counts.base == 0
    assert cache.counts.last_rejection.startswith("/odom: odometry twist (v nan")


def test_not_ready_in_time_names_what_is_missing_and_the_last_dropped_message():
    from sewb_drake.drivers.ros_link import RosConnectionError, wait_until_ready

    cache = MeasurementCache(num_obstacles=1, clock=Clock())
    wait_until_ready("ROS driver", lambda: [], cache, timeout_s=0.0)  # ready: returns
    cache.reject("/odom: odometry twist (v nan, omega 0.0): expected finite numbers")
    with pytest.raises(RosConnectionError) as e:
        wait_until_ready("ROS driver", lambda: ["no message on /odom", "no subscriber on "
                                               "/cmd_vel"], cache, timeout_s=0.05)
    assert str(e.value) == (
        "ROS driver not ready after 0.05 s: no message on /odom; no subscriber on /cmd_vel "
        "(last dropped message: /odom: odometry twist (v nan, omega 0.0): expected finite "
        "numbers)")


def test_twist_carries_v_and_omega_only():
    msg = fill_twist(NS(linear=NS(), angular=NS()), np.arange(1.0, 10.0))
    assert (msg.linear.x, msg.linear.y, msg.angular.z, msg.angular.x) == (1.0, 0.0, 2.0, 0.0)


# -- the cache --------------------------------------------------------------------------
class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_cache_staleness_rules():
    clock = Clock()
    cache = MeasurementCache(num_obstacles=2, clock=clock)
    snap = cache.snapshot(state_timeout_s=0.1, obstacle_timeout_s=0.05)
    assert not snap.fresh and np.all(np.isnan(snap.state)) and np.all(np.isnan(snap.obstacles))
    cache.put_arm(np.ones(7), np.zeros(7))
    cache.put_base(BaseSample(1.0, 2.0, 0.5, 0.3, 0.0))
    cache.put_obstacle(1, np.array([4.0, 5.0, 6.0]))
    snap = cache.snapshot(state_timeout_s=0.1, obstacle_timeout_s=0.05)
    assert snap.fresh
    assert np.allclose(snap.state[:3], [1, 2, 0.5]) and np.allclose(snap.state[3:10], 1)
    assert np.allclose(snap.state[10:12], [0.3 * math.cos(0.5), 0.3 * math.sin(0.5)])
    assert np.all(np.isnan(snap.obstacles[:3])) and np.array_equal(snap.obstacles[3:], [4, 5, 6])
    clock.t += 0.06  # the obstacle is stale, the state is not yet
    snap = cache.snapshot(state_timeout_s=0.1, obstacle_timeout_s=0.05)
    assert snap.fresh and np.all(np.isnan(snap.obstacles))
    clock.t += 0.05
    snap = cache.snapshot(state_timeout_s=0.1, obstacle_timeout_s=0.05)
    assert not snap.fresh and np.allclose(snap.state[:3], [1, 2, 0.5])  # the last state is kept


def test_cache_unwraps_yaw_and_differentiates_a_mocap_base():
    clock = Clock()
    cache = MeasurementCache(num_obstacles=0, clock=clock)
    cache.put_base(BaseSample(0.0, 0.0, 3.1))
    clock.t += 0.01
    cache.put_base(BaseSample(0.01 * math.cos(3.12), 0.01 * math.sin(3.12), 3.12 - 2 * math.pi))
    snap = cache.snapshot(state_timeout_s=1, obstacle_timeout_s=1)
    assert snap.state[2] == pytest.approx(3.12)  # continuous across the wrap
    assert snap.state[12] == pytest.approx(2.0)  # yaw rate (3.12 - 3.1) / 0.01
    assert math.hypot(*snap.state[10:12]) == pytest.approx(1.0)  # 1 cm in 10 ms


# -- limits, sender, watchdog -----------------------------------------------------------
V_MAX = np.array([1.5, 2.0, *[2.0] * 7])
A_MAX = np.array([3.0, 6.0, *[10.0] * 7])


def test_limit_command_clamps_velocity_then_acceleration():
    r = limit_command(np.array([5.0, -1.0, *[0.0] * 7]), np.zeros(9), 0.01, V_MAX, A_MAX)
    assert r.u[0] == pytest.approx(0.03) and r.u[1] == pytest.approx(-0.06)
    assert r.velocity_hits[0] and not r.velocity_hits[1]
    assert r.acceleration_hits[0] and r.acceleration_hits[1] and not r.acceleration_hits[2]
    r = limit_command(np.full(9, 0.001), np.zeros(9), 0.01, V_MAX, A_MAX)
    assert np.allclose(r.u, 0.001) and not r.acceleration_hits.any() and not r.nonfinite
    # near the limit the velocity clamp is what binds: from 1.49 m/s the step would allow
    # 1.52, the clamp gives 1.5 (and -2.0 rad/s from -1.99, not -2.05)
    prev = np.array([1.49, -1.99, *[0.0] * 7])
    r = limit_command(np.array([5.0, -9.0, *[0.0] * 7]), prev, 0.01, V_MAX, A_MAX)
    assert r.u[0] == 1.5 and r.u[1] == -2.0
    assert r.velocity_hits[:2].all() and not r.acceleration_hits[:2].any()


def test_nonfinite_command_ramps_to_zero():
    prev = np.array([1.0, *[0.0] * 8])
    r = limit_command(np.full(9, np.nan), prev, 0.01, V_MAX, A_MAX)
    assert r.nonfinite and np.all(np.isfinite(r.u)) and r.u[0] == pytest.approx(0.97)


def _sender(sent, **kw):
    return CommandSender(publish=lambda u: sent.append(u.copy()), velocity_max=V_MAX,
                         acceleration_max=A_MAX, armed=kw.pop("armed", True), **kw)


def test_sender_counts_limits_and_zeroes_stale_ticks():
    sent = []
    clock = Clock()
    sender = _sender(sent, clock=clock)
    sender.tick(np.array([0.0, 9.0, *[0.0] * 7]), fresh=True)
    clock.t += 0.01
    sender.tick(np.array([0.0, 9.0, *[0.0] * 7]), fresh=True)
    assert not sent[0].any()  # the first tick has no time since a previous one: zero
    assert sent[1][1] == pytest.approx(0.06)  # 6 rad/s^2 over 10 ms, from zero
    clock.t += 0.01
    assert np.array_equal(sender.tick(np.ones(9), fresh=False), np.zeros(9))
    c = sender.counters
    assert (c.commands_sent, c.velocity_limited, c.acceleration_limited) == (3, 2, 2)
    assert c.velocity_limit_hits[1] == 2 and c.stale_zero_commands == 1


def test_unarmed_sender_refuses():
    with pytest.raises(PermissionError, match="--hardware"):
        _sender([], armed=False).tick(np.zeros(9), fresh=True)


def test_stop_latches_zero():
    sent = []
    sender = _sender(sent)
    sender.stop(0.0, 0.01)
    assert np.array_equal(sender.tick(np.ones(9), fresh=True), np.zeros(9))
    assert sender.counters.stop_zero_commands == 1 and not np.any(sent)


def test_watchdog_sends_zero_when_ticks_stop():
    sent, times = [], []

    def publish(u):
        sent.append(u.copy())
        times.append(time.monotonic())

    sender = CommandSender(publish=publish, velocity_max=V_MAX, acceleration_max=np.full(9, 1e6),
                           armed=True)
    dog = Watchdog(sender=sender, timeout_s=0.02, period_s=0.005)
    dog.start()
    try:
        time.sleep(0.05)
        assert not sent  # no tick yet: nothing to guard, nothing sent
        sender.tick(np.full(9, 0.1), fresh=True)  # the first tick sends zero (no dt yet)
        sender.tick(np.full(9, 0.1), fresh=True)
        # the tick's own time stamp, which the watchdog's timeout counts from (a clock read
        # here, after the tick has returned, is later by however long the send took)
        last_tick = sender.counters.last_tick_wall_s
        assert np.allclose(sent[-1], 0.1)
        deadline = time.monotonic() + 5.0
        while not any(not u.any() for u in sent[2:]) and time.monotonic() < deadline:
            time.sleep(0.005)
        zero = next(i for i, u in enumerate(sent) if i >= 2 and not u.any())
        assert times[zero] - last_tick >= 0.02  # not before the timeout ...
        assert times[zero] - last_tick < 0.5  # ... and soon after it, even on a busy machine
        time.sleep(0.05)
        assert sender.counters.watchdog_trips == 1  # one stall, however many zeros
        assert sender.counters.watchdog_zero_commands >= 2
        sender.tick(np.full(9, 0.1), fresh=True)
        assert np.allclose(sent[-1], 0.1)
    finally:
        dog.close()


def test_watchdog_is_late_exactly_after_its_timeout_on_the_senders_clock():
    """The watchdog's rule without its thread or real time: on the sender's clock, late
    from just past timeout_s after the last tick (not before the first tick), one trip per
    stall however many zeros, and a tick ends the stall."""
    sent, clock = [], Clock()
    sender = _sender(sent, clock=clock)
    dog = Watchdog(sender=sender, timeout_s=0.02, period_s=0.005)  # not started
    assert not dog.late()  # no tick yet
    sender.tick(np.full(9, 0.1), fresh=True)
    clock.t += 0.019
    assert not dog.late()
    clock.t += 0.002
    assert dog.late()
    for _ in range(3):  # what the thread does while late
        sender.watchdog_zero()
        clock.t += 0.005
    assert [u.any() for u in sent[-3:]] == [False] * 3
    assert sender.counters.watchdog_trips == 1 and sender.counters.watchdog_zero_commands == 3
    sender.tick(np.full(9, 0.1), fresh=True)
    assert not dog.late()
    clock.t += 0.03
    sender.watchdog_zero()
    assert sender.counters.watchdog_trips == 2  # a new stall


def test_watchdog_thread_is_stopped_by_close():
    dog = Watchdog(sender=_sender([]), timeout_s=0.02, period_s=0.005)
    dog.start()
    dog.close()
    assert not any(t.name == "sewb-watchdog" and t.is_alive() for t in threading.enumerate())


# -- the --hardware refusal -------------------------------------------------------------
def test_ros_station_refuses_without_hardware():
    s = load_scenario(EXP1, overrides=ROS)
    with pytest.raises(HardwareNotEnabled, match="--hardware") as e:
        make_ros_station(s, s.driver, hardware=False)
    assert "\n" not in str(e.value) and "/cmd_vel" in str(e.value)


def test_cli_refuses_a_ros_scenario_without_hardware(tmp_path, capsys):
    code = main(["run", str(EXP1), "--set", ROS, "--out", str(tmp_path / "r")])
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert code == 2 and len(err) == 1
    assert err[0].startswith("sewb: error: refusing to command a robot") and "--hardware" in err[0]


def test_cli_hardware_flag_needs_a_hardware_driver(tmp_path, capsys):
    code = main(["run", str(EXP1), "--hardware", "--out", str(tmp_path / "r")])
    assert code == 2 and "SimDriver" in capsys.readouterr().err


def test_the_fake_robot_moves_through_the_sim_robots_drives():
    """sewb-fake-robot's default robot: a step command reaches the robot through the
    realistic sim robot's limiter and lag (its acceleration bound at each step), not at
    once; the scenario's SimDriver drives are the ones used."""
    import numpy as np

    from sewb_drake.drivers.fake_robot import fake_drives
    from sewb_drake.model.robot import NU, RobotLimits
    from sewb_drake.scene.scenario import Drives, load_scenario

    scenario = load_scenario("diagrams/exp1_dynamic.yaml")
    limits = RobotLimits.from_config(scenario.robot)
    drives = fake_drives(scenario, limits, 0.005)
    u = np.zeros(NU)
    u[0] = 1.0
    v = [float(drives.step(u)[0]) for _ in range(400)]  # 2 s
    a_max = Drives().acceleration_limits()[0]
    assert 0 < v[0] <= a_max * 0.005 + 1e-12
    assert max(np.diff(v)) <= a_max * 0.005 + 1e-12
    assert v[-1] == pytest.approx(1.0, abs=1e-3)
    assert v[20] < 0.5  # not there after 0.1 s


def test_after_a_stall_the_command_ramps_from_the_last_one_sent():
    """With max_step_s, a gap of 2 s between ticks counts as max_step_s: the command
    changes by a_max times that, not by a_max times the gap (without it: the jump)."""
    for max_step, expected in ((0.02, 3.0 * 0.02), (None, 1.5)):
        sent, clock = [], Clock()
        sender = _sender(sent, clock=clock, max_step_s=max_step)
        sender.tick(np.zeros(9), fresh=True)
        clock.t += 2.0  # the loop stalled
        u = np.zeros(9)
        u[0] = 5.0  # beyond the velocity limit too
        assert sender.tick(u, fresh=True)[0] == pytest.approx(expected)
