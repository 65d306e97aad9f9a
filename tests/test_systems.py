"""Tests of the Drake systems: the station's and the controller's ports, the handling of
non-finite or out-of-range inputs, the velocity bounds in closed loop and determinism."""

import dataclasses as dc
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import PortDataType

from sewb_drake.app.run import simulate
from sewb_drake.control.sewb import Fallback
from sewb_drake.diagram import controller as controller_module
from sewb_drake.diagram.controller import MakeController
from sewb_drake.diagram.systems import STATUS, STATUS_FIELDS, SewbController
from sewb_drake.model.robot import (
    ARM_Q_LOWER,
    ARM_Q_UPPER,
    NQ,
    NU,
    RobotLimits,
    input_map,
    integrate,
)
from sewb_drake.scene.scenario import draw_start_pose, load_scenario
from sewb_drake.sim import station as station_module
from sewb_drake.sim.monitor import RunMonitor
from sewb_drake.sim.station import KinematicRobot, MakeStation

ROOT = Path(__file__).resolve().parent.parent
SCENARIO_FILES = sorted((ROOT / "diagrams").glob("*.yaml"))
EXP1 = ROOT / "diagrams" / "exp1_dynamic.yaml"
ABSTRACT = None  # marks an abstract-valued port in the expected-port tables below
PREDICTOR_COUNTERS = ("accepted", "rejected_nonfinite", "rejected_jump", "dropped")
ROBOT_REJECTED, ROBOT_SATURATED = 0, 1  # in KinematicRobot.counters


def _documented_ports(doc: str) -> dict:
    """The ``.. pydrake_system::`` block of a docstring, parsed."""
    match = re.search(r"\.\. pydrake_system::\n\n((?:[ \t]+\S.*\n?)+)", doc)
    assert match is not None, "no pydrake_system block"
    return yaml.safe_load(_dedent(match.group(1)))


def _dedent(text: str) -> str:
    lines = text.splitlines()
    indent = min(len(x) - len(x.lstrip()) for x in lines if x.strip())
    return "\n".join(x[indent:] for x in lines)


def _ports(system, kind: str) -> dict:
    """name -> size (None for abstract-valued ports) of a system's input or output ports."""
    n = system.num_input_ports() if kind == "in" else system.num_output_ports()
    get = system.get_input_port if kind == "in" else system.get_output_port
    out = {}
    for i in range(n):
        port = get(i)
        vector = port.get_data_type() == PortDataType.kVectorValued
        out[port.get_name()] = port.size() if vector else ABSTRACT
    return out


def _check_ports(actual: dict, expected: dict) -> None:
    for name, size in expected.items():
        assert name in actual, f"port {name} missing; have {sorted(actual)}"
        assert actual[name] == size, f"port {name}: size {actual[name]}, expected {size}"


# ------------------------------------------------------------------------------ ports
@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda p: p.name)
def test_station_ports(path):
    scenario = load_scenario(path)
    n = len(scenario.obstacles)
    diagram, truth = MakeStation(scenario)
    assert truth is not None and truth.num_spheres == n
    _check_ports(_ports(diagram, "in"), {"mm.velocity_commanded": NU})
    assert diagram.num_input_ports() == 1
    _check_ports(_ports(diagram, "out"), {
        "mm.state_measured": 2 * NQ,
        "obstacles.measured": 3 * n,
        "truth.query": ABSTRACT,
        "truth.obstacle_position": 3 * n,
        "truth.obstacle_velocity": 3 * n,
    })


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda p: p.name)
def test_controller_ports(path):
    scenario = load_scenario(path)
    n = len(scenario.obstacles)
    parts = MakeController(scenario)
    inputs = _ports(parts.diagram, "in")
    assert inputs == {"mm.state_measured": 2 * NQ, "obstacles.measured": 3 * n}
    _check_ports(_ports(parts.diagram, "out"), {
        "mm.velocity_commanded": NU,
        "sewb.status": len(STATUS_FIELDS),
        "task.target": 3,
        "task.index": 1,
        "nominal.velocity": NU,
        "obstacles.position_estimated": 3 * n,
        "obstacles.position_predicted": 3 * n,
        "obstacles.valid": n,
        "predictor.status": len(PREDICTOR_COUNTERS),
    })
    assert parts.predictor.num_obstacles == n
    assert isinstance(parts.sewb, SewbController)


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda p: p.name)
def test_sewb_leaf_system_ports_match_its_docstring(path):
    scenario = load_scenario(path)
    n = len(scenario.obstacles)
    sewb = MakeController(scenario).sewb
    doc = _documented_ports(SewbController.__doc__)
    inputs, outputs = _ports(sewb, "in"), _ports(sewb, "out")
    assert list(inputs) == doc["input_ports"]
    assert list(outputs) == doc["output_ports"]
    assert inputs == {
        "mm.state_measured": 2 * NQ,
        "model.query": ABSTRACT,
        "nominal.command": NU + 1,
        "task.target": 3,
        "obstacles.estimate": 9 * n,
    }
    assert outputs == {"mm.velocity_commanded": NU, "sewb.status": len(STATUS_FIELDS)}


