"""The paper's claims in closed loop (station + controller + monitor).

* A plain CBF stalls behind a static obstacle between the robot and its target (paper
  §3.3, pseudo-equilibrium); SEWB's ACI takes the robot around it (diagrams/static_stall).
* Experiment 1 (paper Table 1): SEWB visits the four targets without a collision while two
  balls cross the route (diagrams/exp1_dynamic).

These are the slow tests of the suite: about 4 minutes of wall time together (the
seeds 1-9 of Experiment 1 take most of it).
"""

import math
from pathlib import Path

import numpy as np
import pytest

from sewb_drake.app.run import simulate
from sewb_drake.model.robot import NU, RobotLimits
from sewb_drake.scene.scenario import load_scenario, with_controller
from sewb_drake.sim.monitor import RunMonitor

ROOT = Path(__file__).resolve().parent.parent
STALL = ROOT / "diagrams" / "static_stall.yaml"
EXP1 = ROOT / "diagrams" / "exp1_dynamic.yaml"
METRIC_KEYS = ("success", "targets_reached", "targets_total", "total_time_s",
               "ee_path_length_m", "min_obstacle_distance_m", "collisions", "qp_failures",
               "fallbacks", "control_frequency_hz", "tick_time_us")


class Run:
    def __init__(self, scenario, duration_s=None):
        self.scenario = scenario
        self.assembled, self.metrics = simulate(scenario, duration_s=duration_s)
        self.cols = RunMonitor.columns(len(scenario.obstacles))
        self.rows = np.array(self.assembled.monitor.record.rows)

    def col(self, name):
        return self.rows[:, self.cols.index(name)]

    @property
    def u(self):
        return self.rows[:, [self.cols.index(f"u{i}") for i in range(NU)]]


@pytest.fixture(scope="module")
def stall_cbf():
    return Run(with_controller(load_scenario(STALL), "cbf"), duration_s=12.0)


@pytest.fixture(scope="module")
def stall_sewb():
    # with the stall detector on: going round the pillar is progress, it must not fire
    return Run(with_controller(load_scenario(STALL, overrides=STALL_STOP), "sewb"))


STALL_STOP = "task: {stall_timeout_s: 3.0}"


@pytest.fixture(scope="module")
def exp1_sewb():
    return Run(with_controller(load_scenario(EXP1), "sewb"))


# ------------------------------------------------------------------- static stall
def test_cbf_stalls_in_front_of_the_pillar(stall_cbf):
    r = stall_cbf
    m = r.metrics
    assert m["simulated_s"] == pytest.approx(12.0)
    assert m["targets_reached"] == 0
    assert not m["success"]
    assert r.col("ee_err").min() > 1.0  # the EE never gets near the target
    # the base has come to rest: no speed and no motion over the last second
    t = r.col("t")
    last = t >= t[-1] - 1.0
    assert np.abs(r.col("u0")[last]).max() < 0.01
    xy = np.c_[r.col("q0"), r.col("q1")][last]
    assert np.linalg.norm(xy[-1] - xy[0]) < 0.01
    # ... in front of the pillar (centre x = 2.5, radius 0.3), having driven towards it
    pillar = r.scenario.static_obstacles[0]
    assert 1.0 < xy[-1, 0] < pillar.center_xy[0] - pillar.radius
    # and safely so
    assert m["min_obstacle_distance_m"] >= -1e-3
    assert r.col("min_distance").min() >= -1e-3
    assert m["collisions"] == 0


def test_a_stalled_run_ends_early():
    r = Run(with_controller(load_scenario(STALL, overrides=STALL_STOP), "cbf"))
    m = r.metrics
    assert m["stalled"] is True and not m["success"]
    # it ended 3 s after its last progress, long before the 25 s limit
    assert m["simulated_s"] == pytest.approx(m["stalled_at_s"], abs=0.05)
    assert 3.0 < m["stalled_at_s"] < 12.0
    err, t = r.col("ee_err"), r.col("t")
    best = err.min()
    assert err[t >= m["stalled_at_s"] - 3.0].min() > best - 0.02 - 1e-9


def test_sewb_goes_around_the_pillar(stall_sewb):
    r = stall_sewb
    m = r.metrics
    assert m["success"]
    assert m["stalled"] is False
    assert m["targets_reached"] == m["targets_total"] == 1
    assert m["total_time_s"] < r.scenario.time_limit_s
    assert m["collisions"] == 0
    assert m["min_obstacle_distance_m"] > 0
    assert r.col("min_distance").min() > 0
    # it left the line y = 0 to pass the pillar, then came past it
    assert np.abs(r.col("q1")).max() > 0.2
    pillar = r.scenario.static_obstacles[0]
    assert r.col("q0")[-1] > pillar.center_xy[0] + pillar.radius
    assert r.col("ee_err")[-1] < 0.1


def test_sewb_is_faster_than_cbf_on_the_stall(stall_cbf, stall_sewb):
    # the CBF never arrives (12 s), SEWB well within that
    assert stall_sewb.metrics["total_time_s"] < stall_cbf.metrics["total_time_s"]
    assert stall_sewb.col("ee_err").min() < 0.1 < stall_cbf.col("ee_err").min()


