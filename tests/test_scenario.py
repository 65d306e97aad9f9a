"""Tests of sewb_drake.scene.scenario (loading, validation, start poses, round trips) and of the
obstacle motions in sewb_drake.scene.obstacles."""

import dataclasses as dc
import math
from pathlib import Path

import numpy as np
import pytest

from sewb_drake.errors import ScenarioError
from sewb_drake.scene.obstacles import BackAndForth, Stationary, Straight, Waypoints
from sewb_drake.scene.scenario import (
    CONTROLLER_PRESETS,
    Scenario,
    draw_start_pose,
    dump_scenario,
    load_scenario,
    preset_of,
    with_controller,
)

ROOT = Path(__file__).resolve().parent.parent
SCENARIO_FILES = sorted((ROOT / "diagrams").glob("*.yaml"))
STALL = ROOT / "diagrams" / "static_stall.yaml"


def test_there_are_scenario_files():
    assert len(SCENARIO_FILES) >= 2


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda p: p.name)
def test_every_scenario_file_loads(path):
    s = load_scenario(path)
    assert isinstance(s, Scenario)
    assert s.name == path.stem
    assert len(s.task.targets) >= 1
    for o in s.obstacles:
        assert o.radius > 0


def test_exp1_matches_the_paper():
    s = load_scenario(ROOT / "diagrams" / "exp1_dynamic.yaml")
    assert s.task.targets == [[-6.0, 4.0, 0.68], [-0.1, 4.3, 0.78], [0.1, 4.3, 0.76],
                              [6.6, 1.0, 0.76]]
    assert s.controller.zeta == 0.8 and s.controller.d_b == 0.3 and s.controller.d_m == 0.25
    assert s.start.x_range == [-0.2, 0.2] and s.start.y_range == [-0.2, 0.2]
    assert all(isinstance(o.motion, BackAndForth) and o.motion.speed == 2.0
               for o in s.obstacles)


def test_missing_file():
    with pytest.raises(ScenarioError, match="nope.yaml"):
        load_scenario(ROOT / "diagrams" / "nope.yaml")


@pytest.mark.parametrize("overrides, field", [
    ("task: {targts: [[1, 2, 3]]}", "targts"),
    ("controller: {zeta_typo: 0.5}", "zeta_typo"),
    ("{obstacles: [{name: b, radiuss: 0.1}]}", "radiuss"),
])
def test_typo_names_the_field(overrides, field):
    with pytest.raises(ScenarioError, match=field):
        load_scenario(STALL, overrides=overrides)


