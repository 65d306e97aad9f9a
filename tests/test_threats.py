"""Experiments 2 and 3: the threat motions, their random draws, the per-threat metrics and
a short seeded run of each scenario file."""

import dataclasses as dc
import math

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed
from pydrake.systems.analysis import Simulator

from sewb_drake.app.run import simulate
from sewb_drake.errors import ScenarioError
from sewb_drake.model.kinematics import KinematicsEvaluator
from sewb_drake.scene.obstacles import (
    ABSENT_POSITION,
    AIM_RAISE_STEP_M,
    AimedThrow,
    Ballistic,
    NoThrow,
    PoleAttack,
    Region,
    ShaftEnd,
    SphereObstacle,
    Stab,
    Swing,
    Threat,
    ThrowAtRobot,
    Thrown,
    Tossed,
    is_absent,
    threats_of,
)
from sewb_drake.scene.scenario import (
    Scenario,
    load_scenario,
    project_root,
    realize_scenario,
    with_controller,
)
from sewb_drake.sim.monitor import (
    RECOVERY_TOLERANCE_M,
    TRUTH_BELOW_TOL_M,
    TRUTH_CUTOFF_M,
    RunMonitor,
    ThreatRecord,
    threat_totals,
)
from sewb_drake.sim.station import MakeStation, ObstacleSensor

DIAGRAMS = project_root() / "diagrams"


def _fd_velocity(motion, t: float, h: float = 1e-6) -> np.ndarray:
    return (motion.position_at(t + h) - motion.position_at(t - h)) / (2 * h)


# --- Ballistic ---------------------------------------------------------------------------

BALL = Ballistic(launch_position=[1.0, -2.0, 1.5], launch_velocity=[0.5, 1.5, 3.0],
                 launch_time_s=2.0, gravity=9.81, end_height_m=0.1)


@pytest.mark.parametrize("tau", [0.0, 0.1, 0.37, 0.8])
def test_ballistic_matches_the_closed_form(tau):
    p0, v0, g = np.array([1.0, -2.0, 1.5]), np.array([0.5, 1.5, 3.0]), 9.81
    expected = p0 + v0 * tau - 0.5 * g * tau**2 * np.array([0, 0, 1])
    np.testing.assert_allclose(BALL.position_at(2.0 + tau), expected, atol=1e-12)
    np.testing.assert_allclose(BALL.velocity_at(2.0 + tau), v0 - g * tau * np.array([0, 0, 1]),
                               atol=1e-12)
    np.testing.assert_allclose(BALL.velocity_at(2.0 + tau + 1e-3),
                               _fd_velocity(BALL, 2.0 + tau + 1e-3), atol=1e-5)


def test_ballistic_is_absent_before_launch_and_after_landing():
    landing = BALL.flight_time_s()
    # z(T) = end_height_m
    assert 1.5 + 3.0 * landing - 0.5 * 9.81 * landing**2 == pytest.approx(0.1, abs=1e-9)
    for t in (0.0, 1.999, 2.0 + landing + 1e-3, 100.0):
        assert is_absent(BALL.position_at(t)), t
        np.testing.assert_array_equal(BALL.velocity_at(t), 0.0)
    assert not is_absent(BALL.position_at(2.0 + 0.5 * landing))
    (threat,) = BALL.threats()
    assert (threat.kind, threat.start_s) == ("throw", 2.0)
    assert threat.end_s == pytest.approx(2.0 + landing)


def test_ballistic_launch_below_its_end_height_is_rejected():
    with pytest.raises(ScenarioError, match="launch_position"):
        dc.replace(BALL, launch_position=[0, 0, 0.05]).validate("obstacles[0].motion")


def test_thrown_passes_through_its_aim_at_its_time_and_speed():
    spec = Thrown(launch=Region([-3, -1, 1.2], [-2.5, 1, 1.8]),
                  aim=Region([-0.2, -0.2, 0.8], [0.2, 0.2, 1.2]),
                  speed_range=[1.5, 2.0], arrival_time_range_s=[3.0, 4.0])
    spec.validate("thrown")
    for seed in range(20):
        ball = spec.realize(np.random.default_rng(seed))
        ball.validate("ball")
        t = ball.aim_time_s
        assert 3.0 <= t <= 4.0 and ball.launch_time_s >= 0.0
        np.testing.assert_allclose(ball.position_at(t), ball.aim, atol=1e-9)
        horizontal = np.linalg.norm(ball.launch_velocity[:2])
        assert 1.5 <= horizontal <= 2.0
        np.testing.assert_allclose(ball.position_at(ball.launch_time_s), ball.launch_position,
                                   atol=1e-12)
        (threat,) = ball.threats()
        assert threat.speed_m_s == pytest.approx(np.linalg.norm(ball.velocity_at(t)))
    # the same seed draws the same throw; a fixed speed overrides the range
    a, b = spec.realize(np.random.default_rng(3)), spec.realize(np.random.default_rng(3))
    assert a == b
    fast = spec.realize(np.random.default_rng(3), speed=4.0)
    assert np.linalg.norm(fast.launch_velocity[:2]) == pytest.approx(4.0)