@pytest.mark.parametrize("module, make", [
    (station_module, lambda s: MakeStation(s)[0]),
    (controller_module, lambda s: MakeController(s).diagram),
], ids=["station", "controller"])
def test_documented_diagram_ports_exist(module, make):
    diagram = make(load_scenario(EXP1))
    doc = _documented_ports(module.__doc__)
    assert set(doc["input_ports"]) == set(_ports(diagram, "in"))
    assert set(doc["output_ports"]) <= set(_ports(diagram, "out"))


def test_status_fields_are_unique_and_indexed():
    assert len(set(STATUS_FIELDS)) == len(STATUS_FIELDS)
    assert all(STATUS_FIELDS[i] == name for name, i in STATUS.items())
    assert "bad_inputs" in STATUS and "fallback" in STATUS


# ----------------------------------------------------------------- non-finite inputs
@pytest.fixture(scope="module")
def exp1():
    return load_scenario(EXP1)


@pytest.fixture(scope="module")
def limits(exp1):
    return RobotLimits.from_config(exp1.robot)


def _good_state(scenario) -> np.ndarray:
    return np.concatenate([draw_start_pose(scenario), np.zeros(NQ)])


def _good_obstacles(scenario) -> np.ndarray:
    """The spheres' true positions at t = 0 (a measurement without noise)."""
    return np.concatenate([o.motion.position_at(0.0) for o in scenario.obstacles])


class ControllerRig:
    """The controller diagram alone with fixed inputs."""

    def __init__(self, scenario, state, obstacles):
        self.parts = MakeController(scenario)
        self.diagram = self.parts.diagram
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        self.set_inputs(state, obstacles)
        self.simulator.Initialize()

    def set_inputs(self, state=None, obstacles=None):
        if state is not None:
            self.diagram.GetInputPort("mm.state_measured").FixValue(self.context, state)
        if obstacles is not None:
            self.diagram.GetInputPort("obstacles.measured").FixValue(self.context, obstacles)

    def advance(self, t):
        self.simulator.AdvanceTo(t)

    def out(self, name):
        return np.array(self.diagram.GetOutputPort(name).Eval(self.context))

    @property
    def u(self):
        return self.out("mm.velocity_commanded")

    @property
    def status(self):
        return self.out("sewb.status")

    @property
    def predictor(self):
        return dict(zip(PREDICTOR_COUNTERS, self.out("predictor.status"), strict=True))


def test_controller_with_good_inputs_commands_motion(exp1, limits):
    # The reference for the tests below: with finite inputs the robot is driven.
    rig = ControllerRig(exp1, _good_state(exp1), _good_obstacles(exp1))
    rig.advance(0.1)
    u = rig.u
    assert np.all(np.isfinite(u))
    assert np.linalg.norm(u) > 0.1
    assert np.all(np.abs(u) <= limits.u_max * (1 + 1e-9))
    assert rig.status[STATUS["bad_inputs"]] == 0
    assert rig.predictor["accepted"] > 0 and rig.predictor["rejected_nonfinite"] == 0
    assert np.all(rig.out("obstacles.valid") == 1.0)


