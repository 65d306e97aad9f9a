"""The monitors' distances: the closed forms in place of SceneGraph's query at every tick
(monitor.MonitorDistances), in the run monitor's and the hardware monitor's hands."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from test_world_model import Scene

from sewb_drake.app.hardware_run import CUTOFF_M, HardwareMonitor
from sewb_drake.diagram.systems import STATUS_FIELDS, ModelPositions
from sewb_drake.drivers.ros_station import DRIVER_STATUS_FIELDS
from sewb_drake.model.kinematics import KinematicsEvaluator
from sewb_drake.model.robot import NQ, NU
from sewb_drake.model.world_model import WorldModel
from sewb_drake.scene.obstacles import Box, Cylinder, SphereObstacle
from sewb_drake.scene.scenario import RobotConfig
from sewb_drake.sim.monitor import TRUTH_BELOW_TOL_M, MonitorDistances, _pair_minima, in_contact

SPHERES = [SphereObstacle("ball", 0.1), SphereObstacle("other", 0.15)]
# statics within reach of the robot near the origin: an upright cylinder, a turned box
STATICS = [Cylinder(name="post", center_xy=[0.9, 0.2], radius=0.2, height=1.0),
           Box(name="crate", center=[-0.2, -0.9, 0.3], size=[0.4, 0.8, 0.6], yaw=0.4)]


@pytest.fixture(scope="module")
def scene():
    return Scene(spheres=SPHERES, statics=STATICS)


def _draw(rng):
    """The robot near the statics, the balls around it (some in contact)."""
    q = np.zeros(NQ)
    q[:3] = rng.uniform([-0.5, -0.5, -math.pi], [0.5, 0.5, math.pi])
    q[3:] = rng.uniform(-1.0, 1.0, 7)
    q[6] = rng.uniform(-2.5, -0.5)  # joint 4 inside its limits
    p = rng.uniform([-1.2, -1.2, 0.1], [1.2, 1.2, 1.4], (len(SPHERES), 3))
    return q, p


@pytest.mark.parametrize("seed", range(12))
def test_closed_forms_are_scenegraphs_per_part_and_obstacle(scene, seed):
    """The least distance per (part, obstacle): SceneGraph's, exact against a sphere, and
    against a cylinder or a box never above it and within its GJK's tolerance below it."""
    q, p = _draw(np.random.default_rng(seed))
    reader = MonitorDistances(scene.world)
    closed = reader.closed_forms(q, p, 1.0)
    graph = scene.world.read_distances(scene.query(q, p), 1.0)
    n = scene.world.num_spheres + scene.world.num_static
    a, b = _pair_minima(closed, 1.0, n), _pair_minima(graph, 1.0, n)
    apart = (a > 0) & (b > 0)
    spheres = np.zeros_like(apart)
    spheres[:, :len(SPHERES)] = True
    np.testing.assert_allclose(a[apart & spheres], b[apart & spheres], atol=1e-7)
    assert np.all(a[apart] <= b[apart] + 1e-7)
    assert np.all(a[apart] >= b[apart] - TRUTH_BELOW_TOL_M)
    assert np.array_equal(a <= 0, b <= 0)  # contact is contact in both
    assert in_contact(closed) == bool((graph[2] <= 0).any())


def test_closed_forms_leave_an_unseen_sphere_out_and_refuse_a_bad_q(scene):
    reader = MonitorDistances(scene.world)
    q = np.zeros(NQ)
    q[6] = -1.5
    p = np.array([[0.3, 0.0, 0.5], [np.nan, np.nan, np.nan]])  # the second not seen
    part, obstacle, distance = reader.closed_forms(q, p, CUTOFF_M)
    assert 0 in obstacle and 1 not in obstacle
    q[0] = np.nan
    assert reader.closed_forms(q, p, CUTOFF_M) is None  # SceneGraph's world then
    assert MonitorDistances(scene.world, "scenegraph").closed_forms(q, p, 1.0) is None
    assert MonitorDistances(scene.world, "scenegraph").backend == "scenegraph"
    assert reader.backend == "analytic"
    with pytest.raises(ValueError, match="monitor_distances = 'fcl'"):
        MonitorDistances(scene.world, "fcl")


