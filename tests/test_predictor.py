"""Tests of sewb_drake.model.predictor (constant-acceleration obstacle predictor)."""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from sewb_drake.model.predictor import (
    FILTER_STATE_SIZE,
    INVALID_POSITION,
    MAX_SCHEDULED_UPDATES,
    TRACK_STATE_SIZE,
    VERDICTS,
    ConstantAccelerationFilter,
    ObstaclePredictor,
    PredictorConfig,
    gain_schedule,
)

G = np.array([0.0, 0.0, -9.81])
OUTPUT_NAMES = (
    "obstacles.position_estimated",
    "obstacles.velocity_estimated",
    "obstacles.position_predicted",
    "obstacles.valid",
    "obstacles.estimate",
    "predictor.status",
)


# --------------------------------------------------------------------------- filter
def test_the_filters_3x3_inverse_is_lapacks():
    from sewb_drake.model.predictor import inverse_3x3

    rng = np.random.default_rng(0)
    for _ in range(200):
        M = rng.normal(size=(3, 3))
        S = M @ M.T + 1e-3 * np.eye(3)  # an innovation covariance: positive definite
        np.testing.assert_allclose(inverse_3x3(S), np.linalg.inv(S), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(inverse_3x3(M), np.linalg.inv(M), rtol=1e-7, atol=1e-9)
    assert ConstantAccelerationFilter(PredictorConfig()).kalman_filter.inv is inverse_3x3


def _ballistic(p0, v0):
    return lambda t: p0 + v0 * t + 0.5 * G * t * t


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_filter_ballistic_accuracy(seed):
    # A ballistic object has zero jerk: use a process noise suited to it (see
    # test_filter_default_process_noise_tradeoff for the default).
    cfg = PredictorConfig(process_noise=1.0)
    f = ConstantAccelerationFilter(cfg)
    rng = np.random.default_rng(seed)
    p0 = np.array([0.5, -0.3, 1.0])
    v0 = np.array([1.0, 0.5, 3.0])
    true = _ballistic(p0, v0)
    verdicts = []
    t = 0.0
    for k in range(51):  # 0 .. 0.5 s at 100 Hz
        t = k * f.dt
        verdicts.append(f.step(true(t) + rng.normal(0.0, 0.005, 3)))
    assert verdicts[0] == "initialized"
    assert all(v == "accepted" for v in verdicts[1:])
    assert np.linalg.norm(f.velocity - (v0 + G * t)) < 0.2
    assert abs(f.acceleration[2] - (-9.81)) < 2.0
    assert np.linalg.norm(f.predict_position(0.25) - true(t + 0.25)) < 0.05
    assert f.position.shape == f.velocity.shape == f.acceleration.shape == (3,)


def test_filter_default_process_noise_tradeoff():
    # The default (agile targets) is noisier on a ballistic trajectory than a tuned
    # one, but still tracks it; lower process noise must give lower prediction error.
    p0 = np.array([0.0, 0.0, 1.0])
    v0 = np.array([2.0, 0.0, 3.0])
    true = _ballistic(p0, v0)
    errors = {}
    for q in (1.0, 50.0):
        errs = []
        for seed in range(20):
            rng = np.random.default_rng(100 + seed)
            f = ConstantAccelerationFilter(PredictorConfig(process_noise=q))
            for k in range(51):
                f.step(true(k * f.dt) + rng.normal(0.0, 0.005, 3))
            errs.append(np.linalg.norm(f.predict_position(0.25) - true(0.75)))
        errors[q] = float(np.mean(errs))
    assert errors[1.0] < errors[50.0]
    assert errors[50.0] < 0.12


def test_filter_exact_on_noiseless_constant_acceleration():
    f = ConstantAccelerationFilter(PredictorConfig())
    true = _ballistic(np.array([1.0, 2.0, 3.0]), np.array([-1.0, 0.0, 4.0]))
    for k in range(200):
        f.step(true(k * f.dt))
    t = 199 * f.dt
    np.testing.assert_allclose(f.position, true(t), atol=1e-4)
    np.testing.assert_allclose(f.acceleration, G, atol=1e-2)
    np.testing.assert_allclose(f.predict_position(0.25), true(t + 0.25), atol=1e-3)


def test_filter_model_matrices():
    cfg = PredictorConfig(rate_hz=50.0, measurement_noise_m=0.01, process_noise=2.0)
    f = ConstantAccelerationFilter(cfg)
    kf = f.kalman_filter
    dt = 0.02
    assert f.dt == pytest.approx(dt)
    # F maps [p, v, a] (3 each) with the CA model.
    x = np.arange(1.0, 10.0)
    fx = kf.F @ x
    np.testing.assert_allclose(fx[0:3], x[0:3] + dt * x[3:6] + 0.5 * dt * dt * x[6:9])
    np.testing.assert_allclose(fx[3:6], x[3:6] + dt * x[6:9])
    np.testing.assert_allclose(fx[6:9], x[6:9])
    np.testing.assert_allclose(kf.H @ x, x[0:3])
    np.testing.assert_allclose(kf.R, 1e-4 * np.eye(3))
    # Exact white-jerk discretization: Q_aa = q dt, Q_pp = q dt^5 / 20.
    assert kf.Q[6, 6] == pytest.approx(2.0 * dt)
    assert kf.Q[0, 0] == pytest.approx(2.0 * dt**5 / 20.0)
    assert kf.Q[0, 1] == 0.0


def test_filter_reset_initial_covariance():
    f = ConstantAccelerationFilter(PredictorConfig())
    assert not f.initialized
    f.reset(np.array([1.0, 2.0, 3.0]))
    assert f.initialized
    np.testing.assert_array_equal(f.position, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(f.velocity, np.zeros(3))
    np.testing.assert_array_equal(f.acceleration, np.zeros(3))
    p = np.diag(f.covariance)
    assert np.all(p[3:9] > 100.0 * p[0:3].max())
    with pytest.raises(ValueError, match="reset"):
        f.reset(np.array([np.nan, 0.0, 0.0]))


def test_filter_uninitialized_verdicts():
    f = ConstantAccelerationFilter(PredictorConfig())
    assert f.step(None) == "no_measurement"
    assert f.step(np.array([np.inf, 0.0, 0.0])) == "rejected_nonfinite"
    assert not f.initialized
    assert f.step(np.array([0.1, 0.2, 0.3])) == "initialized"
    assert set(VERDICTS) == {
        "accepted",
        "no_measurement",
        "rejected_nonfinite",
        "rejected_jump",
        "initialized",
    }


def _converged_cv_filter():
    v = np.array([1.0, 0.0, 0.0])
    f = ConstantAccelerationFilter(PredictorConfig())
    for k in range(100):
        assert f.step(v * k * f.dt) in ("initialized", "accepted")
    return f, v


@pytest.mark.parametrize(
    "bad", [[np.nan, 0.0, 0.0], [np.inf, 0.0, 0.0], [0.0, -np.inf, 0.0], [np.nan] * 3]
)
def test_filter_rejects_nonfinite_and_predicts(bad):
    f, v = _converged_cv_filter()
    p_before = f.position
    assert f.step(np.array(bad)) == "rejected_nonfinite"
    assert np.all(np.isfinite(f.get_state()))
    # Continued by prediction: moved by about v * dt.
    np.testing.assert_allclose(f.position, p_before + v * f.dt, atol=1e-3)
    assert f.step(None) == "no_measurement"
    np.testing.assert_allclose(f.position, p_before + 2 * v * f.dt, atol=1e-3)
    # And accepts a good measurement afterwards.
    assert f.step(v * 102 * f.dt) == "accepted"


def test_filter_rejects_jump():
    f, v = _converged_cv_filter()
    z_ok = v * 100 * f.dt
    assert f.step(z_ok + np.array([0.0, 0.0, 1.0])) == "rejected_jump"
    # The rejected measurement did not pull the estimate.
    np.testing.assert_allclose(f.position, z_ok, atol=1e-3)
    assert f.step(v * 101 * f.dt + np.array([0.0, 0.3, 0.0])) == "accepted"  # within gate


def test_filter_state_round_trip():
    cfg = PredictorConfig()
    rng = np.random.default_rng(7)
    a = ConstantAccelerationFilter(cfg)
    true = _ballistic(np.array([0.0, 0.0, 1.0]), np.array([1.0, 1.0, 2.0]))
    for k in range(20):
        a.step(true(k * a.dt) + rng.normal(0.0, 0.005, 3))
    s = a.get_state()
    assert s.shape == (FILTER_STATE_SIZE,) == (119,)
    np.testing.assert_array_equal(s[0:3], a.position)
    np.testing.assert_array_equal(s[9:90].reshape(9, 9), a.covariance)
    assert s[90] == 0.0 and s[91] == 19  # not steady, on the gain schedule: 19 updates
    np.testing.assert_array_equal(s[92:].reshape(9, 3), a.kalman_filter.K)
    b = ConstantAccelerationFilter(cfg)
    b.set_state(s.copy())
    assert b.initialized
    np.testing.assert_array_equal(b.get_state(), s)
    for k in range(20, 200):  # through the switch to the steady state
        z = true(k * a.dt) + rng.normal(0.0, 0.005, 3)
        assert a.step(z) == b.step(z)
        np.testing.assert_array_equal(a.get_state(), b.get_state())
        if k % 37 == 0:  # a restored steady filter goes on as the original
            b = ConstantAccelerationFilter(cfg)
            b.set_state(a.get_state())
    assert a.steady and b.steady
    np.testing.assert_array_equal(a.predict_position(0.25), b.predict_position(0.25))
    out = np.zeros(FILTER_STATE_SIZE)
    assert a.get_state(out=out) is out
    with pytest.raises(ValueError, match="119"):
        b.set_state(np.zeros(89))


def _full_filter(cfg: PredictorConfig) -> ConstantAccelerationFilter:
    return ConstantAccelerationFilter(dataclasses.replace(cfg, steady_state=False))


def test_on_its_gain_schedule_the_filter_is_the_full_filter_to_the_bit():
    """The schedule's updates (x only, with precomputed K and P) give the full filter's x,
    P and K bit for bit, until the schedule ends in the steady state."""
    cfg = PredictorConfig()
    schedule = gain_schedule(cfg)
    assert schedule.converged and 50 < len(schedule.K) < 300
    rng = np.random.default_rng(11)
    fast, full = ConstantAccelerationFilter(cfg), _full_filter(cfg)
    true = _ballistic(np.array([0.5, 0.0, 1.0]), np.array([1.5, -2.0, 4.0]))
    for k in range(len(schedule.K) + 1):  # the initialization, then every scheduled update
        z = true(k * fast.dt) + rng.normal(0.0, 0.005, 3)
        assert fast.step(z) == full.step(z)
        assert fast.scheduled and not full.scheduled
        np.testing.assert_array_equal(fast.get_state()[:90], full.get_state()[:90])
        np.testing.assert_array_equal(fast.kalman_filter.K, full.kalman_filter.K)
    assert fast.steady  # the schedule's last K from now on
    assert not full.steady  # (the full filter never goes steady)


def test_filter_goes_steady_and_stays_the_full_filter_to_the_bit():
    """Once P is a fixed point of the update the filter skips P's update; its state stays
    the full filter's, bit for bit, and it is steady within 3 s of updates."""
    cfg = PredictorConfig()
    rng = np.random.default_rng(3)
    steady, full = ConstantAccelerationFilter(cfg), _full_filter(cfg)
    true = _ballistic(np.array([0.0, 0.0, 1.0]), np.array([2.0, -1.0, 3.0]))
    went_steady = None
    for k in range(600):
        z = true(k * steady.dt) + rng.normal(0.0, 0.005, 3)
        assert steady.step(z) == full.step(z)
        assert not full.steady
        if steady.steady and went_steady is None:
            went_steady = k
        np.testing.assert_array_equal(steady.get_state()[:90], full.get_state()[:90])
        np.testing.assert_array_equal(steady.kalman_filter.K, full.kalman_filter.K)
    assert went_steady is not None and went_steady * steady.dt < 3.0, went_steady


def test_with_a_tolerance_the_filter_goes_steady_sooner_and_close():
    """steady_state_tol > 0: steady once K changes by at most that, relative; the estimate
    stays within 1e-9 m of the full filter's."""
    cfg = PredictorConfig(steady_state_tol=1e-12)
    assert len(gain_schedule(cfg).K) < len(gain_schedule(PredictorConfig()).K)
    rng = np.random.default_rng(3)
    steady, full = ConstantAccelerationFilter(cfg), _full_filter(cfg)
    for k in range(400):
        z = np.array([0.02 * k, 0.5, 1.0]) + rng.normal(0.0, 0.005, 3)
        steady.step(z), full.step(z)
        np.testing.assert_allclose(steady.position, full.position, rtol=0, atol=1e-9)
    assert steady.steady


@pytest.mark.parametrize("gap", ["missing", "nonfinite", "jump"])
def test_a_period_without_an_update_leaves_the_steady_state(gap):
    """A missing, non-finite or gated-out measurement: the full prediction from the
    steady P, then the full filter until P is a fixed point again: bit for bit the full
    filter's throughout."""
    cfg = PredictorConfig()
    rng = np.random.default_rng(5)
    steady, full = ConstantAccelerationFilter(cfg), _full_filter(cfg)
    true = _ballistic(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.5, 2.0]))
    for k in range(300):
        z = true(k * steady.dt) + rng.normal(0.0, 0.005, 3)
        steady.step(z), full.step(z)
    assert steady.steady
    bad = {"missing": None, "nonfinite": np.array([np.nan, 0.0, np.inf]),
           "jump": true(300 * steady.dt) + np.array([2.0, 0.0, 0.0])}[gap]
    verdict = steady.step(bad)
    assert verdict == full.step(bad) == {"missing": "no_measurement",
                                         "nonfinite": "rejected_nonfinite",
                                         "jump": "rejected_jump"}[gap]
    assert not steady.steady
    np.testing.assert_array_equal(steady.get_state()[:90], full.get_state()[:90])
    for k in range(301, 800):
        z = true(k * steady.dt) + rng.normal(0.0, 0.005, 3)
        steady.step(z), full.step(z)
        np.testing.assert_array_equal(steady.get_state()[:90], full.get_state()[:90])
    assert steady.steady


