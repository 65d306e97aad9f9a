"""Soak: one scenario for an hour of simulated time, memory sampled every simulated minute.

    python benchmarks/soak.py [SCENARIO] [--minutes 60] [--warmup-minutes 5]
                              [--out DIR] [--set YAML]

Experiment 1 by default: its two balls sweep back and forth across the route for the whole
run, and the task starts over after its last target (``task.repeat``), so the robot goes
round the course again and again. Every simulated minute the process's resident memory
(VmRSS) is sampled (``--sample-s``). After the run it prints, and writes into the run folder's
``soak.json``:

- the memory at the end of the warm-up and at the end, and the least-squares slope of the
  samples after the warm-up [MB per hour]: a leak shows as a slope;
- the control tick's wall time after the warm-up: p50, p99, p99.99 and max [us], and the
  ticks over 0.5 ms and over 1 ms (the FCI's period);
- the targets reached, the collisions and the run's realtime factor;
- the host (sewb_drake.app.host): the tick's figures are this machine's.

The run folder (scenario.yaml, log.csv, metrics.json) is the run's as ``sewb run`` leaves
it. Tick times are wall time on a shared machine: a tick over 1 ms can be the host's (a
neighbour's process) as well as the controller's; run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sewb_drake.app import host  # noqa: E402
from sewb_drake.app.run import build_diagram, run_scenario  # noqa: E402
from sewb_drake.scene.scenario import load_scenario, project_root  # noqa: E402

SOAK = "task: {repeat: true, stall_timeout_s: null}"


def resident_mb() -> float:
    """This process's resident memory (VmRSS) [MB]."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def memory_report(samples: list[tuple[float, float]], warmup_s: float) -> dict:
    """From (simulated time [s], resident memory [MB]) samples: the memory at the end of the
    warm-up and at the end, the growth between them and the slope after the warm-up."""
    after = [(t, m) for t, m in samples if t >= warmup_s]
    out = {"samples": [[t, round(m, 1)] for t, m in samples]}
    if len(after) >= 2:
        t, m = np.array(after).T
        out.update(warm_mb=float(m[0]), end_mb=float(m[-1]), growth_mb=float(m[-1] - m[0]),
                   slope_mb_per_hour=float(np.polyfit(t / 3600.0, m, 1)[0]))
    return out


def tick_report(times_s: np.ndarray, totals_ns: np.ndarray, warmup_s: float) -> dict:
    """The ticks after the warm-up: p50, p99, p99.99 and max [us], over 0.5 ms and 1 ms."""
    us = totals_ns[times_s >= warmup_s] / 1e3
    if not len(us):
        return {"ticks": 0}
    return {"ticks": int(len(us)), "p50_us": float(np.percentile(us, 50)),
            "p99_us": float(np.percentile(us, 99)),
            "p99_99_us": float(np.percentile(us, 99.99)), "max_us": float(us.max()),
            "over_500_us": int((us > 500).sum()), "over_1000_us": int((us > 1000).sum())}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenario", nargs="?", default="diagrams/exp1_dynamic.yaml")
    parser.add_argument("--minutes", type=float, default=60.0, help="simulated [min]")
    parser.add_argument("--warmup-minutes", type=float, default=5.0,
                        help="left out of the figures [min of simulated time]")
    parser.add_argument("--sample-s", type=float, default=60.0,
                        help="memory sampled every this many simulated seconds [s]")
    parser.add_argument("--out", type=Path, default=None, help="run folder (default runs/)")
    parser.add_argument("--set", default="", metavar="YAML", help="YAML overrides")
    args = parser.parse_args(argv)
    if not (args.minutes > 0 and 0 <= args.warmup_minutes < args.minutes):
        parser.error(f"--minutes {args.minutes} and --warmup-minutes {args.warmup_minutes}: "
                     "expected 0 <= warm-up < minutes")
    if not args.sample_s > 0:
        parser.error(f"--sample-s {args.sample_s}: expected > 0 [s]")
    path = Path(args.scenario)
    if not path.exists():
        path = project_root() / args.scenario
    scenario = load_scenario(path, overrides=SOAK + "\ntime_limit_s: "
                             f"{args.minutes * 60.0}\n" + args.set)
    out = args.out or (project_root() / "runs" /
                       f"soak-{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}")
    warmup = args.warmup_minutes * 60.0
    print(host.describe(), flush=True)
    assembled = build_diagram(scenario)
    samples: list[tuple[float, float]] = [(0.0, resident_mb())]
    wall = time.perf_counter()

    def sample(t: float) -> None:
        samples.append((t, resident_mb()))
        print(f"t = {t / 60:5.1f} min  rss {samples[-1][1]:7.1f} MB  wall "
              f"{time.perf_counter() - wall:6.0f} s", flush=True)

    gc_before = [s["collections"] for s in gc.get_stats()]
    metrics = run_scenario(scenario, out_dir=out, plots=False, every=(args.sample_s, sample),
                           assembled=assembled)
    after_run = resident_mb()  # the records read back to write the run folder, too
    profiler = assembled.profiler
    report = {
        "scenario": str(path), "overrides": args.set, "simulated_s": metrics["simulated_s"],
        "warmup_s": warmup, "wall_s": time.perf_counter() - wall,
        "realtime_factor": metrics["realtime_factor"],
        "targets_reached": metrics["targets_reached"], "collisions": metrics["collisions"],
        "min_obstacle_distance_m": metrics["min_obstacle_distance_m"],
        "memory": memory_report(samples, warmup) | {"after_writing_mb": after_run},
        "tick": tick_report(profiler.times, profiler.totals_ns(), warmup),
        "gc_collections": [after - before for before, after in
                           zip(gc_before, (s["collections"] for s in gc.get_stats()),
                               strict=True)],
        "host": host.describe(),
    }
    (out / "soak.json").write_text(json.dumps(report, indent=2) + "\n")
    memory, tick = report["memory"], report["tick"]
    print(json.dumps({k: v for k, v in report.items() if k not in ("memory", "host")}
                     | {"memory": {k: v for k, v in memory.items() if k != "samples"}},
                     indent=2))
    print(f"memory after the warm-up: {memory.get('warm_mb', float('nan')):.1f} -> "
          f"{memory.get('end_mb', float('nan')):.1f} MB "
          f"({memory.get('slope_mb_per_hour', float('nan')):+.1f} MB/h); ticks over 1 ms: "
          f"{tick.get('over_1000_us')} of {tick.get('ticks')} -> {out / 'soak.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