def test_tossed_arrives_at_its_aim_with_its_speed_from_a_hand_above_the_floor():
    spec = Tossed(aim=Region([-0.2, -0.2, 0.8], [0.2, 0.2, 1.3]), speed_range=[1.5, 2.0],
                  approach_yaw_deg=[0, 360], descent_deg=[0, 20],
                  flight_time_range_s=[0.4, 0.6], arrival_time_range_s=[1.0, 2.0],
                  min_launch_height_m=0.5)
    spec.validate("tossed")
    for seed in range(20):
        ball = spec.realize(np.random.default_rng(seed))
        ball.validate("ball")
        t = ball.aim_time_s
        np.testing.assert_allclose(ball.position_at(t), ball.aim, atol=1e-9)
        assert 1.5 - 1e-9 <= np.linalg.norm(ball.velocity_at(t)) <= 2.0 + 1e-9
        assert ball.launch_position[2] >= 0.5 - 1e-9 and ball.launch_time_s >= 0.0
        v = ball.velocity_at(t)
        descent = math.degrees(math.atan2(-v[2], np.linalg.norm(v[:2])))
        assert -1e-6 <= descent <= 20 + 1e-6
    fast = spec.realize(np.random.default_rng(0), speed=4.0)
    assert np.linalg.norm(fast.velocity_at(fast.aim_time_s)) == pytest.approx(4.0)


def test_thrown_with_launch_over_aim_names_the_problem():
    spec = Thrown(launch=Region([0, 0, 1.5], [0, 0, 1.5]), aim=Region([0, 0, 1.0], [0, 0, 1.0]))
    with pytest.raises(ScenarioError, match="horizontally"):
        spec.realize(np.random.default_rng(0))


# --- Stab and Swing: they hit their aim points when the robot does not move ---------------

def test_stab_reaches_its_aim_goes_through_and_back():
    stab = Stab(rest=[2.0, 0.0, 1.0], aim=[0.5, 0.0, 1.0], speed=1.5, start_time_s=1.0,
                overshoot_m=0.1, hold_s=0.2)
    stab.validate("stab")
    t_hit = 1.0 + 1.5 / 1.5
    np.testing.assert_allclose(stab.position_at(t_hit), [0.5, 0, 1.0], atol=1e-12)
    np.testing.assert_allclose(stab.position_at(t_hit + 0.1 / 1.5 + 0.1), [0.4, 0, 1.0],
                               atol=1e-12)  # held at the far end
    (threat,) = stab.threats()
    assert threat.end_s == pytest.approx(1.0 + 2 * 1.6 / 1.5 + 0.2)
    for t in (0.0, 0.99, threat.end_s + 1e-6, 20.0):
        np.testing.assert_allclose(stab.position_at(t), stab.rest, atol=1e-9)
    for t in (1.3, 2.5, 2.9):
        np.testing.assert_allclose(stab.velocity_at(t), _fd_velocity(stab, t), atol=1e-6)
        assert np.linalg.norm(stab.velocity_at(t)) in (pytest.approx(1.5), pytest.approx(0))


def test_swing_sweeps_through_its_aim_on_a_circle_at_its_speed():
    swing = Swing(pivot=[1.5, 0.0, 1.0], aim=[0.5, 0.0, 1.2], axis=[0, 0, 1], sweep_deg=90.0,
                  speed=1.5, start_time_s=1.0, withdraw_m=0.5, withdraw_speed=0.5)
    swing.validate("swing")
    radius = 1.0
    t_mid = 1.0 + math.radians(45) * radius / 1.5
    np.testing.assert_allclose(swing.position_at(t_mid), swing.aim, atol=1e-9)
    t_end = 1.0 + math.radians(90) * radius / 1.5
    for t in np.linspace(0.0, t_end, 9):
        p = swing.position_at(t)
        assert np.linalg.norm(p[:2] - [1.5, 0.0]) == pytest.approx(radius)
        assert p[2] == pytest.approx(1.2)  # the aim's height on a vertical axis
    for t in (1.2, t_mid, t_end - 0.05):
        v = swing.velocity_at(t)
        assert np.linalg.norm(v) == pytest.approx(1.5)
        np.testing.assert_allclose(v, _fd_velocity(swing, t), atol=1e-5)
    (threat,) = swing.threats()
    assert threat.end_s == pytest.approx(t_end + 1.0)  # the withdrawal: 0.5 m at 0.5 m/s
    end = swing.position_at(threat.end_s + 5.0)
    assert np.linalg.norm(end - swing.aim) > np.linalg.norm(swing.position_at(t_end) - swing.aim)


def test_a_stab_s_shaft_trails_the_tip_along_the_thrust():
    stab = Stab(rest=[1.5, 0.0, 1.0], aim=[0.5, 0.0, 1.0], speed=1.5, start_time_s=1.0,
                shaft_length_m=1.2)
    for t in (0.5, 1.3, 1.7, 2.4, 4.0):
        tip, end = stab.position_at(t), stab.shaft_end_at(t)
        np.testing.assert_allclose(end - tip, [1.2, 0.0, 0.0], atol=1e-12)  # behind the tip
        np.testing.assert_allclose(stab.shaft_end_velocity_at(t), stab.velocity_at(t))
    attack = PoleAttack(kinds=["stab"], aim=Region([0, 0, 1], [0, 0, 1]), reach_m=1.3)
    assert attack.realize(np.random.default_rng(0)).shaft_length_m == 1.3