@pytest.mark.parametrize("seed", range(6))
def test_the_ee_from_the_closed_forms_body_poses_is_the_evaluators(scene, seed):
    """The monitors read p_WE off the closed forms' forward kinematics: the same bits as the
    evaluator's own, and only at the q those were made at."""
    q, p = _draw(np.random.default_rng(seed))
    world = scene.world
    kin = KinematicsEvaluator(world.plant, world.robot_instance, world.ee_frame)
    reader = MonitorDistances(world)
    assert reader.closed_forms(q, p, 0.5) is not None
    assert np.array_equal(reader.ee_position(kin, q), kin.ee_position(q.copy()))
    other = q + 0.1
    assert np.array_equal(reader.ee_position(kin, other), kin.ee_position(other))


def _hardware_monitor_run(distances, q, p, seconds=0.05):
    """A HardwareMonitor on its own world model (as hardware_run assembles it), its inputs
    fixed: the robot at q, the measured spheres at p."""
    world = WorldModel(robot=RobotConfig(), spheres=SPHERES, statics=STATICS,
                       with_predicted=False)
    builder = DiagramBuilder()
    sg, to_pose = world.add_to_builder(builder, "measured")
    positions = builder.AddNamedSystem("measured.positions", ModelPositions(world=world))
    monitor = builder.AddNamedSystem("monitor", HardwareMonitor(
        world=world, rate_hz=100.0, log_rate_hz=50.0, status_fields=DRIVER_STATUS_FIELDS,
        distances=distances))
    builder.Connect(positions.get_output_port(), to_pose.get_input_port())
    builder.Connect(sg.get_query_output_port(), monitor.GetInputPort("measured.query"))
    builder.ExportInput(positions.GetInputPort("mm.state_measured"), "state")
    for name in ("obstacles.position_estimated", "obstacles.position_predicted"):
        builder.ExportInput(positions.GetInputPort(name), name)
    for name in ("mm.state_measured", "obstacles.measured", "mm.velocity_commanded",
                 "sewb.status", "task.index", "driver.status"):
        builder.ExportInput(monitor.GetInputPort(name), "monitor." + name)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    state = np.concatenate([q, np.zeros(NQ)])
    p = p.reshape(-1)
    for name, value in (("state", state), ("obstacles.position_estimated", p),
                        ("obstacles.position_predicted", p), ("monitor.mm.state_measured", state),
                        ("monitor.obstacles.measured", p),
                        ("monitor.mm.velocity_commanded", np.zeros(NU)),
                        ("monitor.sewb.status", np.zeros(len(STATUS_FIELDS))),
                        ("monitor.task.index", np.zeros(1)),
                        ("monitor.driver.status", np.zeros(len(DRIVER_STATUS_FIELDS)))):
        diagram.GetInputPort(name).FixValue(context, value)
    simulator.AdvanceTo(seconds)
    return monitor


@pytest.mark.parametrize("seed", range(4))
def test_the_hardware_monitor_reads_the_closed_forms(seed):
    """The hardware monitor's minima from the closed forms are SceneGraph's (within GJK's
    tolerance below, for the map's cylinders and boxes), and its log rows say the same;
    with the robot's q not finite it falls back on the query (the last finite q)."""
    q, p = _draw(np.random.default_rng(100 + seed))
    closed = _hardware_monitor_run("analytic", q, p)
    graph = _hardware_monitor_run("scenegraph", q, p)
    assert (closed.distances_backend, graph.distances_backend) == ("analytic", "scenegraph")
    if graph.min_spheres > 0:
        assert closed.min_spheres == pytest.approx(graph.min_spheres, abs=1e-7)
    else:
        assert closed.min_spheres == graph.min_spheres  # in contact: SceneGraph's depth
    if graph.min_map > 0:
        assert graph.min_map - TRUTH_BELOW_TOL_M <= closed.min_map <= graph.min_map + 1e-7
    else:
        assert closed.min_map == graph.min_map
    assert len(closed.rows) == len(graph.rows) >= 2
    bad = q.copy()
    bad[3] = np.inf
    stale = _hardware_monitor_run("analytic", bad, p)
    assert np.isfinite(stale.min_spheres) and np.isfinite(stale.min_map)

