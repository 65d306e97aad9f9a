"""The route over the static map (control/route.py, diagram/route.py) and !Clutter."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from sewb_drake.app.run import build_diagram, run_scenario
from sewb_drake.control.route import ArmReach, Polygons, RouteMap, goal_points, route_to
from sewb_drake.diagram.route import ROUTE_STATUS, RoutePlanner
from sewb_drake.errors import ScenarioError
from sewb_drake.model.kinematics import KinematicsEvaluator
from sewb_drake.model.world_model import WorldModel
from sewb_drake.scene.clutter import Clutter
from sewb_drake.scene.obstacles import Box, Cylinder
from sewb_drake.scene.scenario import (
    ControllerConfig,
    Scenario,
    StartConfig,
    TaskConfig,
    draw_statics,
    load_scenario,
    realize_scenario,
)

GROW = 0.5  # [m]
REACH = ArmReach(shoulder=(0.1, 0.733), radius_m=0.855, reach_max_m=0.85, deck_offset_m=0.1)


def outline_distance(p: np.ndarray, o) -> float:
    """The exact distance [m] from a floor point to an obstacle's outline (0 inside)."""
    if isinstance(o, Cylinder):
        return max(0.0, math.dist(p, o.center_xy) - o.radius)
    cs, sn = math.cos(o.yaw), math.sin(o.yaw)
    dx, dy = p[0] - o.center[0], p[1] - o.center[1]
    lx, ly = cs * dx + sn * dy, -sn * dx + cs * dy
    ex = max(abs(lx) - 0.5 * o.size[0], 0.0)
    ey = max(abs(ly) - 0.5 * o.size[1], 0.0)
    return math.hypot(ex, ey)


