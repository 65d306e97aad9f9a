"""The oracle of the physical limit (sewb_drake/sim/oracle.py) on synthetic run folders.

Each folder is what ``sewb run`` writes, made by hand: scenario.yaml (dumped from a
Scenario with one thrown ball), a log.csv at 50 Hz in which the robot stands still (the
run "let it hit") and the ball flies its true path, and a metrics.json whose threat has
the closest approach that standing robot really had (the closed forms, every 2 ms).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sewb_drake.app.cli import main
from sewb_drake.errors import SewbError
from sewb_drake.model.primitive_distances import PrimitiveDistances
from sewb_drake.model.robot import NQ, NU, RobotLimits, integrate
from sewb_drake.model.world_model import WorldModel
from sewb_drake.scene.obstacles import Ballistic, SphereObstacle, Stationary
from sewb_drake.scene.scenario import (
    HOME_ARM_Q,
    Drives,
    RobotConfig,
    Scenario,
    SimDriver,
    TaskConfig,
    dump_scenario,
)
from sewb_drake.sim import oracle

RADIUS = 0.1
LOG_DT = 0.02


@pytest.fixture(scope="module")
def closed_forms() -> PrimitiveDistances:
    """The robot against one ball of RADIUS (the synthetic runs' one obstacle)."""
    world = WorldModel(robot=RobotConfig(),
                       spheres=[SphereObstacle(name="ball", radius=RADIUS)], statics=[],
                       with_predicted=False)
    return PrimitiveDistances(world)


def _distance(closed_forms, q, p) -> float:
    if not np.all(np.isfinite(p)) or p[2] < -50:
        return math.inf
    _, _, d = closed_forms.read_distances(np.asarray(q, float), 10.0, np.asarray(p)[None, :])
    return float(d.min(initial=10.0))


def _make_run(folder, closed_forms, ball: Ballistic, *, q_base=(0.0, 0.0, 0.0),
              robot="realistic", drives: Drives | None = None, duration_s=None,
              true_velocity=True, still: tuple = ()):
    """A run folder in which the robot stands at ``q_base`` (home arm) while ``ball``
    flies (log.csv with the true velocities v0..v8, zero, unless not
    ``true_velocity``), and a ball of RADIUS holds still at each point of ``still`` (no
    threat of its own; the run has no collision with it); returns the threat's report as
    written."""
    folder.mkdir(parents=True, exist_ok=True)
    others = [SphereObstacle(name=f"still_{i}", radius=RADIUS,
                             motion=Stationary(position=list(p)))
              for i, p in enumerate(still)]
    scenario = Scenario(task=TaskConfig(targets=[[1.0, 0.0, 1.0]]),
                        obstacles=[SphereObstacle(name="ball", radius=RADIUS, motion=ball),
                                   *others],
                        driver=SimDriver(robot=robot, drives=drives or Drives()))
    (folder / "scenario.yaml").write_text(dump_scenario(scenario))
    (threat,) = ball.threats()
    end = duration_s if duration_s is not None else threat.end_s + 0.5
    q = np.array([*q_base, *HOME_ARM_Q])
    header = (["t"] + [f"q{i}" for i in range(NQ)] + [f"u{i}" for i in range(NU)]
              + ["min_distance", "obs0_x", "obs0_y", "obs0_z"]
              + [f"obs{k + 1}_{c}" for k in range(len(still)) for c in "xyz"]
              + ([f"v{i}" for i in range(NU)] if true_velocity else []))
    lines = [",".join(header)]
    for t in np.arange(0.0, end + 1e-9, LOG_DT):
        p = ball.position_at(t)
        if p[2] < -50:
            p = np.full(3, np.nan)
        row = [t, *q, *np.zeros(NU), _distance(closed_forms, q, p), *p,
               *(x for point in still for x in point),
               *(np.zeros(NU) if true_velocity else [])]
        lines.append(",".join(f"{x:.6g}" for x in row))
    (folder / "log.csv").write_text("\n".join(lines) + "\n")
    window_end = min(threat.end_s, end)
    closest = min(_distance(closed_forms, q, ball.position_at(t))
                  for t in np.arange(threat.start_s, window_end, 0.002))
    report = {"obstacle": "ball", "kind": threat.kind, "start_s": threat.start_s,
              "end_s": threat.end_s, "aim": None, "speed_m_s": None,
              "passed": bool(threat.end_s <= end), "closest_approach_m": closest,
              "max_ee_deviation_m": 0.0, "recovered": True, "recovery_time_s": 0.0}
    metrics = {"success": False, "collisions": int(closest < 0), "threats_total": 1,
               "collision_free": bool(closest > 0),
               "threats": [report], "tick_time_us": {"p50": 100.0}}
    (folder / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return report


def _lob(launch, aim, horizontal_speed, launch_time=0.5) -> Ballistic:
    """A ball thrown from ``launch`` through ``aim`` at that horizontal speed."""
    p0, p1 = np.asarray(launch, float), np.asarray(aim, float)
    flight = float(np.linalg.norm((p1 - p0)[:2])) / horizontal_speed
    v0 = (p1 - p0) / flight
    v0[2] += 0.5 * 9.81 * flight
    return Ballistic(launch_position=p0.tolist(), launch_velocity=v0.tolist(),
                     launch_time_s=launch_time)


def _replay_witness(closed_forms, witness, ball, q_base, t0, t1, accel, latency,
                    dt=0.0005) -> float:
    """The witness's least distance to the ball's exact path, simulated independently of
    the oracle's kernel: Euler steps of the velocities towards the targets at their
    acceleration limits (after the latencies), the robot's own integrate(), joints braking
    to stop at their limits, the closed forms at the ball's exact positions."""
    limits = RobotLimits.from_config(RobotConfig())
    q = np.array([*q_base, *HOME_ARM_Q])
    u = np.zeros(NU)
    target = np.asarray(witness["command_targets"])
    a = np.asarray(accel) * np.asarray(witness["acceleration_fractions"])
    least = _distance(closed_forms, q, ball.position_at(t0))
    for k in range(int(round((t1 - t0) / dt))):
        t = k * dt
        goal = np.clip(target, -limits.u_max, limits.u_max)
        for i in range(2, NU):
            if math.isfinite(a[i]):
                j = i - 2
                room_down = max(q[i + 1] - limits.q_lower[j], 0.0)
                room_up = max(limits.q_upper[j] - q[i + 1], 0.0)
                goal[i] = np.clip(goal[i], -math.sqrt(2 * a[i] * room_down),
                                  math.sqrt(2 * a[i] * room_up))
        step = np.where(t >= np.asarray(latency), a * dt, 0.0)
        u_new = u + np.clip(goal - u, -step, step)
        q = integrate(q, 0.5 * (u + u_new), dt, limits)
        u = u_new
        least = min(least, _distance(closed_forms, q, ball.position_at(t0 + (k + 1) * dt)))
    return least


def test_a_ball_that_passes_far_away_is_avoidable_by_the_run_itself(tmp_path, closed_forms):
    ball = _lob([3.0, 2.5, 1.2], [-1.0, 3.0, 1.0], 2.0)
    report = _make_run(tmp_path / "run", closed_forms, ball)
    assert report["closest_approach_m"] > 1.0
    (label,) = oracle.label_threats(tmp_path / "run")
    assert label["avoidable"] is True
    assert label["witness"]["maneuver"] == "the run itself"
    assert label["best_clearance_m"] == pytest.approx(report["closest_approach_m"])
    assert label["maneuvers"] == 0 and label["proof"] is None  # no search was needed


def test_a_slow_ball_at_a_standing_base_is_avoidable_with_a_witness(tmp_path, closed_forms):
    """A lob from 2.4 m at 1.5 m/s coming down on the deck; the run stood still and was
    hit. The oracle's witness keeps clear, also when replayed independently."""
    ball = _lob([2.5, 0.0, 1.0], [0.1, 0.0, 0.3], 1.5)
    report = _make_run(tmp_path / "run", closed_forms, ball)
    assert report["closest_approach_m"] < 0  # the run let it hit
    (label,) = oracle.label_threats(tmp_path / "run")
    assert label["avoidable"] is True and label["proof"] is None
    witness = label["witness"]
    assert witness["maneuver"] == "search" and witness["clearance_m"] > 0
    assert label["best_clearance_m"] == witness["clearance_m"]
    assert label["maneuvers"] > 100 and label["time_s"] > 0
    drives = Drives()
    latency = [drives.base_command_latency_s] * 2 + [drives.arm_command_latency_s] * 7
    replayed = _replay_witness(closed_forms, witness, ball, (0.0, 0.0, 0.0),
                               report["start_s"], label["window_end_s"],
                               drives.acceleration_limits(), latency)
    assert replayed > 0  # (a search's clearances are capped at the query's cut-off)
    assert min(replayed, oracle.CUTOFF_M) == pytest.approx(witness["clearance_m"], abs=0.01)


def _skimmer(launch_time=0.5) -> Ballistic:
    """A ball skimming in at the base's height along -x, landing 0.2 m from the axle."""
    return Ballistic(launch_position=[1.2, 0.0, 0.15], launch_velocity=[-3.0, 0.0, 1.5],
                     launch_time_s=launch_time)


def test_a_fast_ball_at_the_base_axis_is_unavoidable_with_a_proof(tmp_path, closed_forms):
    """Launched 0.05 m off the base's cylinder at 6 m/s towards its axis: no motion of the
    base gets out of the way in time, for the realistic robot and the ideal one."""
    ball = Ballistic(launch_position=[0.6, 0.0, 0.2], launch_velocity=[-6.0, 0.0, 0.3],
                     launch_time_s=0.5)
    for robot in ("realistic", "ideal"):
        report = _make_run(tmp_path / robot, closed_forms, ball, robot=robot)
        assert report["closest_approach_m"] < 0
        (label,) = oracle.label_threats(tmp_path / robot)
        assert label["avoidable"] is False, robot
        assert "collision cylinder" in label["proof"] and label["witness"] is None
    # the proof is consistent with the search: no maneuver of the family gets away
    run = tmp_path / "realistic"
    scenario = oracle._read_scenario(run)
    log = oracle._Log(run / "log.csv", 1)
    accel, latency, robot = oracle._drives(scenario, run)
    found = oracle._search(oracle._Checker(scenario), log, report["start_s"],
                           report["end_s"], [0], accel, latency, robot)
    assert found["witness"] is None and found["best_clearance_m"] < 0


def test_ideal_robot_escapes_what_a_slow_one_cannot(tmp_path, closed_forms):
    """The same ball at a base heading across its path: the ideal robot drives out of it
    at once; with 0.5 m/s^2 the base cannot have moved 3 cm before it lands on it."""
    ball = _skimmer()
    q_base = (0.0, 0.0, math.pi / 2)
    ideal = _make_run(tmp_path / "ideal", closed_forms, ball, q_base=q_base, robot="ideal")
    slow = Drives(base_acceleration=[0.5, 1.0], arm_acceleration=[1.0] * 7)
    _make_run(tmp_path / "slow", closed_forms, ball, q_base=q_base, drives=slow)
    assert ideal["closest_approach_m"] < 0
    (label,) = oracle.label_threats(tmp_path / "ideal")
    assert label["avoidable"] is True and label["robot"] == "ideal"
    replayed = _replay_witness(closed_forms, label["witness"], ball, q_base,
                               ideal["start_s"], label["window_end_s"], [math.inf] * NU,
                               [0.0] * NU)
    assert 0 < replayed < oracle.CUTOFF_M
    assert replayed == pytest.approx(label["witness"]["clearance_m"], abs=0.01)
    (label,) = oracle.label_threats(tmp_path / "slow")
    assert label["avoidable"] is False and "moved at most" in label["proof"]
    # without the true velocities in the log the proof takes the worst (full speed) and
    # proves nothing here
    _make_run(tmp_path / "slow_no_v", closed_forms, ball, q_base=q_base, drives=slow,
              true_velocity=False)
    (label,) = oracle.label_threats(tmp_path / "slow_no_v")
    assert label["avoidable"] is not False and label["initial_velocity"] == "commanded"


def test_cli_prints_the_labels_and_writes_them_into_metrics(tmp_path, closed_forms, capsys):
    _make_run(tmp_path / "run", closed_forms, _lob([2.5, 0.0, 1.0], [0.1, 0.0, 0.3], 1.5))
    before = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert main(["oracle", str(tmp_path / "run")]) == 0
    out = capsys.readouterr().out
    assert "ball" in out and "throw" in out and "avoidable" in out
    assert "1 threat(s): 1 avoidable, 0 unavoidable, 0 unknown" in out
    after = json.loads((tmp_path / "run" / "metrics.json").read_text())
    (threat,) = after["threats"]
    assert threat["avoidable"] is True and threat["oracle"]["witness"]["clearance_m"] > 0
    assert (after["threats_avoidable"], after["threats_unavoidable"],
            after["threats_unknown"]) == (1, 0, 0)
    for key, value in before.items():  # every other key as it was
        if key != "threats":
            assert after[key] == value
    assert {k: v for k, v in threat.items() if k not in ("avoidable", "oracle")} \
        == before["threats"][0]


def test_a_missing_log_is_one_line_naming_the_file(tmp_path, closed_forms, capsys):
    _make_run(tmp_path / "run", closed_forms, _skimmer())
    (tmp_path / "run" / "log.csv").unlink()
    with pytest.raises(SewbError, match="log.csv"):
        oracle.label_threats(tmp_path / "run")
    assert main(["oracle", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "log.csv" in err[0] and err[0].startswith("sewb: error:")
    assert main(["oracle", str(tmp_path / "nowhere")]) == 2
    assert "nowhere" in capsys.readouterr().err


def test_a_log_without_the_obstacle_columns_names_them(tmp_path, closed_forms):
    _make_run(tmp_path / "run", closed_forms, _skimmer(), true_velocity=False)
    log = tmp_path / "run" / "log.csv"
    lines = log.read_text().splitlines()
    log.write_text("\n".join(",".join(x.split(",")[:-3]) for x in lines) + "\n")
    with pytest.raises(SewbError, match="obs0_x"):
        oracle.label_threats(tmp_path / "run")


def test_reach_bounds_the_distance_under_the_limits():
    # from rest at 3 m/s^2 up to 1.5 m/s (0.5 s to get there, 0.375 m)
    assert oracle._reach(0.5, 0.0, 1.5, 3.0) == pytest.approx(0.375)
    assert oracle._reach(1.0, 0.0, 1.5, 3.0) == pytest.approx(0.375 + 0.75)
    assert oracle._reach(0.1, 1.0, 1.5, 3.0) == pytest.approx(0.1 + 0.015)
    assert oracle._reach(0.2, 1.0, 1.5, 3.0) == pytest.approx(0.5 / 3 + 1.5 / 36 + 1.5 / 30)
    assert oracle._reach(0.2, 0.0, 1.5, math.inf) == pytest.approx(0.3)  # ideal


def test_bench_splits_the_runs_with_a_collision_by_the_labels(tmp_path, closed_forms):
    from sewb_drake.app.bench import collision_avoidability, summarize, table_markdown

    def threat(closest, avoidable=None):
        t = {"obstacle": "ball", "closest_approach_m": closest}
        return t if avoidable is None else {**t, "avoidable": avoidable}

    assert collision_avoidability({"collisions": 0, "threats": [threat(0.2, True)]}) == {
        "colliding_threats": 0, "colliding_threats_avoidable": 0,
        "colliding_threats_unavoidable": 0, "colliding_threats_unknown": 0,
        "collision_avoidability": ""}
    cases = {
        "avoidable": [threat(-0.1, True), threat(0.3, "unknown")],
        "unavoidable": [threat(-0.1, True), threat(-0.02, False)],
        "unknown": [threat(-0.1, True), threat(-0.02, "unknown")],
    }
    for verdict, threats in cases.items():
        split = collision_avoidability({"collisions": 2, "threats": threats})
        assert split["collision_avoidability"] == verdict
    # not labelled (no oracle run), or a collision with no threat's obstacle: unknown
    assert collision_avoidability({"collisions": 1, "threats": [threat(-0.1)]})[
        "collision_avoidability"] == "unknown"
    assert collision_avoidability({"collisions": 1, "threats": [threat(0.1, True)]})[
        "collision_avoidability"] == "unknown"
    # the oracle's labels as written into a run's metrics.json
    _make_run(tmp_path / "run", closed_forms, _skimmer(), q_base=(0.0, 0.0, math.pi / 2),
              drives=Drives(base_acceleration=[0.5, 1.0], arm_acceleration=[1.0] * 7))
    metrics, _ = oracle.write_labels(tmp_path / "run")
    split = collision_avoidability(metrics)
    assert split["collision_avoidability"] == "unavoidable"
    assert split["colliding_threats"] == split["colliding_threats_unavoidable"] == 1

    def row(trial, collisions, verdict=None):
        r = {"controller": "sewb", "trial": trial, "seed": trial, "error": "",
             "success": True, "collisions": collisions, "threats_total": 1,
             "threats_passed": 1, "threats_recovered": 1}
        return r if verdict is None else {**r, "collision_avoidability": verdict}

    rows = [row(0, 0, ""), row(1, 1, "avoidable"), row(2, 2, "unavoidable"),
            row(3, 1, "unknown"), row(4, 1), row(5, 3, "avoidable")]
    s = summarize(rows)["sewb"]
    assert s["runs_with_collision"] == 5
    assert (s["collision_runs_avoidable"], s["collision_runs_unavoidable"],
            s["collision_runs_unknown"]) == (2, 1, 2)
    table = table_markdown(summarize(rows))
    assert "Runs with collision: avoidable / unavoidable / unknown |" in table
    assert "| 2 / 1 / 2 |" in table


def test_the_obstacle_track_interpolates_and_continues_one_row_at_the_ends(tmp_path,
                                                                            closed_forms):
    """The ball is in the log from its launch to its landing only: between rows it is
    interpolated, for up to one row interval beyond its first and last row continued
    along its path, and absent (NaN) farther out."""
    ball = _skimmer(launch_time=0.51)  # launched between two rows
    _make_run(tmp_path / "run", closed_forms, ball)
    log = oracle._Log(tmp_path / "run" / "log.csv", 1)
    present = np.flatnonzero(np.isfinite(log.p[0][:, 0]))
    first, last = log.t[present[0]], log.t[present[-1]]
    times = np.array([first - 0.015, (first + log.t[present[1]]) / 2, last + 0.01,
                      last + 0.03, first - 0.03])
    track = log.track(0, times)

    def parabola(t):  # the flight's path, also a little before the launch and after landing
        tau = t - ball.launch_time_s
        return (np.asarray(ball.launch_position) + np.asarray(ball.launch_velocity) * tau
                - [0.0, 0.0, 0.5 * 9.81 * tau * tau])

    for t, p in zip(times[:3], track[:3], strict=True):
        assert np.allclose(p, parabola(t), atol=3e-3), t  # within a few mm of the path
    assert np.all(np.isnan(track[3:]))
    # the proof and the search see the same true positions as the log's rows
    assert np.allclose(log.track(0, log.t[present]), log.p[0][present])


def test_a_late_reaction_loses_the_escape_a_prompt_one_has(tmp_path, closed_forms, capsys):
    """The slow lob at the standing base: reacting at once there is an escape; a robot
    that keeps standing for most of the ball's flight before it moves has none among the
    maneuvers (unknown), and the CLI prints that without touching metrics.json."""
    ball = _lob([2.5, 0.0, 1.0], [0.1, 0.0, 0.3], 1.5)
    report = _make_run(tmp_path / "run", closed_forms, ball)
    (prompt,) = oracle.label_threats(tmp_path / "run")
    assert prompt["avoidable"] is True and prompt["reaction_s"] == 0.0
    late = report["end_s"] - report["start_s"] - 0.1  # 0.1 s left to move
    (slow,) = oracle.label_threats(tmp_path / "run", reaction_s=late)
    assert slow["avoidable"] == "unknown" and slow["witness"] is None
    assert slow["reaction_s"] == late and slow["best_clearance_m"] < 0
    before = (tmp_path / "run" / "metrics.json").read_text()
    assert main(["oracle", str(tmp_path / "run"), "--reaction", f"{late:.6f}"]) == 0
    out = capsys.readouterr().out
    assert "1 threat(s): 0 avoidable, 0 unavoidable, 1 unknown reacting" in out
    assert (tmp_path / "run" / "metrics.json").read_text() == before
    for bad in ("-0.1", "nan", "soon"):
        with pytest.raises(SystemExit):
            main(["oracle", str(tmp_path / "run"), "--reaction", bad])
        assert "expected a finite time >= 0 [s]" in capsys.readouterr().err
    with pytest.raises(ValueError, match="reaction -1"):
        oracle.label_threats(tmp_path / "run", reaction_s=-1.0)


def test_jointly_an_escape_must_keep_off_every_moving_obstacle(tmp_path, closed_forms,
                                                               capsys):
    """The slow lob at the standing base, with a second ball that holds still: far off,
    the lob's label is the same jointly as alone; against the deck's side (the robot
    starts touching it), no maneuver keeps off both, so jointly the lob is unknown while
    alone it has its escape; the CLI prints that without touching metrics.json."""
    ball = _lob([2.5, 0.0, 1.0], [0.1, 0.0, 0.3], 1.5)
    _make_run(tmp_path / "far", closed_forms, ball, still=[(-6.0, 6.0, 0.5)])
    (alone,) = oracle.label_threats(tmp_path / "far")
    (both,) = oracle.label_threats(tmp_path / "far", jointly=True)
    assert alone["avoidable"] is True and both["avoidable"] is True and both["jointly"]
    assert both["witness"]["maneuver"] == "search"
    _make_run(tmp_path / "near", closed_forms, ball, still=[(0.1, 0.4, 0.2)])
    (alone,) = oracle.label_threats(tmp_path / "near")
    (both,) = oracle.label_threats(tmp_path / "near", jointly=True)
    assert alone["avoidable"] is True and alone["jointly"] is False
    assert both["avoidable"] == "unknown" and both["witness"] is None
    before = (tmp_path / "near" / "metrics.json").read_text()
    assert main(["oracle", str(tmp_path / "near"), "--jointly"]) == 0
    out = capsys.readouterr().out
    assert "1 threat(s): 0 avoidable, 0 unavoidable, 1 unknown keeping off every" in out
    assert (tmp_path / "near" / "metrics.json").read_text() == before


def test_jointly_the_run_is_its_own_witness_only_without_any_collision(tmp_path,
                                                                        closed_forms):
    """A ball passing far off: the run kept off it, and had no collision at all, so
    jointly too it is its own witness; the same run marked with a collision elsewhere
    is searched instead."""
    ball = _lob([3.0, 3.0, 1.2], [3.0, 1.5, 0.5], 1.5)
    _make_run(tmp_path / "run", closed_forms, ball)
    (label,) = oracle.label_threats(tmp_path / "run", jointly=True)
    assert label["witness"]["maneuver"] == "the run itself"
    path = tmp_path / "run" / "metrics.json"
    metrics = json.loads(path.read_text())
    metrics["collision_free"] = False
    path.write_text(json.dumps(metrics))
    (label,) = oracle.label_threats(tmp_path / "run", jointly=True)
    assert label["witness"]["maneuver"] == "search" and label["avoidable"] is True