@pytest.mark.parametrize("index", [0, 2, 3, 9], ids=["x", "phi", "q1", "q7"])
def test_nan_state_gives_zero_command_and_counts_bad_inputs(exp1, index):
    state = _good_state(exp1)
    state[index] = np.nan
    rig = ControllerRig(exp1, state, _good_obstacles(exp1))
    rig.advance(0.05)
    bad_1 = rig.status[STATUS["bad_inputs"]]
    assert np.array_equal(rig.u, np.zeros(NU))
    rig.advance(0.1)
    bad_2 = rig.status[STATUS["bad_inputs"]]
    assert np.array_equal(rig.u, np.zeros(NU))
    assert 0 < bad_1 < bad_2
    # one count per control tick (500 Hz): about 50 in 0.1 s
    assert abs(bad_2 - 0.1 * exp1.controller.rate_hz) <= 1
    assert rig.status[STATUS["fallback"]] == Fallback.STOP
    assert np.all(np.isfinite(rig.status))
    assert np.all(np.isfinite(rig.out("nominal.velocity")))


def test_controller_recovers_after_nan_state(exp1):
    good = _good_state(exp1)
    bad = good.copy()
    bad[:NQ] = np.nan
    rig = ControllerRig(exp1, bad, _good_obstacles(exp1))
    rig.advance(0.05)
    assert np.array_equal(rig.u, np.zeros(NU))
    count = rig.status[STATUS["bad_inputs"]]
    rig.set_inputs(state=good)
    rig.advance(0.1)
    assert rig.status[STATUS["bad_inputs"]] == count  # no more bad ticks
    assert np.linalg.norm(rig.u) > 0.1
    assert rig.status[STATUS["fallback"]] == Fallback.NONE


def test_all_nan_obstacles_are_no_measurement(exp1, limits):
    n = len(exp1.obstacles)
    rig = ControllerRig(exp1, _good_state(exp1), np.full(3 * n, np.nan))
    rig.advance(0.1)
    u = rig.u
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= limits.u_max * (1 + 1e-9))
    assert rig.status[STATUS["bad_inputs"]] == 0
    # entirely NaN rows mean "not seen": neither accepted nor rejected
    assert rig.predictor["accepted"] == 0 and rig.predictor["rejected_nonfinite"] == 0
    for name in ("obstacles.position_estimated", "obstacles.position_predicted"):
        assert np.all(np.isfinite(rig.out(name)))
    assert np.all(rig.out("obstacles.valid") == 0.0)


@pytest.mark.parametrize("bad", [
    (0, 1, np.nan),  # sphere 0, y only NaN
    (0, 2, np.inf),
    (1, 0, -np.inf),
    (1, None, np.inf),  # the whole row inf
], ids=["partly_nan", "inf", "minus_inf", "row_inf"])
def test_non_finite_obstacle_rows_are_rejected_and_counted(exp1, limits, bad):
    sphere, axis, value = bad
    n = len(exp1.obstacles)
    good = _good_obstacles(exp1)
    meas = good.copy()
    if axis is None:
        meas[3 * sphere:3 * sphere + 3] = value
    else:
        meas[3 * sphere + axis] = value
    rig = ControllerRig(exp1, _good_state(exp1), meas)
    rig.advance(0.1)
    updates = round(0.1 * exp1.predictor.rate_hz)  # the predictor runs at t = 0, 0.01, ...
    counts = rig.predictor
    assert abs(counts["rejected_nonfinite"] - updates) <= 1
    assert abs(counts["accepted"] - (n - 1) * updates) <= n - 1  # the other spheres
    est = rig.out("obstacles.position_estimated").reshape(n, 3)
    assert np.all(np.isfinite(est))
    assert np.all(np.isfinite(rig.out("obstacles.position_predicted")))
    valid = rig.out("obstacles.valid")
    assert valid[sphere] == 0.0
    others = [k for k in range(n) if k != sphere]
    assert np.all(valid[others] == 1.0)
    assert np.allclose(est[others], good.reshape(n, 3)[others], atol=1e-6)
    u = rig.u
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= limits.u_max * (1 + 1e-9))
    assert rig.status[STATUS["bad_inputs"]] == 0


