"""``sewb faults``: the bench over a matrix of injected faults (scene/faults.py's
FAULT_MATRIX), one controller, the same scene, seeds and host for every row.

table.md has a row per fault: the runs without a collision, success, the worst minimum
distance, the ticks in each fallback and what the predictor rejected and dropped (means per
run), and what was injected (totals); then the bench's own tables (bench.table_markdown)."""

from __future__ import annotations

import numpy as np

from sewb_drake.app.bench import Variant, table_markdown
from sewb_drake.app.cells import finite_number
from sewb_drake.errors import ScenarioError
from sewb_drake.scene.faults import FAULT_MATRIX

FALLBACK_KINDS = ("no_arm_aci", "cbf_only", "soft_brake", "stop")
PREDICTOR_COUNTS = ("rejected_nonfinite", "rejected_jump", "dropped")
INJECTED_COUNTS = ("outliers", "frozen_samples", "swapped_samples", "solver_failures")


def fault_variants(controller: str, only: str = "") -> list[Variant]:
    """The matrix's rows for ``controller``; ``only``: comma-separated row names (all when
    empty), refused with the names there are when one is not a row."""
    names = list(FAULT_MATRIX)
    if only.strip():
        names = [n.strip() for n in only.split(",") if n.strip()]
        unknown = [n for n in names if n not in FAULT_MATRIX]
        if unknown:
            raise ScenarioError(f"--only {unknown[0]!r}: no such fault row; expected names "
                                f"from {list(FAULT_MATRIX)}")
    return [Variant(name, controller, FAULT_MATRIX[name]) for name in names]


def _mean(rows: list[dict], key: str) -> float:
    values = [float(r.get(key) or 0) for r in rows]
    return float(np.mean(values)) if values else 0.0


def fault_table(summary: dict, rows: list[dict]) -> str:
    """The fault table (module docstring), then the bench's tables."""
    lines = ["| Fault | Collision-free runs | Success | Min distance (worst) "
             "| Fallback ticks per run: no arm ACI / CBF only / soft brake / stop "
             "| Predictor per run: rejected non-finite / rejected jump / dropped "
             "| Injected: outliers / frozen / swapped samples / failed ticks |",
             "|---|---|---|---|---|---|---|"]
    for name, s in summary.items():
        ran = [r for r in rows if r["controller"] == name and not r.get("error")]
        free = sum(1 for r in ran if not int(r.get("collisions", 0) or 0))
        worst = s.get("min_distance_worst_m")
        fallbacks = " / ".join(f"{_mean(ran, 'fallback_ticks_' + k):.1f}"
                               for k in FALLBACK_KINDS)
        predictor = " / ".join(f"{_mean(ran, 'predictor_' + k):.1f}" for k in PREDICTOR_COUNTS)
        injected = " / ".join(str(int(sum(float(r.get("faults_" + k) or 0) for r in ran)))
                              for k in INJECTED_COUNTS)
        crashed = f" ({s['crashed']} crashed)" if s.get("crashed") else ""
        lines.append(f"| {name} | {free}/{s['trials']}{crashed} | {s['successes']}/{s['trials']} "
                     f"| {'–' if not finite_number(worst) else format(worst, '.3f') + ' m'} "
                     f"| {fallbacks} | {predictor} | {injected} |")
    lines += ["", "Each row is the scenario with one fault (or the last rows' combination) "
              "on the same seeds; the faults are unknown to the controller (docs/faults.md, "
              "sewb_drake/scene/faults.py gives each row's fields). Fallback ticks are "
              "control ticks (at controller.rate_hz) spent in each fallback; the "
              "predictor's counts are measurements it refused (not finite, or too far from "
              "its prediction) and tracks it dropped.", ""]
    return "\n".join(lines) + "\n" + table_markdown(summary)