def test_a_swing_s_shaft_runs_from_the_tip_to_the_hands():
    swing = Swing(pivot=[1.5, 0.0, 1.0], aim=[0.5, 0.0, 1.0], axis=[0.0, 0.3, 1.0],
                  sweep_deg=90.0, speed=1.5, start_time_s=1.0, withdraw_m=0.6)
    t1 = 1.0 + math.radians(90.0) * swing._circle()[1] / 1.5
    for t in np.linspace(0.0, t1, 7):  # the hands hold still at the pivot during the arc
        np.testing.assert_allclose(swing.shaft_end_at(t), swing.pivot, atol=1e-12)
        assert np.linalg.norm(swing.position_at(t) - swing.shaft_end_at(t)) == pytest.approx(
            swing.shaft_length_m)
    later = t1 + 5.0  # pulled back with the tip
    np.testing.assert_allclose(swing.shaft_end_at(later) - swing.pivot,
                               swing.position_at(later) - swing.position_at(t1), atol=1e-12)
    np.testing.assert_allclose(swing.shaft_end_velocity_at(t1 + 0.1),
                               swing.velocity_at(t1 + 0.1), atol=1e-12)


def test_a_shaft_must_name_a_pole_and_go_with_kind_shaft():
    shaft = SphereObstacle("s", 0.015, ShaftEnd(pole="tip"), kind="shaft")
    shaft.validate("obstacles[1]")
    with pytest.raises(ScenarioError, match="kind"):
        SphereObstacle("s", 0.015, ShaftEnd(pole="tip"), kind="pole").validate("obstacles[1]")
    with pytest.raises(ScenarioError, match="pole"):
        SphereObstacle("s", 0.015, ShaftEnd(pole=""), kind="shaft").validate("obstacles[1]")
    with pytest.raises(ScenarioError, match=r"obstacles\[1\]\.motion\.pole = 'nope'"):
        load_scenario(DIAGRAMS / "exp3a_single_pole.yaml",
                      overrides="{obstacles: [{name: tip, radius: 0.04, kind: pole, motion: "
                                "!Stationary {position: [1, 0, 1]}}, {name: s, radius: 0.015, "
                                "kind: shaft, motion: !ShaftEnd {pole: nope}}]}")
    with pytest.raises(ScenarioError, match="length_m"):  # no length from a Stationary pole
        load_scenario(DIAGRAMS / "exp3a_single_pole.yaml",
                      overrides="{obstacles: [{name: tip, radius: 0.04, kind: pole, motion: "
                                "!Stationary {position: [1, 0, 1]}}, {name: s, radius: 0.015, "
                                "kind: shaft, motion: !ShaftEnd {pole: tip}}]}")


def test_the_station_moves_a_shaft_s_marker_with_its_pole():
    scenario = realize_scenario(load_scenario(DIAGRAMS / "exp3a_single_pole.yaml"))
    pole = scenario.obstacles[0].motion
    station, _ = MakeStation(scenario)
    context = station.CreateDefaultContext()
    station.GetInputPort("mm.velocity_commanded").FixValue(context, np.zeros(9))
    for t in (0.0, 2.0, 3.0):
        context.SetTime(t)
        p = station.GetOutputPort("truth.obstacle_position").Eval(context).reshape(-1, 3)
        np.testing.assert_allclose(p[0], pole.position_at(t))
        np.testing.assert_allclose(p[1], pole.shaft_end_at(t))


def test_swing_with_its_aim_on_the_axis_is_rejected():
    with pytest.raises(ScenarioError, match="axis through pivot"):
        Swing(pivot=[0, 0, 1], aim=[0, 0, 0.5]).validate("swing")


@pytest.mark.parametrize("kind", ["stab", "swing"])
def test_pole_attacks_hit_their_drawn_aim_points(kind):
    spec = PoleAttack(kinds=[kind], aim=Region([0.0, -0.1, 0.85], [0.45, 0.1, 1.1]),
                      approach_yaw_deg=[-60, 60], approach_pitch_deg=[-10, 25],
                      swing_tilt_deg=[-30, 30], reach_m=1.3)
    spec.validate("attack")
    for seed in range(10):
        motion = spec.realize(np.random.default_rng(seed))
        motion.validate("attack")
        assert type(motion).__name__.lower() == kind
        assert np.all(np.array(spec.aim.low) <= motion.aim)
        assert np.all(motion.aim <= np.array(spec.aim.high))
        assert 1.3 <= motion.speed <= 1.7
        (threat,) = motion.threats()
        ts = np.linspace(threat.start_s, threat.end_s, 4001)
        closest = min(np.linalg.norm(motion.position_at(t) - motion.aim) for t in ts)
        assert closest < 2e-3  # the tip passes through the aim (sampled at 1 ms)
        start = motion.position_at(threat.start_s)
        assert np.linalg.norm(start - motion.aim) > 0.9  # it starts away from the robot