def test_a_gap_on_the_schedule_goes_on_as_the_full_filter_to_the_bit():
    """A missed period at update 30: the schedule's P is the full filter's, so after the
    full prediction the two filters go on with the same numbers."""
    cfg = PredictorConfig()
    fast, full = ConstantAccelerationFilter(cfg), _full_filter(cfg)
    rng = np.random.default_rng(2)
    for k in range(90):
        z = None if k == 30 else np.array([0.02 * k, -0.01 * k, 1.0]) + rng.normal(0, 0.005, 3)
        assert fast.step(z) == full.step(z)
        assert fast.scheduled == (k < 30)
        np.testing.assert_array_equal(fast.get_state()[:90], full.get_state()[:90])


def test_a_schedule_that_does_not_converge_ends_in_the_full_filter():
    """A model whose P never settles to the bit (it keeps changing in its last bits): the
    schedule stops at MAX_SCHEDULED_UPDATES, unconverged, and the filter goes on as the
    full filter, to the bit."""
    cfg = PredictorConfig(rate_hz=120.0, measurement_noise_m=0.001, process_noise=200.0)
    schedule = gain_schedule(cfg)
    assert not schedule.converged and len(schedule.K) == MAX_SCHEDULED_UPDATES
    fast, full = ConstantAccelerationFilter(cfg), _full_filter(cfg)
    for k in range(MAX_SCHEDULED_UPDATES + 20):
        z = np.array([0.01 * k, 0.0, 1.0])
        fast.step(z), full.step(z)
    assert not fast.scheduled and not fast.steady
    np.testing.assert_array_equal(fast.get_state()[:90], full.get_state()[:90])


