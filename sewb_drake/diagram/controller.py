"""The controller side: predictor, world model, task sequencer, nominal and SEWB.

.. pydrake_system::

    name: Controller
    input_ports:
    - mm.state_measured
    - obstacles.measured
    output_ports:
    - mm.velocity_commanded
    - sewb.status
    - task.target
    - task.index
    - nominal.velocity
    - obstacles.position_estimated
    - obstacles.position_predicted
    - obstacles.valid
    - predictor.status
    - route.status

It reads only what a real robot gives: the measured state and the measured obstacles. The
static obstacles come from the scenario's map (``static_obstacles``), as a known map
would on hardware. ``route.status`` is there with ``controller.route`` (the default): the
route planner (diagram/route.py) stands
between the task sequencer and the nominal: the nominal (and a baseline's own nominal) is
led along the base's route round the static obstacles.
"""

from __future__ import annotations

import dataclasses as dc

from pydrake.systems.framework import Diagram, DiagramBuilder

from sewb_drake.diagram.profiling import TickProfiler
from sewb_drake.diagram.route import ROUTE_LEAD_BEYOND_M, RoutePlanner
from sewb_drake.diagram.systems import (
    ModelPositions,
    NominalController,
    SewbController,
    TaskSequencer,
)
from sewb_drake.model.kinematics import KinematicsEvaluator
from sewb_drake.model.predictor import ObstaclePredictor
from sewb_drake.model.robot import RobotLimits
from sewb_drake.model.world_model import WorldModel
from sewb_drake.scene.scenario import Scenario, draw_statics, drives_of


@dc.dataclass
class ControllerParts:
    diagram: Diagram
    world: WorldModel
    sewb: SewbController
    predictor: ObstaclePredictor
    route: RoutePlanner | None = None


def MakeController(scenario: Scenario, profiler: TickProfiler | None = None) -> ControllerParts:
    scenario = draw_statics(scenario)  # a !Clutter map as drawn (idempotent)
    builder = DiagramBuilder()
    n = len(scenario.obstacles)
    on_update = profiler.add_predictor if profiler is not None else None
    predictor = builder.AddNamedSystem("predictor", ObstaclePredictor(
        num_obstacles=n, config=scenario.predictor, on_update_ns=on_update))
    world = WorldModel(robot=scenario.robot, spheres=scenario.obstacles,
                       statics=scenario.static_obstacles, with_predicted=True)
    sg, to_pose = world.add_to_builder(builder, "model")
    kin = KinematicsEvaluator(world.plant, world.robot_instance, world.ee_frame)
    limits = RobotLimits.from_config(scenario.robot)
    rate = scenario.controller.rate_hz
    positions = builder.AddNamedSystem("model.positions", ModelPositions(world=world))
    task = builder.AddNamedSystem("task", TaskSequencer(task=scenario.task, kinematics=kin,
                                                        rate_hz=rate, profiler=profiler))
    nominal = builder.AddNamedSystem("nominal", NominalController(
        config=scenario.nominal, limits=limits, kinematics=kin))
    drives = drives_of(scenario)
    # Planning within the drives, SEWB evaluates the predicted state, the others the
    # measured one: each its own evaluator, whose cache of the last q then hits.
    sewb_kin = (KinematicsEvaluator(world.plant, world.robot_instance, world.ee_frame)
                if drives is not None and scenario.controller.plan_drives else kin)
    sewb = builder.AddNamedSystem("sewb", SewbController(
        config=scenario.controller, limits=limits, world=world, kinematics=sewb_kin,
        profiler=profiler, nominal=scenario.nominal,
        predictor_horizon_s=scenario.predictor.horizon_s, drives=drives,
        faults=scenario.faults, seed=scenario.random_seed))

    route = (builder.AddNamedSystem("route", RoutePlanner(
        config=scenario.controller, world=world, targets=scenario.task.targets,
        kinematics=kin, lead_m=scenario.nominal.posture_far_m + ROUTE_LEAD_BEYOND_M,
        profiler=profiler)) if scenario.controller.route else None)

    state_ports = [positions.GetInputPort("mm.state_measured"),
                   task.GetInputPort("mm.state_measured"),
                   nominal.GetInputPort("mm.state_measured"),
                   sewb.GetInputPort("mm.state_measured")]
    if route is not None:
        state_ports.append(route.GetInputPort("mm.state_measured"))
    builder.ExportInput(state_ports[0], "mm.state_measured")
    for port in state_ports[1:]:
        builder.ConnectInput("mm.state_measured", port)
    builder.ExportInput(predictor.GetInputPort("obstacles.measured"), "obstacles.measured")
    for name in ("obstacles.position_estimated", "obstacles.position_predicted"):
        builder.Connect(predictor.GetOutputPort(name), positions.GetInputPort(name))
    builder.Connect(predictor.GetOutputPort("obstacles.estimate"),
                    sewb.GetInputPort("obstacles.estimate"))
    builder.Connect(positions.get_output_port(), to_pose.get_input_port())
    builder.Connect(sg.get_query_output_port(), sewb.GetInputPort("model.query"))
    led = task.GetOutputPort("task.target")  # the nominal's target: the task's, or the route's
    if route is not None:
        builder.Connect(led, route.GetInputPort("task.target"))
        led = route.GetOutputPort("route.target")
        builder.ExportOutput(route.GetOutputPort("route.status"), "route.status")
    builder.Connect(led, nominal.GetInputPort("task.target"))
    builder.Connect(led, sewb.GetInputPort("task.target"))
    builder.Connect(nominal.GetOutputPort("nominal.command"),
                    sewb.GetInputPort("nominal.command"))
    builder.ExportOutput(sewb.GetOutputPort("mm.velocity_commanded"), "mm.velocity_commanded")
    builder.ExportOutput(sewb.GetOutputPort("sewb.status"), "sewb.status")
    builder.ExportOutput(task.GetOutputPort("task.target"), "task.target")
    builder.ExportOutput(task.GetOutputPort("task.index"), "task.index")
    builder.ExportOutput(nominal.GetOutputPort("nominal.velocity"), "nominal.velocity")
    for name in ("obstacles.position_estimated", "obstacles.position_predicted",
                 "obstacles.valid", "predictor.status"):
        builder.ExportOutput(predictor.GetOutputPort(name), name)
    diagram = builder.Build()
    diagram.set_name("controller")
    return ControllerParts(diagram, world, sewb, predictor, route)