def test_pole_attack_rejects_an_unknown_kind():
    with pytest.raises(ScenarioError, match="kinds"):
        PoleAttack(kinds=["poke"]).validate("obstacles[0].motion")


# --- throws aimed at the robot ------------------------------------------------------------

def _far(p):  # a robot that is nowhere near the hand
    return 10.0


def test_aimed_throw_passes_the_ee_plus_offset_at_its_speed_after_its_flight():
    throw = AimedThrow(launch_time_s=2.0, offset=[0.05, -0.1, -0.2], speed=1.8,
                       approach_yaw_deg=30.0, descent_deg=15.0, flight_time_s=0.4, lead=False)
    throw.validate("throw")
    p_WE = np.array([1.0, 2.0, 1.4])  # high enough for the full flight from 0.5 m up
    ball = throw.resolve(2.0, p_WE, np.array([1.0, 0.0, 0.0]), _far)
    ball.validate("resolved")
    aim = p_WE + [0.05, -0.1, -0.2]
    np.testing.assert_allclose(ball.position_at(2.4), aim, atol=1e-9)
    v = ball.velocity_at(2.4)
    assert np.linalg.norm(v) == pytest.approx(1.8)
    yaw, descent = math.radians(30.0), math.radians(15.0)
    np.testing.assert_allclose(v / 1.8, [-math.cos(yaw) * math.cos(descent),
                                         -math.sin(yaw) * math.cos(descent),
                                         -math.sin(descent)], atol=1e-9)
    assert ball.aim_time_s == pytest.approx(2.4)
    assert is_absent(ball.position_at(1.99)) and ball.launch_position[2] >= 0.5 - 1e-9
    # an aim too low for that flight from a hand 0.5 m up: the flight is shortened
    low = throw.resolve(2.0, np.array([1.0, 2.0, 0.8]), np.zeros(3), _far)
    assert low.aim_time_s < 2.4 and low.launch_position[2] == pytest.approx(0.5)
    np.testing.assert_allclose(low.position_at(low.aim_time_s), [1.05, 1.9, 0.6], atol=1e-9)
    # the unresolved motion is no ball at all (e.g. on the fake ROS robot)
    assert is_absent(throw.position_at(2.4))


def test_aimed_throw_leads_a_moving_target():
    throw = AimedThrow(launch_time_s=0.0, offset=[0, 0, 0], flight_time_s=0.5, lead=True)
    ball = throw.resolve(0.0, np.array([0.0, 0.0, 1.6]), np.array([1.0, 0.5, 0.0]), _far)
    assert ball.aim_time_s == pytest.approx(0.5)
    np.testing.assert_allclose(ball.position_at(0.5), [0.5, 0.25, 1.6], atol=1e-9)
    np.testing.assert_allclose(ball.aim, [0.5, 0.25, 1.6], atol=1e-9)


def test_aimed_throw_turns_until_the_hand_is_clear_of_the_robot():
    robot_xy = np.array([0.8, 0.0])  # the robot stands where a throw from yaw 0 would start

    def clearance(p):
        return float(np.linalg.norm(p[:2] - robot_xy)) - 0.3

    throw = AimedThrow(launch_time_s=0.0, offset=[0, 0, 0], speed=2.0, approach_yaw_deg=0.0,
                       descent_deg=10.0, flight_time_s=0.4, lead=False, min_clearance_m=0.6)
    ball = throw.resolve(0.0, np.array([0.0, 0.0, 1.2]), np.zeros(3), _far)
    assert clearance(np.array(ball.launch_position)) < 0.6  # from yaw 0: next to the robot
    ball = throw.resolve(0.0, np.array([0.0, 0.0, 1.2]), np.zeros(3), clearance)
    assert clearance(np.array(ball.launch_position)) >= 0.6
    np.testing.assert_allclose(ball.position_at(ball.aim_time_s), [0.0, 0.0, 1.2], atol=1e-9)


def test_aimed_throw_turns_until_its_path_is_clear_of_the_base():
    """A ball whose path runs through the base on its way to the arm is no throw at the
    arm: the yaw is turned until the path keeps its clearance short of the aim."""
    base_xy, aim = np.array([0.45, 0.0]), np.array([0.0, 0.0, 0.9])

    def clearance(p):  # a base disc of radius 0.2 m, 0.6 m high, 0.45 m from the aim in +x
        return max(float(np.linalg.norm(p[:2] - base_xy)) - 0.2, p[2] - 0.6)

    throw = AimedThrow(launch_time_s=0.0, offset=[0, 0, 0], speed=2.0, approach_yaw_deg=0.0,
                       descent_deg=10.0, flight_time_s=0.45, lead=False, min_clearance_m=0.0,
                       min_launch_height_m=0.2, min_path_clearance_m=0.15)

    def path_clearance(ball):
        worst = np.inf
        for t in np.linspace(0.0, ball.aim_time_s, 60):
            p = ball.position_at(t)
            if np.linalg.norm(p - aim) >= 0.3:
                worst = min(worst, clearance(p))
        return worst

    unchecked = dc.replace(throw, min_path_clearance_m=0.0).resolve(0.0, aim, np.zeros(3),
                                                                     clearance)
    assert path_clearance(unchecked) < 0.0  # from +x it rises through the base
    ball = throw.resolve(0.0, aim, np.zeros(3), clearance)
    assert path_clearance(ball) >= 0.15 - 1e-9
    np.testing.assert_allclose(ball.position_at(ball.aim_time_s), aim, atol=1e-9)
    with pytest.raises(ScenarioError, match="min_path_clearance_m"):
        dc.replace(throw, min_path_clearance_m=-0.1).validate("throw")