@pytest.mark.parametrize("overrides, field", [
    ("{obstacles: [{name: b, radius: -0.1}]}", "obstacles[0].radius"),
    ("{static_obstacles: [!Cylinder {name: c, radius: -1.0}]}", "static_obstacles[0].radius"),
    ("{static_obstacles: [!Box {name: c, size: [1, 0, 1]}]}", "static_obstacles[0].size[1]"),
    ("controller: {zeta: 1.5}", "controller.zeta"),
    ("controller: {zeta: 0.0}", "controller.zeta"),
    ("controller: {d_b: -0.3}", "controller.d_b"),
    ("controller: {softmin_z: .nan}", "controller.softmin_z"),
    ("controller: {landing_turn_max: 0.0}", "controller.landing_turn_max"),
    ("controller: {escape_horizon_s: 0.0}", "controller.escape_horizon_s"),
    ("controller: {escape_after_s: -0.1}", "controller.escape_after_s"),
    ("controller: {escape_kinds: [airborne, ball]}", "controller.escape_kinds[1]"),
    ("controller: {escape_steer_kinds: [pole, stick]}", "controller.escape_steer_kinds[1]"),
    ("controller: {separation_kinds: [rolling]}", "controller.separation_kinds[0]"),
    ("controller: {pole_lunge_m: 0.0}", "controller.pole_lunge_m"),
    ("controller: {pole_lunge_m: .nan}", "controller.pole_lunge_m"),
    ("task: {targets: [[1.0, 2.0]]}", "task.targets[0]"),
    ("task: {targets: []}", "task.targets"),
    ("controller: {solver: foo}", "controller.solver"),
    ("controller: {l_star: foo}", "controller.l_star"),
    ("controller: {arm_cbf_inputs: base}", "controller.arm_cbf_inputs"),
    ("start: {x_range: [1.0, -1.0]}", "start.x_range"),
    ("start: {arm_q: [0.0, 1.0]}", "start.arm_q"),
    ("robot: {arm_velocity_scale: 1.5}", "robot.arm_velocity_scale"),
    ("{obstacles: [{name: b, kind: flying}]}", "obstacles[0].kind"),
    ("{obstacles: [{name: b, motion: !BackAndForth {a: [0, 0, 0], b: [0, 0, 0]}}]}",
     "obstacles[0].motion.b"),
    ("{obstacles: [{name: b, motion: !Straight {velocity: [1, 0]}}]}",
     "obstacles[0].motion.velocity"),
    ("{obstacles: [{name: b, motion: !Waypoints {points: [[0, 0, 0]]}}]}",
     "obstacles[0].motion.points"),
    ("{obstacles: [{name: pillar}]}", "obstacles[].name"),  # clashes with the static one
    ("predictor: {horizon_s: -1.0}", "predictor.horizon_s"),
    ("driver: {measurement_dropout: 1.0}", "driver.measurement_dropout"),
    ("{monitor_distances: fcl}", "monitor_distances"),
    ("time_limit_s: 0.0", "time_limit_s"),
    ("log_rate_hz: -50.0", "log_rate_hz"),
    ("controller: {rate_hz: .inf}", "controller.rate_hz"),
    ("robot: {base_v_max: 0.0}", "robot.base_v_max"),
    ("robot: {base_omega_max: -2.0}", "robot.base_omega_max"),
    ("nominal: {weight_arm: 0.0}", "nominal.weight_arm"),
    ("driver: {time_step_s: 0.0}", "driver.time_step_s"),
])
def test_bad_value_names_the_field(overrides, field):
    """The message names the field and its value, then what was expected."""
    with pytest.raises(ScenarioError) as info:
        load_scenario(STALL, overrides=overrides)
    message = str(info.value)
    assert f"{field} = " in message and ": expected " in message, message
    assert message.index(f"{field} = ") < message.index(": expected ")


@pytest.mark.parametrize("overrides, message", [
    ("controller: {zeta: 2.0}", "controller.zeta = 2.0: expected in (0, 1)"),
    ("time_limit_s: 0.0", "time_limit_s = 0.0: expected > 0 [s]"),
    ("nominal: {weight_arm: 0.0}", "nominal.weight_arm = 0.0: expected > 0 (H must be PD)"),
    ("{robot: {base_v_max: 0.5}, controller: {landing_escape_speed: 0.6}}",
     "controller.landing_escape_speed = 0.6: expected < robot.base_v_max = 0.5 [m/s]"),
    ("controller: {neo_influence_m: 0.01, neo_stop_m: 0.05}",
     "controller.neo_influence_m = 0.01: expected > neo_stop_m = 0.05 >= 0 [m]"),
])
def test_bad_value_message_in_full(overrides, message):
    with pytest.raises(ScenarioError) as info:
        load_scenario(STALL, overrides=overrides)
    assert str(info.value) == message


@pytest.mark.parametrize("overrides, field", [
    ("{static_obstacles: [!Cylinder {name: c, center_xy: [.nan, 0.0]}]}",
     "static_obstacles[0].center_xy"),
    ("start: {arm_q: [.nan, 0, 0, -2, 0, 2, 0]}", "start.arm_q"),
    ("task: {settle_s: -1.0}", "task.settle_s"),
    ("task: {stall_timeout_s: 0.0}", "task.stall_timeout_s"),
    ("task: {stall_progress_m: -0.1}", "task.stall_progress_m"),
    ("{obstacles: [{name: b, motion: !Straight {start_time_s: .nan}}]}",
     "obstacles[0].motion.start_time_s"),
    ("{obstacles: [{name: b, motion: !BackAndForth {phase_s: .nan}}]}",
     "obstacles[0].motion.phase_s"),
])
def test_non_finite_values_are_rejected(overrides, field):
    with pytest.raises(ScenarioError, match=field.replace("[", r"\[").replace("]", r"\]")):
        load_scenario(STALL, overrides=overrides)