def dense(path: np.ndarray, spacing: float = 0.01) -> np.ndarray:
    points = [path[0]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(1, int(math.ceil(np.linalg.norm(b - a) / spacing)))
        points += [a + (b - a) * k / n for k in range(1, n + 1)]
    return np.array(points)


def clutter_scene(seed: int) -> list:
    scenario = Scenario(task=TaskConfig(targets=[[5.6, 1.0, 0.75], [5.6, -1.2, 0.9]]),
                        static_obstacles=[Clutter()], random_seed=seed)
    return draw_statics(scenario).static_obstacles


@pytest.mark.parametrize("seed", range(6))
def test_the_route_keeps_off_the_grown_obstacles(seed):
    statics = clutter_scene(seed)
    route_map = RouteMap.of(statics, GROW, deck_top_m=0.4)
    route = route_to(route_map, np.array([5.6, 1.0, 0.75]), REACH, "target 1")
    assert route.plan is not None, route.reason
    step = route.plan.follow(np.array([0.0, 0.0]))
    assert step is not None
    samples = dense(step.path)
    worst = min(outline_distance(p, o) for p in samples for o in statics)
    assert worst >= GROW - 1e-6  # every point of it, not only its corners
    # the length is the path's, and it ends at a goal within the arm's reach
    assert step.length == pytest.approx(np.linalg.norm(np.diff(step.path, axis=0),
                                                       axis=1).sum(), abs=1e-6)
    assert math.dist(step.path[-1], (5.6, 1.0)) <= REACH.goal_radius(0.75) + 1e-9
    # the carrot is in sight of the deck: the straight way to it keeps off too
    carrot = route.plan.carrot(step, 1.2)
    line = dense(np.array([step.path[0], carrot]))
    assert min(outline_distance(p, o) for p in line for o in statics) >= GROW - 1e-6


def test_the_segment_test_against_a_dense_sampling():
    """Polygons.clear says a segment crosses no polygon's interior exactly when no point
    sampled along it is strictly inside one; touching an edge is clear."""
    rng = np.random.default_rng(4)
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    polygons = Polygons.of([square, square + [2.5, 0.3]])
    a, b = rng.uniform(-1, 4, (400, 2)), rng.uniform(-1, 4, (400, 2))
    clear = polygons.clear(a, b)
    for i in range(len(a)):
        t = np.linspace(0, 1, 2001)[:, None]
        inside = polygons.inside(a[i] + t * (b[i] - a[i])).any()
        assert clear[i] == (not inside), (a[i], b[i])
    # along an edge, and through a corner only, is clear; across the middle is not
    assert polygons.clear(np.array([-1.0, 0.0]), np.array([[2.0, 0.0]]))[0]
    assert polygons.clear(np.array([-1.0, 1.0]), np.array([[1.0, -1.0]]))[0]
    assert not polygons.clear(np.array([-1.0, 0.5]), np.array([[2.0, 0.5]]))[0]


def wall_with_gap(gap: float, center_y: float = 0.0) -> list:
    """A wall of cylinders across x = 2.5, 12 m long, with one gap of ``gap`` [m] between
    the outlines of the two middle ones, at y = ``center_y``."""
    r = 0.3
    ys = [center_y - (gap / 2 + r) - 2 * r * k for k in range(10)] + [
        center_y + gap / 2 + r + 2 * r * k for k in range(10)]
    return [Cylinder(name=f"c{i}", center_xy=[2.5, y], radius=r, height=1.0)
            for i, y in enumerate(ys)]


def test_a_gap_narrower_than_the_base_is_never_taken():
    # the deck is 0.7 m across; with the margin and the clearance its centre keeps
    # 0.5 m from each outline: a gap under 1.0 m is closed, one above it open
    for gap, through in ((0.72, False), (0.95, False), (1.3, True)):
        route_map = RouteMap.of(wall_with_gap(gap), GROW, deck_top_m=0.4)
        plan = route_to(route_map, np.array([5.0, 0.0, 0.7]), REACH, "target").plan
        step = plan.follow(np.array([0.0, 0.0]))
        samples = dense(step.path)
        crossing = samples[np.argmin(np.abs(samples[:, 0] - 2.5))]
        assert (abs(crossing[1]) < gap / 2 + 0.3) == through, (gap, crossing)
        if not through:
            assert step.length > 12.0  # round the end of the wall


def test_only_obstacles_below_the_deck_top_block_the_base():
    shelf = Box(name="shelf", center=[2.0, 0.0, 1.2], size=[1.0, 3.0, 0.2])  # 1.1 m up
    crate = Box(name="crate", center=[2.0, 0.0, 0.3], size=[1.0, 3.0, 0.6])
    assert len(RouteMap.of([shelf], GROW, deck_top_m=0.4).polygons) == 0
    assert len(RouteMap.of([crate], GROW, deck_top_m=0.4).polygons) == 1


def test_goal_radius_follows_the_arm_reach():
    assert REACH.goal_radius(0.75) == pytest.approx(0.7 * 0.75)  # the reach barrier's bound
    assert 0 < REACH.goal_radius(1.45) < REACH.goal_radius(0.75)
    assert REACH.goal_radius(1.7) == 0.0  # above the arm's reach
    goals = goal_points([1.0, 2.0], 0.5)
    assert np.allclose(goals[0], [1.0, 2.0])
    assert np.allclose(np.linalg.norm(goals[1:17] - [1.0, 2.0], axis=1), 0.25)


def run_folder_metrics(scenario: Scenario, tmp_path, **kwargs) -> dict:
    return run_scenario(scenario, out_dir=tmp_path, plots=False, **kwargs)


def boxed_in(target_xy, half: float = 1.6) -> list:
    x, y = target_xy
    return [Box(name="n", center=[x, y + half, 0.5], size=[2 * half + 0.3, 0.3, 1.0]),
            Box(name="s", center=[x, y - half, 0.5], size=[2 * half + 0.3, 0.3, 1.0]),
            Box(name="e", center=[x + half, y, 0.5], size=[0.3, 2 * half + 0.3, 1.0]),
            Box(name="w", center=[x - half, y, 0.5], size=[0.3, 2 * half + 0.3, 1.0])]


def small_scenario(targets, statics, **controller) -> Scenario:
    return Scenario(
        name="route_test", time_limit_s=20.0,
        start=StartConfig(x_range=[0.0, 0.0], y_range=[0.0, 0.0], yaw_range=[0.0, 0.0]),
        task=TaskConfig(targets=targets, stall_timeout_s=6.0),
        static_obstacles=statics, controller=ControllerConfig(**controller))


@pytest.mark.parametrize("case", ["walled_in", "too_high", "inside_a_crate"])
def test_a_target_with_no_route_stops_the_run_at_once(case, tmp_path):
    target = {"walled_in": [4.0, 0.0, 0.7], "too_high": [3.0, 0.0, 1.9],
              "inside_a_crate": [4.0, 0.0, 0.7]}[case]
    statics = {"walled_in": boxed_in((4.0, 0.0)),
               "too_high": [],
               "inside_a_crate": [Box(name="crate", center=[4.0, 0.0, 0.3],
                                      size=[2.6, 2.6, 0.6])]}[case]
    scenario = small_scenario([[1.0, 0.0, 0.7], target], statics)
    metrics = run_folder_metrics(scenario, tmp_path)
    stopped = metrics["stopped_by"]
    assert stopped.startswith("no route (target 2 of 2 at [")
    expected = {"walled_in": "close every way to it", "too_high": "reaches heights",
                "inside_a_crate": "no base position within the arm's reach"}[case]
    assert expected in stopped
    assert metrics["targets_reached"] == 1  # the first target, which has one, is reached
    assert metrics["simulated_s"] < 12.0  # stopped when the second became the target
    assert (tmp_path / "metrics.json").exists()


def test_the_closed_loop_gets_out_of_a_pocket_where_plain_sewb_stalls(tmp_path):
    pocket = [Box(name="back", center=[2.6, 0.0, 0.5], size=[0.3, 2.6, 1.0]),
              Box(name="left", center=[1.85, 1.15, 0.5], size=[1.2, 0.3, 1.0]),
              Box(name="right", center=[1.85, -1.15, 0.5], size=[1.2, 0.3, 1.0])]
    with_route = run_folder_metrics(small_scenario([[4.2, 0.0, 0.7]], pocket), tmp_path / "on")
    assert with_route["success"] and with_route["collisions"] == 0
    assert with_route["route"]["plans"] >= 1
    plain = run_folder_metrics(small_scenario([[4.2, 0.0, 0.7]], pocket, route=False),
                               tmp_path / "off")
    assert not plain["success"] and plain["stopped_by"] == "stalled"
    assert plain["route"] is None


def planner_alone(statics, target):
    scenario = small_scenario([target], statics)
    world = WorldModel(robot=scenario.robot, spheres=[], statics=statics,
                       with_predicted=False)
    kin = KinematicsEvaluator(world.plant, world.robot_instance, world.ee_frame)
    planner = RoutePlanner(config=scenario.controller, world=world, targets=[target],
                           kinematics=kin, lead_m=2.0)
    context = planner.CreateDefaultContext()
    state = np.zeros(20)
    state[3:10] = scenario.start.arm_q
    planner.GetInputPort("mm.state_measured").FixValue(context, state)
    planner.GetInputPort("task.target").FixValue(context, np.array(target, float))
    return planner, context


def update(simulator, dt: float = 0.05):
    """Advances the planner alone by dt [s] (its updates at 20 Hz); (route.target,
    route.status)."""
    simulator.AdvanceTo(simulator.get_context().get_time() + dt)
    planner, context = simulator.get_system(), simulator.get_context()
    return (planner.GetOutputPort("route.target").Eval(context).copy(),
            planner.GetOutputPort("route.status").Eval(context).copy())


def test_a_static_obstacle_added_in_the_way_makes_the_planner_replan():
    post = Cylinder(name="post", center_xy=[-3.0, 3.0], radius=0.2)
    planner, context = planner_alone([post], [5.0, 0.0, 0.7])
    simulator = Simulator(planner, context)
    target, status = update(simulator)
    assert status[ROUTE_STATUS["state"]] == 2.0  # the goal in sight: the task's target
    assert np.allclose(target, [5.0, 0.0, 0.7])
    wall = Box(name="wall", center=[2.5, 0.0, 0.5], size=[0.4, 3.0, 1.0])
    planner.GetInputPort("map.static_obstacles").FixValue(context, [post, wall])
    target, after = update(simulator)
    assert after[ROUTE_STATUS["replans"]] == status[ROUTE_STATUS["replans"]] + 1
    assert after[ROUTE_STATUS["state"]] == 1.0  # led round the wall now
    assert abs(target[1]) > 0.5 and after[ROUTE_STATUS["remaining_m"]] > 5.0
    # the same map again is no new map
    planner.GetInputPort("map.static_obstacles").FixValue(context, [post, wall])
    _, again = update(simulator)
    assert again[ROUTE_STATUS["replans"]] == after[ROUTE_STATUS["replans"]]


def test_no_progress_blocks_the_corner_and_plans_again():
    planner, context = planner_alone(wall_with_gap(1.3, center_y=2.0), [5.0, 0.0, 0.7])
    simulator = Simulator(planner, context)
    _, first = update(simulator)
    assert first[ROUTE_STATUS["state"]] == 1.0 and first[ROUTE_STATUS["replans"]] == 0
    _, still = update(simulator, ControllerConfig().route_stuck_s - 0.2)
    assert still[ROUTE_STATUS["replans"]] == 0
    _, later = update(simulator, 0.4)  # the robot has not moved since: stuck
    assert later[ROUTE_STATUS["replans"]] == 1
    assert later[ROUTE_STATUS["plans"]] == first[ROUTE_STATUS["plans"]] + 1
    assert later[ROUTE_STATUS["remaining_m"]] > first[ROUTE_STATUS["remaining_m"]]


def test_route_off_builds_todays_diagram():
    scenario = load_scenario("diagrams/exp1_dynamic.yaml", controller="sewb",
                             overrides="controller: {route: false}")
    a = build_diagram(scenario)
    assert a.controller.route is None
    assert not a.diagram.GetSubsystemByName("controller").HasSubsystemNamed("route")
    on = build_diagram(load_scenario("diagrams/exp1_dynamic.yaml", controller="sewb"))
    assert on.controller.route is not None
    for preset in ("paper", "neo", "cbf"):  # the paper's method and baselines have none
        assert not load_scenario("diagrams/exp1_dynamic.yaml",
                                 controller=preset).controller.route


def test_clutter_is_drawn_from_the_seed_and_kept_apart():
    clutter = Clutter(count=12, min_gap_m=0.2, keep_out_m=0.8)
    targets = [[5.6, 1.0, 0.75], [5.6, -1.2, 0.9]]
    scenario = Scenario(task=TaskConfig(targets=targets), static_obstacles=[clutter],
                        random_seed=7)
    drawn = draw_statics(scenario).static_obstacles
    assert drawn == draw_statics(scenario).static_obstacles  # the seed's, every time
    other = draw_statics(dc.replace(scenario, random_seed=8)).static_obstacles
    assert drawn != other
    assert len(drawn) == 12 and {type(o) for o in drawn} == {Box, Cylinder}

    def circle(o):
        if isinstance(o, Cylinder):
            return np.array(o.center_xy), o.radius
        return np.array(o.center[:2]), 0.5 * math.hypot(o.size[0], o.size[1])

    for i, a in enumerate(drawn):
        ca, ra = circle(a)
        assert 0.8 <= ca[0] <= 4.5 and -2.0 <= ca[1] <= 2.0
        size = 2 * a.radius if isinstance(a, Cylinder) else max(a.size[:2])
        assert 0.3 <= size <= 0.7
        for t in [[0.0, 0.0]] + [t[:2] for t in targets]:
            assert np.linalg.norm(ca - t) >= ra + 0.8 - 1e-9
        for b in drawn[i + 1:]:
            cb, rb = circle(b)
            assert np.linalg.norm(ca - cb) >= ra + rb + 0.2 - 1e-9


def test_the_run_folder_holds_the_scene_as_drawn(tmp_path):
    scenario = load_scenario("diagrams/clutter.yaml", overrides="random_seed: 3")
    assert isinstance(scenario.static_obstacles[0], Clutter)
    drawn = realize_scenario(scenario).static_obstacles
    run_scenario(scenario, out_dir=tmp_path, duration_s=0.1, plots=False)
    text = (tmp_path / "scenario.yaml").read_text()
    assert "!Clutter" not in text and text.count("name: clutter_") == 12
    assert load_scenario(tmp_path / "scenario.yaml").static_obstacles == drawn


def test_bad_clutter_and_route_fields_are_refused_with_the_field_named():
    with pytest.raises(ScenarioError, match=r"static_obstacles\[0\]\.size_range_m"):
        load_scenario("diagrams/clutter.yaml",
                      overrides="static_obstacles: [!Clutter {size_range_m: [0.7, 0.3]}]")
    crowded = load_scenario("diagrams/clutter.yaml", overrides=(
        "static_obstacles: [!Clutter {count: 400, x_range: [0, 1], y_range: [0, 1]}]"))
    with pytest.raises(ScenarioError, match=r"static_obstacles\[0\] \(drawn with seed 0\): "
                                            r"obstacle \d+ of count = 400 does not fit"):
        realize_scenario(crowded)
    with pytest.raises(ScenarioError, match=r"controller\.route_lookahead_m = 0\.0"):
        load_scenario("diagrams/exp1_dynamic.yaml",
                      overrides="controller: {route_lookahead_m: 0.0}")


@pytest.mark.parametrize("gap, clearance", [(1.6, 0.3), (1.2, 0.1)])
def test_the_tight_way_is_taken_only_where_the_preferred_one_is_closed(gap, clearance):
    """The deck keeps route_clearance_m (0.3 m) where a gap allows it; a gap that only
    the least clearance (0.1 m) opens is taken rather than the 12 m wall's end."""
    planner, context = planner_alone(wall_with_gap(gap), [5.0, 0.0, 0.7])
    _, status = update(Simulator(planner, context))
    assert status[ROUTE_STATUS["clearance_m"]] == pytest.approx(clearance)
    assert status[ROUTE_STATUS["remaining_m"]] < 6.0  # through the gap


def test_a_long_detour_is_progress_for_the_stall_detector(tmp_path):
    """Round the end of a 6 m wall the EE first goes away from the target for longer than
    the stall timeout; the route's length left falls all the while, and the run is no
    stall."""
    wall = [Box(name="wall", center=[2.0, 0.0, 0.5], size=[0.3, 6.0, 1.0])]
    scenario = dc.replace(small_scenario([[4.0, 0.0, 0.7]], wall), time_limit_s=30.0)
    scenario.task.stall_timeout_s = 3.0
    metrics = run_folder_metrics(scenario, tmp_path)
    assert metrics["success"] and not metrics["stalled"], metrics["stopped_by"]
    assert metrics["collisions"] == 0