def test_aimed_throw_raises_a_low_aim_rather_than_throw_from_next_to_the_robot():
    """A ball that must pass 0.6 m up at 2 m/s, from a hand at least 0.5 m up, leaves the
    hand 0.36 m from its aim; with the robot a 0.1 m column at the aim no direction keeps
    the hand 0.3 m off it. One step up (0.05 m) the flight is long enough."""

    def clearance(p):
        return float(np.linalg.norm(p[:2])) - 0.1

    throw = AimedThrow(launch_time_s=0.0, offset=[0, 0, 0], speed=2.0, approach_yaw_deg=0.0,
                       descent_deg=10.0, flight_time_s=0.4, lead=False, min_clearance_m=0.3,
                       min_path_clearance_m=0.0, min_launch_height_m=0.5)
    p_WE = np.array([0.0, 0.0, 0.6])
    ball = throw.resolve(0.0, p_WE, np.zeros(3), clearance)
    assert isinstance(ball, Ballistic)
    np.testing.assert_allclose(ball.aim, [0.0, 0.0, 0.6 + AIM_RAISE_STEP_M], atol=1e-9)
    assert clearance(np.array(ball.launch_position)) >= 0.3
    np.testing.assert_allclose(ball.position_at(ball.aim_time_s), ball.aim, atol=1e-9)
    # not allowed to raise it: the throw is not made, and the ball never enters the scene
    none = dc.replace(throw, max_aim_raise_m=0.0).resolve(0.0, p_WE, np.zeros(3), clearance)
    assert isinstance(none, NoThrow) and none.threats() == []
    assert is_absent(none.position_at(0.1)) and np.all(none.velocity_at(0.1) == 0.0)
    assert "0.3 m off the robot" in none.reason
    np.testing.assert_allclose(none.aim, p_WE)
    with pytest.raises(ScenarioError, match="max_aim_raise_m"):
        dc.replace(throw, max_aim_raise_m=-0.1).validate("throw")


def test_a_throw_not_made_is_listed_and_is_no_threat():
    """A thrower who must stand 5 m off the robot in a 9 m hall cannot throw from 0.4 s
    of flight: the run lists the throw in ``throws_not_made`` and counts no threat."""
    scenario = realize_scenario(with_controller(load_scenario(
        DIAGRAMS / "exp2_flying_balls.yaml", overrides=(
            "{obstacles: [{name: b, radius: 0.1, motion: !AimedThrow {launch_time_s: 0.3, "
            "offset: [0.0, 0.0, -0.1], speed: 2.0, flight_time_s: 0.4, "
            "min_clearance_m: 5.0}}]}")), "sewb"))
    _, metrics = simulate(scenario, duration_s=1.0)
    assert metrics["throws_not_made_total"] == 1
    (entry,) = metrics["throws_not_made"]
    assert entry["obstacle"] == "b" and entry["launch_time_s"] == pytest.approx(0.3, abs=0.003)
    assert "5.0 m off the robot" in entry["reason"]
    assert metrics["threats_total"] == 0 and metrics["threats"] == []
    assert metrics["min_obstacle_distance_m"] > 0.3  # nothing came


def test_throw_at_robot_draws_are_seeded_and_within_their_ranges():
    spec = ThrowAtRobot(launch_time_range_s=[1.0, 2.0], speed_range=[1.5, 2.0],
                        flight_time_range_s=[0.3, 0.5])
    spec.validate("spec")
    a, b = spec.realize(np.random.default_rng(3)), spec.realize(np.random.default_rng(3))
    assert a == b and a != spec.realize(np.random.default_rng(4))
    for seed in range(20):
        t = spec.realize(np.random.default_rng(seed))
        assert 1.0 <= t.launch_time_s <= 2.0 and 1.5 <= t.speed <= 2.0
        assert 0.3 <= t.flight_time_s <= 0.5
        assert np.all(np.array(t.offset) >= spec.offset.low)
        assert spec.realize(np.random.default_rng(seed), speed=3.0).speed == 3.0


