"""Runs the controller diagram against a hardware station, in real time.

The same controller as in simulation (:func:`~sewb_drake.diagram.controller.MakeController`); the
station comes from :func:`~sewb_drake.sim.station.MakeStation` with ``hardware`` (the
``--hardware`` flag). There is no ground truth, so the run records what can be known
without it, computed by :class:`HardwareMonitor` from the *measured* robot state and the
*measured* obstacles on a world model of its own:

- ``log.csv``: t [s] (the run's clock), the wall clock (UNIX time [s], to line up with a
  rosbag), q (10), u (9) commanded, EE position, target index, the minimum
  distance from the measured spheres and from the map's static obstacles to the model robot
  [m], the measured obstacle centres (NaN: not seen), ``driver.status`` and controller status;
- ``metrics.json``: ``min_distance_measured_obstacles_m`` and ``min_distance_map_m`` (not
  the truth: the model robot at the measured q against the measurements), targets reached,
  EE path length, tick times, and under ``driver`` the command rate achieved, watchdog and
  limit counters, messages received and dropped.

Pacing is real time (rate 1). After a stall longer than the watchdog's timeout the pacing
restarts from the present (``realtime_resets``) rather than catching up with a burst of
ticks; ``t`` in the log then lags the wall clock by the stalls.

Ctrl-C (SIGINT) latches a stop: the ticks send zero, the simulation ends at its next step,
zero velocity is sent for ``stop_duration_s`` and the run folder is written. A second
Ctrl-C leaves the simulation at once (zero is still sent, the folder still written).
"""

from __future__ import annotations

import csv
import dataclasses as dc
import gc
import json
import logging
import math
import signal
import time
import typing
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import (
    Context,
    Diagram,
    DiagramBuilder,
    DiscreteValues,
    EventStatus,
    LeafSystem,
)

from sewb_drake.app import host
from sewb_drake.app.run import _jsonable
from sewb_drake.diagram.controller import ControllerParts, MakeController
from sewb_drake.diagram.profiling import TickProfiler
from sewb_drake.diagram.spool import Spool
from sewb_drake.diagram.systems import STATUS, STATUS_FIELDS, ModelPositions
from sewb_drake.drivers.handles import handle_of
from sewb_drake.model.kinematics import KinematicsEvaluator
from sewb_drake.model.robot import NQ, NU
from sewb_drake.model.world_model import WorldModel
from sewb_drake.scene.scenario import Scenario, draw_statics, dump_scenario
from sewb_drake.sim.monitor import LOGGED_STATUS, MonitorDistances
from sewb_drake.sim.station import MakeStation

log = logging.getLogger("sewb")
CUTOFF_M = 3.0  # distances beyond this are reported as this [m]


