"""Injected faults (scene/faults.py, sim/faults.py) and ``sewb faults`` (app/faults.py): each
fault does what its field says, is refused on bad values with one line naming the field,
replays from the run folder, and the matrix's rows load on every shipped scenario."""

import dataclasses as dc
import json

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from sewb_drake.app.bench import Variant, bench
from sewb_drake.app.cli import main
from sewb_drake.app.faults import fault_table, fault_variants
from sewb_drake.app.run import run_scenario
from sewb_drake.control.constraints import Memory, Tick
from sewb_drake.control.scene_barriers import Barriers
from sewb_drake.control.sewb import Fallback, SewbPolicy
from sewb_drake.errors import ScenarioError
from sewb_drake.model.kinematics import Kinematics
from sewb_drake.model.robot import NQ, NU, RobotLimits
from sewb_drake.scene.faults import FAULT_MATRIX, Faults, swap_indices
from sewb_drake.scene.scenario import (
    ControllerConfig,
    RobotConfig,
    load_scenario,
    project_root,
)
from sewb_drake.sim.faults import SensorFaults, fault_windows
from sewb_drake.sim.station import MakeStation, ObstacleSensor

DIAGRAMS = project_root() / "diagrams"
EXP1 = DIAGRAMS / "exp1_dynamic.yaml"


# --- the fields and their checks ---------------------------------------------------------

@pytest.mark.parametrize("text, field", [
    ("faults: {mocap_latency_s: -0.01}", "faults.mocap_latency_s"),
    ("faults: {state_latency_s: .nan}", "faults.state_latency_s"),
    ("faults: {state_latency_s: 2.0}", "faults.state_latency_s"),
    ("faults: {outlier_rate: 1.5}", "faults.outlier_rate"),
    ("faults: {outlier_jump_m: .inf}", "faults.outlier_jump_m"),
    ("faults: {freeze_rate_hz: 0.2, freeze_s: 0}", "faults.freeze_s"),
    ("faults: {swap_rate_hz: 0.2, swap_pair: [air_ball, nobody]}", "faults.swap_pair"),
    ("faults: {swap_rate_hz: 0.2, swap_pair: [air_ball, air_ball]}", "faults.swap_pair"),
    ("faults: {solver_failure_rate: -1}", "faults.solver_failure_rate"),
    ("faults: {frozen: true}", "frozen"),
])
def test_a_bad_fault_is_refused_with_one_line_naming_it(text, field):
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")) as e:
        load_scenario(EXP1, overrides=text)
    assert "\n" not in str(e.value)


def test_faults_that_need_the_sim_station_or_sewb_s_qp_are_refused_elsewhere():
    with pytest.raises(ScenarioError, match="faults.outlier_rate: the sensor faults"):
        load_scenario(EXP1, overrides="driver: !RosDriver {}\nfaults: {outlier_rate: 0.01}")
    with pytest.raises(ScenarioError, match="solver_failure_rate.*not method 'neo'"):
        load_scenario(EXP1, controller="neo", overrides="faults: {solver_failure_rate: 0.1}")
    # the solver's fault alone is SEWB's, on any station
    s = load_scenario(EXP1, overrides="driver: !RosDriver {}\nfaults: {solver_failure_rate: 0.1}")
    assert s.faults.names() == ["solver_failure_rate"]


def test_a_swap_needs_two_obstacles():
    with pytest.raises(ScenarioError, match="faults.swap_pair.*two different"):
        load_scenario(DIAGRAMS / "static_stall.yaml", overrides="faults: {swap_rate_hz: 0.5}")
    names = ["a", "b", "c"]
    assert swap_indices(Faults(), names) == (0, 1)
    assert swap_indices(Faults(swap_pair=["c", "a"]), names) == (2, 0)


@pytest.mark.parametrize("scenario", sorted(DIAGRAMS.glob("*.yaml")), ids=lambda p: p.stem)
def test_every_row_of_the_matrix_loads_on_every_shipped_scenario(scenario):
    """A row whose YAML had a typo, or a fault a shipped scene cannot take, fails here and
    not 40 minutes into a bench; a scene with one obstacle refuses the rows that swap two,
    naming the row."""
    two = len(load_scenario(scenario).obstacles) >= 2
    for name, layer in FAULT_MATRIX.items():
        if not two and "swap_rate_hz" in layer:
            with pytest.raises(ScenarioError, match=f"row {name!r}|faults.swap_pair"):
                load_scenario(scenario, layers=[(name, layer)])
            continue
        s = load_scenario(scenario, layers=[(name, layer)])
        assert bool(layer) == (s != load_scenario(scenario)), name