def test_the_steady_state_can_be_switched_off():
    f = _full_filter(PredictorConfig())
    for k in range(400):
        f.step(np.array([0.01 * k, 0.0, 1.0]))
    assert not f.steady
    with pytest.raises(ValueError, match="steady_state_tol = -1.0: expected >= 0"):
        PredictorConfig(steady_state_tol=-1.0).validate()
    with pytest.raises(ValueError, match="steady_state = 1: expected true or false"):
        PredictorConfig(steady_state=1).validate()


def test_predict_position_closed_form():
    f = ConstantAccelerationFilter(PredictorConfig())
    s = np.zeros(FILTER_STATE_SIZE)
    s[0:9] = [1, 2, 3, 0.5, 0, -1, 0, 2, -9.81]
    s[9:90] = np.eye(9).reshape(-1)
    f.set_state(s)
    tau = 0.3
    expected = np.array([1, 2, 3]) + np.array([0.5, 0, -1]) * tau
    expected += 0.5 * np.array([0, 2, -9.81]) * tau**2
    np.testing.assert_allclose(f.predict_position(tau), expected)
    np.testing.assert_allclose(f.predict_position(0.0), [1, 2, 3])


# --------------------------------------------------------------------------- config
def test_config_defaults_and_yaml():
    cfg = PredictorConfig()
    cfg.validate()
    assert cfg.horizon_s == 0.25
    assert cfg.drop_below_height_m is None
    loaded = yaml_load_typed(
        schema=PredictorConfig, data="horizon_s: 0.5\ndrop_below_height_m: 0.3\n"
    )
    assert loaded.horizon_s == 0.5
    assert loaded.drop_below_height_m == 0.3
    assert loaded.rate_hz == 100.0
    loaded = yaml_load_typed(schema=PredictorConfig, data="drop_below_height_m: null\n")
    assert loaded.drop_below_height_m is None
    loaded.validate()
    assert cfg.steady_state and cfg.steady_state_tol == 0.0
    off = yaml_load_typed(schema=PredictorConfig, data="steady_state: false\n")
    assert off.steady_state is False
    # the run folder's scenario.yaml keeps it (a dumped null would read back as the default)
    assert yaml_load_typed(schema=PredictorConfig, data=yaml_dump_typed(off)) == off


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("horizon_s", -1.0, ">= 0"),
        ("rate_hz", 0.0, "> 0"),
        ("measurement_noise_m", -0.1, "> 0"),
        ("measurement_noise_m", math.nan, "finite"),
        ("process_noise", 0.0, "> 0"),
        ("max_jump_m", math.inf, "finite"),
        ("stale_after_s", -0.3, "> 0"),
        ("drop_below_height_m", math.nan, "finite"),
        ("horizon_s", "0.25", "real number"),
    ],
)
def test_config_validation_names_field(field, value, expected):
    cfg = PredictorConfig(**{field: value})
    with pytest.raises(ValueError, match=f"PredictorConfig.{field}") as info:
        cfg.validate()
    msg = str(info.value)
    assert repr(value) in msg
    assert expected in msg