class HardwareMonitor(LeafSystem):
    """Measured-only metrics and the log of a hardware run.

    .. pydrake_system::

        name: HardwareMonitor
        input_ports:
        - measured.query
        - mm.state_measured
        - obstacles.measured
        - mm.velocity_commanded
        - sewb.status
        - task.index
        - driver.status

    ``measured.query`` is a world model posed from the measured state and obstacles.
    """

    def __init__(self, *, world: WorldModel, rate_hz: float, log_rate_hz: float,
                 status_fields: tuple[str, ...], distances: str = "analytic"):
        """``status_fields``: the names of the station's driver-status vector;
        ``distances``: Scenario.monitor_distances (the closed forms at every tick, the
        query only in contact; or the query at every tick). It runs in the control loop:
        the query out to 3 m cost about 200 us a tick, the closed forms about 10."""
        super().__init__()
        self._reader = MonitorDistances(world, distances)
        self.distances_backend = self._reader.backend
        self.status_fields = tuple(status_fields)
        self._world = world
        self._n = world.num_spheres
        self._kin = KinematicsEvaluator(world.plant, world.robot_instance, world.ee_frame)
        self._log_every = max(1, int(round(rate_hz / log_rate_hz)))
        # the log's rows (columns), in fixed memory however long the run
        self.rows = Spool(len(self.columns(self._n, self.status_fields)))
        self.min_spheres = math.inf
        self.min_map = math.inf
        self.path_length_m = 0.0
        self.ticks = 0
        self._last_ee: np.ndarray | None = None
        self._query = self.DeclareAbstractInputPort("measured.query",
                                                    AbstractValue.Make(QueryObject()))
        self._state = self.DeclareVectorInputPort("mm.state_measured", 2 * NQ)
        self._obstacles = self.DeclareVectorInputPort("obstacles.measured", 3 * self._n)
        self._u = self.DeclareVectorInputPort("mm.velocity_commanded", NU)
        self._status = self.DeclareVectorInputPort("sewb.status", len(STATUS_FIELDS))
        self._index = self.DeclareVectorInputPort("task.index", 1)
        self._driver = self.DeclareVectorInputPort("driver.status", len(self.status_fields))
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, 0.0, self._update)

    @staticmethod
    def columns(num_spheres: int, status_fields: tuple[str, ...]) -> list[str]:
        cols = ["t", "unix_time_s"] + [f"q{i}" for i in range(NQ)] + [f"u{i}" for i in range(NU)]
        cols += ["ee_x", "ee_y", "ee_z", "target_index", "min_distance_measured_obstacles",
                 "min_distance_map"]
        for k in range(num_spheres):
            cols += [f"obs{k}_measured_x", f"obs{k}_measured_y", f"obs{k}_measured_z"]
        cols += [f"driver_{s}" for s in status_fields]
        return cols + [f"status_{s}" for s in LOGGED_STATUS]

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        q = np.array(self._state.Eval(context)[:NQ])
        p = np.array(self._obstacles.Eval(context)).reshape(self._n, 3)
        _, obstacle, distance = self._reader.read(q, p, CUTOFF_M, self._query, context)
        d_spheres = float(distance[obstacle < self._n].min(initial=CUTOFF_M))
        d_map = float(distance[obstacle >= self._n].min(initial=CUTOFF_M))
        self.min_spheres, self.min_map = min(self.min_spheres, d_spheres), min(self.min_map, d_map)
        p_WE = (self._reader.ee_position(self._kin, q) if np.all(np.isfinite(q))
                else np.full(3, np.nan))
        if self._last_ee is not None and np.all(np.isfinite(p_WE)):
            self.path_length_m += float(np.linalg.norm(p_WE - self._last_ee))
        self._last_ee = p_WE
        if self.ticks % self._log_every == 0:
            status = self._status.Eval(context)
            self.rows.append([context.get_time(), time.time(), *q, *self._u.Eval(context), *p_WE,
                              self._index.Eval(context)[0], d_spheres, d_map, *p.reshape(-1),
                              *self._driver.Eval(context),
                              *(status[STATUS[s]] for s in LOGGED_STATUS)])
        self.ticks += 1


@dc.dataclass
class HardwareAssembled:
    diagram: Diagram
    controller: ControllerParts
    monitor: HardwareMonitor
    profiler: TickProfiler
    station: Diagram
    handle: typing.Any  # sewb_drake.drivers.handles: RosHandle or FciHandle


def build_hardware_diagram(scenario: Scenario, *, hardware: bool) -> HardwareAssembled:
    """Hardware station -> the controller -> station, and the measured-only monitor.

    The station is made first: it refuses at once without ``hardware``, then connects to
    the robot and waits for its topics (it sends nothing before the run starts)."""
    scenario = draw_statics(scenario)
    station_diagram, _ = MakeStation(scenario, hardware=hardware)
    handle = handle_of(station_diagram, scenario)
    try:
        return _assemble(scenario, station_diagram, handle)
    except BaseException:
        handle.close()
        raise


