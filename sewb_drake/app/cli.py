"""The ``sewb`` command line.

    sewb run [SCENARIO] [--controller NAME] [--seed N] [--out DIR] [--set YAML]
             [--duration S] [--no-plots] [--meshcat] [--port N] [--realtime-rate X]
             [--no-replay] [--hardware] [--verbose]
    sewb bench [SCENARIO] [--controllers a,b|all] [--trials 50] [--seed 0] [--jobs N]
               [--out DIR] [--set YAML] [--cluster ADDRESS] [--resume DIR]
    sewb sweep [SCENARIO] --param d_b|d_m|threat_speed --values 0.2,0.3,0.4 [--trials 5] [--jobs N]
    sewb ablate [SCENARIO] ...; sewb faults [SCENARIO] ... (the bench's arguments)
    sewb plot DIR
    sewb oracle DIR [--reaction S] [--jointly]

``SCENARIO`` defaults to diagrams/exp1_dynamic.yaml. Every run writes its folder (the
scenario as run, log.csv, metrics.json, run.log, the plots' PNGs unless --no-plots,
replay.html unless --no-replay; --meshcat serves the run live on localhost); the
default folder is runs/<scenario>/<controller>-seed<N>-<time>. ``sewb plot DIR`` redraws
the PNGs of a run folder from its log.csv and scenario.yaml. ``sewb oracle DIR`` labels
each threat of a simulated run folder avoidable, unavoidable or unknown (could any
motion within the robot's limits have kept off it? sewb_drake/sim/oracle.py), writes
the labels into its metrics.json and prints them. ``--cluster tcp://HOST:PORT`` runs
bench, sweep, ablate and faults as tasks on a Dask scheduler (docs/cluster.md);
``--resume DIR`` goes on with a stopped one, running only the trials its results.csv
lacks.
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import json
import logging
import math
import sys
import time
import typing
from pathlib import Path

from sewb_drake.errors import ScenarioError, SewbError
from sewb_drake.scene.scenario import (
    CONTROLLER_PRESETS,
    ControllerConfig,
    SimDriver,
    ablation_steps,
    load_scenario,
    preset_of,
    project_root,
)

DEFAULT_SCENARIO = "diagrams/exp1_dynamic.yaml"
# --controller: a preset, or an ablation step (paper+<addition>, sewb ablate)
_CONTROLLER_CHOICES = sorted(CONTROLLER_PRESETS) + ablation_steps()[1:]
log = logging.getLogger("sewb")


def _integer_at_least_zero(note: str = ""):
    """An argparse type: an integer >= 0 (a seed: numpy's generators take no negative
    one; a number of processes), else an error naming the value."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = -1
        if value < 0:
            raise argparse.ArgumentTypeError(f"{text!r}: expected an integer >= 0{note}")
        return value
    return parse


_seed = _integer_at_least_zero()
_jobs = _integer_at_least_zero(" (0: one per CPU)")