def test_config_validation_message_format():
    with pytest.raises(ValueError) as info:
        PredictorConfig(horizon_s=-1.0).validate()
    assert str(info.value) == "PredictorConfig.horizon_s = -1.0: expected >= 0"


def test_filter_and_system_validate_config():
    with pytest.raises(ValueError, match="rate_hz"):
        ConstantAccelerationFilter(PredictorConfig(rate_hz=-1.0))
    with pytest.raises(ValueError, match="stale_after_s"):
        ObstaclePredictor(num_obstacles=1, config=PredictorConfig(stale_after_s=0.0))


@pytest.mark.parametrize("bad", [-1, 1.5, True, "2"])
def test_system_num_obstacles_validation(bad):
    with pytest.raises(ValueError, match=f"num_obstacles = {bad!r}"):
        ObstaclePredictor(num_obstacles=bad, config=PredictorConfig())


def test_system_compiled_schedule_must_be_a_bool():
    with pytest.raises(TypeError, match=r"compiled_schedule = 'no': expected True or False"):
        ObstaclePredictor(num_obstacles=1, config=PredictorConfig(), compiled_schedule="no")


def test_system_requires_keywords():
    with pytest.raises(TypeError):
        ObstaclePredictor(2, PredictorConfig())  # keyword-only


# --------------------------------------------------------------------------- system
def test_system_ports_and_state_layout():
    n = 3
    sys = ObstaclePredictor(num_obstacles=n, config=PredictorConfig())
    assert sys.num_input_ports() == 1
    assert sys.get_input_port(0).get_name() == "obstacles.measured"
    assert sys.get_input_port(0).size() == 3 * n
    assert sys.num_output_ports() == len(OUTPUT_NAMES)
    sizes = [3 * n, 3 * n, 3 * n, n, 9 * n, 4]
    for name, size in zip(OUTPUT_NAMES, sizes, strict=True):
        assert sys.GetOutputPort(name).size() == size
        for j in range(sys.num_output_ports()):
            assert not sys.HasDirectFeedthrough(0, j)
    context = sys.CreateDefaultContext()
    assert context.num_discrete_state_groups() == 1
    assert context.get_discrete_state(0).size() == TRACK_STATE_SIZE * n + 5 == sys.state_size
    assert TRACK_STATE_SIZE == 122  # as the docstring lays it out
    assert sys.num_obstacles == n
    # Before any update every track is invalid and at the sentinel.
    sys.get_input_port(0).FixValue(context, np.full(3 * n, np.nan))
    pos = sys.GetOutputPort("obstacles.position_estimated").Eval(context)
    np.testing.assert_array_equal(pos, np.tile(INVALID_POSITION, n))
    np.testing.assert_array_equal(sys.GetOutputPort("obstacles.valid").Eval(context), 0.0)
    np.testing.assert_array_equal(sys.GetOutputPort("predictor.status").Eval(context), 0.0)