def _assemble(scenario: Scenario, station_diagram: Diagram, handle) -> HardwareAssembled:
    builder = DiagramBuilder()
    profiler = TickProfiler()
    parts = MakeController(scenario, profiler)
    controller = builder.AddNamedSystem("controller", parts.diagram)
    world = WorldModel(robot=scenario.robot, spheres=scenario.obstacles,
                       statics=scenario.static_obstacles, with_predicted=False)
    sg, to_pose = world.add_to_builder(builder, "measured")
    positions = builder.AddNamedSystem("measured.positions", ModelPositions(world=world))
    rate = scenario.controller.rate_hz
    monitor = builder.AddNamedSystem("monitor", HardwareMonitor(
        world=world, rate_hz=rate, log_rate_hz=scenario.log_rate_hz,
        status_fields=handle.status_fields, distances=scenario.monitor_distances))
    station = builder.AddNamedSystem("station", station_diagram)
    for name in ("mm.state_measured", "obstacles.measured"):
        builder.Connect(station.GetOutputPort(name), controller.GetInputPort(name))
        builder.Connect(station.GetOutputPort(name), monitor.GetInputPort(name))
    builder.Connect(station.GetOutputPort("mm.state_measured"),
                    positions.GetInputPort("mm.state_measured"))
    for name in ("obstacles.position_estimated", "obstacles.position_predicted"):
        builder.Connect(station.GetOutputPort("obstacles.measured"), positions.GetInputPort(name))
    builder.Connect(positions.get_output_port(), to_pose.get_input_port())
    builder.Connect(sg.get_query_output_port(), monitor.GetInputPort("measured.query"))
    builder.Connect(controller.GetOutputPort("mm.velocity_commanded"),
                    station.GetInputPort("mm.velocity_commanded"))
    builder.Connect(controller.GetOutputPort("mm.velocity_commanded"),
                    monitor.GetInputPort("mm.velocity_commanded"))
    for name in ("sewb.status", "task.index"):
        builder.Connect(controller.GetOutputPort(name), monitor.GetInputPort(name))
    builder.Connect(station.GetOutputPort(handle.status_port),
                    monitor.GetInputPort("driver.status"))
    diagram = builder.Build()
    diagram.set_name("sewb_hardware_run")
    return HardwareAssembled(diagram, parts, monitor, profiler, station_diagram, handle)