def test_station_throws_at_a_still_robot_and_hits_the_ee():
    """The sim station resolves the throw at its launch from the true robot: with the robot
    standing still the ball reaches EE + offset at the drawn time."""
    scenario = realize_scenario(load_scenario(DIAGRAMS / "exp2_flying_balls.yaml", overrides=(
        "{obstacles: [{name: b, radius: 0.1, motion: !AimedThrow {launch_time_s: 0.5, "
        "offset: [0.0, 0.0, -0.1], speed: 2.0, approach_yaw_deg: 90.0, descent_deg: 10.0, "
        "flight_time_s: 0.35, min_clearance_m: 0.4}}]}")))
    station, world = MakeStation(scenario)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    station.GetInputPort("mm.velocity_commanded").FixValue(context, np.zeros(9))
    simulator.AdvanceTo(0.3)
    p = station.GetOutputPort("truth.obstacle_position").Eval(context)
    assert is_absent(p)  # not thrown yet
    simulator.AdvanceTo(0.51)
    obstacles = station.GetSubsystemByName("obstacles")
    (ball,) = obstacles.resolved_motions(obstacles.GetMyContextFromRoot(context))
    assert isinstance(ball, Ballistic) and ball.launch_time_s == pytest.approx(0.5, abs=0.003)
    assert ball.aim_time_s <= 0.5 + 0.35 + 0.003
    simulator.AdvanceTo(ball.aim_time_s)
    q = station.GetOutputPort("mm.state_measured").Eval(context)[:10]
    p_WE = KinematicsEvaluator(world.plant, world.robot_instance, world.ee_frame).ee_position(q)
    p = station.GetOutputPort("truth.obstacle_position").Eval(context)
    np.testing.assert_allclose(p, p_WE + [0.0, 0.0, -0.1], atol=1e-6)
    np.testing.assert_allclose(ball.aim, p, atol=1e-6)  # made as drawn: the aim not raised


# --- scenarios: draws, YAML, the sensor --------------------------------------------------

@pytest.mark.parametrize("name", ["exp2_flying_balls", "exp3a_single_pole", "exp3b_two_poles"])
def test_realized_scenario_is_reproducible_and_round_trips(name):
    scenario = load_scenario(DIAGRAMS / f"{name}.yaml")
    a = realize_scenario(scenario)
    assert a == realize_scenario(scenario)
    assert realize_scenario(a) == a  # idempotent: nothing left to draw
    other = realize_scenario(dc.replace(scenario, random_seed=1))
    assert other.obstacles != a.obstacles
    assert all(threats_of(o.motion) for o in a.obstacles if o.kind != "shaft")  # a shaft: none
    back = yaml_load_typed(schema=Scenario, data=yaml_dump_typed(a))
    assert back.obstacles == a.obstacles  # the run folder's scenario.yaml replays the draw


def test_threat_speed_overrides_every_draw():
    scenario = load_scenario(DIAGRAMS / "exp3b_two_poles.yaml", overrides="threat_speed_m_s: 3.0")
    assert all(o.motion.speed == 3.0 for o in realize_scenario(scenario).obstacles
               if o.kind != "shaft")
    with pytest.raises(ScenarioError, match="threat_speed_m_s"):
        load_scenario(DIAGRAMS / "exp3b_two_poles.yaml", overrides="threat_speed_m_s: -1")


def test_sensor_does_not_see_a_sphere_out_of_the_scene():
    sensor = ObstacleSensor(num_spheres=2, rate_hz=100.0, noise_m=0.01, dropout=0.0, seed=0)
    simulator = Simulator(sensor)
    context = simulator.get_mutable_context()
    sensor.get_input_port().FixValue(context, np.concatenate([ABSENT_POSITION, [1, 2, 3]]))
    simulator.AdvanceTo(0.025)  # a few samples
    out = sensor.get_output_port().Eval(context).reshape(2, 3)
    assert np.all(np.isnan(out[0]))
    np.testing.assert_allclose(out[1], [1, 2, 3], atol=0.05)


# --- per-threat metrics -----------------------------------------------------------------

def test_threat_record_closest_approach_deviation_and_recovery():
    rec = ThreatRecord(0, "pole", Threat("stab", start_s=1.0, end_s=2.0))
    # (t, distance of that obstacle, EE error)
    for t, d, err in [(0.5, 0.05, 0.0), (1.0, 0.8, 0.002), (1.5, 0.2, 0.3), (2.0, 0.4, 0.1),
                      (2.5, 0.1, 0.05), (3.0, 0.9, 0.5 * RECOVERY_TOLERANCE_M), (3.5, 0.9, 0.4)]:
        rec.update(t, d, err)
    report = rec.report(last_time_s=4.0)
    assert report["closest_approach_m"] == 0.2  # only inside the window
    assert report["max_ee_deviation_m"] == 0.3  # until it was back
    assert report["recovered"] and report["recovery_time_s"] == pytest.approx(1.0)
    late = ThreatRecord(0, "pole", Threat("swing", start_s=5.0, end_s=6.0)).report(4.0)
    assert not late["passed"] and late["closest_approach_m"] is None
    totals = threat_totals([report, late])
    assert totals["threats_total"] == 2 and totals["threats_recovered"] == 1
    assert totals["threats_passed"] == 1
    assert totals["threat_closest_approach_m"] == 0.2
    assert totals["threat_recovery_time_max_s"] == pytest.approx(1.0)