def test_system_zero_obstacles():
    sys = ObstaclePredictor(num_obstacles=0, config=PredictorConfig())
    context = sys.CreateDefaultContext()
    sys.get_input_port(0).FixValue(context, np.zeros(0))
    simulator = Simulator(sys, context)
    simulator.AdvanceTo(0.05)
    assert sys.GetOutputPort("obstacles.valid").Eval(context).size == 0
    np.testing.assert_array_equal(sys.GetOutputPort("predictor.status").Eval(context), 0.0)


class _ScriptedMeasurements(LeafSystem):
    """Outputs 3N measured positions given by ``fn(t) -> (N, 3)`` (NaN rows allowed)."""

    def __init__(self, n, fn):
        super().__init__()
        self._fn = fn
        self.DeclareVectorOutputPort("measured", 3 * n, self._calc, {self.time_ticket()})

    def _calc(self, context, output: BasicVector):
        output.SetFromVector(np.asarray(self._fn(context.get_time()), float).reshape(-1))


def _build(n, fn, config, **kwargs):
    builder = DiagramBuilder()
    src = builder.AddSystem(_ScriptedMeasurements(n, fn))
    pred = builder.AddSystem(ObstaclePredictor(num_obstacles=n, config=config, **kwargs))
    builder.Connect(src.get_output_port(0), pred.get_input_port(0))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    ctx = pred.GetMyContextFromRoot(simulator.get_mutable_context())
    return simulator, pred, ctx


