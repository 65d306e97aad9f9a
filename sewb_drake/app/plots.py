"""The paper's figures from a run folder (Figs. exp1, exp3): PNGs drawn from ``log.csv``.

Four figures, each a :class:`matplotlib.figure.Figure` (Agg, no pyplot state):

- ``min_distance.png``: the true minimum distance robot-obstacle [m] over time [s], base
  and arm apart, with the zero line (< 0 is a collision; distances beyond the monitor's
  3 m cut-off are logged as 3 m);
- ``ee_error.png``: the EE position error target - EE in W, x, y and z [m], over time [s],
  with a vertical mark where the task moves to the next target;
- ``joint_velocities.png``: the commanded inputs over time [s]: base v [m/s] and omega
  [rad/s] (top), the seven arm joint velocities [rad/s] (bottom), with their +-limits;
- ``ee_path.png``: top view of W (x, y [m], equal aspect): the EE path, the base path,
  the targets numbered in order, static obstacles (circles for cylinders, rotated
  rectangles for boxes) and the spheres' true paths (red airborne, green ground).

Artists: every data curve is a ``Line2D`` with ``gid == CURVE``; reference lines (zero,
limits) are ``Line2D`` with ``gid == REFERENCE``; target marks are a ``LineCollection``
(not in ``ax.lines``). :func:`curves` lists an axes' data curves.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Rectangle

from sewb_drake.app.cells import finite_number as _finite
from sewb_drake.errors import SewbError
from sewb_drake.model.robot import RobotLimits
from sewb_drake.scene.obstacles import Box, Cylinder
from sewb_drake.scene.scenario import Scenario, load_scenario

CURVE = "curve"  # gid of data curves
REFERENCE = "reference"  # gid of zero and limit lines
DPI = 110
FILES = ("min_distance.png", "ee_error.png", "joint_velocities.png", "ee_path.png")
SPHERE_COLOR = {"airborne": "tab:red", "ground": "tab:green", "pole": "tab:blue",
                "shaft": "tab:brown"}

Log = dict[str, np.ndarray]


def read_log(path: Path) -> Log:
    """The columns of a log.csv by name, as float arrays (one entry per row)."""
    path = Path(path)
    if not path.is_file():
        raise SewbError(f"{path} does not exist: expected a run's log.csv")
    try:
        with open(path, newline="", encoding="utf-8") as f:
            table = list(csv.reader(f))
    except UnicodeDecodeError as e:
        raise SewbError(f"{path}: byte {e.start} is not UTF-8 text, expected a run's "
                        "log.csv") from e
    except (OSError, csv.Error) as e:
        raise SewbError(f"{path}: cannot be read ({e}), expected a run's log.csv") from e
    if not table:
        raise SewbError(f"{path} is empty: expected a header row")
    header, rows = table[0], table[1:]
    try:
        data = np.array(rows, dtype=float).reshape(len(rows), len(header))
    except ValueError as e:
        raise SewbError(f"{path}: expected {len(header)} numbers a row ({e})") from e
    return {name: data[:, k] for k, name in enumerate(header)}


def curves(ax: Axes) -> list[Line2D]:
    """The data curves of ``ax`` (lines with ``gid == CURVE``), in drawing order."""
    return [line for line in ax.lines if line.get_gid() == CURVE]


def _curve(ax: Axes, x, y, **kw) -> Line2D:
    (line,) = ax.plot(x, y, gid=CURVE, **kw)
    return line


def _reference(ax: Axes, y: float, **kw) -> None:
    ax.axhline(y, linestyle="--", linewidth=0.9, gid=REFERENCE, **kw)


def _target_marks(ax: Axes, log: Log) -> None:
    t, index = log["t"], log["target_index"]
    changes = t[1:][np.diff(index) != 0]
    if changes.size:
        ax.vlines(changes, 0, 1, transform=ax.get_xaxis_transform(), colors="0.5",
                  linestyles=":", linewidth=1.0, label="next target")


def _figure(rows: int = 1, height: float = 3.2) -> tuple[Figure, list[Axes]]:
    fig = Figure(figsize=(7.0, height * rows), layout="constrained")
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time t [s]")
    return fig, list(axes)


def plot_min_distance(log: Log) -> Figure:
    """True minimum distance robot-obstacle [m]: base and arm curves, dashed zero line."""
    fig, (ax,) = _figure()
    _curve(ax, log["t"], log["min_distance_base"], label="base", color="tab:blue")
    _curve(ax, log["t"], log["min_distance_arm"], label="arm", color="tab:orange")
    _reference(ax, 0.0, color="tab:red", label="collision")
    ax.set_ylabel("min distance [m]")
    ax.set_title("True minimum distance to obstacles (< 0: collision)")
    ax.legend(loc="upper right")
    return fig


def plot_ee_error(log: Log) -> Figure:
    """EE position error (target - EE, in W) x, y, z [m], target changes marked."""
    fig, (ax,) = _figure()
    for axis in "xyz":
        _curve(ax, log["t"], log[f"ee_err_{axis}"], label=f"e_{axis}")
    _target_marks(ax, log)
    ax.set_ylabel("EE position error [m]")
    ax.set_title("End-effector position error (target - EE, world frame)")
    ax.legend(loc="best")
    return fig


def plot_joint_velocities(log: Log, u_max: np.ndarray) -> Figure:
    """Commanded u: base (v [m/s], omega [rad/s]) on top, arm (7, [rad/s]) below, +-limits.

    ``u_max`` (9): the limits |u_i| <= u_max_i, as ``RobotLimits.u_max``.
    """
    u_max = np.asarray(u_max, dtype=float)
    if u_max.shape != (9,):
        raise SewbError(f"u_max has shape {u_max.shape}: expected (9,) velocity limits")
    fig, (base, arm) = _figure(rows=2, height=2.8)
    for k, (name, color) in enumerate((("v [m/s]", "tab:blue"), ("ω [rad/s]", "tab:orange"))):
        _curve(base, log["t"], log[f"u{k}"], label=name, color=color)
        for sign in (1, -1):
            _reference(base, sign * u_max[k], color=color, alpha=0.7)
    base.set_ylabel("base v [m/s], ω [rad/s]")
    base.set_title("Commanded velocities (dashed: limits)")
    for j in range(7):
        _curve(arm, log["t"], log[f"u{j + 2}"], label=f"q̇{j + 1}", linewidth=1.0)
    for limit in np.unique(u_max[2:]):
        for sign in (1, -1):
            _reference(arm, sign * limit, color="0.4")
    arm.set_ylabel("arm joint velocity [rad/s]")
    base.legend(loc="upper right", fontsize="small")
    arm.legend(loc="upper right", ncols=4, fontsize="small")
    return fig


def _static_patch(obstacle: Cylinder | Box):
    style = dict(facecolor="0.75", edgecolor="0.3", zorder=1)
    if isinstance(obstacle, Cylinder):
        return Circle(tuple(obstacle.center_xy), obstacle.radius, **style)
    (cx, cy, _), (sx, sy, _) = obstacle.center, obstacle.size
    return Rectangle((cx - sx / 2, cy - sy / 2), sx, sy, angle=math.degrees(obstacle.yaw),
                     rotation_point="center", **style)


def _draw_targets(ax: Axes, targets: list[list[float]]) -> None:
    xy = np.asarray(targets, dtype=float)[:, :2]
    ax.scatter(xy[:, 0], xy[:, 1], marker="*", s=140, color="gold", edgecolors="k",
               zorder=4, label="targets")
    for i, (x, y) in enumerate(xy):  # labels alternate above/below: targets may be close
        ax.annotate(str(i + 1), (x, y), xytext=(6, 6 if i % 2 == 0 else -16),
                    textcoords="offset points", fontweight="bold")


def plot_ee_path(log: Log, scenario: Scenario) -> Figure:
    """Top view of W (x, y [m]): EE and base paths, targets, static obstacles, spheres."""
    fig = Figure(figsize=(7.0, 6.0), layout="constrained")
    ax = fig.subplots()
    for obstacle in scenario.static_obstacles:
        ax.add_patch(_static_patch(obstacle))
    for k, sphere in enumerate(scenario.obstacles):
        _curve(ax, log[f"obs{k}_x"], log[f"obs{k}_y"], color=SPHERE_COLOR[sphere.kind],
               alpha=0.6, linewidth=1.0, label=f"{sphere.name} ({sphere.kind})")
    _curve(ax, log["q0"], log["q1"], color="0.2", linestyle="--", label="base")
    _curve(ax, log["ee_x"], log["ee_y"], color="tab:blue", label="EE")
    _draw_targets(ax, scenario.task.targets)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x in W [m]")
    ax.set_ylabel("y in W [m]")
    ax.set_title("Top view: EE and base paths, obstacles (grey static)")
    ax.legend(loc="best", fontsize="small")
    return fig


def _required_columns(num_spheres: int) -> list[str]:
    cols = ["t", "q0", "q1", "target_index", "ee_x", "ee_y", "min_distance_base",
            "min_distance_arm"] + [f"u{i}" for i in range(9)]
    cols += [f"ee_err_{a}" for a in "xyz"]
    return cols + [f"obs{k}_{a}" for k in range(num_spheres) for a in "xy"]


def write_plots(run_dir: Path) -> list[Path]:
    """Draws the four PNGs of ``run_dir`` from its log.csv and scenario.yaml; their paths."""
    run_dir = Path(run_dir)
    for name in ("log.csv", "scenario.yaml"):
        if not (run_dir / name).is_file():
            raise SewbError(f"{run_dir / name} does not exist: expected a run folder")
    log = read_log(run_dir / "log.csv")
    scenario = load_scenario(run_dir / "scenario.yaml")
    missing = [c for c in _required_columns(len(scenario.obstacles)) if c not in log]
    if missing:
        raise SewbError(f"{run_dir / 'log.csv'} lacks columns {missing}")
    u_max = RobotLimits.from_config(scenario.robot).u_max
    figures = (plot_min_distance(log), plot_ee_error(log),
               plot_joint_velocities(log, u_max), plot_ee_path(log, scenario))
    paths = []
    for fig, name in zip(figures, FILES, strict=True):
        fig.savefig(run_dir / name, dpi=DPI)
        fig.clear()
        paths.append(run_dir / name)
    return paths


# ------------------------------------------------------------------- benchmark plots
def plot_bench_min_distance(rows: list[dict]) -> Figure:
    """Box plot of the true min obstacle distance per method (one box per controller)."""
    fig, (ax,) = _figure(height=3.6)
    methods = list(dict.fromkeys(r["controller"] for r in rows))
    data = [[float(r["min_obstacle_distance_m"]) for r in rows
             if r["controller"] == m and _finite(r.get("min_obstacle_distance_m"))]
            for m in methods]
    ax.boxplot(data, tick_labels=methods)
    _reference(ax, 0.0, color="k", label="collision")
    ax.set_ylabel("min obstacle distance [m]")
    ax.set_title("True minimum distance per trial")
    return fig


def plot_bench_time(rows: list[dict]) -> Figure:
    """Time to reach every target per method, successful trials only (one box each)."""
    fig, (ax,) = _figure(height=3.6)
    methods = list(dict.fromkeys(r["controller"] for r in rows))
    data = [[float(r["total_time_s"]) for r in rows
             if r["controller"] == m and r.get("success") in (True, "True")
             and _finite(r.get("total_time_s"))] for m in methods]
    ax.boxplot(data, tick_labels=methods)
    ax.set_ylabel("time to goal [s]")
    ax.set_title("Time to goal (successful trials)")
    for i, d in enumerate(data, start=1):
        if not d:
            ax.text(i, ax.get_ylim()[0], "no success", ha="center", va="bottom", fontsize=8)
    return fig


def plot_ablation(summary: dict, steps: list[str]) -> Figure:
    """The ablation's metrics against its step (``sewb ablate``): the share of trials that
    reached every target and the share with a collision (left axis), the worst and the
    mean true min distance (right axis), one point per step in order."""
    fig, (ax,) = _figure(height=4.2)
    steps = [s for s in steps if s in summary]
    x = np.arange(len(steps))
    trials = [max(1, summary[s]["trials"]) for s in steps]
    _curve(ax, x, [summary[s]["successes"] / n for s, n in zip(steps, trials, strict=True)],
           marker="o", label="success")
    _curve(ax, x, [summary[s]["runs_with_collision"] / n
                   for s, n in zip(steps, trials, strict=True)], marker="s",
           label="runs with a collision")
    ax.set_ylabel("share of the trials")
    ax.set_ylim(-0.05, 1.05)
    right = ax.twinx()
    for key, label, style in (("min_distance_worst_m", "min distance, worst", "--"),
                              ("min_distance_mean_m", "min distance, mean", ":")):
        values = [summary[s].get(key) for s in steps]
        right.plot(x, [np.nan if v is None else v for v in values], style, marker=".",
                   color="gray", gid=CURVE, label=label)
    right.axhline(0.0, color="k", linewidth=0.6)
    right.set_ylabel("true min distance [m]")
    ax.set_xticks(x, [s.replace("paper+", "+") for s in steps], rotation=45, ha="right")
    ax.set_title("Ablation: from the paper's formulation to sewb, one addition at a time")
    lines = ax.get_lines() + right.get_lines()
    ax.legend(lines, [line.get_label() for line in lines], fontsize=7, loc="center left")
    return fig


def write_bench_plots(out: Path, rows: list[dict]) -> list[Path]:
    """bench_min_distance.png and bench_time.png into the bench folder."""
    paths = []
    for name, fig in (("bench_min_distance.png", plot_bench_min_distance(rows)),
                      ("bench_time.png", plot_bench_time(rows))):
        path = Path(out) / name
        fig.savefig(path, dpi=110)
        paths.append(path)
    return paths