def _seconds(text: str) -> float:
    """A duration [s]: > 0 (inf: up to the scenario's time limit)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not value > 0:  # NaN too
        raise argparse.ArgumentTypeError(f"{text!r}: expected a duration > 0 [s]")
    return value


def resolve_scenario(name: str) -> Path:
    """A scenario path as given, else relative to the project root."""
    path = Path(name)
    if path.exists() or path.is_absolute():
        return path
    candidate = project_root() / name
    return candidate if candidate.exists() else path


class _Parser(argparse.ArgumentParser):
    """argparse's parser, whose errors are one line like the others (``sewb: error:
    WHERE: WHAT``, exit status 2) with where the help is, not the usage text first."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(2, f"sewb: error: {self.prog}: {message} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="sewb", description="SEWB whole-body controller on Drake")
    parser.add_argument("--verbose", "-v", action="store_true", help="debug logs, tracebacks")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run one scenario and save the run folder")
    run.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO)
    run.add_argument("--controller", default=None, choices=_CONTROLLER_CHOICES,
                     help="a preset: sewb = CBF+ACI(b,m), cbf = CBF rows only, cbf_aci_b = ACI "
                     "on the base, ... (default: the scenario file's controller fields; --set "
                     "applies on top of the preset)")
    run.add_argument("--seed", type=_seed, default=None,
                     help="random seed >= 0 (start pose, noise)")
    run.add_argument("--out", type=Path, default=None, help="run folder (default under runs/)")
    run.add_argument("--set", default="", metavar="YAML",
                     help="YAML overrides, e.g. 'controller: {d_b: 0.4}'")
    run.add_argument("--duration", type=_seconds, default=None,
                     help="stop after this many simulated seconds [s] (at most the "
                          "scenario's time_limit_s)")
    run.add_argument("--no-plots", dest="plots", action="store_false",
                     help="do not draw the PNG plots into the run folder")
    run.add_argument("--meshcat", action="store_true",
                     help="watch live in a browser (Meshcat on localhost; URL in the log)")
    run.add_argument("--port", type=int, default=None,
                     help="Meshcat's port (default: the first free one from 7000)")
    run.add_argument("--realtime-rate", type=float, default=None, metavar="X",
                     help="pace the run at X times real time (default 1 with --meshcat, "
                          "else as fast as possible; 0 = as fast as possible)")
    run.add_argument("--no-replay", dest="replay", action="store_false",
                     help="do not record replay.html into the run folder")
    run.add_argument("--hardware", action="store_true",
                     help="allow a hardware driver (!RosDriver, !FciDriver) to command the robot; "
                          "runs in real time, Ctrl-C stops the robot")
    run.add_argument("--verbose", "-v", action="store_true", help="debug logs, tracebacks")
    bench = sub.add_parser("bench", help="every controller over randomized trials (Table 1)")
    bench.add_argument("--controllers", default=None,
                       help=f"comma-separated, or 'all' = {','.join(CONTROLLER_PRESETS)} "
                            "(default all)")
    bench.add_argument("--route", default=None, choices=("preset", "on", "off", "both"),
                       help="each controller's route over the static map: its preset's "
                            "(sewb's on, the baselines' off; the default), on, off, or both "
                            "rows")
    _trial_arguments(bench, "bench folder")
    sw = sub.add_parser("sweep", help="min distance against d_b or d_m (paper Fig. exp1)")
    sw.add_argument("scenario", nargs="?", default=None)
    sw.add_argument("--param", default=None, choices=("d_b", "d_m", "threat_speed"),
                    help="the swept parameter (required, unless --resume)")
    sw.add_argument("--values", default=None,
                    help="comma-separated, e.g. 0.2,0.3,0.4 (required, unless --resume)")
    sw.add_argument("--trials", type=int, default=None, help="per value (default 5)")
    sw.add_argument("--seed", type=_seed, default=None, help="trial k uses seed + k (default 0)")
    sw.add_argument("--jobs", type=_jobs, default=None,
                    help="processes (default or 0: one per CPU)")
    sw.add_argument("--controller", default=None, choices=_CONTROLLER_CHOICES,
                    help="default sewb")
    sw.add_argument("--out", type=Path, default=None)
    sw.add_argument("--set", default=None, metavar="YAML", help="YAML overrides")
    _where_arguments(sw, "sweep")
    sw.add_argument("--verbose", "-v", action="store_true", help="debug logs, tracebacks")
    ablate = sub.add_parser("ablate", help="from the paper's formulation to sewb, one "
                            "addition at a time, over randomized trials")
    _trial_arguments(ablate, "ablation folder")
    faults = sub.add_parser("faults", help="one controller under a matrix of injected "
                            "faults (noise, dropout, latency, outliers, ...), over randomized "
                            "trials")
    _trial_arguments(faults, "faults folder")
    faults.add_argument("--controller", default=None, choices=_CONTROLLER_CHOICES,
                        help="default sewb")
    faults.add_argument("--only", default=None, metavar="ROWS",
                        help="comma-separated fault rows (default: all; docs/faults.md)")
    plot = sub.add_parser("plot", help="redraw the PNG plots of a run folder")
    plot.add_argument("dir", type=Path, help="a run folder (with log.csv and scenario.yaml)")
    plot.add_argument("--verbose", "-v", action="store_true", help="debug logs, tracebacks")
    oracle = sub.add_parser("oracle", help="label a run's threats avoidable / unavoidable / "
                            "unknown (the physical limit) into its metrics.json")
    oracle.add_argument("dir", type=Path, help="a simulated run folder (scenario.yaml, "
                        "log.csv, metrics.json)")
    oracle.add_argument("--reaction", type=_reaction, default=0.0, metavar="S",
                        help="the escapes searched keep the robot's velocity for S seconds "
                        "after a threat is first seen before they change it (a controller "
                        "that needs that long to see it); prints the labels, and leaves "
                        "metrics.json's (S = 0) as they are")
    oracle.add_argument("--jointly", action="store_true",
                        help="an escape must keep off every moving obstacle of the scene, "
                        "not only the threat's own (two attacks at once); prints the "
                        "labels, and leaves metrics.json's as they are")
    oracle.add_argument("--verbose", "-v", action="store_true", help="debug logs, tracebacks")
    parser.sweep = sw  # its required arguments are checked after parsing (_parse)
    return parser