def test_threat_record_names_the_parts_it_touched_by_first_contact():
    """The base's and the arm's closest approaches apart, and the parts a threat touched
    in its window in the order it touched them; a contact outside the window is not the
    threat's."""
    rec = ThreatRecord(0, "ball", Threat("throw", start_s=1.0, end_s=2.0))
    # (t, base distance, arm distance)
    for t, base, arm in [(0.5, -0.3, -0.3), (1.0, 0.5, 0.2), (1.2, 0.3, -0.05),
                         (1.4, -0.02, 0.1), (1.6, -0.1, -0.2), (2.5, -0.4, 0.6)]:
        rec.update(t, min(base, arm), 0.0, True, base, arm)
    report = rec.report(last_time_s=3.0)
    assert report["hit_parts"] == ["arm", "base"]
    assert report["closest_base_m"] == -0.1 and report["closest_arm_m"] == -0.2
    assert report["closest_approach_m"] == -0.2
    clear = ThreatRecord(0, "ball", Threat("throw", start_s=1.0, end_s=2.0))
    clear.update(1.5, 0.3, 0.0, True, 0.3, math.inf)  # no arm pair within the cut-off
    report = clear.report(last_time_s=3.0)
    assert report["hit_parts"] == [] and report["closest_arm_m"] is None
    both = ThreatRecord(0, "ball", Threat("throw", start_s=1.0, end_s=2.0))
    both.update(1.5, -0.2, 0.0, True, -0.2, -0.01)  # both at one tick: the deeper first
    assert both.report(3.0)["hit_parts"] == ["base", "arm"]


def test_a_run_without_threats_reports_none():
    totals = threat_totals([])
    assert totals["threats_total"] == 0 and totals["threat_closest_approach_m"] is None


# --- a short seeded run of each scenario file --------------------------------------------

@pytest.mark.parametrize("name,duration", [("exp3a_single_pole", 4.5),
                                           ("exp3b_two_poles", 4.5),
                                           ("exp2_flying_balls", 3.5)])
def test_short_seeded_run_of_each_scenario(name, duration):
    scenario = realize_scenario(with_controller(load_scenario(DIAGRAMS / f"{name}.yaml"),
                                                "sewb"))
    assembled, metrics = simulate(scenario, duration_s=duration)
    assert metrics["simulated_s"] == pytest.approx(duration, abs=0.01)
    assert metrics["threats_total"] + metrics.get("throws_not_made_total", 0) == sum(
        len(threats_of(o.motion)) for o in scenario.obstacles)
    assert len(metrics["threats"]) == metrics["threats_total"]
    started = [t for t in metrics["threats"] if t["start_s"] <= duration]
    assert started, "the scenario's first threat should come within the short run"
    for t in started:
        assert t["closest_approach_m"] is not None and t["closest_approach_m"] < 3.0
    assert metrics["bad_inputs"] == 0
    if name == "exp2_flying_balls":
        # a ball that has come down is dropped by the predictor (drop_below_height_m)
        landed = [t for t in metrics["threats"] if t["end_s"] < duration - 0.1]
        assert metrics["predictor"]["dropped"] >= len(landed)
    if name.startswith("exp3"):
        assert metrics["success"]  # the EE was on its target before the attack
        if name == "exp3a_single_pole":  # (Exp 3b seed 0's base swing hits the realistic
            assert metrics["collisions"] == 0  # robot, though avoidable: docs/results.md)
    rows = np.array(assembled.monitor.record.rows)
    assert np.all(np.isfinite(rows[:, 1:20]))  # q and u are never NaN


def test_the_monitor_s_narrow_cutoff_between_log_rows_changes_no_metric(monkeypatch):
    """Between log rows the monitor queries only as far as a running minimum can change;
    the metrics are those of the full 3 m query every tick."""
    # seed 99 without the nominal's steering (which dodges it): the base pole's shaft
    # sweeps the base from 3.3 s for about a second, so the run has a collision that ends,
    # and after the attacks both running minima are negative (a cut-off below zero then
    # hid the end of the collision: 105 collisions)
    scenario = realize_scenario(with_controller(load_scenario(
        DIAGRAMS / "exp3b_two_poles.yaml",
        overrides="{random_seed: 99, controller: {escape_steer_kinds: []}}"), "sewb"))
    _, narrow = simulate(scenario, duration_s=7.0)
    monkeypatch.setattr(RunMonitor, "cutoff_needed", lambda self, t: TRUTH_CUTOFF_M)
    _, full = simulate(scenario, duration_s=7.0)
    assert 1 <= full["collisions"] <= 3 and full["time_in_collision_s"] < 1.5
    # the shaft of the base's pole made the run's deepest contact (its tip stayed 0.27 m
    # off): that pole's threat reports it
    (base_pole,) = [t for t in full["threats"] if t["obstacle"] == "pole_base"]
    assert base_pole["closest_approach_m"] == pytest.approx(full["min_obstacle_distance_m"])
    assert base_pole["closest_approach_m"] < 0.0
    timing = ("tick_time_us", "tick_breakdown_us", "control_frequency_hz", "wall_time_s",
              "realtime_factor")
    for key in full:
        if key == "route":  # its plans' wall times aside
            for k in ("plans", "replans"):
                assert narrow[key][k] == full[key][k], k
        elif key not in timing:
            assert narrow[key] == full[key], key
    assert full["threats"] and full["min_arm_distance_m"] < TRUTH_CUTOFF_M


