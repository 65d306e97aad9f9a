"""Tests of the run plots (sewb_drake.app.plots) and of ``sewb plot``."""

import csv
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.image import imread

from sewb_drake.app.cli import main
from sewb_drake.app.plots import (
    FILES,
    curves,
    plot_ee_error,
    plot_ee_path,
    plot_joint_velocities,
    plot_min_distance,
    read_log,
    write_plots,
)
from sewb_drake.model.robot import RobotLimits
from sewb_drake.scene.scenario import dump_scenario, load_scenario
from sewb_drake.sim.monitor import RunMonitor

ROOT = Path(__file__).resolve().parent.parent
EXP1 = ROOT / "diagrams" / "exp1_dynamic.yaml"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
ROWS = 50



def _synthetic_rows(columns: list[str]) -> np.ndarray:
    rng = np.random.default_rng(0)
    data = rng.normal(scale=0.3, size=(ROWS, len(columns)))
    col = {name: k for k, name in enumerate(columns)}
    t = np.linspace(0.0, 2.0, ROWS)
    data[:, col["t"]] = t
    data[:, col["target_index"]] = np.repeat([0, 1, 2], [20, 20, ROWS - 40])
    data[:, col["q0"]], data[:, col["q1"]] = 3 * t - 3, np.sin(t)
    data[:, col["ee_x"]], data[:, col["ee_y"]] = 3 * t - 2.8, np.sin(t) + 0.1
    data[:, col["min_distance_base"]] = 1.0 - t / 2
    data[:, col["min_distance_arm"]] = 0.5 + 0.2 * np.cos(3 * t)
    return data


@pytest.fixture
def run_dir(tmp_path) -> Path:
    """A run folder: Experiment 1's scenario and a made-up log with the real columns."""
    return make_run_folder(tmp_path / "run")


def make_run_folder(folder: Path) -> Path:
    """Experiment 1's scenario and a made-up log with the real columns, into ``folder``
    (made here)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "scenario.yaml").write_text(dump_scenario(load_scenario(EXP1)))
    columns = RunMonitor.columns(2)
    with open(folder / "log.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        w.writerows([f"{x:.6g}" for x in row] for row in _synthetic_rows(columns))
    return folder


def _labels(ax) -> list[str]:
    return [line.get_label() for line in curves(ax)]


def test_read_log_has_every_column(run_dir):
    log = read_log(run_dir / "log.csv")
    assert list(log) == RunMonitor.columns(2)
    assert all(v.shape == (ROWS,) for v in log.values())
    assert log["t"][-1] == pytest.approx(2.0)


def test_min_distance_has_base_and_arm_and_a_zero_line(run_dir):
    fig = plot_min_distance(read_log(run_dir / "log.csv"))
    assert isinstance(fig, Figure)
    (ax,) = fig.axes
    assert _labels(ax) == ["base", "arm"]
    assert [line.get_label() for line in ax.lines] == ["base", "arm", "collision"]
    zero = ax.lines[2]
    assert zero.get_linestyle() == "--" and set(zero.get_ydata()) == {0.0}
    assert "[m]" in ax.get_ylabel() and "[s]" in ax.get_xlabel()


def test_ee_error_has_three_curves_and_target_marks(run_dir):
    (ax,) = plot_ee_error(read_log(run_dir / "log.csv")).axes
    assert len(ax.lines) == 3 and _labels(ax) == ["e_x", "e_y", "e_z"]
    (marks,) = ax.collections  # one vertical mark per target change (2 here)
    assert len(marks.get_segments()) == 2


def test_joint_velocities_base_and_arm(run_dir):
    u_max = RobotLimits.from_config(load_scenario(EXP1).robot).u_max
    base, arm = plot_joint_velocities(read_log(run_dir / "log.csv"), u_max).axes
    assert len(curves(base)) == 2 and len(curves(arm)) == 7
    limits = {line.get_ydata()[0] for line in base.lines if line not in curves(base)}
    assert limits == {u_max[0], -u_max[0], u_max[1], -u_max[1]}
    arm_limits = {line.get_ydata()[0] for line in arm.lines if line not in curves(arm)}
    assert arm_limits == set(u_max[2:]) | set(-u_max[2:])
    assert "[rad/s]" in arm.get_ylabel() and "[m/s]" in base.get_ylabel()


def test_ee_path_draws_paths_targets_and_obstacles(run_dir):
    scenario = load_scenario(run_dir / "scenario.yaml")
    (ax,) = plot_ee_path(read_log(run_dir / "log.csv"), scenario).axes
    labels = _labels(ax)
    assert len(labels) == 2 + len(scenario.obstacles) == 4
    assert "EE" in labels and "base" in labels
    colors = {line.get_label(): line.get_color() for line in curves(ax)}
    assert colors["air_ball (airborne)"] == "tab:red"
    assert colors["ground_ball (ground)"] == "tab:green"
    assert len(ax.patches) == len(scenario.static_obstacles) == 3
    assert len(ax.texts) == len(scenario.task.targets)
    assert ax.get_aspect() == 1.0


def _assert_pngs(folder: Path) -> None:
    for name in FILES:
        path = folder / name
        assert path.read_bytes()[:8] == PNG_SIGNATURE, name
        image = imread(path)
        assert image.shape[0] > 0 and image.shape[1] > 0


def test_write_plots_writes_four_pngs(run_dir):
    paths = write_plots(run_dir)
    assert [p.name for p in paths] == list(FILES)
    _assert_pngs(run_dir)


def test_sewb_plot_redraws_a_run_folder(run_dir, capsys):
    assert main(["plot", str(run_dir)]) == 0
    _assert_pngs(run_dir)
    assert capsys.readouterr().out.split() == [str(run_dir / name) for name in FILES]


def test_sewb_plot_without_a_log_is_one_line(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["plot", str(empty)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "log.csv" in lines[0]
    assert not list(empty.iterdir())


def test_every_run_writes_the_plots(tmp_path):
    out = tmp_path / "r"
    code = main(["run", str(ROOT / "diagrams" / "static_stall.yaml"), "--duration", "0.4",
                 "--out", str(out)])
    assert code == 0
    _assert_pngs(out)


def test_no_plots_flag_skips_them(tmp_path):
    out = tmp_path / "r"
    code = main(["run", str(ROOT / "diagrams" / "static_stall.yaml"), "--duration", "0.1",
                 "--no-plots", "--out", str(out)])
    assert code == 0
    assert (out / "log.csv").is_file()
    assert not list(out.glob("*.png"))