def run_hardware(scenario: Scenario, out_dir: Path | None = None,
                 duration_s: float | None = None, *, hardware: bool) -> dict:
    """Runs in real time until the targets are reached, the time limit, ``duration_s`` or
    Ctrl-C; always ends by sending zero velocity. Writes the run folder; returns metrics."""
    scenario = draw_statics(scenario)  # a !Clutter map as drawn, in the run folder too
    a = build_hardware_diagram(scenario, hardware=hardware)
    link = a.handle
    simulator = Simulator(a.diagram)
    simulator.set_target_realtime_rate(1.0)
    context = simulator.get_mutable_context()
    controller = a.diagram.GetSubsystemByName("controller")
    controller_context = controller.GetMyContextFromRoot(context)
    index_port = controller.GetOutputPort("task.index")
    total = len(scenario.task.targets)
    interrupted: list[bool] = []

    def on_sigint(signum, frame):
        if interrupted:
            raise KeyboardInterrupt
        interrupted.append(True)
        link.latch_stop()

    paced = {"from_wall": time.perf_counter(), "from_t": 0.0, "resets": 0}
    route, no_route = a.controller.route, []

    def done(root_context):
        # After a stall (the watchdog's case) Drake would catch up at full speed: a burst of
        # ticks. Pace from now on instead; the log's t then lags the wall clock by the stall.
        t = root_context.get_time()
        behind = (time.perf_counter() - paced["from_wall"]) - (t - paced["from_t"])
        if behind > link.watchdog_s:
            simulator.ResetStatistics()
            paced.update(from_wall=time.perf_counter(), from_t=t, resets=paced["resets"] + 1)
        if interrupted:
            return EventStatus.ReachedTermination(a.diagram, "interrupted (Ctrl-C)")
        if route is not None and route.reason:  # the robot holds; the run ends here
            no_route.append(f"no route ({route.reason})")
            return EventStatus.ReachedTermination(a.diagram, no_route[-1])
        endless = scenario.task.hold_last or scenario.task.repeat
        if not endless and index_port.Eval(controller_context)[0] >= total:
            return EventStatus.ReachedTermination(a.diagram, "all targets reached")
        return EventStatus.DidNothing()

    simulator.set_monitor(done)
    end = scenario.time_limit_s if duration_s is None else min(duration_s, scenario.time_limit_s)
    previous = signal.signal(signal.SIGINT, on_sigint)
    gc.collect()  # the garbage of building collected now, not inside a control tick
    wall = time.perf_counter()
    try:
        simulator.Initialize()
        paced["from_wall"] = time.perf_counter()
        link.start()
        log.info("hardware: commanding the robot (Ctrl-C stops it)")
        simulator.AdvanceTo(end)
    except KeyboardInterrupt:  # the second Ctrl-C: out of the simulation at once
        interrupted.append(True)
    finally:
        link.close()
        signal.signal(signal.SIGINT, previous)
        wall = time.perf_counter() - wall
        log.info("hardware: stopped (zero velocity sent)")
    status = np.asarray(controller.GetOutputPort("sewb.status").Eval(controller_context))
    metrics = hardware_metrics(scenario, a, status, context.get_time(), wall,
                               int(index_port.Eval(controller_context)[0]), bool(interrupted))
    metrics["realtime_resets"] = paced["resets"]  # stalls after which pacing restarted
    if no_route and not interrupted:
        metrics["stopped_by"] = no_route[-1]
    if out_dir is not None:
        write_hardware_run(Path(out_dir), scenario, a, metrics)
    return metrics


def hardware_metrics(scenario: Scenario, a: HardwareAssembled, status: np.ndarray, t: float,
                     wall: float, targets_reached: int, interrupted: bool) -> dict:
    """What is known without ground truth (see the module's docstring)."""
    summary = a.profiler.summary_us()["tick"]
    driver = a.handle.metrics()
    return {
        "hardware": True,
        "stopped_by": "interrupt" if interrupted else "end",
        "targets_reached": targets_reached,
        "targets_total": len(scenario.task.targets),
        "success": targets_reached >= len(scenario.task.targets),
        "ee_path_length_m": a.monitor.path_length_m,
        # the model robot at the measured q against the measured spheres / the map: not the truth
        "min_distance_measured_obstacles_m": a.monitor.min_spheres,
        "min_distance_map_m": a.monitor.min_map,
        "monitor_distances": a.monitor.distances_backend,  # the closed forms, or SceneGraph
        "control_rate_hz": scenario.controller.rate_hz,
        "control_frequency_hz": 1e6 / summary["mean"] if summary["mean"] > 0 else math.inf,
        "tick_time_us": {k: summary[k] for k in ("p50", "p99", "mean", "max")},
        "qp_failures": int(status[STATUS["qp_failures"]]),
        "fallbacks": int(status[STATUS["fallbacks"]]),
        "bad_inputs": int(status[STATUS["bad_inputs"]]),
        "run_s": t,
        "wall_time_s": wall,
        "driver": driver,
        "host": host.describe(),  # what the tick times were measured on
    }


def write_hardware_run(out_dir: Path, scenario: Scenario, a: HardwareAssembled,
                       metrics: dict) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "scenario.yaml").write_text(dump_scenario(scenario))
    with open(out_dir / "log.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(HardwareMonitor.columns(len(scenario.obstacles), a.monitor.status_fields))
        for block in a.monitor.rows.blocks():
            w.writerows([f"{row[0]:.6g}", f"{row[1]:.3f}", *(f"{x:.6g}" for x in row[2:])]
                        for row in block.tolist())
    (out_dir / "metrics.json").write_text(json.dumps(_jsonable(metrics), indent=2) + "\n")
