"""Tick benchmark: wall time of one controller tick on the Experiment 1 scene, by part.

    python benchmarks/tick.py [--scenario diagrams/exp1_dynamic.yaml] [--duration 20]
                              [--controller sewb] [--seed 0] [--alone]

A tick is what the controller does at one control instant: the predictor's update (when
it runs at that instant), the distance query, the gradients and barriers, the nominal QP
and the primary QP. It prints p50/p99/mean per part [us] and the implied control
frequency. The numbers are wall time on a shared machine: compare runs made together.

``--alone`` also times the controller diagram by itself, as it runs on a robot: the
simulation's controller inputs (measured state, measured obstacles) are recorded at every
control instant and played back into a fresh controller with no simulator between its
ticks; its commands are not fed back (they are the recorded run's). It also prints the
control period: the wall time of advancing the controller diagram by one control instant,
every system's update and Drake's event dispatch included (what a robot's loop waits
for).

``--floor`` (with ``--alone``) replays the controller once more with every system's
callbacks reduced to their Drake reads and writes: the same port evaluations, state
accesses and update events as a tick makes, and no arithmetic (the SEWB system's tick
reads its three inputs and commands zero; the nominal's calc reads its two and takes its
output; the sequencer and the predictor read their state and input). What is left is
what Drake's systems and their Python callbacks cost the tick by themselves: the floor
under any change of the controller's own code.

``--evict-mb MB`` (with ``--alone``) replays the controller once more, writing MB
megabytes of memory between its ticks: what the work between two ticks does to the
controller's caches. In the simulation, the simulator's own work between ticks (the
station, the monitor's ground-truth query) does that to the tick: about 1 MB gives the
in-simulation figures here.

The host comes first: its CPU and the reference workload's time (``sewb_drake.app.host``),
measured before and after the runs; the tick's p50 is also given as a multiple of it, the
figure to compare between hosts (the same code ticks about 4.5 times slower on one machine
of this project's kind than on another: docs/speed.md).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pydrake.systems.analysis import Simulator  # noqa: E402

from sewb_drake.app import host  # noqa: E402
from sewb_drake.app.run import build_diagram, simulate  # noqa: E402
from sewb_drake.diagram import systems  # noqa: E402
from sewb_drake.diagram.controller import MakeController  # noqa: E402
from sewb_drake.diagram.profiling import TickProfiler  # noqa: E402
from sewb_drake.model import predictor  # noqa: E402
from sewb_drake.model.robot import NU  # noqa: E402
from sewb_drake.scene.scenario import load_scenario, with_controller  # noqa: E402

INPUTS = ("mm.state_measured", "obstacles.measured")


def record_inputs(scenario, duration_s: float) -> tuple:
    """(the scenario as built, [(t, the controller's input values)] at each control
    instant of a simulation of ``duration_s``)."""
    a = build_diagram(scenario)
    simulator = Simulator(a.diagram)
    controller = a.diagram.GetSubsystemByName("controller")
    context = controller.GetMyContextFromRoot(simulator.get_mutable_context())
    dt = 1.0 / scenario.controller.rate_hz
    recorded = []
    simulator.Initialize()
    for k in range(int(round(duration_s / dt)) + 1):  # the inputs each tick reads
        simulator.AdvanceTo(k * dt)
        recorded.append((k * dt, [controller.GetInputPort(n).Eval(context).copy()
                                  for n in INPUTS]))
    return a.scenario, recorded


def controller_alone(scenario, duration_s: float, evict_mb: float = 0.0,
                     recorded: tuple | None = None) -> dict:
    """The controller's tick profile on its own, from a recorded simulation's inputs
    (``record_inputs``, recorded here unless given), with ``evict_mb`` megabytes of memory
    written between ticks (0: none)."""
    built, recorded = recorded if recorded is not None else record_inputs(scenario, duration_s)
    dt = 1.0 / built.controller.rate_hz
    evict = np.zeros(int(evict_mb * 1e6) // 8) if evict_mb > 0 else None
    profiler = TickProfiler()
    alone = MakeController(built, profiler).diagram
    replay = Simulator(alone)
    ports = [alone.GetInputPort(n) for n in INPUTS]
    replay_context = replay.get_mutable_context()
    replay.Initialize()
    wall = time.perf_counter()
    period_ns = []
    for t, values in recorded:
        for port, value in zip(ports, values, strict=True):
            port.FixValue(replay_context, value)
        if evict is not None:
            evict += 1.0  # every cache line of it written
        start = time.perf_counter_ns()
        replay.AdvanceTo(t + 0.5 * dt)  # the tick at t, with its inputs
        period_ns.append(time.perf_counter_ns() - start)
    summary = profiler.summary_us()
    tick = summary.pop("tick")
    period = np.array(period_ns[1:], float) / 1e3  # the first also initializes
    return {"tick": tick, "parts": summary, "control_frequency_hz": 1e6 / tick["mean"],
            "period": {"p50": float(np.percentile(period, 50)),
                       "p99": float(np.percentile(period, 99)), "mean": float(period.mean())},
            "simulated_s": recorded[-1][0], "wall_time_s": time.perf_counter() - wall,
            "ticks": len(profiler), "recorded": len(recorded), "evict_mb": evict_mb}


def _floor_sequence(self, context, discrete_state) -> None:
    discrete_state.get_mutable_value(self._index)
    discrete_state.get_mutable_value(self._since)
    self._state_in.Eval(context)


def _floor_nominal(self, context, output) -> None:
    self._state_in.Eval(context)
    self._target_in.Eval(context)
    output.get_mutable_value()


def _floor_tick(self, context, memory, status, prof, u_prev, history) -> np.ndarray:
    self._state_in.Eval(context)
    self._estimate_in.Eval(context)
    self._nominal_in.Eval(context)
    return np.zeros(NU)


def _floor_predictor(self, context, discrete_state) -> None:
    discrete_state.get_mutable_value(self._state_index)
    self._input.Eval(context)
    context.get_time()


_FLOOR = ((systems.TaskSequencer, "_sequence", _floor_sequence),
          (systems.NominalController, "_calc", _floor_nominal),
          (systems.SewbController, "_tick", _floor_tick),
          (predictor.ObstaclePredictor, "_do_update", _floor_predictor))


@contextlib.contextmanager
def dispatch_floor():
    """Within it, the controller's systems built do only their Drake reads and writes
    (module docstring, ``--floor``)."""
    kept = [(cls, name, getattr(cls, name)) for cls, name, _ in _FLOOR]
    try:
        for cls, name, floor in _FLOOR:
            setattr(cls, name, floor)
        yield
    finally:
        for cls, name, method in kept:
            setattr(cls, name, method)


def _print_host(machine: dict, reference: list[float]) -> None:
    libpython = machine["python_libpython"] or "libpython built in"
    print(f"host: {machine['cpu']} (family {machine['cpu_family']}, model "
          f"{machine['cpu_model']}, {machine['cpu_mhz']} MHz), {machine['cpus']} CPUs; Python "
          f"{machine['python']} ({machine['python_executable']}, {libpython}); reference "
          f"workload {reference[0]:.2f} us before the runs, {reference[1]:.2f} us after")


def _print(title: str, result: dict, reference_us: float | None = None) -> None:
    print(title)
    print(f"{'part':<12}{'p50 [us]':>10}{'p99 [us]':>10}{'mean [us]':>11}")
    for name, v in result["parts"].items():
        print(f"{name:<12}{v['p50']:>10.1f}{v['p99']:>10.1f}{v['mean']:>11.1f}")
    t = result["tick"]
    print(f"{'tick':<12}{t['p50']:>10.1f}{t['p99']:>10.1f}{t['mean']:>11.1f}")
    if reference_us:
        print(f"tick p50 = {t['p50'] / reference_us:.1f} x the reference workload")
    print(f"control frequency (1 / mean tick): {result['control_frequency_hz']:.0f} Hz")
    if "period" in result:
        p = result["period"]
        print(f"control period, every event of the controller diagram and Drake's dispatch: "
              f"p50 {p['p50']:.1f}, p99 {p['p99']:.1f}, mean {p['mean']:.1f} us")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="diagrams/exp1_dynamic.yaml")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    parser.add_argument("--controller", default="sewb")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", default="", help="YAML overrides of the scenario")
    parser.add_argument("--alone", action="store_true",
                        help="also time the controller diagram alone, on recorded inputs")
    parser.add_argument("--evict-mb", type=float, default=0.0,
                        help="with --alone: replay once more, writing this many MB of memory "
                             "between ticks")
    parser.add_argument("--floor", action="store_true",
                        help="with --alone: replay once more, every system doing only its "
                             "Drake reads and writes")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)
    if not (math.isfinite(args.evict_mb) and args.evict_mb >= 0):
        parser.error(f"--evict-mb {args.evict_mb}: expected a size >= 0 [MB]")
    if args.evict_mb > 0 and not args.alone:
        parser.error("--evict-mb replays the controller alone: give --alone too")
    if args.floor and not args.alone:
        parser.error("--floor replays the controller alone: give --alone too")
    scenario = with_controller(load_scenario(args.scenario, overrides=args.set),
                               args.controller)
    scenario = type(scenario)(**{**scenario.__dict__, "random_seed": args.seed})
    reference = [host.reference_us()]
    _, metrics = simulate(scenario, duration_s=args.duration)
    result = {"tick": metrics["tick_time_us"], "parts": metrics["tick_breakdown_us"],
              "control_frequency_hz": metrics["control_frequency_hz"],
              "simulated_s": metrics["simulated_s"], "wall_time_s": metrics["wall_time_s"]}
    results = {"in_simulation": result}
    if args.alone:
        recorded = record_inputs(scenario, metrics["simulated_s"])
        results["controller_alone"] = controller_alone(scenario, metrics["simulated_s"],
                                                       recorded=recorded)
        if args.evict_mb > 0:
            results["controller_alone_evicted"] = controller_alone(
                scenario, metrics["simulated_s"], args.evict_mb, recorded)
        if args.floor:
            with dispatch_floor():
                results["dispatch_floor"] = controller_alone(
                    scenario, metrics["simulated_s"], recorded=recorded)
    reference.append(host.reference_us())
    ref = sum(reference) / 2
    for r in results.values():
        r["tick_per_reference"] = r["tick"]["p50"] / ref
    if args.json:
        out = results if args.alone else result
        print(json.dumps({**out, "host": metrics["host"], "reference_us": reference}, indent=2))
        return 0
    _print_host(metrics["host"], reference)
    _print(f"scenario {args.scenario}, controller {args.controller}, seed {args.seed}, "
           f"{metrics['simulated_s']:.1f} s simulated in {metrics['wall_time_s']:.1f} s",
           result, ref)
    if args.alone:
        _print("the controller alone, on the run's recorded inputs:",
               results["controller_alone"], ref)
    if "controller_alone_evicted" in results:
        _print(f"the controller alone, {args.evict_mb:g} MB of memory written between ticks:",
               results["controller_alone_evicted"], ref)
    if "dispatch_floor" in results:
        _print("the controller's systems doing only their Drake reads and writes:",
               results["dispatch_floor"], ref)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
