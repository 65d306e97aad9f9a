"""Benchmarks over randomized trials: every (controller, trial) pair, in parallel processes.

Trial k of every controller uses seed ``seed + k``, so the same trial index gives the same
start pose and noise for every method. A crashing trial is recorded as a failure with its
error; the others go on. Outputs in the bench folder:

- ``results.csv``: one row per run with every metric of metrics.json (nested keys joined
  with ``_``, e.g. ``tick_time_us_p50``), plus controller, trial, seed, error, and the
  threats it collided with by the oracle's labels (:func:`collision_avoidability`);
- ``summary.json``: per controller, the aggregates of ``summarize``;
- ``table.md``: the paper's Table 1 columns (frequency, time, length, min obstacle
  distance) plus success rate, collisions and worst-case min distance; with threats, a
  table of them, the runs with a collision split by whether what they hit was avoidable;
- ``bench_min_distance.png`` (box plot per method) and ``bench_time.png`` (time to goal);
- ``runs/<controller>/trial<k>/``: each run's own folder (scenario, log, metrics);
- ``bench.json``: what the bench runs (scenario text, rows, trials, seed, overrides) and the
  sewb_drake version it runs, for ``--resume``.

results.csv grows as the runs finish, so that a bench stopped in any way (Ctrl-C, a killed
process, a lost machine) keeps its finished runs; ``resume=True`` (``--resume DIR``) runs
only the trials that are not in it. The trials run in a local process pool, or as tasks on
a Dask cluster (``cluster=ADDRESS``, app/cluster.py): the same trials, rows and folders.
"""

from __future__ import annotations

import csv
import dataclasses as dc
import json
import logging
import math
import multiprocessing
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np

from sewb_drake.app import provenance
from sewb_drake.app.cells import finite_number
from sewb_drake.errors import ClusterError, RunFolderError
from sewb_drake.scene.scenario import (
    CONTROLLER_PRESETS,
    is_controller,
    load_scenario,
    read_scenario_text,
)

log = logging.getLogger("sewb")


@dc.dataclass(frozen=True)
class Trial:
    scenario: str  # path of the scenario file
    overrides: str  # YAML overrides
    controller: str
    index: int
    seed: int
    out_dir: str
    # a row other than the controller's own (sewb faults' rows): its name, and the YAML
    # applied over the scenario and ``overrides`` (load_scenario's layers)
    label: str = ""
    layer: str = ""
    # the scenario file's text, read once by the bench (a cluster's worker need not have
    # the file); empty: read from ``scenario``
    scenario_text: str = ""

    @property
    def row(self) -> str:
        """The name of the table's row this run belongs to."""
        return self.label or self.controller


@dc.dataclass(frozen=True)
class Variant:
    """A row of a bench: its name, the controller preset it runs and YAML over the
    scenario (empty: the preset as it is)."""

    name: str
    controller: str
    layer: str = ""


def flatten(metrics: dict, prefix: str = "") -> dict:
    """{'a': {'b': 1}} -> {'a_b': 1}; lists (the per-threat reports) are left out: they
    stay in each run's metrics.json."""
    out = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "_"))
        elif not isinstance(value, list):
            out[name] = value
    return out


# results.csv's columns that depend on the host and its load, not on the run: the wall
# times, and on a cluster the worker that ran it. Everything else a run gives again
# exactly, on any host of the same pinned environment, for the same seed.
HOST_DEPENDENT = ("tick_time_us_", "tick_breakdown_us_", "control_frequency_hz",
                  "realtime_factor", "route_plan_ms_", "wall_time_s", "host_", "worker")


def host_dependent(column: str) -> bool:
    return column.startswith(HOST_DEPENDENT)


def comparable(rows: Iterable[dict]) -> list[dict]:
    """The rows without their host-dependent columns: what two benches of the same trials
    give alike, on any hosts (a cluster's and the local pool's, say)."""
    return [{k: v for k, v in r.items() if not host_dependent(k)} for r in rows]