def _parse(argv: list[str] | None) -> argparse.Namespace:
    """The arguments; sweep's --param and --values required unless --resume, refused as
    argparse refuses a missing argument."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command == "sweep" and args.resume is None:
        missing = [f"--{name}" for name in ("param", "values") if getattr(args, name) is None]
        if missing:
            parser.sweep.error("the following arguments are required: " + ", ".join(missing))
    return args


def _trial_arguments(parser: argparse.ArgumentParser, folder: str) -> None:
    """The arguments of a command over randomized trials (bench, ablate, faults): the
    scenario, --trials, --seed, --jobs, --out (``folder``), --set, --cluster, --resume,
    --verbose. Those that say what the bench runs default to None, so that --resume can
    tell them given (_BENCH_DEFAULTS fills them in)."""
    parser.add_argument("scenario", nargs="?", default=None,
                        help=f"the scenario file (default {DEFAULT_SCENARIO})")
    parser.add_argument("--trials", type=int, default=None, help="default 50")
    parser.add_argument("--seed", type=_seed, default=None,
                        help="trial k uses seed + k (default 0)")
    parser.add_argument("--jobs", type=_jobs, default=None,
                        help="local processes (default or 0: one per CPU; not with --cluster)")
    parser.add_argument("--out", type=Path, default=None, help=f"{folder} (default runs/)")
    parser.add_argument("--set", default=None, metavar="YAML", help="YAML overrides")
    _where_arguments(parser, folder)
    parser.add_argument("--verbose", "-v", action="store_true", help="debug logs, tracebacks")


def _where_arguments(parser: argparse.ArgumentParser, folder: str) -> None:
    """--cluster and --resume: where the trials run, and going on with a stopped one."""
    parser.add_argument("--cluster", default=None, metavar="ADDRESS",
                        help="run each trial as a task on the Dask scheduler at ADDRESS "
                             "(tcp://HOST:PORT; docs/cluster.md) instead of local processes")
    parser.add_argument("--resume", type=Path, default=None, metavar="DIR",
                        help=f"go on with the stopped {folder} DIR: its own arguments "
                             "(bench.json), only the trials its results.csv lacks")


# What the bench runs, by command: the argument's name and its default. With --resume
# they come from the folder's bench.json instead, and giving one is an error.
_BENCH_DEFAULTS = {
    "bench": {"scenario": DEFAULT_SCENARIO, "trials": 50, "seed": 0, "set": "",
              "controllers": "all", "route": "preset"},
    "ablate": {"scenario": DEFAULT_SCENARIO, "trials": 50, "seed": 0, "set": ""},
    "faults": {"scenario": DEFAULT_SCENARIO, "trials": 50, "seed": 0, "set": "",
               "controller": "sewb", "only": ""},
    "sweep": {"scenario": DEFAULT_SCENARIO, "trials": 5, "seed": 0, "set": "",
              "controller": "sewb", "param": None, "values": None},
}


def _bench_arguments(args: argparse.Namespace) -> dict | None:
    """Fills in the defaults of what the bench runs; with --resume, refuses any of them
    given and returns the folder's bench.json (checked to be this command's), else None."""
    from sewb_drake.app.bench import read_manifest

    defaults = _BENCH_DEFAULTS[args.command]
    if args.resume is None:
        for name, value in defaults.items():
            if getattr(args, name) is None:
                setattr(args, name, value)
        return None
    given = [name for name in [*defaults, "out"] if getattr(args, name) is not None]
    if given:
        flag = "SCENARIO" if given[0] == "scenario" else f"--{given[0]}"
        raise ScenarioError(f"--resume {args.resume} with {flag}: a resumed bench runs "
                            f"what its folder's bench.json says, in that folder; drop {flag}")
    manifest = read_manifest(args.resume)
    if manifest.get("command") != args.command:
        raise ScenarioError(f"--resume {args.resume}: a folder of `sewb "
                            f"{manifest.get('command')}`, expected one of `sewb "
                            f"{args.command}`")
    return manifest


def _setup_logging(verbose: bool, folder: Path | None = None) -> None:
    root = logging.getLogger()
    for handler in list(root.handlers):
        root.removeHandler(handler)
        handler.close()
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    console = logging.StreamHandler(sys.stderr)
    console.setFormatter(logging.Formatter("%(levelname)s %(message)s"))
    root.addHandler(console)
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
        handler = logging.FileHandler(folder / "run.log")
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s %(message)s"))
        root.addHandler(handler)


def cmd_run(args: argparse.Namespace) -> int:
    from sewb_drake.app.run import run_scenario
    from sewb_drake.app.visualization import VisualizationConfig

    viz = VisualizationConfig(meshcat=args.meshcat, port=args.port,  # validates them
                              realtime_rate=args.realtime_rate, replay=args.replay)
    path = resolve_scenario(args.scenario)
    scenario = load_scenario(path, overrides=args.set, controller=args.controller)
    if args.seed is not None:
        scenario = dc.replace(scenario, random_seed=args.seed)
    controller = preset_of(scenario.controller) or "custom"  # what the fields make it
    out = args.out or (project_root() / "runs" / scenario.name / (
        f"{controller}-seed{scenario.random_seed}-{time.strftime('%Y%m%d-%H%M%S')}"))
    _setup_logging(args.verbose, out)
    log.info("scenario %s, controller %s, seed %d -> %s", path, controller,
             scenario.random_seed, out)
    if args.hardware or not isinstance(scenario.driver, SimDriver):
        return _run_hardware(args, scenario, out)
    try:
        metrics = run_scenario(scenario, out_dir=out, duration_s=args.duration,
                               plots=args.plots, viz=viz)
    except KeyboardInterrupt:  # the run up to the Ctrl-C is in its folder
        log.info("wrote %s (interrupted)", out)
        raise
    summary = {k: metrics[k] for k in (
        "success", "stalled", "targets_reached", "targets_total", "total_time_s",
        "ee_path_length_m", "min_obstacle_distance_m", "collisions", "fallbacks",
        "control_frequency_hz")}
    summary["tick_time_us"] = metrics["tick_time_us"]
    print(json.dumps(summary, indent=2, default=float))
    log.info("wrote %s", out)
    return 0


def _run_hardware(args: argparse.Namespace, scenario, out: Path) -> int:
    """A hardware driver: real time, no truth, no plots or replay; 130 after Ctrl-C."""
    from sewb_drake.app.hardware_run import run_hardware

    if isinstance(scenario.driver, SimDriver):
        raise ScenarioError("--hardware: the scenario's driver is a SimDriver; expected a "
                            "hardware driver (driver: !RosDriver {...} or !FciDriver {...})")
    if args.meshcat or args.realtime_rate is not None:
        log.warning("--meshcat and --realtime-rate are ignored on hardware (real time, no viewer)")
    metrics = run_hardware(scenario, out_dir=out, duration_s=args.duration,
                           hardware=args.hardware)
    keys = ("stopped_by", "targets_reached", "targets_total", "min_distance_measured_obstacles_m",
            "min_distance_map_m", "control_frequency_hz")
    summary = {k: metrics[k] for k in keys}
    # The ROS driver's counters, or the FCI driver's (the arm; its base source's under base).
    driver_keys = ("command_rate_hz", "commands_sent", "arm_status", "watchdog_trips",
                   "velocity_limited", "velocity_clamped", "acceleration_limited",
                   "stale_zero_commands", "stale_state_cycles")
    summary["driver"] = {k: metrics["driver"][k] for k in driver_keys if k in metrics["driver"]}
    print(json.dumps(summary, indent=2, default=float))
    log.info("wrote %s (hardware run: no plots, no replay)", out)
    return 130 if metrics["stopped_by"] == "interrupt" else 0


def cmd_bench(args: argparse.Namespace) -> int:
    if _bench_arguments(args) is not None:
        _run_bench(args, [], "bench")
        return 0
    names = (list(CONTROLLER_PRESETS) if args.controllers == "all"
             else [c.strip() for c in args.controllers.split(",") if c.strip()])
    unknown = [c for c in names if c not in CONTROLLER_PRESETS]
    if unknown or not names:
        raise ScenarioError(f"--controllers {args.controllers!r}: expected 'all' or names "
                            f"from {sorted(CONTROLLER_PRESETS)}")
    _run_bench(args, route_variants(names, args.route), "bench")
    return 0


def route_variants(names: list[str], route: str) -> list:
    """The bench's rows for ``--route``: the presets as they are ("preset"), each with the
    route on or off (a row named "<preset> route on/off" where that is not the preset's
    own), or "both": each preset's row, then the other setting's."""
    from sewb_drake.app.bench import Variant

    rows: list = []
    for name in names:
        own = CONTROLLER_PRESETS[name].get("route", ControllerConfig.route)
        settings = {"preset": [own], "on": [True], "off": [False], "both": [own, not own]}
        for on in settings[route]:
            rows.append(name if on == own else Variant(
                f"{name} route {'on' if on else 'off'}", name,
                f"controller: {{route: {str(on).lower()}}}"))
    return rows


def cmd_ablate(args: argparse.Namespace) -> int:
    """The bench over the ablation's steps (scene.scenario.ablation_steps) in one run: the
    same scene, seeds and host for every step; table.md has a row per step, ablation.png
    the metrics against the step."""
    from sewb_drake.app.ablation import changes_markdown
    from sewb_drake.app.bench import table_markdown
    from sewb_drake.app.plots import plot_ablation

    _bench_arguments(args)
    steps = ablation_steps()

    def table(summary: dict, rows: list[dict]) -> str:  # the bench's, then each step's change
        return table_markdown(summary) + "\n" + changes_markdown(rows, steps)

    out, summary = _run_bench(args, steps, "ablate", table=table)
    plot_ablation(summary, steps).savefig(out / "ablation.png", dpi=110)
    return 0


def cmd_faults(args: argparse.Namespace) -> int:
    """The bench over the fault matrix (app/faults.py) for one controller."""
    from sewb_drake.app.faults import fault_table, fault_variants

    rows = [] if _bench_arguments(args) is not None else fault_variants(args.controller,
                                                                          args.only)
    _run_bench(args, rows, "faults", table=fault_table)
    return 0


def _run_bench(args: argparse.Namespace, names: list, what: str,
               table=None) -> tuple[Path, dict]:
    """The bench of ``names`` (controllers, or bench.Variant rows) over ``args``' trials
    (_trial_arguments) into its folder (default runs/<what>-<scenario>-<time>), its
    table.md written by ``table`` (default the bench's); prints it. With --resume, the
    rows, scenario, trials, seed and overrides are the folder's bench.json's, and
    ``names`` is not used. (folder, summary)."""
    import os

    from sewb_drake.app.bench import Variant, bench, read_manifest

    if args.resume is not None:
        manifest = read_manifest(args.resume)
        names = [Variant(**row) for row in manifest["rows"]]
        path, trials, seed = Path(manifest["scenario"]), manifest["trials"], manifest["seed"]
        overrides, out = manifest["overrides"], args.resume
    else:
        path, trials, seed, overrides = (resolve_scenario(args.scenario), args.trials,
                                         args.seed, args.set)
        if trials < 1:
            raise ScenarioError(f"--trials {trials}: expected >= 1")
        name = load_scenario(path, overrides=overrides).name
        out = args.out or (project_root() / "runs"
                           / f"{what}-{name}-{time.strftime('%Y%m%d-%H%M%S')}")
    _check_where(args)
    _setup_logging(args.verbose, None)
    jobs = args.jobs or os.cpu_count() or 1
    log.info("%s %s: %s x %d trials, %s -> %s", what, path,
             ",".join(getattr(n, "name", n) for n in names), trials,
             f"on the cluster at {args.cluster}" if args.cluster else f"{jobs} processes", out)
    wall = time.perf_counter()
    try:
        _, summary = bench(str(path), names, trials, seed, jobs, out, overrides,
                           table=table, cluster=args.cluster,
                           resume=args.resume is not None, command=what)
    except ValueError as e:  # a row no scenario can take (bench checks them first)
        raise ScenarioError(str(e)) from e
    print((out / "table.md").read_text())
    print(f"{len(names) * trials} runs in {time.perf_counter() - wall:.0f} s -> {out}")
    return out, summary


def _check_where(args: argparse.Namespace) -> None:
    """--jobs is the local pool's: refused beside --cluster (the workers' own --nthreads
    and --nworkers say how many trials run at once there)."""
    if args.cluster is not None and args.jobs is not None:
        raise ScenarioError(f"--jobs {args.jobs} with --cluster: the cluster runs as many "
                            "trials at once as its workers have threads; drop --jobs")


def cmd_sweep(args: argparse.Namespace) -> int:
    import os

    from sewb_drake.app.sweep import parse_values, sweep

    manifest = _bench_arguments(args)
    if manifest is not None:
        for name in ("scenario", "param", "values", "trials", "seed", "controller"):
            setattr(args, name, manifest[name])
        args.set, out = manifest["overrides"], args.resume
        values = [float(v) for v in args.values]
    else:
        try:
            values = parse_values(args.values)
        except ValueError as e:
            raise ScenarioError(str(e)) from e
        if args.trials < 1:
            raise ScenarioError(f"--trials {args.trials}: expected >= 1")
    path = resolve_scenario(args.scenario)
    if manifest is None:
        name = load_scenario(path, overrides=args.set).name
        out = args.out or (project_root() / "runs" /
                           f"sweep-{name}-{args.param}-{time.strftime('%Y%m%d-%H%M%S')}")
    _check_where(args)
    _setup_logging(args.verbose, None)
    sweep(str(path), args.param, values, args.trials, args.seed,
          args.jobs or os.cpu_count() or 1, out, args.controller, args.set,
          cluster=args.cluster, resume=manifest is not None)
    print((out / "sweep.md").read_text())
    print(f"-> {out / f'sweep_{args.param}.png'}")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from sewb_drake.app.plots import write_plots

    for path in write_plots(args.dir):
        print(path)
    return 0


_VERDICT = {True: "avoidable", False: "unavoidable", "unknown": "unknown"}


def _oracle_line(threat: dict, label: dict) -> str:
    """One threat's label: obstacle, kind, window, verdict, clearance and how it is known."""
    clearance = label["best_clearance_m"]
    text = (f"{threat['obstacle']}  {threat.get('kind', '?')}  "
            f"[{label['t_seen_s']:.3f}, {label['window_end_s']:.3f}] s"
            f"{' (truncated)' if label['truncated'] else ''}  {_VERDICT[label['avoidable']]}"
            f"  clearance {'-' if clearance is None else format(clearance, '.3f') + ' m'}")
    witness = label["witness"]
    if witness is not None and witness["maneuver"] == "the run itself":
        return text + "  (the run itself)"
    if witness is not None:
        base = witness["base"]
        return text + f"  (v {base['v']}, omega {base['omega']}; arm {witness['arm']})"
    if label["proof"]:
        return text + f"  ({label['proof']})"
    return text + (f"  ({label['note']})" if label.get("note") else
                   f"  (no escape among {label['maneuvers']} maneuvers)")


