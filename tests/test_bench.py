"""The benchmark's aggregation, table and crash handling (no simulation but one tiny run)."""

import csv
import io
import json

import pytest

from sewb_drake.app.bench import (
    Trial,
    _progress,
    bench,
    colliding_parts,
    flatten,
    summarize,
    table_markdown,
)


def _row(controller, trial, success, t=30.0, length=25.0, dmin=0.05, collisions=0, hz=1500.0,
         seed=None):
    return {"controller": controller, "trial": trial, "seed": trial if seed is None else seed,
            "error": "",
            "success": success, "total_time_s": t, "ee_path_length_m": length,
            "min_obstacle_distance_m": dmin, "collisions": collisions,
            "control_frequency_hz": hz, "tick_time_us_p50": 600.0, "tick_time_us_p99": 900.0}


def test_flatten_joins_nested_keys():
    assert flatten({"a": 1, "t": {"p50": 2, "x": {"y": 3}}}) == {"a": 1, "t_p50": 2, "t_x_y": 3}


def test_summary_averages_time_and_length_over_successes_only():
    rows = [_row("sewb", 0, True, t=20.0, length=10.0),
            _row("sewb", 1, True, t=30.0, length=20.0),
            _row("sewb", 2, False, t=60.0, length=99.0, dmin=-0.1, collisions=2),
            _row("cbf", 0, False, t=60.0, length=5.0, dmin=0.2)]
    s = summarize(rows)
    assert s["sewb"]["successes"] == 2 and s["sewb"]["trials"] == 3
    assert s["sewb"]["time_s"] == pytest.approx(25.0)
    assert s["sewb"]["length_m"] == pytest.approx(15.0)
    assert s["sewb"]["min_distance_worst_m"] == pytest.approx(-0.1)
    assert s["sewb"]["collisions"] == 2 and s["sewb"]["runs_with_collision"] == 1
    assert s["cbf"]["time_s"] is None and s["cbf"]["success_rate"] == 0.0
    table = table_markdown(s)
    assert "| sewb |" in table and "| cbf |" in table and "successful trials only" in table
    assert "2/3" in table and "0/1" in table


def _fake_runner(trial: Trial) -> dict:
    if trial.index == 1 and trial.controller == "cbf":
        raise RuntimeError("boom")  # the real runner catches this itself; see below
    return _row(trial.controller, trial.index, True, t=10.0 + trial.seed, seed=trial.seed)


def _crashing_runner(trial: Trial) -> dict:
    try:
        return _fake_runner(trial)
    except RuntimeError as e:
        return {"controller": trial.controller, "trial": trial.index, "seed": trial.seed,
                "error": f"RuntimeError: {e}", "success": False}