def collided(row: dict) -> bool:
    """A run (a results row, or its metrics) with a collision: "runs with collision"."""
    return int(row.get("collisions", 0) or 0) > 0


AVOIDABILITY = ("avoidable", "unavoidable", "unknown")
_VERDICTS = {True: "avoidable", False: "unavoidable"}


def collision_avoidability(metrics: dict) -> dict:
    """Of a run's metrics, the threats it collided with (closest approach < 0) by the
    oracle's label (``threats[*].avoidable``, sewb_drake/sim/oracle.py; a threat without
    one is unknown): ``colliding_threats`` and ``colliding_threats_<label>``, and for a run
    with a collision ``collision_avoidability``: "unavoidable" if one of them was,
    "unknown" if one was unknown or none of them collided (the collision was with another
    obstacle), else "avoidable" ("" for a run without a collision)."""
    colliding = [t for t in metrics.get("threats", [])
                 if t.get("closest_approach_m") is not None and t["closest_approach_m"] < 0]
    labels = [_VERDICTS.get(t.get("avoidable"), "unknown") for t in colliding]
    out = {"colliding_threats": len(colliding),
           **{f"colliding_threats_{k}": labels.count(k) for k in AVOIDABILITY}}
    if not collided(metrics):
        verdict = ""
    elif "unavoidable" in labels:
        verdict = "unavoidable"
    elif "unknown" in labels or not labels:
        verdict = "unknown"
    else:
        verdict = "avoidable"
    out["collision_avoidability"] = verdict
    return out


HIT_PARTS = ("arm_only", "arm_first", "base_first", "base_only")


def colliding_parts(metrics: dict) -> dict:
    """Of a run's metrics, its threats that touched the robot (``threats[*].hit_parts``,
    the monitor's ground truth) by the parts they touched: ``hit_threats_<kind>`` for
    the kinds of HIT_PARTS (arm only; the arm, then the base; the base, then the arm;
    the base only). A thrown ball passes through what it touches in the simulation, so
    "the arm, then the base" is mostly one ball that went on into the deck."""
    counts = dict.fromkeys(HIT_PARTS, 0)
    for t in metrics.get("threats", []):
        parts = t.get("hit_parts") or []
        if parts:
            first = parts[0]
            counts[f"{first}_{'first' if len(parts) > 1 else 'only'}"] += 1
    return {f"hit_threats_{k}": n for k, n in counts.items()}


def run_trial(trial: Trial) -> dict:
    """One run; never raises (an error becomes a failed row)."""
    from sewb_drake.app.run import run_scenario

    row = _row_of(trial)
    try:
        scenario = load_scenario(  # --set over the preset, the row's YAML over both
            trial.scenario, overrides=trial.overrides, controller=trial.controller,
            layers=[(f"row {trial.label!r}", trial.layer)] if trial.layer else (),
            text=trial.scenario_text or None)
        scenario = dc.replace(scenario, random_seed=trial.seed)
        metrics = run_scenario(scenario, out_dir=Path(trial.out_dir), plots=False)
        row.update(flatten(metrics))
        row.update(collision_avoidability(metrics))
        row.update(colliding_parts(metrics))
    except Exception as e:  # noqa: BLE001 - a crashed trial is data, not the end of the bench
        return failed_row(trial, f"{type(e).__name__}: {e}", traceback.format_exc())
    return row


def _row_of(trial: Trial) -> dict:
    row = {"controller": trial.row, "trial": trial.index, "seed": trial.seed, "error": ""}
    if trial.label:
        row["preset"] = trial.controller
    return row


def failed_row(trial: Trial, error: str, trace: str = "") -> dict:
    """The row of a trial that crashed (its error on one line) or never ran to the end."""
    row = _row_of(trial)
    row.update(success=False, collision_free=False, error=error.replace("\n", " "))
    if trace:
        row["traceback"] = trace
    return row