def test_non_finite_row_after_tracking_keeps_the_estimate(exp1):
    n = len(exp1.obstacles)
    good = _good_obstacles(exp1)
    rig = ControllerRig(exp1, _good_state(exp1), good)
    rig.advance(0.05)
    before = rig.predictor
    meas = good.copy()
    meas[0] = np.nan  # sphere 0 partly NaN
    rig.set_inputs(obstacles=meas)
    rig.advance(0.1)
    after = rig.predictor
    assert after["rejected_nonfinite"] - before["rejected_nonfinite"] >= 4
    est = rig.out("obstacles.position_estimated").reshape(n, 3)
    assert np.all(np.isfinite(est))
    # not stale yet (stale_after_s = 0.3 s): the track goes on from the last estimate
    assert rig.out("obstacles.valid")[0] == 1.0
    assert np.linalg.norm(est[0] - good[:3]) < 0.05


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("case", ["base_far", "joints_above", "joints_below", "huge"])
def test_state_far_outside_limits_gives_a_bounded_command(exp1, limits, case):
    state = _good_state(exp1)
    if case == "base_far":
        state[:3] = [1e6, -1e6, 1e3]
    elif case == "joints_above":
        state[3:NQ] = ARM_Q_UPPER + 5.0
    elif case == "joints_below":
        state[3:NQ] = ARM_Q_LOWER - 5.0
    else:
        state[:NQ] = 1e300
    rig = ControllerRig(exp1, state, _good_obstacles(exp1))
    rig.advance(0.05)
    u = rig.u
    assert np.all(np.isfinite(u))
    assert np.all(np.abs(u) <= limits.u_max * (1 + 1e-9))
    assert np.all(np.isfinite(rig.status))
    if case in ("base_far", "huge"):  # implausible: refused at every tick, the robot held
        assert not u.any() and rig.status[STATUS["fallback"]] == Fallback.STOP
        assert rig.status[STATUS["bad_inputs"]] == 25  # 500 Hz for 0.05 s
    else:  # a real, if wild, state: every joint is driven back towards its range
        assert rig.status[STATUS["bad_inputs"]] == 0
        toward = -1.0 if case == "joints_above" else 1.0
        assert np.all(np.sign(u[2:]) == toward), u[2:]


# ------------------------------------------------------------------- the sim robot
def _robot_run(q0, u, limits, t=0.1, dt=0.002):
    robot = KinematicRobot(q0=q0, limits=limits, time_step=dt)
    simulator = Simulator(robot)
    context = simulator.get_mutable_context()
    robot.GetInputPort("mm.velocity_commanded").FixValue(context, u)
    simulator.AdvanceTo(t)
    counts = robot.counters(context)
    y = np.array(robot.GetOutputPort("truth.state").Eval(context))
    return counts, y


@pytest.mark.parametrize("u", [
    np.full(NU, np.nan),
    np.r_[np.nan, np.zeros(NU - 1)],
    np.r_[np.zeros(NU - 1), np.inf],
    np.full(NU, -np.inf),
], ids=["all_nan", "v_nan", "q7_inf", "all_minus_inf"])
def test_robot_rejects_non_finite_command(exp1, limits, u):
    q0 = draw_start_pose(exp1)
    x, y = _robot_run(q0, u, limits)
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(y))
    assert np.allclose(y[:NQ], q0)  # the command was replaced by zero
    assert np.allclose(y[NQ:], 0.0)
    assert x[ROBOT_REJECTED] == pytest.approx(0.1 / 0.002, abs=1)
    assert x[ROBOT_SATURATED] == 0