def test_unknown_motion_tag_is_an_error():
    with pytest.raises(ScenarioError, match="Teleport"):
        load_scenario(STALL, overrides="{obstacles: [{name: b, motion: !Teleport {}}]}")


@pytest.mark.parametrize("overrides, message", [
    ("controller: {zeta: abc}", "--set: controller.zeta = 'abc': expected a number"),
    ("task: {targets: [[1, 2, x]]}", "--set: task.targets[0][2] = 'x': expected a number"),
    ("random_seed: 1.5", "--set: random_seed = 1.5: expected an integer"),
    ("controller: {aci_base: maybe}",
     "--set: controller.aci_base = 'maybe': expected true or false"),
    ("controller: {zeta: [1, 2]}", "--set: controller.zeta = [1, 2]: expected a number"),
    ("predictor: {drop_below_height_m: abc}",
     "--set: predictor.drop_below_height_m = 'abc': expected a number"),
    ("controller: {zetaa: 0.5}",
     "--set: controller.zetaa = 0.5: expected a field of ControllerConfig (did you mean 'zeta'?)"),
    ("controller: [1]",
     "--set: controller = [1]: expected a mapping of ControllerConfig's fields"),
    ("static_obstacles: [!Cylinder {name: a, center_xy: [0, q], radius: 1, height: 1}]",
     "--set: static_obstacles[0].center_xy[1] = 'q': expected a number"),
    ("static_obstacles: [!Cone {name: a}]",
     "--set: static_obstacles[0] = '!Cone': expected one of !Cylinder, !Box, !Clutter"),
    ("{obstacles: [{name: b, radius: 0.1, motion: !BackAndForth {a: [0, 0, 1], b: [1, 1, 1], "
     "speed: fast}}]}", "--set: obstacles[0].motion.speed = 'fast': expected a number"),
    ("driver: !RosDriver {command_rate_hz: fast}",
     "--set: driver.command_rate_hz = 'fast': expected a number"),
])
def test_a_value_of_the_wrong_type_names_its_field_its_value_and_the_type(overrides, message):
    """pydrake's own message for these lacks the field ("could not convert string to
    float: 'abc'") or its path; the scenario loader names both (yaml_fields.misfit)."""
    with pytest.raises(ScenarioError) as e:
        load_scenario(STALL, overrides=overrides)
    assert str(e.value) == message


def test_a_wrong_type_in_a_file_names_the_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\ntask:\n  targets: [[1, 0, 0.7]]\ncontroller:\n  zeta: abc\n")
    with pytest.raises(ScenarioError) as e:
        load_scenario(bad)
    assert str(e.value) == f"{bad}: controller.zeta = 'abc': expected a number"


def test_numbers_pyyaml_reads_as_strings_are_not_misfits():
    """1e-3 is a number to yaml_load_typed, a string to PyYAML: the misfit search, which
    reads with PyYAML, must not blame it (only the wrong field, which comes after it)."""
    from sewb_drake.scene.scenario import ControllerConfig
    from sewb_drake.scene.yaml_fields import misfit

    assert load_scenario(STALL, overrides="controller: {cutoff_m: 1e-3}").controller.cutoff_m \
        == 1e-3
    assert misfit(ControllerConfig, "{cutoff_m: 1e-3, zeta: abc}") == \
        "zeta = 'abc': expected a number"
    assert misfit(ControllerConfig, "{cutoff_m: 1e-3, zeta: 0.5}") is None


def test_overrides_apply_on_top_of_the_file():
    s = load_scenario(STALL, overrides="controller: {d_b: 0.5}\nrandom_seed: 7")
    assert s.controller.d_b == 0.5
    assert s.random_seed == 7
    assert s.controller.zeta == 0.8  # untouched fields keep the file's / defaults
    assert s.task.targets == [[5.0, 0.0, 0.7]]


