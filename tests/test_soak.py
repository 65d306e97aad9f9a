"""The soak (benchmarks/soak.py) and what it needs: a task that starts over, a run's
periodic hook, memory figures from samples."""

import dataclasses as dc
import json
import sys

import numpy as np
import pytest

from sewb_drake.app.run import run_scenario
from sewb_drake.errors import ScenarioError
from sewb_drake.scene.scenario import load_scenario, project_root

sys.path.insert(0, str(project_root() / "benchmarks"))
import soak  # noqa: E402

EXP1 = project_root() / "diagrams" / "exp1_dynamic.yaml"
# two targets 3 cm apart near the EE's start: a round in a fraction of a second
NEAR = ("task: {targets: [[0.55, 0.0, 0.65], [0.55, 0.03, 0.65]], tolerance_m: 0.05, "
        "repeat: true, stall_timeout_s: null}\nobstacles: []\nstatic_obstacles: []\n"
        "start: {x_range: [0, 0], y_range: [0, 0], yaw_range: [0, 0]}")


def test_a_repeating_task_goes_round_until_the_time_limit(tmp_path):
    scenario = dc.replace(load_scenario(EXP1, overrides=NEAR), time_limit_s=4.0)
    calls = []
    metrics = run_scenario(scenario, out_dir=tmp_path, plots=False,
                           every=(1.0, calls.append))
    assert metrics["stopped_by"] == "time limit" and metrics["success"]
    assert metrics["targets_reached"] > 2 * len(scenario.task.targets)
    assert calls == [1.0, 2.0, 3.0, 4.0]  # the hook at each period, up to the end
    index = np.genfromtxt(tmp_path / "log.csv", delimiter=",", names=True)["target_index"]
    assert np.all(np.diff(index) >= 0) and index[-1] > 2


def test_repeat_and_hold_last_are_one_or_the_other():
    with pytest.raises(ScenarioError, match="task.repeat"):
        load_scenario(EXP1, overrides="task: {repeat: true, hold_last: true}")


def test_the_memory_report_fits_the_samples_after_the_warm_up():
    samples = [(0.0, 100.0), (60.0, 300.0)] + [(60.0 * k, 300.0 + 0.5 * k)
                                               for k in range(2, 61)]
    report = soak.memory_report(samples, warmup_s=120.0)
    assert report["warm_mb"] == 301.0 and report["end_mb"] == 330.0
    assert report["slope_mb_per_hour"] == pytest.approx(30.0)  # 0.5 MB a minute
    ticks = soak.tick_report(np.array([0.0, 1.0, 2.0, 3.0]),
                             np.array([5e6, 1e5, 2e6, 3e5]), warmup_s=1.0)
    assert ticks["ticks"] == 3 and ticks["max_us"] == 2000.0 and ticks["over_1000_us"] == 1


def test_the_soak_writes_its_report(tmp_path, capsys):
    assert soak.main([str(EXP1), "--minutes", "0.1", "--warmup-minutes", "0.05",
                      "--sample-s", "1", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "soak.json").read_text())
    assert report["simulated_s"] == pytest.approx(6.0)
    assert len(report["memory"]["samples"]) == 7  # at 0 and each second up to the end
    assert report["tick"]["ticks"] > 1000 and report["tick"]["max_us"] > 0
    assert (tmp_path / "log.csv").exists() and (tmp_path / "metrics.json").exists()
    assert "ticks over 1 ms" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        soak.main(["--minutes", "1", "--warmup-minutes", "2"])