@pytest.mark.parametrize("scale", [1e300, -1e308, 10.0])
def test_robot_saturates_command_beyond_limits(exp1, limits, scale):
    q0 = draw_start_pose(exp1)
    t = 0.1
    x, y = _robot_run(q0, np.full(NU, scale), limits, t=t)
    assert np.all(np.isfinite(x))
    assert x[ROBOT_REJECTED] == 0
    assert x[ROBOT_SATURATED] == pytest.approx(t / 0.002, abs=1)
    moved = np.linalg.norm(y[:2] - q0[:2])
    assert moved <= limits.u_max[0] * t * (1 + 1e-6) + 1e-9
    assert moved > 0.5 * limits.u_max[0] * t
    assert np.all(np.abs(y[NQ:NQ + 2]) <= limits.u_max[0] * (1 + 1e-9))
    assert abs(y[2] - q0[2]) == pytest.approx(limits.u_max[1] * t, rel=1e-6)
    assert np.all(y[3:NQ] >= ARM_Q_LOWER - 1e-12) and np.all(y[3:NQ] <= ARM_Q_UPPER + 1e-12)


def test_robot_started_outside_joint_limits_stays_finite_and_inside(exp1, limits):
    q0 = draw_start_pose(exp1)
    q0[3:] = ARM_Q_UPPER + 10.0
    _, y = _robot_run(q0, np.full(NU, 1.0), limits)
    assert np.all(np.isfinite(y))
    assert np.all(y[3:NQ] <= ARM_Q_UPPER + 1e-12)
    assert np.all(y[3:NQ] >= ARM_Q_LOWER - 1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_robot_step_is_the_unicycle_arc_and_n_of_phi(limits, seed):
    """One step of the sim robot, within the limits: q(t + dt) is robot.integrate's (the
    exact arc, the same bits) and the base's v is N(phi(t)) u; the joints' v is their
    displacement over dt."""
    rng = np.random.default_rng(seed)
    q0 = np.r_[rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi),
               rng.uniform(ARM_Q_LOWER + 0.1, ARM_Q_UPPER - 0.1)]
    u = rng.uniform(-0.9, 0.9, NU) * limits.u_max
    if seed == 0:
        u[1] = 0.0  # the straight line
    x, y = _robot_run(q0, u, limits, t=0.002)
    q1 = integrate(q0, u, 0.002, limits)
    assert np.array_equal(y[:NQ], q1)
    np.testing.assert_array_equal(y[NQ:NQ + 3], (input_map(q0[2]) @ u)[:3])
    np.testing.assert_allclose(y[NQ + 3:], u[2:], rtol=1e-9)
    assert x[ROBOT_REJECTED] == 0 and x[ROBOT_SATURATED] == 0


def test_station_nan_command_keeps_state_finite(exp1):
    diagram, _ = MakeStation(exp1)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.GetInputPort("mm.velocity_commanded").FixValue(context, np.full(NU, np.nan))
    simulator.AdvanceTo(0.1)
    y = np.array(diagram.GetOutputPort("mm.state_measured").Eval(context))
    assert np.all(np.isfinite(y))
    assert np.allclose(y[:NQ], draw_start_pose(exp1))
    robot = diagram.GetSubsystemByName("robot")
    x = robot.counters(robot.GetMyContextFromRoot(context))
    assert x[ROBOT_REJECTED] > 0
    # the sensor keeps measuring the spheres
    meas = np.array(diagram.GetOutputPort("obstacles.measured").Eval(context))
    assert meas.shape == (3 * len(exp1.obstacles),) and np.all(np.isfinite(meas))