def test_with_controller_presets():
    s = load_scenario(STALL)
    for name, fields in CONTROLLER_PRESETS.items():
        t = with_controller(s, name)
        for key, value in fields.items():
            assert getattr(t.controller, key) == value
    cbf = with_controller(s, "cbf")
    assert not cbf.controller.aci_base and not cbf.controller.aci_arm
    assert cbf.nominal == s.nominal  # a preset without nominal fields keeps the scenario's
    paper = with_controller(s, "paper")  # the paper as printed: hard ACI, T = d - h, a stop
    c = paper.controller
    assert (c.aci_soft_weight, c.aci_gain_base, c.aci_gain_arm, c.fallback) == (0, 1, 1, "stop")
    assert (c.arm_cbf_inputs, c.arm_aci_inputs, c.base_aci_point) == ("arm_only", "arm_only",
                                                                      "witness")
    assert not (c.time_varying or c.base_landing or c.brake_escape or c.escape_steer_kinds
                or c.brake_urgency or c.plan_drives or c.side_lock or c.safety_margin_m
                or c.separation_kinds)
    assert paper.nominal.posture_gain == 0.0 and s.nominal.posture_gain > 0.0
    assert preset_of(c) == "paper" and preset_of(s.controller) == "sewb"
    assert s.controller.aci_base  # the original is not modified
    with pytest.raises(ScenarioError, match="foo"):
        with_controller(s, "foo")


# --------------------------------------------------------------------------- start pose
def test_draw_start_pose_deterministic_and_in_range():
    base = load_scenario(ROOT / "diagrams" / "exp1_dynamic.yaml")
    poses = []
    for seed in range(20):
        s = dc.replace(base, random_seed=seed)
        q = draw_start_pose(s)
        np.testing.assert_array_equal(q, draw_start_pose(s))
        assert q.shape == (10,)
        assert -0.2 <= q[0] <= 0.2 and -0.2 <= q[1] <= 0.2
        assert 0.0 <= q[2] <= 2 * math.pi
        np.testing.assert_array_equal(q[3:], s.start.arm_q)
        poses.append(q[:3])
    poses = np.array(poses)
    assert len({tuple(p) for p in poses}) == 20  # seeds differ
    assert np.ptp(poses[:, 2]) > math.pi  # headings spread over the range


def test_draw_start_pose_degenerate_ranges():
    s = load_scenario(STALL)
    np.testing.assert_array_equal(draw_start_pose(s)[:3], [0.0, 0.0, 0.0])
    s = load_scenario(STALL, overrides="start: {x_range: [1.5, 1.5], yaw_range: [0.3, 0.3]}")
    q = draw_start_pose(s)
    assert q[0] == 1.5 and q[1] == 0.0 and q[2] == 0.3


# --------------------------------------------------------------------------- round trip
@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda p: p.name)
def test_dump_then_load_round_trips(path, tmp_path):
    s = load_scenario(path, overrides="controller: {softmin_delta: 0.01}")
    out = tmp_path / "dumped.yaml"
    out.write_text(dump_scenario(s))
    s2 = load_scenario(out)
    assert s2 == s
    assert dump_scenario(s2) == dump_scenario(s)


def test_dump_keeps_union_types(tmp_path):
    s = load_scenario(ROOT / "diagrams" / "exp1_dynamic.yaml")
    out = tmp_path / "dumped.yaml"
    out.write_text(dump_scenario(s))
    s2 = load_scenario(out)
    assert [type(o) for o in s2.static_obstacles] == [type(o) for o in s.static_obstacles]
    assert [type(o.motion) for o in s2.obstacles] == [type(o.motion) for o in s.obstacles]


# --------------------------------------------------------------------------- motions
H = 1e-6


def _fd_velocity(motion, t):
    return (motion.position_at(t + H) - motion.position_at(t - H)) / (2 * H)


MOTIONS = {
    "stationary": (Stationary(position=[1.0, 2.0, 0.3]), [0.0, 1.0, 7.3]),
    "straight": (Straight(start=[0.0, 1.0, 0.5], velocity=[1.5, -0.5, 0.2], start_time_s=1.0),
                 [0.5, 1.5, 4.0]),
    "back_and_forth": (BackAndForth(a=[0.0, 3.0, 0.15], b=[0.0, 6.0, 0.15], speed=2.0,
                                    phase_s=0.3), [0.1, 1.0, 2.0, 3.3, 7.7]),
    "waypoints": (Waypoints(points=[[0, 0, 0], [2, 0, 0], [2, 1, 1]], speed=0.5,
                            start_time_s=0.5), [0.2, 1.0, 3.0, 5.0, 8.0, 20.0]),
    "waypoints_loop": (Waypoints(points=[[0, 0, 0], [2, 0, 0], [2, 2, 0]], speed=1.0,
                                 loop=True), [0.5, 1.5, 3.0, 5.0, 7.5, 9.0]),
}


