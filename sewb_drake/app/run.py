"""Build the whole diagram (station + controller + monitor), run it, and save the run.

A run folder holds: ``scenario.yaml`` (the scenario as run, seed and controller included),
``log.csv`` (the time series), ``metrics.json``, ``run.log`` and the plots
(:mod:`sewb_drake.app.plots`: min_distance, ee_error, joint_velocities, ee_path PNGs) and,
unless the replay is off, ``replay.html`` (:mod:`sewb_drake.app.visualization`).
"""

from __future__ import annotations

import csv
import dataclasses as dc
import gc
import json
import logging
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator, SimulatorStatus
from pydrake.systems.framework import Diagram, DiagramBuilder, EventStatus

from sewb_drake.app import host
from sewb_drake.app.plots import write_plots
from sewb_drake.app.visualization import (
    Viewer,
    VisualizationConfig,
    add_visualization,
    make_meshcat,
)
from sewb_drake.diagram.controller import ControllerParts, MakeController
from sewb_drake.diagram.profiling import TickProfiler
from sewb_drake.diagram.route import ROUTE_STATUS
from sewb_drake.scene.obstacles import Ballistic, NoThrow, threats_of
from sewb_drake.scene.scenario import Scenario, dump_scenario, realize_scenario
from sewb_drake.sim.monitor import RunMonitor, threat_totals
from sewb_drake.sim.oracle import write_labels
from sewb_drake.sim.station import MakeStation

log = logging.getLogger("sewb")


@dc.dataclass
class Assembled:
    diagram: Diagram
    controller: ControllerParts
    monitor: RunMonitor
    profiler: TickProfiler
    scenario: Scenario  # as run: every randomized motion drawn (realize_scenario)
    viewer: Viewer | None = None


def build_diagram(scenario: Scenario, viz: VisualizationConfig | None = None,
                  meshcat: Meshcat | None = None) -> Assembled:
    """Station -> controller -> station, with the monitor reading ground truth.

    With ``viz`` enabled (live or replay) the viewer's systems are added too, drawing into
    ``meshcat`` (made from ``viz`` when not given).
    """
    scenario = realize_scenario(scenario)
    builder = DiagramBuilder()
    profiler = TickProfiler()
    station_diagram, truth = MakeStation(scenario)
    station = builder.AddNamedSystem("station", station_diagram)
    parts = MakeController(scenario, profiler)
    controller = builder.AddNamedSystem("controller", parts.diagram)
    for name in ("mm.state_measured", "obstacles.measured"):
        builder.Connect(station.GetOutputPort(name), controller.GetInputPort(name))
    builder.Connect(controller.GetOutputPort("mm.velocity_commanded"),
                    station.GetInputPort("mm.velocity_commanded"))
    monitor = builder.AddNamedSystem("monitor", RunMonitor(
        world=truth, num_targets=len(scenario.task.targets),
        rate_hz=scenario.controller.rate_hz, log_rate_hz=scenario.log_rate_hz,
        threats=[(k, o.name, th) for k, o in enumerate(scenario.obstacles)
                 for th in threats_of(o.motion)],
        stall_timeout_s=scenario.task.stall_timeout_s,
        stall_progress_m=scenario.task.stall_progress_m,
        monitor_distances=scenario.monitor_distances, tolerance_m=scenario.task.tolerance_m,
        settle_s=scenario.task.settle_s))
    for name in ("truth.query", "truth.state", "truth.obstacle_position"):
        builder.Connect(station.GetOutputPort(name), monitor.GetInputPort(name))
    if parts.route is not None:  # the stall detector reads the route's progress
        builder.Connect(controller.GetOutputPort("route.status"),
                        monitor.GetInputPort("route.status"))
    for name in ("mm.velocity_commanded", "sewb.status", "task.index", "task.target",
                 "obstacles.position_predicted"):
        builder.Connect(controller.GetOutputPort(name), monitor.GetInputPort(name))
    viewer = None
    if viz is not None and viz.enabled:
        viewer = add_visualization(builder, scenario=scenario, station=station,
                                   controller=controller, config=viz,
                                   meshcat=meshcat or make_meshcat(viz))
    diagram = builder.Build()
    diagram.set_name("sewb_run")
    return Assembled(diagram, parts, monitor, profiler, scenario, viewer)