def _reaction(text: str) -> float:
    """--reaction's value: a finite time >= 0 [s]."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite time >= 0 [s]")
    return value


def cmd_oracle(args: argparse.Namespace) -> int:
    from sewb_drake.sim.oracle import label_threats, read_threats, write_labels

    if args.reaction > 0.0 or args.jointly:
        threats = read_threats(args.dir)
        labels = label_threats(args.dir, args.reaction, jointly=args.jointly)
        how = []
        if args.reaction > 0.0:
            how.append(f"reacting {args.reaction:g} s after each threat is first seen")
        if args.jointly:
            how.append("keeping off every moving obstacle")
        where = f"{', '.join(how)} ({args.dir / 'metrics.json'} is left as it is)"
    else:
        metrics, labels = write_labels(args.dir)
        threats, where = metrics["threats"], f"-> {args.dir / 'metrics.json'}"
    for threat, label in zip(threats, labels, strict=True):
        print(_oracle_line(threat, label))
    verdicts = [_VERDICT[x["avoidable"]] for x in labels]
    print(f"{len(labels)} threat(s): " + ", ".join(
        f"{verdicts.count(v)} {v}" for v in _VERDICT.values()) + f" {where}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    _setup_logging(args.verbose)
    try:
        if args.command == "run":
            return cmd_run(args)
        if args.command == "plot":
            return cmd_plot(args)
        if args.command == "bench":
            return cmd_bench(args)
        if args.command == "sweep":
            return cmd_sweep(args)
        if args.command == "ablate":
            return cmd_ablate(args)
        if args.command == "faults":
            return cmd_faults(args)
        if args.command == "oracle":
            return cmd_oracle(args)
    except SewbError as e:
        if args.verbose:
            raise
        print(f"sewb: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sewb: interrupted", file=sys.stderr)
        return 130
    return 1


if __name__ == "__main__":
    raise SystemExit(main())