def summarize(rows: Sequence[dict]) -> dict:
    """Aggregates per controller. Time and length are averaged over successful trials."""
    out = {}
    for controller in dict.fromkeys(r["controller"] for r in rows):
        mine = [r for r in rows if r["controller"] == controller]
        ok = [r for r in mine if r.get("success") and not r.get("error")]
        ran = [r for r in mine if not r.get("error")]
        def mean(key, among):
            values = [float(r[key]) for r in among if finite_number(r.get(key))]
            return float(np.mean(values)) if values else None
        min_d = [float(r["min_obstacle_distance_m"]) for r in ran
                 if finite_number(r.get("min_obstacle_distance_m"))]
        out[controller] = {
            "trials": len(mine),
            "crashed": len(mine) - len(ran),
            "successes": len(ok),
            "stalled": sum(1 for r in ran if str(r.get("stalled")) == "True"),
            "success_rate": len(ok) / len(mine) if mine else 0.0,
            "collisions": int(sum(int(r.get("collisions", 0) or 0) for r in ran)),
            "runs_with_collision": sum(1 for r in ran if collided(r)),
            "control_frequency_hz": mean("control_frequency_hz", ran),
            "tick_p50_us": mean("tick_time_us_p50", ran),
            "tick_p99_us": mean("tick_time_us_p99", ran),
            "time_s": mean("total_time_s", ok),
            "length_m": mean("ee_path_length_m", ok),
            "min_distance_mean_m": float(np.mean(min_d)) if min_d else None,
            "min_distance_worst_m": float(np.min(min_d)) if min_d else None,
            # stopped at once: a target no base position within the arm's reach of could
            # be driven to (controller.route); reported apart from the others
            "no_route": sum(1 for r in ran if str(r.get("stopped_by", "")).startswith(
                "no route")),
            **_route_summary(ran),
            **_threat_summary(ran),
        }
    return out


def _route_summary(ran: Sequence[dict]) -> dict:
    """The route's planning times (the median of the runs' medians, the worst) [ms] and
    replans; empty with the route off."""
    p50 = [float(r["route_plan_ms_p50"]) for r in ran if finite_number(r.get("route_plan_ms_p50"))]
    if not p50:
        return {}
    worst = [float(r["route_plan_ms_max"]) for r in ran
             if finite_number(r.get("route_plan_ms_max"))]
    replans = [int(r.get("route_replans", 0) or 0) for r in ran]
    return {"route_plan_ms_p50": float(np.median(p50)), "route_plan_ms_max": max(worst),
            "route_replans": sum(replans), "route_replanned_runs": sum(1 for n in replans if n)}


def _threat_summary(ran: Sequence[dict]) -> dict:
    """Over every threat of the runs (Experiments 2 and 3); empty without threats."""
    total = sum(int(r.get("threats_total", 0) or 0) for r in ran)
    if not total:
        return {}
    def values(key):
        return [float(r[key]) for r in ran if finite_number(r.get(key))]
    closest, deviation = values("threat_closest_approach_m"), values("threat_max_ee_deviation_m")
    recovery = values("threat_recovery_time_max_s")
    verdicts = [r.get("collision_avoidability") if r.get("collision_avoidability")
                in AVOIDABILITY else "unknown" for r in ran if collided(r)]
    return {
        "threats": total,
        "throws_not_made": sum(int(r.get("throws_not_made_total", 0) or 0) for r in ran),
        "threats_recovered": sum(int(r.get("threats_recovered", 0) or 0) for r in ran),
        "threats_passed": sum(int(r.get("threats_passed", 0) or 0) for r in ran),
        "threat_closest_worst_m": min(closest) if closest else None,
        "threat_ee_deviation_mean_m": float(np.mean(deviation)) if deviation else None,
        "threat_ee_deviation_worst_m": max(deviation) if deviation else None,
        "threat_recovery_mean_s": float(np.mean(recovery)) if recovery else None,
        "threat_recovery_worst_s": max(recovery) if recovery else None,
        # the runs with a collision, by whether the threats they collided with were
        # avoidable (collision_avoidability; a run without the oracle's labels: unknown)
        **{f"collision_runs_{k}": verdicts.count(k) for k in AVOIDABILITY},
        # the threats that touched the robot, by the parts they touched (colliding_parts)
        **{f"hit_threats_{k}": sum(int(r.get(f"hit_threats_{k}", 0) or 0) for r in ran)
           for k in HIT_PARTS},
    }