def test_only_picks_rows_and_refuses_an_unknown_one():
    rows = fault_variants("sewb", "none, solver 1 %")
    assert rows == [Variant("none", "sewb", ""), Variant("solver 1 %", "sewb",
                                                          FAULT_MATRIX["solver 1 %"])]
    assert [v.name for v in fault_variants("cbf")] == list(FAULT_MATRIX)
    with pytest.raises(ScenarioError, match="--only 'solver 2 %'.*expected names"):
        fault_variants("sewb", "solver 2 %")


# --- the sensor faults ------------------------------------------------------------------

def test_windows_do_not_overlap_and_come_at_their_rate():
    starts = fault_windows(0.5, 0.2, 4000.0, np.random.default_rng(1))
    assert np.all(np.diff(starts) > 0.2)  # each starts after the last one ended
    # a Poisson process of rate 0.5 /s restarted after each 0.2 s window: 1 / (2 + 0.2)
    assert len(starts) / 4000.0 == pytest.approx(1 / 2.2, rel=0.05)
    assert len(fault_windows(0.0, 0.2, 100.0, np.random.default_rng(1))) == 0
    again = fault_windows(0.5, 0.2, 4000.0, np.random.default_rng(1))
    np.testing.assert_array_equal(starts, again)


def test_outliers_jump_by_their_length_at_their_rate():
    faults = SensorFaults(Faults(outlier_rate=0.1, outlier_jump_m=0.5), None, seed=3,
                          until_s=10.0)
    true = np.tile([1.0, 2.0, 3.0], (4, 1))
    true[3] = np.nan  # not seen: never an outlier
    jumped = 0
    for k in range(2000):
        p = true.copy()
        faults.apply(p, k, 0.01 * k)
        moved = np.linalg.norm(p[:3] - true[:3], axis=1)
        assert np.all((moved < 1e-12) | (abs(moved - 0.5) < 1e-9))
        assert np.all(np.isnan(p[3]))
        jumped += int((moved > 0).sum())
    assert faults.outliers == jumped
    assert jumped / 6000 == pytest.approx(0.1, rel=0.15)


def test_swapped_markers_swap_inside_their_windows_only():
    faults = SensorFaults(Faults(swap_rate_hz=1.0, swap_s=0.2), (0, 2), seed=0, until_s=20.0)
    starts = faults._swaps
    assert len(starts) > 5
    true = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    for t in np.arange(0.0, 20.0, 0.01):
        p = true.copy()
        faults.apply(p, 0, t)
        inside = np.any((starts <= t) & (t < starts + 0.2))
        expected = true[[2, 1, 0]] if inside else true
        np.testing.assert_array_equal(p, expected)
    assert faults.swapped > 0


def test_a_frozen_stream_repeats_its_last_sample():
    """The sensor's output holds during a freeze and moves again after it; with latency
    too (the late path)."""
    for latency in (0.0, 0.02):
        faults = SensorFaults(Faults(freeze_rate_hz=0.5, freeze_s=0.5), None, seed=2,
                              until_s=20.0)
        sensor = ObstacleSensor(num_spheres=1, rate_hz=100.0, noise_m=0.0, dropout=0.0,
                                seed=0, latency_s=latency, faults=faults)
        simulator = Simulator(sensor)
        context = simulator.get_mutable_context()
        start = faults._freezes[0]
        outputs = {}
        for t in (start - 0.1, start + 0.1, start + 0.3, start + 0.45, start + 0.7):
            # the obstacle at x = t while the simulation runs up to t
            sensor.get_input_port().FixValue(context, [t, 0.0, 0.0])
            simulator.AdvanceTo(t + latency)
            outputs[round(t - start, 2)] = sensor.get_output_port().Eval(context)[0]
        # the last sample before the window was taken at x = start + 0.1, and stays out
        assert outputs[0.1] == pytest.approx(start + 0.1)
        assert outputs[0.3] == outputs[0.1] and outputs[0.45] == outputs[0.1]
        assert outputs[0.7] == pytest.approx(start + 0.7)  # sampled again after it
        assert faults.frozen == 50  # 0.5 s at 100 Hz


def test_extra_state_latency_delays_the_measured_state_on_the_ideal_robot():
    scenario = load_scenario(EXP1, overrides="driver: {robot: ideal}\n"
                             "faults: {state_latency_s: 0.05}")
    station, _ = MakeStation(scenario)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    u = np.zeros(NU)
    u[2] = 1.0  # joint 1 at 1 rad/s
    station.GetInputPort("mm.velocity_commanded").FixValue(context, u)
    simulator.AdvanceTo(0.3)
    true = station.GetOutputPort("truth.state").Eval(context)[:NQ]
    seen = station.GetOutputPort("mm.state_measured").Eval(context)[:NQ]
    assert true[3] - seen[3] == pytest.approx(0.05, abs=0.005)  # 50 ms at 1 rad/s


# --- the solver failures ----------------------------------------------------------------

