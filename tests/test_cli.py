"""Tests of the ``sewb`` command line (sewb_drake.app.cli.main)."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from sewb_drake.app.cli import main
from sewb_drake.scene.scenario import load_scenario, with_controller
from sewb_drake.sim.monitor import RunMonitor

ROOT = Path(__file__).resolve().parent.parent
STALL = ROOT / "diagrams" / "static_stall.yaml"
METRIC_KEYS = ("success", "targets_reached", "targets_total", "total_time_s",
               "ee_path_length_m", "min_obstacle_distance_m", "collisions", "qp_failures",
               "fallbacks", "control_frequency_hz", "tick_time_us")



def test_run_writes_the_run_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # the scenario path resolves against the project root
    out = tmp_path / "r"
    code = main(["run", "diagrams/static_stall.yaml", "--duration", "0.5", "--out", str(out)])
    assert code == 0
    written = {p.name for p in out.iterdir()}
    assert {"log.csv", "metrics.json", "run.log", "scenario.yaml", "min_distance.png",
            "ee_error.png", "joint_velocities.png", "ee_path.png"} <= written

    written = load_scenario(out / "scenario.yaml")
    original = load_scenario(STALL)
    assert written.random_seed == original.random_seed
    assert written == with_controller(original, "sewb")  # the default controller

    with open(out / "log.csv", newline="") as f:
        table = list(csv.reader(f))
    assert table[0] == RunMonitor.columns(len(written.obstacles))
    assert all(len(row) == len(table[0]) for row in table[1:])
    t = np.array([float(row[0]) for row in table[1:]])
    # a row every 1 / log_rate_hz (50 Hz) from 0 on; the run stops at 0.5 s, before the
    # monitor's update there
    assert len(t) == round(0.5 * written.log_rate_hz) == 25
    np.testing.assert_allclose(np.diff(t), 1.0 / written.log_rate_hz, atol=1e-9)
    assert t[0] == 0.0 and t[-1] == pytest.approx(0.48)

    metrics = json.loads((out / "metrics.json").read_text())
    for key in METRIC_KEYS:
        assert key in metrics, key
    assert metrics["simulated_s"] == pytest.approx(0.5)
    assert metrics["targets_total"] == 1
    assert {"p50", "p99"} <= set(metrics["tick_time_us"])
    assert metrics["host"]["cpus"] >= 1 and metrics["host"]["cpu"]  # what timed the ticks

    assert "static_stall" in (out / "run.log").read_text()
    summary = json.loads(capsys.readouterr().out)
    assert summary["targets_total"] == 1 and "tick_time_us" in summary


def test_seed_and_controller_are_recorded(tmp_path):
    out = tmp_path / "r"
    code = main(["run", str(STALL), "--seed", "5", "--controller", "cbf", "--duration", "0.1",
                 "--out", str(out)])
    assert code == 0
    written = load_scenario(out / "scenario.yaml")
    assert written.random_seed == 5
    assert not written.controller.aci_base and not written.controller.aci_arm


def test_set_override_is_recorded(tmp_path):
    out = tmp_path / "r"
    code = main(["run", str(STALL), "--set", "controller: {d_b: 0.4}", "--duration", "0.1",
                 "--out", str(out)])
    assert code == 0
    assert load_scenario(out / "scenario.yaml").controller.d_b == 0.4


def test_bad_override_is_one_line_naming_the_field(tmp_path, capsys):
    out = tmp_path / "r"
    code = main(["run", str(STALL), "--set", "controller: {zeta: 2}", "--out", str(out)])
    assert code == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "controller.zeta" in lines[0]
    assert "Traceback" not in err
    assert not out.exists()


def test_unknown_field_in_override_is_an_error(tmp_path, capsys):
    code = main(["run", str(STALL), "--set", "controller: {zetaa: 0.5}",
                 "--out", str(tmp_path / "r")])
    assert code == 2
    err = capsys.readouterr().err
    assert "zetaa" in err and "Traceback" not in err


def test_missing_scenario_file(tmp_path, capsys):
    out = tmp_path / "r"
    code = main(["run", "diagrams/no_such_scenario.yaml", "--out", str(out)])
    assert code == 2
    err = capsys.readouterr().err
    assert "no_such_scenario.yaml" in err
    assert "does not exist" in err
    assert "Traceback" not in err
    assert not out.exists()


def test_unknown_controller_is_rejected_by_argparse(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["run", str(STALL), "--controller", "double_cbf_typo",
              "--out", str(tmp_path / "r")])
    assert e.value.code == 2
    assert "double_cbf_typo" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("argv, flag, value", [
    (["run", "--seed", "-3"], "--seed", "-3"),
    (["run", "--seed", "two"], "--seed", "two"),
    (["run", "--duration", "-1"], "--duration", "-1"),
    (["run", "--duration", "0"], "--duration", "0"),
    (["run", "--duration", "nan"], "--duration", "nan"),
    (["bench", "--seed", "-1"], "--seed", "-1"),
    (["bench", "--jobs", "-2"], "--jobs", "-2"),
    (["sweep", "--param", "d_b", "--values", "0.3", "--jobs", "-1"], "--jobs", "-1"),
])
def test_bad_numbers_on_the_command_line_name_the_flag_and_the_value(argv, flag, value,
                                                                      tmp_path, capsys):
    """Rejected by argparse before anything runs (a negative seed reached numpy's
    generator, a negative or NaN duration Drake's AdvanceTo: both crashed)."""
    with pytest.raises(SystemExit) as e:
        main([argv[0], str(STALL), *argv[1:], "--out", str(tmp_path / "r")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}: {value!r}: expected" in err, err
    assert "Traceback" not in err
    assert not (tmp_path / "r").exists()


def test_a_negative_random_seed_in_the_scenario_names_the_field(tmp_path, capsys):
    code = main(["run", str(STALL), "--set", "random_seed: -1", "--out", str(tmp_path / "r")])
    assert code == 2
    err = capsys.readouterr().err
    assert "random_seed = -1: expected an integer >= 0" in err, err
    assert not (tmp_path / "r").exists()


def test_no_subcommand_is_rejected(capsys):
    with pytest.raises(SystemExit) as e:
        main([])
    assert e.value.code == 2
    capsys.readouterr()


def _stop_at(monkeypatch, t_stop: float, error: BaseException) -> None:
    """The sim robot's step raises ``error`` once simulated time passes ``t_stop``."""
    from sewb_drake.sim.station import KinematicRobot

    step = KinematicRobot._update

    def stopping(self, context, discrete_state):
        if context.get_time() > t_stop:
            raise error
        step(self, context, discrete_state)

    monkeypatch.setattr(KinematicRobot, "_update", stopping)


@pytest.mark.parametrize("error, code, stopped_by", [
    (KeyboardInterrupt(), 130, "interrupt"),
    (ZeroDivisionError("in the robot's step"), None,
     "error: ZeroDivisionError: in the robot's step"),
])
def test_a_run_stopped_midway_leaves_its_folder(tmp_path, monkeypatch, capsys, error, code,
                                                stopped_by):
    """Ctrl-C (exit code 130) or an error inside the simulation: the run folder still holds
    the scenario, the log up to there and the metrics, which say why it stopped."""
    monkeypatch.chdir(tmp_path)
    _stop_at(monkeypatch, 0.3, error)
    out = tmp_path / "r"
    argv = ["run", str(STALL), "--out", str(out), "--no-replay"]
    if code is None:
        with pytest.raises(ZeroDivisionError):
            main(argv)
    else:
        assert main(argv) == code
        assert "sewb: interrupted" in capsys.readouterr().err
    assert {"scenario.yaml", "log.csv", "metrics.json", "run.log"} <= {
        p.name for p in out.iterdir()}
    assert load_scenario(out / "scenario.yaml") == with_controller(load_scenario(STALL), "sewb")
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stopped_by"] == stopped_by and metrics["success"] is False
    assert 0.3 <= metrics["simulated_s"] < 0.31
    with open(out / "log.csv", newline="") as f:
        t = [float(row[0]) for row in list(csv.reader(f))[1:]]
    assert len(t) == 16 and t[-1] == pytest.approx(0.3)  # 50 Hz, 0 to 0.3 s
    assert "run stopped at t = 0.30" in (out / "run.log").read_text()


def test_a_run_to_its_end_says_why_it_ended(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(STALL), "--out", str(tmp_path / "a"), "--duration", "0.2",
                 "--no-replay", "--no-plots"]) == 0
    assert json.loads((tmp_path / "a" / "metrics.json").read_text())["stopped_by"] == \
        "duration"


def test_set_has_the_last_word_and_a_saved_scenario_reruns_its_controller(tmp_path,
                                                                          monkeypatch):
    """--set applies over the --controller preset; without --controller the file's own
    controller fields stand, so a run folder's scenario.yaml runs the same controller."""
    monkeypatch.chdir(tmp_path)
    args = ["--duration", "0.1", "--no-replay", "--no-plots"]
    assert main(["run", str(STALL), "--controller", "sewb", "--set",
                 "controller: {aci_arm: false}", "--out", str(tmp_path / "a"), *args]) == 0
    a = load_scenario(tmp_path / "a" / "scenario.yaml")
    assert a.controller.aci_arm is False and a.controller.aci_base is True
    assert "controller cbf_aci_b" in (tmp_path / "a" / "run.log").read_text()  # what it is
    assert main(["run", str(STALL), "--controller", "cbf", "--out", str(tmp_path / "b"),
                 *args]) == 0
    assert main(["run", str(tmp_path / "b" / "scenario.yaml"), "--out", str(tmp_path / "c"),
                 *args]) == 0
    b, c = (load_scenario(tmp_path / d / "scenario.yaml") for d in "bc")
    assert c == b and c.controller.aci_base is False and c.controller.aci_arm is False
    assert "controller cbf," in (tmp_path / "c" / "run.log").read_text()


@pytest.mark.parametrize("robot", ["ideal", "realistic"])
def test_the_total_time_is_the_tick_the_last_target_was_reached(tmp_path, monkeypatch, robot):
    """Logged at every tick: total_time_s is the first tick at which the true EE is within
    the tolerance of the last target, and the EE path is measured up to there. The run
    ends when the task sequencer sees it: the next tick on the ideal robot, within the
    measurement's latency on the realistic one."""
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "r"
    assert main(["run", str(STALL), "--out", str(out), "--no-replay", "--no-plots",
                 "--set", f"{{log_rate_hz: 500, driver: !SimDriver {{robot: {robot}}}}}"]) == 0
    scenario = load_scenario(out / "scenario.yaml")
    metrics = json.loads((out / "metrics.json").read_text())
    with open(out / "log.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    t = np.array([float(r["t"]) for r in rows])
    err = np.array([float(r["ee_err"]) for r in rows])
    assert np.allclose(np.diff(t), 0.002)  # every tick
    first = int(np.argmax(err <= scenario.task.tolerance_m))
    assert err[first] <= scenario.task.tolerance_m < err[first - 1]
    assert metrics["success"] and metrics["total_time_s"] == pytest.approx(t[first], abs=1e-9)
    assert float(rows[first]["target_index"]) == 0
    if robot == "ideal":  # that tick is the log's last: the index moves at it, the run ends
        assert first == len(rows) - 1  # at the next step
    else:  # the sequencer saw it once the state measured there had come in
        drives = scenario.driver.drives
        late = drives.base_state_latency_s + drives.base_state_jitter_s
        assert 0 < (len(rows) - 1 - first) * 0.002 <= late + 0.002
    ee = np.array([[float(r[k]) for k in ("ee_x", "ee_y", "ee_z")] for r in rows[:first + 1]])
    path = np.linalg.norm(np.diff(ee, axis=0), axis=1).sum()
    assert metrics["ee_path_length_m"] == pytest.approx(path, rel=1e-4)  # 6 digits logged