def _outputs(pred, ctx):
    n = pred.num_obstacles
    out = {
        "p": pred.GetOutputPort("obstacles.position_estimated").Eval(ctx).reshape(n, 3),
        "v": pred.GetOutputPort("obstacles.velocity_estimated").Eval(ctx).reshape(n, 3),
        "pred": pred.GetOutputPort("obstacles.position_predicted").Eval(ctx).reshape(n, 3),
        "valid": pred.GetOutputPort("obstacles.valid").Eval(ctx),
        "status": pred.GetOutputPort("predictor.status").Eval(ctx),
    }
    # obstacles.estimate is the three stacked, for a reader of all three (the SEWB system)
    np.testing.assert_array_equal(pred.GetOutputPort("obstacles.estimate").Eval(ctx),
                                  np.concatenate([out["p"].ravel(), out["v"].ravel(),
                                                  out["pred"].ravel()]))
    return out


class _MeasurementNoise:
    """Seeded Gaussian noise, one draw per distinct time (the source may be evaluated
    several times at the same time)."""

    def __init__(self, sigma, seed):
        self._rng = np.random.default_rng(seed)
        self._sigma = sigma
        self._cache = {}

    def __call__(self, t):
        key = round(t, 9)
        if key not in self._cache:
            self._cache[key] = self._rng.normal(0.0, self._sigma, 3)
        return self._cache[key]


def _in(t, lo, hi):
    return lo <= t < hi


SEED = 11


def test_system_moving_ball_simulation():
    """Obstacle 0: constant-velocity ball, first measured at 0.1 s, NaN rows at 0.395-0.445
    s, inf at 0.595-0.625 s, a 1 m jump at 0.695-0.715 s; 1 mm noise. Obstacle 1: never
    measured."""
    p0 = np.array([0.2, -0.5, 1.0])
    v0 = np.array([1.5, 0.8, -0.4])
    nan3 = np.full(3, np.nan)
    noise = _MeasurementNoise(sigma=0.001, seed=SEED)

    def true(t):
        return p0 + v0 * t

    def fn(t):
        if t < 0.095 or _in(t, 0.395, 0.445):
            z0 = nan3
        elif _in(t, 0.595, 0.625):
            z0 = np.array([np.inf, 0.0, 0.0])
        elif _in(t, 0.695, 0.715):
            z0 = true(t) + np.array([0.0, 1.0, 0.0])
        else:
            z0 = true(t) + noise(t)
        return np.vstack([z0, nan3])

    simulator, pred, ctx = _build(2, fn, PredictorConfig())
    sentinel = np.asarray(INVALID_POSITION)
    t = 0.0
    first_valid = None
    while t < 1.0 - 1e-9:
        t = round(t + 0.0025, 6)  # also between the 100 Hz updates
        simulator.AdvanceTo(t)
        out = _outputs(pred, ctx)
        for key in ("p", "v", "pred", "valid", "status"):
            assert np.all(np.isfinite(out[key])), (t, key)
        # Never-measured obstacle stays invalid at the sentinel.
        assert out["valid"][1] == 0.0
        np.testing.assert_array_equal(out["p"][1], sentinel)
        np.testing.assert_array_equal(out["pred"][1], sentinel)
        np.testing.assert_array_equal(out["v"][1], 0.0)
        # Simulator.AdvanceTo(t) stops before handling the events at t: the first
        # measurement (0.10 s) is incorporated in the first step after 0.10 s.
        if t <= 0.1:
            assert out["valid"][0] == 0.0
            np.testing.assert_array_equal(out["pred"][0], sentinel)
        else:
            assert out["valid"][0] == 1.0, t  # gaps and rejections never exceed stale time
            if first_valid is None:
                first_valid = t
        if t >= 0.35:
            np.testing.assert_allclose(out["pred"][0], true(t + 0.25), atol=0.05, err_msg=t)
            np.testing.assert_allclose(out["p"][0], true(t), atol=0.02, err_msg=t)
            np.testing.assert_allclose(out["v"][0], v0, atol=0.1, err_msg=t)
    assert first_valid is not None and first_valid < 0.105
    status = _outputs(pred, ctx)["status"]
    # Updates at 0.60, 0.61, 0.62 are inf; 0.70, 0.71 are jumps; 0.40 .. 0.44 are missing.
    assert status[1] == 3.0
    assert status[2] == 2.0
    assert status[3] == 0.0
    # Accepted (including the initialization at 0.10): updates 0.10 .. 0.99 = 90
    # (the one at 1.00 is not handled by AdvanceTo(1.0)), minus 5 missing, 3
    # nonfinite and 2 jumps.
    assert status[0] == 90 - 5 - 3 - 2