@pytest.mark.parametrize("name", MOTIONS)
def test_velocity_is_the_derivative_of_position(name):
    motion, times = MOTIONS[name]
    motion.validate(name)
    for t in times:
        np.testing.assert_allclose(motion.velocity_at(t), _fd_velocity(motion, t), atol=1e-6,
                                   err_msg=f"{name} at t = {t}")


@pytest.mark.parametrize("name", MOTIONS)
def test_velocity_matches_on_a_dense_grid_away_from_kinks(name):
    motion, _ = MOTIONS[name]
    ts = np.linspace(0.0, 12.0, 1201) + 0.0037  # off the kinks of these motions
    for t in ts:
        np.testing.assert_allclose(motion.velocity_at(t), _fd_velocity(motion, t), atol=1e-5,
                                   err_msg=f"{name} at t = {t}")


def test_back_and_forth_hits_a_and_b():
    m = BackAndForth(a=[0.0, 3.0, 0.15], b=[0.0, 6.0, 0.15], speed=2.0)
    length = 3.0
    np.testing.assert_allclose(m.position_at(0.0), m.a)
    np.testing.assert_allclose(m.position_at(length / m.speed), m.b, atol=1e-12)
    np.testing.assert_allclose(m.position_at(2 * length / m.speed), m.a, atol=1e-12)
    np.testing.assert_allclose(m.position_at(10 * length / m.speed), m.a, atol=1e-9)
    np.testing.assert_allclose(m.velocity_at(0.1), [0.0, 2.0, 0.0])
    np.testing.assert_allclose(m.velocity_at(1.6), [0.0, -2.0, 0.0])
    ys = [m.position_at(t)[1] for t in np.linspace(0, 10, 2001)]
    assert min(ys) == pytest.approx(3.0, abs=1e-9) and max(ys) == pytest.approx(6.0, abs=1e-9)
    shifted = BackAndForth(a=m.a, b=m.b, speed=2.0, phase_s=0.5)
    np.testing.assert_allclose(shifted.position_at(0.0), m.position_at(0.5))


def test_straight_waits_then_moves():
    m = Straight(start=[1.0, 0.0, 0.0], velocity=[2.0, 0.0, 0.0], start_time_s=1.0)
    np.testing.assert_allclose(m.position_at(0.5), [1.0, 0.0, 0.0])
    np.testing.assert_allclose(m.velocity_at(0.5), 0.0)
    np.testing.assert_allclose(m.position_at(2.0), [3.0, 0.0, 0.0])


def test_waypoints_path_and_end():
    m = Waypoints(points=[[0, 0, 0], [2, 0, 0], [2, 1, 1]], speed=0.5, start_time_s=0.5)
    np.testing.assert_allclose(m.position_at(0.0), [0, 0, 0])
    np.testing.assert_allclose(m.position_at(0.5 + 4.0), [2, 0, 0], atol=1e-12)
    total = 2.0 + math.sqrt(2.0)
    np.testing.assert_allclose(m.position_at(0.5 + total / 0.5 + 3.0), [2, 1, 1])
    np.testing.assert_allclose(m.velocity_at(0.5 + total / 0.5 + 3.0), 0.0)  # holds still
    np.testing.assert_allclose(np.linalg.norm(m.velocity_at(2.0)), 0.5)
    loop = Waypoints(points=[[0, 0, 0], [2, 0, 0], [2, 2, 0]], speed=1.0, loop=True)
    period = 4.0 + math.sqrt(8.0)
    np.testing.assert_allclose(loop.position_at(period + 1.0), loop.position_at(1.0),
                               atol=1e-9)