# --------------------------------------------------------------------- experiment 1
def test_exp1_sewb_reaches_every_target_without_collision(exp1_sewb):
    r = exp1_sewb
    m = r.metrics
    assert m["success"] is True
    assert m["targets_reached"] == m["targets_total"] == 4
    assert m["collisions"] == 0
    assert m["min_obstacle_distance_m"] > 0
    assert r.col("min_distance").min() > 0
    assert 0 < m["total_time_s"] < r.scenario.time_limit_s
    # the run ends when the sequencer sees the true EE there: within the measurement's
    # latency on the realistic robot
    assert 0 <= m["simulated_s"] - m["total_time_s"] <= 0.025
    # the targets are taken in order, one at a time
    index = r.col("target_index")
    assert index[0] == 0
    assert np.all(np.diff(index) >= 0) and np.all(np.diff(index) <= 1)
    assert index[-1] >= 3
    # the EE path is at least the straight-line route through the targets
    targets = np.array(r.scenario.task.targets)
    route = np.linalg.norm(np.diff(targets, axis=0), axis=1).sum()
    assert m["ee_path_length_m"] > route


def test_exp1_log_is_finite_and_within_bounds(exp1_sewb):
    r = exp1_sewb
    assert r.rows.shape[1] == len(r.cols)
    assert len(r.rows) >= 0.9 * r.metrics["simulated_s"] * r.scenario.log_rate_hz
    predicted = np.array(["_pred_" in c for c in r.cols])
    assert np.all(np.isfinite(r.rows[:, ~predicted]))  # Exp 1's balls are always in the scene
    # a prediction is NaN only until the predictor has a track (the first samples)
    t = r.rows[:, r.cols.index("t")]
    assert np.all(np.isfinite(r.rows[t > 0.1][:, predicted]))
    u_max = RobotLimits.from_config(r.scenario.robot).u_max
    assert np.all(np.abs(r.u) <= u_max * (1 + 1e-9))
    assert r.metrics["bad_inputs"] == 0


def test_exp1_metrics_keys(exp1_sewb):
    m = exp1_sewb.metrics
    for key in METRIC_KEYS:
        assert key in m, key
    assert m["targets_total"] == 4
    assert m["stopped_by"] == "all targets reached"
    assert isinstance(m["qp_failures"], int) and m["qp_failures"] >= 0
    assert isinstance(m["fallbacks"], int) and m["fallbacks"] > 0  # the balls force some
    assert sum(m["fallback_ticks"].values()) == m["fallbacks"]  # every one under its kind
    ticks = m["tick_time_us"]
    assert 0 < ticks["p50"] <= ticks["p99"]
    assert all(math.isfinite(ticks[k]) for k in ("p50", "p99"))
    assert math.isfinite(m["control_frequency_hz"]) and m["control_frequency_hz"] > 0
    assert m["ee_path_length_m"] > 0 and math.isfinite(m["ee_path_length_m"])
    assert m["predictor"]["accepted"] > 0


# ---------------------------------------------------- Experiment 1, seeds 1 to 9
@pytest.mark.parametrize("seed", range(1, 10))
def test_exp1_sewb_every_seed_reaches_all_targets_without_collision(seed):
    """The issue's acceptance: seeds 0-9 (seed 0 above), all targets, true min distance > 0."""
    import dataclasses as dc

    scenario = with_controller(dc.replace(load_scenario(EXP1), random_seed=seed), "sewb")
    _, m = simulate(scenario)
    assert m["success"], m
    assert m["targets_reached"] == 4
    assert m["collisions"] == 0
    assert m["min_obstacle_distance_m"] > 0.0


def test_a_pole_s_shaft_keeps_the_arm_off_it_and_the_tip_alone_would_not():
    """A pole held still across the way to the EE's target, its tip off to the side: with
    the shaft in the scene the arm stays off it; with the tip alone the EE goes straight
    through where the shaft is."""
    tip = ("{name: tip, radius: 0.04, kind: pole, motion: !Stab {rest: [0.75, 0.8, 0.8], "
           "aim: [0.75, 2.0, 0.8], start_time_s: 100.0, shaft_length_m: 1.3}}")
    shaft = "{name: shaft, radius: 0.015, kind: shaft, motion: !ShaftEnd {pole: tip}}"
    a, b = np.array([0.75, 0.8, 0.8]), np.array([0.75, -0.5, 0.8])  # the shaft's axis

    def run(obstacles):
        scenario = with_controller(load_scenario(
            ROOT / "diagrams" / "exp3a_single_pole.yaml",
            overrides="{time_limit_s: 6.0, task: {targets: [[1.1, 0.0, 0.8]]}, obstacles: ["
                      + ", ".join(obstacles) + "]}"), "sewb")
        assembled, metrics = simulate(scenario, duration_s=6.0)
        rows = np.array(assembled.monitor.record.rows)
        cols = RunMonitor.columns(len(scenario.obstacles))
        ee = rows[:, [cols.index(c) for c in ("ee_x", "ee_y", "ee_z")]]
        s = np.clip((ee - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
        return metrics, float(np.linalg.norm(ee - (a + s[:, None] * (b - a)), axis=1).min())

    with_shaft, ee_to_axis = run([tip, shaft])
    assert with_shaft["collisions"] == 0
    assert 0.0 < with_shaft["min_arm_distance_m"] < 0.3  # it came up to the shaft...
    assert ee_to_axis > 0.1  # ...and kept off it
    tip_only, ee_to_axis = run([tip])
    assert tip_only["min_arm_distance_m"] > 0.4  # the tip is nowhere near
    assert ee_to_axis < 0.06  # the EE went through where the shaft is
