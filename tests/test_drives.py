"""The drives (model/drives.py), the realistic sim robot, and SEWB planning within them
(control/drive_plan.py)."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from sewb_drake.app.run import run_scenario, simulate
from sewb_drake.control.drive_plan import DrivePlan, braking_rhs, predict_state, separation_rhs
from sewb_drake.drivers.fci_arm import VelocityShaper
from sewb_drake.drivers.safety import limit_command
from sewb_drake.errors import ScenarioError
from sewb_drake.model.drives import RATE_HIT, VELOCITY_HIT, DriveModel, shape_velocity
from sewb_drake.model.robot import NQ, NU, RobotLimits
from sewb_drake.scene.scenario import (
    Drives,
    RobotConfig,
    drives_of,
    load_scenario,
    project_root,
    with_controller,
)
from sewb_drake.sim.station import MakeStation

DIAGRAMS = project_root() / "diagrams"
LIMITS = RobotLimits.from_config(RobotConfig())
DT = 0.002


@pytest.fixture(scope="module")
def exp1():
    return load_scenario(DIAGRAMS / "exp1_dynamic.yaml")


def test_the_limiter_keeps_velocity_acceleration_and_jerk_and_does_not_overshoot():
    rng = np.random.default_rng(0)
    v_max, a_max = np.full(3, 2.0), np.array([3.0, 15.0, 7.5])
    j_max = np.array([np.inf, 7500.0, 3750.0])
    velocity, accel, hits = np.zeros(3), np.zeros(3), np.zeros(3, np.int64)
    target = np.zeros(3)
    for k in range(2000):
        if k % 200 == 0:
            target = rng.uniform(-3, 3, 3)
        before, a_before = velocity.copy(), accel.copy()
        shape_velocity(target, v_max, a_max, j_max, 0.001, velocity, accel, hits)
        assert np.all(np.abs(velocity) <= v_max + 1e-12)
        assert np.all(np.abs(velocity - before) <= a_max * 0.001 * (1 + 1e-9))
        jerk = np.abs(accel - a_before)[1:] / 0.001
        assert np.all(jerk <= j_max[1:] * (1 + 1e-6))
        if np.any(np.abs(target) > v_max):
            assert np.all(hits[np.abs(target) > v_max] & VELOCITY_HIT)
    # it settles on an in-range target without passing it
    target = np.array([1.0, -1.5, 0.5])
    velocity[:] = accel[:] = 0.0
    past = np.where(np.isinf(j_max), 1e-9, j_max * 0.001 * 0.001)  # its run-out's bound
    for _ in range(3000):
        shape_velocity(target, v_max, a_max, j_max, 0.001, velocity, accel, hits)
        assert np.all(np.sign(target) * (target - velocity) >= -past)
    np.testing.assert_allclose(velocity, target, atol=1e-9)
    assert not np.any(hits & RATE_HIT)


def test_the_ros_driver_and_the_fci_shaper_are_the_shared_limiter():
    """limit_command (the ROS driver's last line) and VelocityShaper (the FCI arm's) give
    the bits shape_velocity gives: one limiter, three stations."""
    rng = np.random.default_rng(1)
    v_max, a_max = LIMITS.u_max, np.array([3.0, 6.0, 15, 7.5, 10, 12.5, 15, 20, 20])
    velocity, accel, hits = np.zeros(NU), np.zeros(NU), np.zeros(NU, np.int64)
    u_prev = np.zeros(NU)
    for _ in range(200):
        target = rng.uniform(-3, 3, NU)
        r = limit_command(target, u_prev, 0.01, v_max, a_max)
        shape_velocity(target, v_max, a_max, np.full(NU, np.inf), 0.01, velocity, accel, hits)
        assert np.array_equal(r.u, velocity)
        assert np.array_equal(r.acceleration_hits, (hits & RATE_HIT) != 0)
        u_prev = r.u
    j_max = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])
    shaper = VelocityShaper(v_max=v_max[2:], a_max=a_max[2:], j_max=j_max)
    velocity, accel, hits = np.zeros(7), np.zeros(7), np.zeros(7, np.int64)
    for _ in range(500):
        target = rng.uniform(-3, 3, 7)
        sent = shaper.step(target)
        shape_velocity(target, v_max[2:], a_max[2:], j_max, 0.001, velocity, accel, hits)
        assert np.array_equal(sent, velocity)


def test_the_drive_model_waits_its_latency_then_ramps_then_lags():
    model = DriveModel(v_max=[2.0], a_max=[4.0], j_max=[np.inf], lag_s=[0.05],
                       latency_s=[0.01], dt=0.001)
    out = [float(model.step(np.array([1.0]))[0]) for _ in range(1000)]
    assert out[8] == 0.0 and out[10] > 0.0  # 10 steps of latency
    shaped_at = 0.26  # the limiter's ramp reaches 1.0 at 0.01 + 1.0 / 4.0 s
    assert model.shaped[0] == 1.0
    lag = np.array(out)
    # on the ramp the lag trails by a T (4 m/s^2 x 0.05 s)
    assert 1.0 - lag[int(shaped_at / 0.001)] == pytest.approx(4.0 * 0.05, abs=0.01)
    assert abs(lag[-1] - 1.0) < 1e-5
    assert np.all(np.diff(lag) >= 0) and np.all(np.diff(lag) <= 4.0 * 0.001 + 1e-12)


def test_the_realistic_station_measures_late_and_its_robot_follows_its_drives(exp1):
    diagram, _ = MakeStation(exp1)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    u = np.zeros(NU)
    u[0] = 1.5  # full speed ahead, from rest
    diagram.GetInputPort("mm.velocity_commanded").FixValue(context, u)
    simulator.AdvanceTo(0.3)
    truth = np.array(diagram.GetOutputPort("truth.state").Eval(context))
    measured = np.array(diagram.GetOutputPort("mm.state_measured").Eval(context))
    drives = exp1.driver.drives
    speed = math.hypot(truth[NQ], truth[NQ + 1])
    # latency, then at most the acceleration limit, behind the lag
    assert 0.0 < speed <= drives.base_acceleration[0] * (0.3 - drives.base_command_latency_s)
    travelled = math.hypot(*(truth[:2] - measured[:2]))
    late = drives.base_state_latency_s
    assert speed * late * 0.5 < travelled < speed * (late + drives.base_state_jitter_s) + 1e-3


def test_the_ideal_robot_is_the_paper_s_and_the_same_bits_as_before(exp1):
    """``robot: ideal``: the command within the limits at once, the state as it is."""
    scenario = load_scenario(DIAGRAMS / "exp1_dynamic.yaml",
                             overrides="driver: !SimDriver {robot: ideal}")
    assert drives_of(scenario) is None
    diagram, _ = MakeStation(scenario)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    u = np.zeros(NU)
    u[0] = 1.0
    diagram.GetInputPort("mm.velocity_commanded").FixValue(context, u)
    simulator.AdvanceTo(0.1)
    truth = np.array(diagram.GetOutputPort("truth.state").Eval(context))
    measured = np.array(diagram.GetOutputPort("mm.state_measured").Eval(context))
    assert np.array_equal(truth, measured)
    assert math.hypot(truth[NQ], truth[NQ + 1]) == pytest.approx(1.0)


@pytest.mark.parametrize("field, value", [
    ("base_lag_s", "-0.1"), ("mocap_latency_s", ".nan"), ("arm_command_latency_s", ".inf"),
    ("base_acceleration", "[3.0, -6.0]"), ("arm_jerk", "[1.0, 2.0]"),
])
def test_a_bad_drive_field_is_one_line_naming_it(field, value):
    with pytest.raises(ScenarioError, match=rf"^driver\.drives\.{field} = .*: expected"):
        load_scenario(DIAGRAMS / "exp1_dynamic.yaml",
                      overrides=f"driver: !SimDriver {{drives: {{{field}: {value}}}}}")


def test_a_latency_longer_than_the_predictor_s_horizon_is_refused_with_both_values():
    with pytest.raises(ScenarioError, match=r"base_state_latency_s \+ base_state_jitter_s = "
                                            r"0\.31.*predictor\.horizon_s = 0\.25"):
        load_scenario(DIAGRAMS / "exp1_dynamic.yaml", overrides=(
            "driver: !SimDriver {drives: {base_state_latency_s: 0.3}}"))


def test_the_prediction_integrates_the_commands_in_flight():
    plan = DrivePlan.make(Drives(), LIMITS.u_max, 0.002, 0.5)
    history = np.zeros((plan.history, NU))
    history[:, 0] = 1.0  # 1 m/s ahead for as long as it remembers
    history[:, 2] = 0.5
    x = np.zeros(2 * NQ)
    out = np.zeros(2 * NQ)
    predict_state(x, history, plan.history - 1, 0.002, plan.window_s, out)
    assert out[0] == pytest.approx(plan.window_s[0])  # 1 m/s over the base's window
    assert out[3] == pytest.approx(0.5 * plan.window_s[2])
    assert out[NQ] == 1.0 and out[NQ + 3] == 0.5


def test_the_braking_bound_is_the_speed_that_can_still_stop():
    a, tau = np.array([3.0, 6.0]), 0.05
    grad = np.array([1.0, 0.0])
    for h in (0.05, 0.3, 1.0, 3.0):
        rhs = braking_rhs(-100.0, h, grad, a, 0.5, tau, 1.0)
        v = -rhs  # the largest closing speed allowed
        a_d = 0.5 * 3.0
        assert v * tau + v * v / (2 * a_d) == pytest.approx(h)  # react, then brake: h
        assert braking_rhs(-0.1 * h, h, grad, a, 0.5, tau, 1.0) == -0.1 * h  # the tighter


def test_the_separation_bound_is_the_speed_that_stops_before_the_obstacle_could_arrive():
    """Reacting, then braking, the robot covers v tau + v^2 / (2 a_d) while an obstacle
    coming straight at it at s covers s (tau + v / a_d): together h. At s = 0 it is the
    braking bound; below h = s tau the robot must recede."""
    a, tau = np.array([3.0, 6.0]), 0.05
    grad = np.array([1.0, 0.0])
    a_d = 0.5 * 3.0
    for s in (0.5, 1.5, 2.0):
        for h in (0.2, 0.6, 1.5):
            v = -separation_rhs(h, grad, a, 0.5, tau, s)
            assert 0.0 < v < -braking_rhs(-100.0, h, grad, a, 0.5, tau, 1.0)
            assert v * tau + v * v / (2 * a_d) + s * (tau + v / a_d) == pytest.approx(h)
        assert separation_rhs(0.5 * s * tau, grad, a, 0.5, tau, s) > 0.0  # recede
    for h in (0.05, 0.3, 1.0):
        assert separation_rhs(h, grad, a, 0.5, tau, 0.0) == pytest.approx(
            braking_rhs(-100.0, h, grad, a, 0.5, tau, 1.0))


def _clutter_ball(seed: int, kinds: str, turnback: bool = True, duration: float = 7.0) -> dict:
    scenario = load_scenario(DIAGRAMS / "clutter.yaml", overrides=(
        f"{{random_seed: {seed}, controller: {{separation_kinds: {kinds}, "
        f"steer_turnback: {str(turnback).lower()}}}}}"))
    _, metrics = simulate(scenario, duration_s=duration)
    return metrics


def test_a_base_crossing_a_ground_ball_s_line_keeps_the_separation_it_could_come_back_in():
    """Clutter seed 17: the base drives at full speed at the ground ball's line while the
    ball rolls away along it, 1 m off; the ball turns round at the line's end and comes
    back. Its rows saw a ball moving away (the time-varying term lets the base close), and
    by the turn the base could neither stop nor get out of the way: hit at the deck. With
    the separation bound it came on no faster than it could stop before a ball turning
    at it would arrive."""
    assert _clutter_ball(17, "[ground]")["min_base_distance_m"] > 0.0
    assert _clutter_ball(17, "[]")["min_base_distance_m"] < -0.1


def test_a_base_does_not_stop_in_a_sweep_that_the_ball_rolling_away_takes_back():
    """Clutter seed 35: the base drives into the ground ball's sweep at 1 m/s while the
    ball rolls away along its line, 1.2 m up it; the ball turns round at the line's end.
    The separation bound lets the base close on it (it can still stop in time), but
    stopped in the line it is hit: steered only once the filter saw the ball coming, it
    backed out 1 mm too late when measured. With the steering reading the ball as turning
    back now too (steer_turnback) it stays out of the sweep: the margin kept (0.157 m when
    measured)."""
    with_turnback = _clutter_ball(35, "[ground]", duration=6.5)["min_base_distance_m"]
    without = _clutter_ball(35, "[ground]", turnback=False, duration=6.5)["min_base_distance_m"]
    assert with_turnback > 0.05 > without


def _stall_run(yaw: float, plan: bool, alpha: float = 8.0) -> dict:
    scenario = load_scenario(DIAGRAMS / "static_stall.yaml", overrides=(
        f"{{start: {{yaw_range: [{yaw}, {yaw}]}}, time_limit_s: 8.0, "
        f"controller: {{plan_drives: {str(plan).lower()}, cbf_alpha: {alpha}}}}}"))
    _, metrics = simulate(with_controller(scenario, "cbf"), duration_s=8.0)
    return metrics


def test_a_base_at_full_speed_at_a_pillar_stops_outside_the_margin_from_every_heading():
    """The stall scene's pillar 2.5 m ahead of a target behind it, the CBF alone (nothing
    steers round), the robot starting at every heading: it turns, drives at it and stops
    with its parts no nearer than the safety margin, on the realistic robot. The gain
    cbf_alpha = 8 asks of the rows a deceleration of 8 v, 12 m/s^2 at full speed, four
    times the base's: the braking bound and the prediction make the rows ask only what
    the drives can do."""
    margin = 0.05
    for deg in range(0, 360, 45):
        m = _stall_run(math.radians(deg), plan=True)
        assert m["collisions"] == 0 and m["min_obstacle_distance_m"] >= margin - 1e-3, deg


def test_the_velocity_level_rows_alone_do_not_stop_it_there():
    for deg in (0, 180):
        m = _stall_run(math.radians(deg), plan=False)
        assert m["min_obstacle_distance_m"] < 0.0, deg  # it hits the pillar


def test_a_run_folder_labels_each_threat_with_the_oracle(tmp_path):
    scenario = load_scenario(DIAGRAMS / "exp3a_single_pole.yaml")
    metrics = run_scenario(scenario, out_dir=tmp_path, duration_s=4.0, plots=False)
    assert metrics["threats"]
    for t in metrics["threats"]:
        assert t["avoidable"] in (True, False, "unknown") and "oracle" in t
    total = (metrics["threats_avoidable"] + metrics["threats_unavoidable"]
             + metrics["threats_unknown"])
    assert total == len(metrics["threats"])