def test_back_and_forth_positions_and_velocities_follow_its_segment():
    """Out along a -> b at its speed, back, and again; the segment's numbers are kept
    between calls, and made again when a or b changes."""
    m = BackAndForth(a=[0.0, 0.0, 1.0], b=[2.0, 0.0, 1.0], speed=1.0)
    np.testing.assert_allclose(m.position_at(0.5), [0.5, 0.0, 1.0])
    np.testing.assert_allclose(m.velocity_at(0.5), [1.0, 0.0, 0.0])
    np.testing.assert_allclose(m.position_at(3.0), [1.0, 0.0, 1.0])  # on the way back
    np.testing.assert_allclose(m.velocity_at(3.0), [-1.0, 0.0, 0.0])
    np.testing.assert_allclose(m.position_at(4.5), [0.5, 0.0, 1.0])  # out again
    m.b = [0.0, 4.0, 1.0]
    np.testing.assert_allclose(m.position_at(0.5), [0.0, 0.5, 1.0])
    np.testing.assert_allclose(m.velocity_at(5.0), [0.0, -1.0, 0.0])
    assert m == BackAndForth(a=[0.0, 0.0, 1.0], b=[0.0, 4.0, 1.0], speed=1.0)


def test_the_ablation_stacks_every_addition_from_the_paper_to_sewb():
    """The ablation's steps: the paper preset, then each addition on top of the ones
    before it, in order; the last step is sewb itself (its controller and its nominal),
    and every step differs from the one before."""
    from sewb_drake.scene.scenario import ADDITIONS, ablation_steps

    steps = ablation_steps()
    assert steps[0] == "paper" and len(steps) == len(ADDITIONS) + 1
    s = load_scenario(STALL)
    configs = [with_controller(s, step) for step in steps]
    sewb = with_controller(s, "sewb")
    assert configs[-1].controller == sewb.controller and configs[-1].nominal == sewb.nominal
    for before, after in zip(configs[:-1], configs[1:], strict=True):
        assert (before.controller, before.nominal) != (after.controller, after.nominal)
    with pytest.raises(ScenarioError, match="ablation step"):
        with_controller(s, "paper+nothing")


def test_a_hardware_driver_s_timing_is_what_the_controller_plans_with():
    """The ROS and FCI drivers' ``timing`` reaches drives_of (and so the drive plan); its
    defaults are the sim robot's; a bad value is refused naming it; the FCI driver's
    nested ros section has no timing of its own."""
    from sewb_drake.scene.scenario import Drives, drives_of
    from sewb_drake.scene.timing import StationTiming

    exp1 = Path(__file__).resolve().parent.parent / "diagrams" / "exp1_dynamic.yaml"
    ros = load_scenario(exp1, overrides="driver: !RosDriver {timing: {mocap_latency_s: 0.03, "
                        "base_lag_s: 0.1}}")
    drives = drives_of(ros)
    assert drives.mocap_latency_s == 0.03 and drives.base_lag_s == 0.1
    assert drives.base_acceleration == [ros.driver.base_acceleration_max,
                                        ros.driver.base_angular_acceleration_max]
    fci = load_scenario(exp1, overrides="driver: !FciDriver {timing: {arm_lag_s: 0.02}}")
    assert drives_of(fci).arm_lag_s == 0.02
    assert drives_of(fci).arm_jerk == list(fci.driver.joint_jerk_limits)
    assert Drives().timing() == StationTiming()  # the same defaults everywhere
    with pytest.raises(ScenarioError, match=r"driver\.timing\.mocap_latency_s = -1"):
        load_scenario(exp1, overrides="driver: !RosDriver {timing: {mocap_latency_s: -1}}")
    with pytest.raises(ScenarioError, match=r"driver\.timing\.base_state_latency_s \+ "
                       "base_state_jitter_s = 0.31 s: expected at most the predictor's"):
        load_scenario(exp1, overrides="driver: !FciDriver {timing: {base_state_latency_s: 0.3}}")
    with pytest.raises(ScenarioError, match=r"driver\.ros\.timing = \{'arm_lag_s': 0\.1\}"):
        load_scenario(exp1, overrides="driver: !FciDriver {ros: {timing: {arm_lag_s: 0.1}}}")