def test_bench_survives_a_crashing_trial_and_writes_its_files(tmp_path):
    rows, summary = bench("diagrams/static_stall.yaml", ["sewb", "cbf"], trials=3, seed=7,
                          jobs=1, out=tmp_path, runner=_crashing_runner, progress=False)
    assert len(rows) == 6
    assert [r["seed"] for r in rows if r["controller"] == "sewb"] == [7, 8, 9]
    assert summary["cbf"]["crashed"] == 1 and summary["cbf"]["successes"] == 2
    with open(tmp_path / "results.csv") as f:
        assert len(list(csv.DictReader(f))) == 6
    assert json.loads((tmp_path / "summary.json").read_text())["sewb"]["successes"] == 3
    assert "boom" in (tmp_path / "errors.txt").read_text()
    assert (tmp_path / "table.md").exists()
    for name in ("bench_min_distance.png", "bench_time.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _interrupted_runner(trial: Trial) -> dict:
    if trial.index == 2:
        raise KeyboardInterrupt  # Ctrl-C during the third trial
    return _row(trial.controller, trial.index, True, t=10.0, seed=trial.seed)


def test_an_interrupted_bench_writes_the_runs_it_finished(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        bench("diagrams/static_stall.yaml", ["sewb", "cbf"], trials=4, seed=0, jobs=1,
              out=tmp_path, runner=_interrupted_runner, progress=False)
    with open(tmp_path / "results.csv") as f:
        done = [(r["controller"], r["trial"]) for r in csv.DictReader(f)]
    assert done == [("sewb", "0"), ("sewb", "1"), ("cbf", "0"), ("cbf", "1")]
    table = (tmp_path / "table.md").read_text()
    assert table.startswith("Interrupted (Ctrl-C) after 4 of 8 runs: the table is theirs.")
    assert json.loads((tmp_path / "summary.json").read_text())["sewb"]["trials"] == 2


def test_bench_rejects_an_unknown_controller(tmp_path):
    with pytest.raises(ValueError, match="nope"):
        bench("diagrams/static_stall.yaml", ["nope"], 1, 0, 1, tmp_path, progress=False)


def test_real_trial_crash_is_a_row_not_an_exception(tmp_path):
    from sewb_drake.app.bench import run_trial

    row = run_trial(Trial("diagrams/does_not_exist.yaml", "", "sewb", 0, 0, str(tmp_path)))
    assert row["success"] is False and "does not exist" in row["error"]


def test_two_real_trials_in_parallel_processes(tmp_path):
    rows, summary = bench("diagrams/static_stall.yaml", ["sewb"], trials=2, seed=0, jobs=2,
                          out=tmp_path, overrides="time_limit_s: 0.3", progress=False)
    assert all(r["error"] == "" for r in rows), rows
    assert (tmp_path / "runs" / "sewb" / "trial1" / "metrics.json").exists()
    assert summary["sewb"]["trials"] == 2


def test_bench_plots_have_one_box_per_method():
    from sewb_drake.app.plots import plot_bench_min_distance, plot_bench_time

    rows = [_row("sewb", 0, True), _row("sewb", 1, True, dmin=0.07),
            _row("cbf", 0, False, dmin=0.2), _row("mpc", 0, True, dmin=-0.05)]
    fig = plot_bench_min_distance(rows)
    labels = [t.get_text() for t in fig.axes[0].get_xticklabels()]
    assert labels == ["sewb", "cbf", "mpc"]
    fig = plot_bench_time(rows)
    assert [t.get_text() for t in fig.axes[0].get_xticklabels()] == ["sewb", "cbf", "mpc"]
    assert any("no success" in t.get_text() for t in fig.axes[0].texts)  # cbf


def test_sweep_writes_curves_and_table(tmp_path):
    from sewb_drake.app.cli import main

    out = tmp_path / "sw"
    code = main(["sweep", "diagrams/static_stall.yaml", "--param", "d_b", "--values", "0.2,0.4",
                 "--trials", "1", "--jobs", "1", "--out", str(out),
                 "--set", "time_limit_s: 0.5"])
    assert code == 0
    assert (out / "sweep_d_b.png").read_bytes()[:4] == b"\x89PNG"
    table = (out / "sweep.md").read_text()
    assert "| 0.2 |" in table and "| 0.4 |" in table
    assert (out / "d_b=0.4" / "runs" / "sewb" / "trial0" / "log.csv").exists()


def test_an_interrupted_sweep_writes_the_values_it_finished(tmp_path, monkeypatch):
    """Ctrl-C during the third value's bench: sweep.md and sweep.json hold the first two,
    and say it was interrupted; the interrupt goes on."""
    from sewb_drake.app import sweep as sweep_module

    calls = []

    def fake_bench(scenario, controllers, trials, seed, jobs, folder, extra, **where):
        calls.append(extra)
        if len(calls) == 3:
            raise KeyboardInterrupt
        row = _row(controllers[0], 0, True, t=10.0)
        return [row], summarize([row])

    monkeypatch.setattr(sweep_module, "bench", fake_bench)
    with pytest.raises(KeyboardInterrupt):
        sweep_module.sweep("diagrams/static_stall.yaml", "d_b", [0.2, 0.3, 0.4, 0.5], 1, 0, 1,
                           tmp_path, controller="sewb")
    assert calls == ["controller: {d_b: 0.2}", "controller: {d_b: 0.3}",
                     "controller: {d_b: 0.4}"]
    table = (tmp_path / "sweep.md").read_text()
    assert table.startswith("Interrupted (Ctrl-C) after 2 of 4 values: the table is theirs.")
    assert "| 0.2 |" in table and "| 0.3 |" in table and "| 0.4 |" not in table
    assert set(json.loads((tmp_path / "sweep.json").read_text())) == {"0.2", "0.3"}


def test_sweep_rejects_bad_values(capsys):
    from sewb_drake.app.cli import main

    assert main(["sweep", "--param", "d_b", "--values", "0.2,abc"]) == 2
    assert "--values" in capsys.readouterr().err


def test_threat_columns_are_aggregated_and_tabled():
    rows = [
        {**_row("sewb", 0, True), "threats_total": 2, "threats_passed": 2,
         "threats_recovered": 2, "threat_closest_approach_m": 0.2,
         "threat_max_ee_deviation_m": 0.5, "threat_recovery_time_max_s": 1.0},
        {**_row("sewb", 1, True), "threats_total": 2, "threats_passed": 1,
         "threats_recovered": 0, "threat_closest_approach_m": -0.01,
         "threat_max_ee_deviation_m": 0.9, "threat_recovery_time_max_s": ""},
        _row("cbf", 0, True),
    ]
    summary = summarize(rows)
    s = summary["sewb"]
    assert (s["threats"], s["threats_passed"], s["threats_recovered"]) == (4, 3, 2)
    assert s["threat_closest_worst_m"] == -0.01
    assert s["threat_ee_deviation_mean_m"] == pytest.approx(0.7)
    assert s["threat_ee_deviation_worst_m"] == 0.9
    assert s["threat_recovery_worst_s"] == 1.0
    assert "threats" not in summary["cbf"]  # a scene without threats has no threat columns
    table = table_markdown(summary)
    assert "| sewb | 4 | 2/3 | -0.010 m | 0.700 / 0.900 m | 1.00 / 1.00 s |" in table


def test_flatten_leaves_the_per_threat_list_to_metrics_json():
    assert flatten({"threats": [{"kind": "stab"}], "threats_total": 1}) == {"threats_total": 1}


def test_sweep_over_threat_speed_sets_the_scenario_field():
    from sewb_drake.app.sweep import override_text
    from sewb_drake.scene.scenario import load_scenario

    text = override_text("threat_speed", 2.5)
    scenario = load_scenario("diagrams/exp3a_single_pole.yaml", overrides=text)
    assert scenario.threat_speed_m_s == 2.5
    assert override_text("d_b", 0.4) == "controller: {d_b: 0.4}"


def test_stalled_runs_are_counted_and_named_in_the_table():
    rows = [_row("cbf", 0, False) | {"stalled": True},
            _row("cbf", 1, False) | {"stalled": "True"},  # as read back from results.csv
            _row("sewb", 0, True) | {"stalled": False}]
    s = summarize(rows)
    assert s["cbf"]["stalled"] == 2 and s["sewb"]["stalled"] == 0
    assert "ended early: cbf 2." in table_markdown(s)


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_progress_is_ten_lines_in_a_log_and_one_bar_on_a_terminal():
    log, terminal = io.StringIO(), _Terminal()
    for done in range(1, 38):
        _progress(done, 37, started=0.0, stream=log)
        _progress(done, 37, started=0.0, stream=terminal)
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue()
    assert len(lines) == 10 and lines[-1].startswith("[" + "#" * 30 + "] 37/37")
    assert [int(line.split("] ")[1].split("/")[0]) for line in lines] == [
        4, 8, 12, 15, 19, 23, 26, 30, 34, 37]
    assert terminal.getvalue().count("\r") == 37 and terminal.getvalue().endswith("\n")
    assert terminal.getvalue().count("\n") == 1


def test_sewb_ablate_runs_every_step_in_one_bench(tmp_path, capsys):
    """``sewb ablate``: one bench over the ablation's steps (the paper, then each addition
    stacked), a table row per step, results for each trial and the plot against the step."""
    from sewb_drake.app.cli import main
    from sewb_drake.scene.scenario import ablation_steps, project_root

    out = tmp_path / "ablate"
    code = main(["ablate", str(project_root() / "diagrams" / "static_stall.yaml"),
                 "--trials", "1", "--jobs", "2", "--out", str(out),
                 "--set", "time_limit_s: 0.3"])
    assert code == 0
    table = (out / "table.md").read_text()
    for step in ablation_steps():
        assert f"| {step} |" in table
    # each step against the one before on the same seed: no run hit or reached either way
    assert "| paper+soft_aci | 0 → 0 (−0 / +0), p = 1 | 0 → 0 (−0 / +0), p = 1 |" in table
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["controller"] for r in rows] == ablation_steps()
    assert (out / "ablation.png").stat().st_size > 10_000
    assert main(["ablate", "--trials", "0"]) == 2


def test_the_threat_table_splits_the_threats_that_hit_by_the_parts_they_touched():
    """Each run's threats that touched the robot are counted by the parts they touched
    (arm only / arm, then base / base, then arm / base only) and summed in the table."""
    def run(*parts):
        return {"threats": [{"obstacle": f"b{i}", "hit_parts": list(p)}
                            for i, p in enumerate(parts)]}
    split = colliding_parts(run(["arm"], ["arm", "base"], ["arm", "base"], [], ["base"]))
    assert split == {"hit_threats_arm_only": 1, "hit_threats_arm_first": 2,
                     "hit_threats_base_first": 0, "hit_threats_base_only": 1}
    assert colliding_parts({}) == dict.fromkeys(split, 0)  # no threats
    rows = [{"controller": "sewb", "trial": k, "seed": k, "error": "", "success": True,
             "collisions": 1, "threats_total": 2, "threats_passed": 2,
             "threats_recovered": 1, **colliding_parts(r)}
            for k, r in enumerate([run(["base", "arm"], ["base"]), run(["arm"], [])])]
    s = summarize(rows)["sewb"]
    assert (s["hit_threats_arm_only"], s["hit_threats_arm_first"],
            s["hit_threats_base_first"], s["hit_threats_base_only"]) == (1, 0, 1, 1)
    assert "by the parts they touched" in table_markdown(summarize(rows))
    assert "sewb 1 / 0 / 1 / 1." in table_markdown(summarize(rows))