def test_system_partial_nan_row_is_rejected():
    def fn(t):
        if _in(t, 0.195, 0.205):
            return np.array([[np.nan, 0.0, 1.0]])
        return np.array([[0.0, 0.0, 1.0]])

    simulator, pred, ctx = _build(1, fn, PredictorConfig())
    simulator.AdvanceTo(0.3)
    status = _outputs(pred, ctx)["status"]
    assert status[1] == 1.0
    assert status[0] == 30.0 - 1.0  # updates at 0.00 .. 0.29


def test_system_stale_track_becomes_invalid_and_reacquires():
    # 0.303 s: the update at 0.79 s (0.30 s after the last measurement) still sees a live
    # track, so invalidity at 0.795 s comes from the output-side staleness check.
    cfg = PredictorConfig(stale_after_s=0.303)
    v0 = np.array([0.5, 0.0, 0.0])

    def fn(t):
        if _in(t, 0.495, 1.195):
            return np.full((1, 3), np.nan)  # measurements stop after 0.49 s
        return np.array([[0.0, 0.0, 1.0]]) + v0 * t

    simulator, pred, ctx = _build(1, fn, cfg)
    simulator.AdvanceTo(0.7)
    out = _outputs(pred, ctx)
    assert out["valid"][0] == 1.0  # still predicting through the gap
    np.testing.assert_allclose(out["p"][0], [0.35, 0.0, 1.0], atol=0.02)
    simulator.AdvanceTo(0.785)
    assert _outputs(pred, ctx)["valid"][0] == 1.0
    simulator.AdvanceTo(0.795)  # 0.49 + 0.303 < t: stale between updates
    out = _outputs(pred, ctx)
    assert out["valid"][0] == 0.0
    np.testing.assert_array_equal(out["pred"][0], INVALID_POSITION)
    np.testing.assert_array_equal(out["v"][0], 0.0)
    simulator.AdvanceTo(1.1)
    assert _outputs(pred, ctx)["valid"][0] == 0.0
    # Measurements resume at 1.2 s: track re-initialized at the new position.
    simulator.AdvanceTo(1.205)
    out = _outputs(pred, ctx)
    assert out["valid"][0] == 1.0
    np.testing.assert_allclose(out["p"][0], [0.6, 0.0, 1.0], atol=1e-6)


def test_system_stale_track_recovers_from_real_jump():
    # The obstacle really teleports by 1 m: rejected by the gate until the track is
    # stale, then re-initialized at the new place.
    def fn(t):
        return np.array([[0.0, 0.0, 1.0 if t < 0.195 else 2.0]])

    simulator, pred, ctx = _build(1, fn, PredictorConfig(stale_after_s=0.1))
    simulator.AdvanceTo(0.5)
    out = _outputs(pred, ctx)
    assert out["valid"][0] == 1.0
    np.testing.assert_allclose(out["p"][0], [0.0, 0.0, 2.0], atol=1e-3)
    assert out["status"][2] >= 10.0  # jumps 0.20 .. 0.29 (at least) were rejected


def test_system_drop_below_height():
    h = 0.5
    cfg = PredictorConfig(drop_below_height_m=h)
    rng = np.random.default_rng(3)

    def fn(t):
        if t < 0.995:  # ball falling from 2 m, crosses 0.5 m at ~0.553 s
            z = 2.0 - 0.5 * 9.81 * t * t
        else:  # a new ball appears at 1.5 m
            z = 1.5
        return np.array([[0.1, 0.2, z]]) + rng.normal(0.0, 0.005, (1, 3))

    simulator, pred, ctx = _build(1, fn, cfg)
    simulator.AdvanceTo(0.5)
    out = _outputs(pred, ctx)
    assert out["valid"][0] == 1.0
    assert out["status"][3] == 0.0
    simulator.AdvanceTo(0.6)
    out = _outputs(pred, ctx)
    assert out["valid"][0] == 0.0
    assert out["status"][3] == 1.0
    np.testing.assert_array_equal(out["p"][0], INVALID_POSITION)
    # Keeps falling below the height: never re-acquired, counted once.
    simulator.AdvanceTo(0.99)
    out = _outputs(pred, ctx)
    assert out["valid"][0] == 0.0
    assert out["status"][3] == 1.0
    # Re-acquired above the height.
    simulator.AdvanceTo(1.05)
    out = _outputs(pred, ctx)
    assert out["valid"][0] == 1.0
    np.testing.assert_allclose(out["p"][0], [0.1, 0.2, 1.5], atol=0.02)
    assert out["status"][3] == 1.0


def test_system_never_acquires_below_drop_height():
    cfg = PredictorConfig(drop_below_height_m=0.5)
    simulator, pred, ctx = _build(1, lambda t: np.array([[0.0, 0.0, 0.2]]), cfg)
    simulator.AdvanceTo(0.2)
    out = _outputs(pred, ctx)
    assert out["valid"][0] == 0.0
    np.testing.assert_array_equal(out["status"], 0.0)