def table_markdown(summary: dict) -> str:
    def f(x, fmt, unit=""):
        return "–" if x is None else format(x, fmt) + unit
    lines = [
        "| Method | Frequency | Time | Length | Min obs dis (mean) | Min obs dis (worst) "
        "| Success | Runs with collision |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, s in summary.items():
        lines.append(
            f"| {name} | {f(s['control_frequency_hz'], '.0f', ' Hz')} "
            f"| {f(s['time_s'], '.2f', ' s')} | {f(s['length_m'], '.2f', ' m')} "
            f"| {f(s['min_distance_mean_m'], '.3f', ' m')} "
            f"| {f(s['min_distance_worst_m'], '.3f', ' m')} "
            f"| {s['successes']}/{s['trials'] - s.get('no_route', 0)} "
            f"| {s['runs_with_collision']} |")
    lines.append("")
    if any(s.get("no_route") for s in summary.values()):
        lines.append("Runs stopped at once with no route (`stopped_by: no route`), left out "
                     "of the success column's count: " + ", ".join(
                         f"{name} {s['no_route']}" for name, s in summary.items()
                         if s.get("no_route")) + ".")
        lines.append("")
    routed = {k: s for k, s in summary.items() if s.get("route_plan_ms_p50") is not None}
    if routed:
        lines.append("The route's plans (one per target, and one per replan): " + "; ".join(
            f"{name} p50 {s['route_plan_ms_p50']:.2f} ms, max {s['route_plan_ms_max']:.2f} ms,"
            f" {s['route_replans']} replans in {s['route_replanned_runs']} runs"
            for name, s in routed.items()) + ".")
        lines.append("")
    if any(s.get("stalled") for s in summary.values()):
        lines.append("Stalled runs (no progress for `task.stall_timeout_s`) ended early: "
                     + ", ".join(f"{name} {s['stalled']}" for name, s in summary.items()
                                 if s.get("stalled")) + ".")
        lines.append("")
    lines.append("Time and length are averaged over the successful trials only; frequency is "
                 "each run's 1 / mean tick wall time (the rate the controller could run at), "
                 "averaged over the runs; min obstacle distance is the true distance from "
                 "ground truth (< 0 is a collision).")
    with_threats = {k: s for k, s in summary.items() if s.get("threats")}
    if with_threats:
        lines += ["", "| Method | Threats | Recovered | Closest approach (worst) "
                  "| Max EE deviation (mean / worst) | Recovery time (mean / worst) "
                  "| Runs with collision: avoidable / unavoidable / unknown |",
                  "|---|---|---|---|---|---|---|"]
        for name, s in with_threats.items():
            split = " / ".join(str(s.get(f"collision_runs_{k}", 0)) for k in AVOIDABILITY)
            lines.append(
                f"| {name} | {s['threats']} | {s['threats_recovered']}/{s['threats_passed']} "
                f"| {f(s['threat_closest_worst_m'], '.3f')} m "
                f"| {f(s['threat_ee_deviation_mean_m'], '.3f')} / "
                f"{f(s['threat_ee_deviation_worst_m'], '.3f')} m "
                f"| {f(s['threat_recovery_mean_s'], '.2f')} / "
                f"{f(s['threat_recovery_worst_s'], '.2f')} s | {split} |")
        lines += ["", "Per threat (a thrown ball's flight, a pole's stab or swing): the closest "
                  "approach of that obstacle; the largest EE error to its target from the "
                  "threat's start until the EE is back; recovered = EE back within 1 cm of its "
                  "target after the threat has passed (of the threats that passed before the "
                  "run ended). Per run, the EE deviation is its threats' largest and the "
                  "recovery time its slowest recovered threat's; mean and worst are over the "
                  "runs. A run with a collision is avoidable when every threat it collided "
                  "with was avoidable by some motion within the robot's limits, unavoidable "
                  "when one of them was not (a proof), else unknown: an unknown threat, a "
                  "run whose threats were not labelled (`sewb oracle RUN_DIR` labels them; "
                  "sewb_drake/sim/oracle.py) or a collision with another obstacle."]
        hit = {k: s for k, s in with_threats.items()
               if any(s.get(f"hit_threats_{p}") for p in HIT_PARTS)}
        if hit:
            lines += ["", "Threats that touched the robot, by the parts they touched (arm only "
                      "/ arm, then base / base, then arm / base only; a ball passes through "
                      "what it touches in the simulation): " + "; ".join(
                          f"{k} " + " / ".join(str(s[f"hit_threats_{p}"]) for p in HIT_PARTS)
                          for k, s in hit.items()) + "."]
        not_made = {k: s["throws_not_made"] for k, s in with_threats.items()
                    if s.get("throws_not_made")}
        if not_made:
            lines += ["", "Throws not made (no hand position kept the thrower's rules; not "
                      "counted as threats): " + ", ".join(f"{k} {n}" for k, n in
                                                          not_made.items()) + "."]
    return "\n".join(lines) + "\n"


def _progress(done: int, total: int, started: float, stream=sys.stderr) -> None:
    """One bar redrawn in place on a terminal; into a file or a pipe (a log, CI) a line at
    every tenth of the runs instead, so that the log holds ten lines, not one per run."""
    on_terminal = stream.isatty()
    if not on_terminal and done != total and done * 10 // total == (done - 1) * 10 // total:
        return
    elapsed = time.perf_counter() - started
    eta = elapsed / done * (total - done) if done else float("nan")
    bar = "#" * int(30 * done / total) + "." * (30 - int(30 * done / total))
    eta_text = "?" if math.isnan(eta) else f"{int(eta // 60)}m{int(eta % 60):02d}s"
    text = f"[{bar}] {done}/{total}  elapsed {int(elapsed)}s  ETA {eta_text}"
    if on_terminal:
        stream.write(f"\r{text}  " + ("\n" if done == total else ""))
    else:
        stream.write(text + "\n")
    stream.flush()


class LocalPool:
    """The bench's executor on this machine: ``jobs`` spawned processes (1: in this one).
    ``with LocalPool(2) as pool: for row in pool.run(runner, trials): ...``, rows in the
    order they finish."""

    def __init__(self, jobs: int):
        self.jobs = jobs
        self._pool = None

    def __enter__(self) -> LocalPool:
        if self.jobs > 1:
            self._pool = multiprocessing.get_context("spawn").Pool(processes=self.jobs)
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.terminate()  # after a Ctrl-C too: no run goes on behind the bench
            self._pool.join()
            self._pool = None

    def run(self, runner: Callable[[Trial], dict], trials: Iterable[Trial]) -> Iterator[dict]:
        if self._pool is None:
            yield from map(runner, trials)
        else:
            yield from self._pool.imap_unordered(runner, list(trials))


MANIFEST = "bench.json"


def bench(scenario: str, controllers: Iterable[str | Variant], trials: int, seed: int,
          jobs: int, out: Path, overrides: str = "", runner: Callable[[Trial], dict] = run_trial,
          progress: bool = True, table: Callable[[dict, list[dict]], str] | None = None,
          cluster: str | None = None, resume: bool = False, command: str = "bench"
          ) -> tuple[list[dict], dict]:
    """Runs every (row, trial) pair, a row being a controller preset or a Variant, on
    ``jobs`` local processes or on the Dask scheduler at ``cluster``; writes bench.json,
    results.csv as the runs finish, then summary.json and table.md (``table(summary,
    rows)``, default the bench's). ``resume``: ``out`` holds this same bench, stopped; the
    trials in its results.csv are not run again, and the tables cover all of them.
    ``command`` names the command (bench, ablate, faults, sweep) in bench.json.
    On Ctrl-C the runs done so far are written (table.md says how many of how many), then
    the interrupt is raised again."""
    variants = [c if isinstance(c, Variant) else Variant(c, c) for c in controllers]
    for v in variants:
        if not is_controller(v.controller):
            raise ValueError(f"controller {v.controller!r}: expected one of "
                             f"{sorted(CONTROLLER_PRESETS)} or an ablation step")
    text = read_scenario_text(Path(scenario))
    for v in variants:  # fail early, before any process starts
        load_scenario(scenario, overrides=overrides, controller=v.controller,
                      layers=[(f"row {v.name!r}", v.layer)] if v.layer else (), text=text)
    manifest = bench_manifest(command, scenario, text, overrides, variants, trials, seed)
    done_rows = resumed_rows(out, manifest) if resume else []
    out.mkdir(parents=True, exist_ok=True)
    (out / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    names = [v.name for v in variants]
    work = [Trial(str(scenario), overrides, v.controller, k, seed + k,
                  str(out / "runs" / _folder_name(v.name) / f"trial{k}"),
                  label=v.name if v.name != v.controller else "", layer=v.layer,
                  scenario_text=text)
            for k in range(trials) for v in variants]
    done = {(r["controller"], int(r["trial"])) for r in done_rows}
    todo = [t for t in work if (t.row, t.index) not in done]
    if resume:
        log.info("resuming %s: %d of %d runs done, %d to run", out, len(work) - len(todo),
                 len(work), len(todo))
    rows: list[dict] = list(done_rows)
    results = ResultsFile(out / "results.csv", rows)
    started = time.perf_counter()
    interrupted, lost = False, None
    if cluster is not None:
        from sewb_drake.app.cluster import DaskTrials

        executor = DaskTrials(cluster, failed_row)
    else:
        executor = LocalPool(jobs)
    try:
        with executor:
            for row in executor.run(runner, todo):
                rows.append(row)
                results.add(row)
                if progress:
                    _progress(len(rows) - len(done_rows), len(todo), started)
    except KeyboardInterrupt:
        interrupted = True
    except ClusterError as e:  # the cluster lost mid-bench: the tables of what came back
        if len(rows) == len(done_rows):
            raise
        lost = e
    rows.sort(key=lambda r: (names.index(r["controller"]), int(r["trial"])))
    summary = summarize(rows)
    if rows:
        note = ""
        if interrupted:
            note = interrupted_note(len(rows), len(work), "runs")
        elif lost is not None:
            note = (f"Stopped after {len(rows)} of {len(work)} runs (the cluster was lost: "
                    f"{lost}): the table is theirs.\n\n")
        write_results(out, rows, summary, note=note, table=table)
    if interrupted or lost is not None:
        log.warning("bench %s after %d of %d runs; %s",
                    "interrupted" if interrupted else "stopped", len(rows), len(work),
                    f"their results are in {out} (--resume {out} runs the rest)" if rows
                    else "none to write")
        if lost is not None:
            raise lost
        raise KeyboardInterrupt
    return rows, summary


def bench_manifest(command: str, scenario: str, text: str, overrides: str,
                   variants: Sequence[Variant], trials: int, seed: int) -> dict:
    """bench.json: what a bench runs and the sewb_drake version it runs it with."""
    version = provenance.fingerprint()
    return {
        # absolute: --resume may run from another folder
        "command": command, "scenario": str(Path(scenario).resolve()), "scenario_text": text,
        "overrides": overrides, "rows": [dc.asdict(v) for v in variants],
        "trials": trials, "seed": seed,
        "sewb_drake": {k: version[k] for k in ("version", "commit", "source", "dependencies")},
    }


def read_manifest(out: Path) -> dict:
    """A bench folder's bench.json; a RunFolderError naming the path when it has none."""
    path = Path(out) / MANIFEST
    if not path.is_file():
        raise RunFolderError(f"--resume {out}: no {MANIFEST} there; expected the folder of a "
                             "bench, ablate, faults or sweep run")
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise RunFolderError(f"{path}: not readable as JSON ({e}); expected the bench's "
                             "manifest") from e


def resumed_rows(out: Path, manifest: dict) -> list[dict]:
    """The rows of the stopped bench in ``out``, after checking that it is the bench
    ``manifest`` describes, run by the same sewb_drake (a RunFolderError naming what
    differs, else)."""
    before = read_manifest(out)
    for key in ("command", "scenario", "overrides", "rows", "trials", "seed"):
        if before.get(key) != manifest[key]:
            raise RunFolderError(f"--resume {out}: its bench has {key} {before.get(key)!r}, "
                                 f"this one {manifest[key]!r}; expected the same bench")
    if before.get("scenario_text") != manifest["scenario_text"]:
        raise RunFolderError(f"--resume {out}: the scenario file {manifest['scenario']} has "
                             f"changed since the bench began (its text then is in "
                             f"{out / MANIFEST}); expected the same scene")
    found = provenance.differences(manifest["sewb_drake"], before.get("sewb_drake", {}))
    if found:
        raise RunFolderError(f"--resume {out}: its runs were made by another version "
                             f"(theirs against this one's): {'; '.join(found)}; their rows "
                             "and new ones would not compare")
    path = Path(out) / "results.csv"
    return read_results(path) if path.exists() else []


class ResultsFile:
    """results.csv kept up to date as rows come: each row appended and flushed, the whole
    file written again (to a temporary file, then renamed over it) when a row brings a
    column that the header lacks."""

    def __init__(self, path: Path, rows: Sequence[dict] = ()):
        self.path = Path(path)
        self.rows = list(rows)
        self.columns: list[str] = []
        self._rewrite()

    def add(self, row: dict) -> None:
        self.rows.append(row)
        if any(k not in self._known for k in row if k != "traceback"):
            self._rewrite()
            return
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore").writerow(row)

    def _rewrite(self) -> None:
        self.columns = _columns(self.rows)
        self._known = set(self.columns)
        _write_csv(self.path, self.columns, self.rows)


def _columns(rows: Sequence[dict]) -> list[str]:
    return list(dict.fromkeys(["controller", "trial", "seed", "error"]
                              + [k for r in rows for k in r if k != "traceback"]))


def _write_csv(path: Path, columns: list[str], rows: Sequence[dict]) -> None:
    """results.csv written whole: a temporary file renamed over it, so that a reader (or a
    kill) never meets half of it."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)


def read_results(path: Path) -> list[dict]:
    """results.csv's rows with their cells typed back (True/False, integers, floats, else
    the text); a last line cut short (a bench killed while writing it) is left out."""
    text = Path(path).read_text()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    rows = []
    for record in csv.DictReader(text.splitlines()):
        if record.get("controller") in (None, "") or record.get("trial") in (None, ""):
            continue
        rows.append({k: _cell(v) for k, v in record.items() if k is not None})
    return rows


def _cell(text: str | None):
    if text is None or text == "":
        return ""
    if text in ("True", "False"):
        return text == "True"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def interrupted_note(done: int, total: int, what: str) -> str:
    """The line a table written after a Ctrl-C opens with."""
    return f"Interrupted (Ctrl-C) after {done} of {total} {what}: the table is theirs.\n\n"


def _folder_name(name: str) -> str:
    """A row's name as a folder's: each run of spaces and slashes one '_'."""
    return "_".join("".join(c if c != "/" else " " for c in name).split())


def write_results(out: Path, rows: list[dict], summary: dict, note: str = "",
                  table: Callable[[dict, list[dict]], str] | None = None) -> None:
    """results.csv (a row per run), summary.json, table.md (``note`` first, then
    ``table(summary, rows)`` or the bench's), the plots and, for runs that crashed,
    errors.txt."""
    _write_csv(out / "results.csv", _columns(rows), rows)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "table.md").write_text(note + (table(summary, rows) if table is not None
                                          else table_markdown(summary)))
    from sewb_drake.app.plots import write_bench_plots

    write_bench_plots(out, rows)
    errors = [r for r in rows if r.get("error")]
    if errors:
        (out / "errors.txt").write_text("\n\n".join(
            f"{r['controller']} trial {r['trial']} (seed {r['seed']}): {r['error']}\n"
            f"{r.get('traceback', '')}" for r in errors))