def simulate(scenario: Scenario, assembled: Assembled | None = None,
             duration_s: float | None = None,
             viz: VisualizationConfig | None = None) -> tuple[Assembled, dict]:
    """Runs until every target is reached or the time limit; returns the metrics.

    With a viewer, the run is paced at its realtime rate and recorded (see ``viz``). A
    Ctrl-C or an error inside the simulation is raised again here (see
    :func:`run_scenario`, which first saves the run up to it).
    """
    a, metrics, stopped = _simulate(scenario, assembled, duration_s, viz)
    if stopped is not None:
        raise stopped
    return a, metrics


# (every [s] of simulated time, called with the time [s]): a run's periodic hook
Every = tuple[float, Callable[[float], None]]


def _simulate(scenario: Scenario, assembled: Assembled | None, duration_s: float | None,
              viz: VisualizationConfig | None, every: Every | None = None
              ) -> tuple[Assembled, dict, BaseException | None]:
    """simulate(), but a Ctrl-C or an error inside the simulation is returned, not raised:
    the metrics are then those of the run up to it, with ``stopped_by`` saying so.
    ``every``: (period [s], hook), the hook called at each multiple of the period of
    simulated time up to the end (between the simulator's advances: outside any tick)."""
    a = assembled or build_diagram(scenario, viz)
    simulator = Simulator(a.diagram)
    viz = a.viewer.config if a.viewer is not None else viz
    if viz is not None:
        simulator.set_target_realtime_rate(viz.target_realtime_rate())
    if a.viewer is not None:
        a.viewer.start_recording()
    context = simulator.get_mutable_context()
    index_port = a.diagram.GetSubsystemByName("controller").GetOutputPort("task.index")
    controller_context = a.diagram.GetSubsystemByName("controller").GetMyContextFromRoot(context)
    total = len(scenario.task.targets)
    stop_on_done = not (scenario.task.hold_last or scenario.task.repeat)

    route = a.controller.route

    def done(root_context):
        if stop_on_done and index_port.Eval(controller_context)[0] >= total:
            return EventStatus.ReachedTermination(a.diagram, "all targets reached")
        if route is not None and route.reason:
            return EventStatus.ReachedTermination(a.diagram, f"no route ({route.reason})")
        if a.monitor.stalled:
            return EventStatus.ReachedTermination(a.diagram, "stalled")
        return EventStatus.DidNothing()

    simulator.set_monitor(done)
    # The garbage of building (and of earlier runs in this process) collected now, not by
    # a full collection inside a control tick (73 ms in the first tick of a third run).
    gc.collect()
    simulator.Initialize()
    end = scenario.time_limit_s if duration_s is None else min(duration_s, scenario.time_limit_s)
    wall = time.perf_counter()
    stopped: BaseException | None = None
    try:
        result = _advance(simulator, end, every)
        stopped_by = (result.message() if result.reason()
                      == SimulatorStatus.ReturnReason.kReachedTerminationCondition
                      else "time limit" if end >= scenario.time_limit_s else "duration")
    except (KeyboardInterrupt, Exception) as e:  # noqa: BLE001 - saved, then raised again
        stopped = e
        stopped_by = ("interrupt" if isinstance(e, KeyboardInterrupt)
                      else f"error: {type(e).__name__}: {e}")
    wall = time.perf_counter() - wall
    if stopped is not None:
        (log.warning if isinstance(stopped, KeyboardInterrupt) else log.error)(
            "run stopped at t = %.3f s by %s", context.get_time(), stopped_by)
    if a.viewer is not None:
        a.viewer.finish_recording()
    status = a.diagram.GetSubsystemByName("controller").GetOutputPort("sewb.status").Eval(
        controller_context)
    pred_status = a.diagram.GetSubsystemByName("controller").GetOutputPort(
        "predictor.status").Eval(controller_context)
    a.monitor.finish(context.get_time(), int(index_port.Eval(controller_context)[0]))
    metrics = a.monitor.metrics(np.asarray(status))
    _add_resolved_throws(a, context, metrics)
    ticks = a.profiler.summary_us()
    metrics["tick_time_us"] = {k: ticks["tick"][k] for k in ("p50", "p99", "mean", "max")}
    metrics["tick_breakdown_us"] = {k: v for k, v in ticks.items() if k != "tick"}
    mean_us = ticks["tick"]["mean"]
    metrics["control_frequency_hz"] = 1e6 / mean_us if mean_us > 0 else math.inf
    metrics["control_rate_hz"] = scenario.controller.rate_hz
    metrics["predictor"] = dict(zip(("accepted", "rejected_nonfinite", "rejected_jump",
                                     "dropped"), (int(x) for x in pred_status), strict=True))
    metrics["faults"] = _fault_metrics(a)
    metrics["route"] = _route_metrics(a, controller_context)
    metrics["simulated_s"] = context.get_time()
    metrics["wall_time_s"] = wall
    metrics["realtime_factor"] = context.get_time() / wall if wall > 0 else math.inf
    metrics["host"] = host.describe()  # what the wall times above were measured on
    # "all targets reached", "stalled", "no route (...)", "time limit", "duration",
    # "interrupt" (Ctrl-C) or "error: ..." (an exception inside the simulation)
    metrics["stopped_by"] = stopped_by
    return a, metrics, stopped