def test_system_state_matches_filter():
    # The system's filter state equals a standalone filter fed the same measurements.
    cfg = PredictorConfig()
    true = _ballistic(np.array([0.0, 0.0, 1.5]), np.array([1.0, 0.0, 2.0]))
    simulator, pred, ctx = _build(1, lambda t: true(t)[None, :], cfg)
    simulator.AdvanceTo(0.2)
    f = ConstantAccelerationFilter(cfg)
    for k in range(20):  # updates at 0.00 .. 0.19 (AdvanceTo(0.2) stops before 0.20's)
        f.step(true(k * 0.01))
    np.testing.assert_allclose(pred.get_filter_state(ctx, 0), f.get_state(), rtol=1e-9, atol=1e-12)
    out = _outputs(pred, ctx)
    # Outputs extrapolate from the last update (0.19 s) to the context time (0.2 s).
    np.testing.assert_allclose(out["p"][0], f.predict_position(0.01), atol=1e-9)
    np.testing.assert_allclose(out["pred"][0], f.predict_position(0.26), atol=1e-9)
    np.testing.assert_allclose(out["v"][0], f.velocity + 0.01 * f.acceleration, atol=1e-9)


def _eventful_tracks(t):
    """Three tracks over 4 s, 2 mm noise: 0 falls below 0.5 m at about 1.05 s and a new
    ball appears at 1.5 m at 2.5 s; 1 moves at constant velocity with a gap of missing
    measurements (0.8-0.9 s), a 1 m outlier (1.5 s), an inf row (1.8 s) and a partly NaN
    row (2.2 s); 2 is first measured at 0.5 s and goes stale (2.0-2.4 s)."""
    rows = np.empty((3, 3))
    rows[0] = (0.3, 0.1, 2.0 - 0.5 * 9.81 * (t - 0.5) ** 2 if t > 0.5 else 2.0)
    if t >= 2.495:
        rows[0] = (0.0, 0.5, 1.5)
    rows[1] = np.array([0.2, -0.5, 1.0]) + np.array([1.5, 0.8, 0.0]) * t
    if _in(t, 0.795, 0.895):
        rows[1] = np.nan
    elif _in(t, 1.495, 1.505):
        rows[1, 0] += 1.0
    elif _in(t, 1.795, 1.805):
        rows[1, 2] = np.inf
    elif _in(t, 2.195, 2.205):
        rows[1, 1] = np.nan
    rows[2] = (-1.0 + 0.3 * t, 2.0, 1.0)
    if t < 0.495 or _in(t, 1.995, 2.395):
        rows[2] = np.nan
    return rows + _EVENTFUL_NOISE(t)


_EVENTFUL_NOISE = _MeasurementNoise(0.002, 5)  # one draw per time, the same for each reader


@pytest.mark.parametrize("config", [PredictorConfig(drop_below_height_m=0.5),
                                    PredictorConfig(steady_state_tol=1e-3)],
                         ids=["to_the_bit", "with_a_tolerance"])
def test_the_compiled_schedule_is_the_filters_update_to_the_bit(config):
    """The updates on the gain schedule and in the steady state, in the compiled loop, give
    the state (every track's x, P, K, flags and the counters) that the tracks' filterpy
    filters give, bit for bit, at every update: through the schedule, the steady state, a
    drop and a re-acquisition, a gap, an outlier, non-finite rows and a stale track. And
    the compiled loop takes them: the filters update only the rest."""
    fast_sim, fast, fast_ctx = _build(3, _eventful_tracks, config)
    full_sim, full, full_ctx = _build(3, _eventful_tracks, config, compiled_schedule=False)
    by_filter = []
    fast._update_track = lambda i, *a, f=fast._update_track: by_filter.append(i) or f(i, *a)
    for k in range(1, 401):
        fast_sim.AdvanceTo(0.01 * k)
        full_sim.AdvanceTo(0.01 * k)
        np.testing.assert_array_equal(fast_ctx.get_discrete_state_vector().value(),
                                      full_ctx.get_discrete_state_vector().value())
    status = fast.GetOutputPort("predictor.status").Eval(fast_ctx)
    assert status[0] > 900 and status[1:3].min() >= 1  # accepted; both rejections
    assert status[3] == (config.drop_below_height_m is not None)  # the drop
    # Of the 1200 updates, the filters take those of the tracks not yet (or no longer)
    # acquired, the (re-)initializations and, after each period without an accepted
    # measurement, the full filter's until its gain converges again: 527 here.
    assert 0 < len(by_filter) < 600