# ------------------------------------------------------------- closed loop, determinism
def test_command_respects_velocity_bounds_in_closed_loop(exp1, limits):
    # one log row per control tick, so that every command is checked
    scenario = dc.replace(exp1, log_rate_hz=exp1.controller.rate_hz)
    assembled, metrics = simulate(scenario, duration_s=2.0)
    cols = RunMonitor.columns(len(scenario.obstacles))
    rows = np.array(assembled.monitor.record.rows)
    assert len(rows) >= 0.9 * 2.0 * scenario.controller.rate_hz
    u = rows[:, [cols.index(f"u{i}") for i in range(NU)]]
    assert np.all(np.isfinite(u))
    assert np.all(np.abs(u) <= limits.u_max * (1 + 1e-9))
    assert np.abs(u).max() > 0.1  # it did move
    assert metrics["bad_inputs"] == 0


def _rows(scenario, duration_s):
    assembled, _ = simulate(scenario, duration_s=duration_s)
    return assembled.monitor.record.rows


def test_same_seed_gives_identical_logs(exp1):
    a = _rows(exp1, 1.5)
    b = _rows(exp1, 1.5)
    assert len(a) >= 70
    assert np.array_equal(np.array(a), np.array(b), equal_nan=True)  # NaN: no track yet


def test_different_seed_gives_a_different_start(exp1):
    other = dc.replace(exp1, random_seed=exp1.random_seed + 5)
    a, b = draw_start_pose(exp1), draw_start_pose(other)
    assert not np.allclose(a[:3], b[:3])
    rows = _rows(other, 0.1)
    cols = RunMonitor.columns(len(other.obstacles))
    q_logged = np.array(rows[0])[[cols.index(f"q{i}") for i in range(3)]]
    assert np.allclose(q_logged, b[:3])
    s = exp1.start
    assert s.x_range[0] <= b[0] <= s.x_range[1] and s.y_range[0] <= b[1] <= s.y_range[1]


def test_fallback_ticks_are_counted_by_kind():
    """Every tick with a fallback lands under its kind's name in metrics.json."""
    from sewb_drake.app.run import simulate
    from sewb_drake.control.sewb import Fallback
    from sewb_drake.scene.scenario import load_scenario, with_controller

    scenario = with_controller(load_scenario(ROOT / "diagrams" / "exp1_dynamic.yaml"), "sewb")
    _, m = simulate(scenario, duration_s=2.0)  # the first fallbacks come at about 1.4 s
    assert m["fallbacks"] > 0
    assert set(m["fallback_ticks"]) <= {f.name.lower() for f in Fallback if f}
    assert all(isinstance(v, int) and v > 0 for v in m["fallback_ticks"].values())
    assert sum(m["fallback_ticks"].values()) == m["fallbacks"]


_NO_COMPILE_IN_A_RUN = """
import importlib, pkgutil, sys
import numba
import sewb_drake
from sewb_drake.app.run import build_diagram, simulate
from sewb_drake.scene.scenario import load_scenario, with_controller

def dispatchers():
    out = {}
    for info in pkgutil.iter_modules(sewb_drake.__path__):
        module = importlib.import_module("sewb_drake." + info.name)
        for name, value in vars(module).items():
            if isinstance(value, numba.core.registry.CPUDispatcher):
                out[module.__name__ + "." + name] = value
    return out

scenario = with_controller(load_scenario(sys.argv[1]), "sewb")
assembled = build_diagram(scenario)
before = {k: len(v.signatures) for k, v in dispatchers().items()}
simulate(scenario, assembled=assembled, duration_s=float(sys.argv[2]))
grew = sorted(k for k, v in dispatchers().items() if len(v.signatures) != before.get(k, 0))
print("compiled in the run:", grew)
sys.exit(1 if grew else 0)
"""


def test_no_compiled_loop_compiles_during_a_run():
    """Every compiled loop gets its one specialization (compiled, or loaded from numba's
    cache, a stall of milliseconds to seconds) when the controller is built, not in a
    control tick: in a fresh process, 1.5 s of Exp 1 (the arm's ACI on from 1.1 s, the
    fallback from 1.4 s) adds none."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", _NO_COMPILE_IN_A_RUN, str(EXP1), "1.5"],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr[-2000:]