def _route_metrics(a: Assembled, controller_context) -> dict | None:
    """The route's plans (diagram/route.py): how many, how many after no progress or a new
    map, their wall times [ms]; None with the route off."""
    route = a.controller.route
    if route is None:
        return None
    status = np.asarray(a.diagram.GetSubsystemByName("controller").GetOutputPort(
        "route.status").Eval(controller_context))
    times = np.asarray(route.plan_times_ms)
    return {"plans": int(status[ROUTE_STATUS["plans"]]),
            "replans": int(status[ROUTE_STATUS["replans"]]),
            "plan_ms_p50": float(np.median(times)) if len(times) else None,
            "plan_ms_max": float(times.max()) if len(times) else None}


def _fault_metrics(a: Assembled) -> dict:
    """What the run's faults injected (scene/faults.py): the fields set, the motion
    capture's outliers and frozen and swapped samples, and the ticks whose QP solves were
    made to fail."""
    out = {"injected": a.scenario.faults.names()}
    station = a.diagram.GetSubsystemByName("station")
    if station.HasSubsystemNamed("mocap"):
        out.update(station.GetSubsystemByName("mocap").fault_counts())
    controller = a.diagram.GetSubsystemByName("controller")
    policy = (controller.GetSubsystemByName("sewb").policy
              if controller.HasSubsystemNamed("sewb") else None)
    out["solver_failures"] = int(getattr(policy, "failures_injected", 0))
    return out


def _advance(simulator: Simulator, end: float, every: Every | None):
    """simulator.AdvanceTo(end), with ``every``'s hook at each period on the way."""
    if every is None:
        return simulator.AdvanceTo(end)
    period, hook = every
    k = 1
    while True:
        result = simulator.AdvanceTo(min(k * period, end))
        if result.reason() == SimulatorStatus.ReturnReason.kReachedTerminationCondition:
            return result
        if k * period <= end:
            hook(k * period)
        if k * period >= end:
            return result
        k += 1


def _add_resolved_throws(a: Assembled, context, metrics: dict) -> None:
    """The launch point and aim of each throw aimed at the robot during the run (a
    reactive motion is resolved only at its launch) into its threat's report. A throw
    that could not be made (``NoThrow``) is no threat: its report moves to
    ``throws_not_made`` and the run's threat totals are taken without it."""
    station = a.diagram.GetSubsystemByName("station")
    if not station.HasSubsystemNamed("obstacles"):  # not the sim station
        return
    obstacles = station.GetSubsystemByName("obstacles")
    motions = obstacles.resolved_motions(obstacles.GetMyContextFromRoot(context))
    not_made = []
    for sphere, motion in zip(a.scenario.obstacles, motions, strict=True):
        if isinstance(motion, NoThrow):
            not_made.append({"obstacle": sphere.name, "launch_time_s": motion.launch_time_s,
                             "aim": [float(x) for x in motion.aim], "reason": motion.reason})
            metrics["threats"] = [r for r in metrics["threats"]
                                  if not (r["obstacle"] == sphere.name and r["kind"] == "throw")]
        if motion is sphere.motion or not isinstance(motion, Ballistic):
            continue
        for report in metrics["threats"]:
            if report["obstacle"] == sphere.name and report["aim"] is None:
                report["aim"] = [float(x) for x in motion.aim]
                report["launch_position"] = [float(x) for x in motion.launch_position]
                report["aim_time_s"] = float(motion.aim_time_s)
    metrics["throws_not_made"] = not_made
    metrics["throws_not_made_total"] = len(not_made)
    if not_made:
        metrics.update(threat_totals(metrics["threats"]))