def _ticks(policy, n):
    q = np.array([0.0, 0.0, 0.0, 0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    kin = Kinematics.make(q, np.zeros(3), np.zeros((6, NU)))
    u_d = np.full(NU, 0.1)
    return [policy(Tick(kin, Barriers([], None), u_d, Memory(np.zeros(1), np.zeros(NU)),
                        (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3))))).fallback
            for _ in range(n)]


def test_injected_solver_failures_send_their_ticks_to_the_fallbacks():
    config = ControllerConfig(aci_base=False, aci_arm=False)
    limits = RobotLimits.from_config(RobotConfig())
    clean = SewbPolicy(config=config, limits=limits, num_obstacles=0)
    assert set(_ticks(clean, 20)) == {Fallback.NONE} and clean.failures_injected == 0
    always = SewbPolicy(config=config, limits=limits, num_obstacles=0, failure_rate=1.0)
    assert set(_ticks(always, 20)) == {Fallback.SOFT_BRAKE}
    assert always.failures_injected == 20
    some = [SewbPolicy(config=config, limits=limits, num_obstacles=0, failure_rate=0.3,
                       failure_seed=5) for _ in range(2)]
    first, second = (_ticks(p, 400) for p in some)
    assert first == second  # the same seed, the same failing ticks
    assert first.count(Fallback.SOFT_BRAKE) == some[0].failures_injected
    assert some[0].failures_injected / 400 == pytest.approx(0.3, abs=0.07)


# --- a run, its metrics and its replay ----------------------------------------------------

def test_a_run_with_faults_reports_them_and_its_folder_replays_them(tmp_path):
    faults = ("faults: {outlier_rate: 0.02, freeze_rate_hz: 1.0, swap_rate_hz: 1.0, "
              "solver_failure_rate: 0.05, mocap_latency_s: 0.02, state_latency_s: 0.01}")
    scenario = dc.replace(load_scenario(EXP1, overrides=faults), time_limit_s=3.0)
    first = run_scenario(scenario, out_dir=tmp_path / "a", plots=False)
    f = first["faults"]
    assert set(f["injected"]) == {"outlier_rate", "freeze_rate_hz", "swap_rate_hz",
                                  "solver_failure_rate", "mocap_latency_s", "state_latency_s"}
    assert min(f["outliers"], f["frozen_samples"], f["swapped_samples"],
               f["solver_failures"]) > 0
    assert first["fallback_ticks"].get("soft_brake", 0) >= f["solver_failures"]
    assert first["predictor"]["rejected_jump"] > 0  # the outliers and swaps, refused
    replayed = load_scenario(tmp_path / "a" / "scenario.yaml")
    assert replayed.faults == scenario.faults
    again = run_scenario(replayed, out_dir=tmp_path / "b", plots=False)
    assert again["faults"] == f
    assert again["min_obstacle_distance_m"] == pytest.approx(first["min_obstacle_distance_m"])
    clean = run_scenario(dc.replace(scenario, faults=Faults()), out_dir=tmp_path / "c",
                         plots=False)
    assert clean["faults"] == {"injected": [], "outliers": 0, "frozen_samples": 0,
                               "swapped_samples": 0, "solver_failures": 0}


def _fake_runner(trial):
    """A run's row without the run: collisions where the row injects solver failures."""
    bad = "solver" in trial.label
    return {"controller": trial.row, "trial": trial.index, "seed": trial.seed, "error": "",
            "success": not bad, "collision_free": not bad, "collisions": int(bad),
            "min_obstacle_distance_m": -0.01 if bad else 0.1, "fallback_ticks_soft_brake": 7,
            "predictor_rejected_jump": 3, "faults_outliers": 2, "faults_solver_failures": 5}


def test_the_fault_bench_writes_a_row_per_fault(tmp_path):
    rows, summary = bench(str(EXP1), fault_variants("sewb", "none,solver 10 %"), trials=3,
                          seed=0, jobs=1, out=tmp_path, runner=_fake_runner, progress=False,
                          table=fault_table)
    assert list(summary) == ["none", "solver 10 %"]
    table = (tmp_path / "table.md").read_text()
    assert "| none | 3/3 | 3/3 | 0.100 m | 0.0 / 0.0 / 7.0 / 0.0 | 0.0 / 3.0 / 0.0 " \
           "| 6 / 0 / 0 / 15 |" in table
    assert "| solver 10 % | 0/3 | 0/3 | -0.010 m |" in table


def test_sewb_faults_on_a_bad_row_name_is_one_line(capsys):
    assert main(["faults", str(EXP1), "--only", "nope", "--trials", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--only 'nope'" in err[0]


def test_the_metrics_file_holds_the_fault_counts(tmp_path):
    scenario = dc.replace(load_scenario(EXP1, overrides="faults: {solver_failure_rate: 0.5}"),
                          time_limit_s=0.5)
    run_scenario(scenario, out_dir=tmp_path, plots=False)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["faults"]["solver_failures"] > 50
