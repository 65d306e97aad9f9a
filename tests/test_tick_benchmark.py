"""benchmarks/tick.py: the tick profile in the simulation and of the controller alone."""

import importlib.util
import json

from sewb_drake.scenario import project_root


def _tick_module():
    spec = importlib.util.spec_from_file_location(
        "tick_benchmark", project_root() / "benchmarks" / "tick.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_tick_benchmark_times_the_controller_in_the_run_and_alone(capsys):
    tick = _tick_module()
    assert tick.main(["--duration", "0.4", "--alone", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("in_simulation", "controller_alone"):
        result = out[key]
        assert set(result["parts"]) >= {"kinematics", "distances", "nominal", "primary_qp"}
        assert 0 < result["tick"]["p50"] <= result["tick"]["p99"] <= result["tick"]["max"]
        assert result["control_frequency_hz"] > 0
    alone = out["controller_alone"]
    # 0.4 s at 500 Hz, the tick at 0 included: one profiled tick per recorded instant
    assert alone["recorded"] == alone["ticks"] == 201
    assert abs(alone["simulated_s"] - 0.4) < 1e-9