def write_run(out_dir: Path, scenario: Scenario, assembled: Assembled, metrics: dict,
              plots: bool = True) -> None:
    """log.csv, metrics.json and the plots into ``out_dir`` (scenario.yaml is written
    before the run, by run_scenario)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / "log.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(RunMonitor.columns(len(scenario.obstacles)))
        for block in assembled.monitor.record.rows.blocks():  # a block at a time
            w.writerows([f"{x:.6g}" for x in row] for row in block.tolist())
    (out_dir / "metrics.json").write_text(json.dumps(_jsonable(metrics), indent=2) + "\n")
    if plots:
        write_plots(out_dir)


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, float) and not math.isfinite(x):
        return None if math.isnan(x) else (1e9 if x > 0 else -1e9)
    if isinstance(x, (np.floating, np.integer)):
        return _jsonable(x.item())
    return x


def _with_labels(out_dir: Path, metrics: dict) -> dict:
    """The oracle's labels (sim/oracle.py: could any command within the robot's limits
    have kept off each threat?) written into the folder's metrics.json and returned in
    the metrics; the wall time they took is logged."""
    wall = time.perf_counter()
    written, labels = write_labels(out_dir)
    for threat, label in zip(metrics["threats"], written["threats"], strict=True):
        threat["avoidable"], threat["oracle"] = label["avoidable"], label["oracle"]
    for key in ("threats_avoidable", "threats_unavoidable", "threats_unknown"):
        metrics[key] = written[key]
    log.info("oracle: %d threats labelled in %.2f s (%d avoidable, %d unavoidable, "
             "%d unknown)", len(labels), time.perf_counter() - wall,
             written["threats_avoidable"], written["threats_unavoidable"],
             written["threats_unknown"])
    return metrics


def run_scenario(scenario: Scenario, out_dir: Path | None = None,
                 duration_s: float | None = None, plots: bool = True,
                 viz: VisualizationConfig | None = None, every: Every | None = None,
                 assembled: Assembled | None = None) -> dict:
    """Runs the scenario and writes its folder into ``out_dir``. A run stopped by Ctrl-C
    or an error is saved as far as it went (``metrics.json``: ``stopped_by``), then the
    interrupt or the error is raised again. ``every``: (period [s], hook), called at each
    period of simulated time (the soak samples its memory so); ``assembled``: the diagram
    build_diagram(scenario, viz) made, when the caller reads its parts afterwards."""
    a = assembled or build_diagram(scenario, viz)
    if out_dir is not None:  # on disk before the run: whatever happens next
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / "scenario.yaml").write_text(dump_scenario(a.scenario))
    a, metrics, stopped = _simulate(scenario, a, duration_s, viz, every)
    if out_dir is not None:  # the run folder holds the motions as drawn
        write_run(Path(out_dir), a.scenario, a, metrics, plots=plots and stopped is None)
        if stopped is None and metrics.get("threats"):  # the physical limit of each threat
            metrics = _with_labels(Path(out_dir), metrics)
        if a.viewer is not None and a.viewer.config.replay and stopped is None:
            wall = time.perf_counter()
            size = a.viewer.write_replay(Path(out_dir) / "replay.html")
            log.info("replay.html: %.1f MB in %.2f s", size / 1e6, time.perf_counter() - wall)
    if stopped is not None:
        raise stopped
    return metrics