def test_the_monitor_s_closed_forms_give_scenegraph_s_metrics():
    """The true distances from the closed forms (monitor_distances: analytic, the default)
    against SceneGraph's query at every tick, on the run with a collision that ends (above):
    the same collisions, time in collision and deepest contact (SceneGraph's, in both), the
    distances apart never above SceneGraph's and within its GJK's tolerance below; every log
    row checked; the controller's run the same."""
    scenario = realize_scenario(with_controller(load_scenario(
        DIAGRAMS / "exp3b_two_poles.yaml",
        overrides="{random_seed: 99, controller: {escape_steer_kinds: []}}"), "sewb"))
    assembled, closed = simulate(scenario, duration_s=7.0)
    rows = np.array(assembled.monitor.record.rows)
    reference, graph = simulate(dc.replace(scenario, monitor_distances="scenegraph"),
                                duration_s=7.0)
    assert (closed["monitor_distances"], graph["monitor_distances"]) == ("analytic", "scenegraph")
    assert closed["truth_checks"] == len(rows) and graph["truth_checks"] == 0
    assert closed["truth_check_above_m"] < 1e-9
    assert closed["truth_check_below_m"] < TRUTH_BELOW_TOL_M
    assert closed["collisions"] == graph["collisions"] >= 1
    assert closed["time_in_collision_s"] == graph["time_in_collision_s"]
    assert closed["min_obstacle_distance_m"] == graph["min_obstacle_distance_m"] < 0.0
    for key in ("min_base_distance_m", "min_arm_distance_m"):
        assert graph[key] - TRUTH_BELOW_TOL_M <= closed[key] <= graph[key] + 1e-9, key
    for a, b in zip(closed["threats"], graph["threats"], strict=True):
        assert b["closest_approach_m"] - TRUTH_BELOW_TOL_M <= a["closest_approach_m"]
        assert a["closest_approach_m"] <= b["closest_approach_m"] + 1e-9
    ref_rows = np.array(reference.monitor.record.rows)
    start = RunMonitor.columns(len(scenario.obstacles)).index("min_distance")
    distance = slice(start, start + 3)  # min_distance, min_distance_base, min_distance_arm
    kept = np.ones(rows.shape[1], bool)
    kept[distance] = False
    np.testing.assert_array_equal(rows[:, kept], ref_rows[:, kept])  # the same run
    assert np.all(rows[:, distance] <= ref_rows[:, distance] + 1e-9)
    assert np.all(rows[:, distance] >= ref_rows[:, distance] - TRUTH_BELOW_TOL_M)


def test_sphere_kinds_include_the_pole():
    SphereObstacle(kind="pole").validate("obstacles[0]")
    with pytest.raises(ScenarioError, match="kind"):
        SphereObstacle(kind="stick").validate("obstacles[0]")


@pytest.mark.parametrize("motion,field", [
    (Tossed(aim=Region([0, 0, 1], [0, 0, 1]), speed_range=[2.0, 1.0]), "speed_range"),
    (Tossed(aim=Region([0, 0, 0.2], [0, 0, 1])), "aim.low"),
    (Thrown(launch=Region([0, 0, 1], [1, 1, 0.5]), aim=Region([2, 0, 1], [2, 0, 1])),
     "launch"),
    (PoleAttack(aim=Region([0, 0, 1], [0, 0, 1]), sweep_deg=400.0), "sweep_deg"),
    (Stab(rest=[1, 0, 1], aim=[1, 0, 1]), r"aim = \[1, 0, 1\]: expected another point than rest"),
    (Swing(withdraw_m=-1.0), "withdraw_m"),
    (ThrowAtRobot(flight_time_range_s=[0.0, 0.5]), "flight_time_range_s"),
    (ThrowAtRobot(min_clearance_m=-1.0), "min_clearance_m"),
    (AimedThrow(descent_deg=95.0), "descent_deg"),
    (AimedThrow(min_launch_height_m=0.05), "min_launch_height_m"),
])
def test_bad_threat_values_name_the_field(motion, field):
    with pytest.raises(ScenarioError, match=field):
        motion.validate("obstacles[0].motion")


def test_a_typo_in_a_threat_field_is_an_error_naming_it(tmp_path):
    text = (DIAGRAMS / "exp3a_single_pole.yaml").read_text().replace("reach_m:", "reach:")
    path = tmp_path / "typo.yaml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match="reach"):
        load_scenario(path)


def test_a_threat_window_ends_when_its_ball_has_landed():
    rec = ThreatRecord(0, "ball", Threat("throw", start_s=1.0, end_s=3.0))
    for t, d, present in [(1.0, 0.9, True), (1.2, 0.3, True), (1.4, 0.5, False),
                          (1.6, 0.05, False)]:
        rec.update(t, d, 0.2, present)
    rec.update(1.8, 0.05, 0.5 * RECOVERY_TOLERANCE_M, False)
    report = rec.report(last_time_s=2.0)
    assert report["end_s"] == pytest.approx(1.4) and report["passed"]
    assert report["closest_approach_m"] == pytest.approx(0.3)  # not after it left
    assert report["recovery_time_s"] == pytest.approx(0.4)
    # not yet in the scene at the window's start (thrown a moment later): still open
    late = ThreatRecord(0, "ball", Threat("throw", start_s=1.0, end_s=3.0))
    late.update(1.0, 3.0, 0.0, False)
    assert late.report(2.0)["end_s"] == 3.0
