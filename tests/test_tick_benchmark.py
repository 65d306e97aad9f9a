"""benchmarks/tick.py: the tick profile in the simulation and of the controller alone."""

import importlib.util
import json
import math
import os
import sys
import sysconfig

from sewb_drake.scene.scenario import project_root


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
        assert set(result["parts"]) >= {"kinematics", "distances", "nominal", "primary_qp",
                                         "task", "predictor"}
        assert result["parts"]["task"]["p50"] > 0  # the sequencer updates at every tick
        assert 0 < result["tick"]["p50"] <= result["tick"]["p99"] <= result["tick"]["max"]
        assert result["control_frequency_hz"] > 0
    alone = out["controller_alone"]
    assert 0 < alone["period"]["p50"] <= alone["period"]["p99"]
    # the host, and the tick as a multiple of the reference workload timed around the runs
    assert out["host"]["cpus"] >= 1 and out["host"]["packages"]["drake"] == "1.51.1"
    before, after = out["reference_us"]
    assert before > 0 and after > 0
    for key in ("in_simulation", "controller_alone"):
        ratio = out[key]["tick"]["p50"] / ((before + after) / 2)
        assert abs(out[key]["tick_per_reference"] - ratio) < 1e-9 * ratio
    # 0.4 s at 500 Hz, the tick at 0 included: one profiled tick per recorded instant
    assert alone["recorded"] == alone["ticks"] == 201
    assert abs(alone["simulated_s"] - 0.4) < 1e-9


def test_tick_benchmark_replays_with_memory_written_between_ticks(capsys):
    """--evict-mb replays the same recorded inputs once more, writing that much memory
    between ticks; a bad size, or no --alone, is refused with the value named."""
    import pytest

    tick = _tick_module()
    assert tick.main(["--duration", "0.2", "--alone", "--evict-mb", "0.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    alone, evicted = out["controller_alone"], out["controller_alone_evicted"]
    assert alone["evict_mb"] == 0.0 and evicted["evict_mb"] == 0.5
    assert evicted["ticks"] == alone["ticks"] == evicted["recorded"] == 101
    assert 0 < evicted["tick"]["p50"] <= evicted["tick"]["p99"]
    for argv, expected in ((["--alone", "--evict-mb", "-1"], "--evict-mb -1.0"),
                           (["--alone", "--evict-mb", "nan"], "--evict-mb nan"),
                           (["--evict-mb", "1"], "give --alone too")):
        with pytest.raises(SystemExit) as raised:
            tick.main(["--duration", "0.1", *argv])
        assert raised.value.code == 2
        assert expected in capsys.readouterr().err


def test_profiler_adds_the_other_systems_updates_of_the_same_instant():
    """A tick's total is SEWB's laps plus the task sequencer's and the predictor's updates
    at the same time; an update at an instant without a tick is not counted."""
    from sewb_drake.diagram.profiling import OTHER_PARTS, PARTS, TickProfiler

    profiler = TickProfiler()
    for k, t in enumerate((0.0, 0.002, 0.004)):
        profiler.begin(t)
        profiler.lap("distances")
        profiler.end()
        profiler.add_task(t, 1000 * (k + 1))
    profiler.add_predictor(0.002, 50_000)
    profiler.add_predictor(0.003, 10**9)  # no tick at 0.003
    total = profiler.totals_ns()
    own = sum(profiler.laps[p][1] for p in PARTS if p not in OTHER_PARTS)
    assert list(profiler.laps["task"]) == [1000, 2000, 3000]
    assert list(profiler.laps["predictor"]) == [0, 50_000, 0]
    assert total[1] == own + 2000 + 50_000
    assert total.max() < 10**9
    assert set(profiler.summary_us()) == {"tick", *PARTS}


def test_profiler_laps_split_the_tick_by_part(monkeypatch):
    """Each lap is the time since the one before (or begin); a part that laps twice gets
    both; what follows the last lap is glue; a part that did not lap is 0."""
    from sewb_drake.diagram import profiling

    clock = iter([100, 110, 125, 130, 140])
    monkeypatch.setattr(profiling, "_now", lambda: next(clock))
    profiler = profiling.TickProfiler()
    profiler.begin(0.0)
    for part in ("kinematics", "distances", "kinematics"):
        profiler.lap(part)
    profiler.end()
    laps = {p: int(v[0]) for p, v in profiler.laps.items() if p not in profiling.OTHER_PARTS}
    assert laps == {"kinematics": 15, "distances": 15, "glue": 10, "gradients": 0,
                    "nominal": 0, "primary_qp": 0}


def test_host_names_the_machine_and_times_the_reference_workload():
    """describe() gives the CPU, Python and the tick's packages; reference_us() a positive
    median; bad round sizes are refused with the values named."""
    import pytest

    from sewb_drake.app import host

    machine = host.describe()
    assert set(machine) >= {"cpu", "cpu_family", "cpu_model", "cpu_mhz", "cpus", "python",
                            "python_executable", "python_libpython", "packages"}
    assert isinstance(machine["cpu"], str) and machine["cpu"]
    assert machine["python"].startswith("3.11")
    assert os.path.samefile(machine["python_executable"], sys.executable)
    # a shared libpython is reported only for a build that makes one, and is a file
    if machine["python_libpython"] is not None:
        assert sysconfig.get_config_var("Py_ENABLE_SHARED")
        assert os.path.isfile(machine["python_libpython"])
    assert set(machine["packages"]) == {"drake", "numpy", "numba"}
    assert machine["packages"]["numpy"] is not None
    machine["packages"]["numpy"] = machine["cpu"] = None  # read once, handed out as copies
    assert host.describe()["packages"]["numpy"] is not None and host.describe()["cpu"]
    reference = host.reference_us(units=50, repeats=3)
    assert math.isfinite(reference) and reference > 0
    for units, repeats in ((0, 3), (10, 0)):
        with pytest.raises(ValueError, match=f"units = {units}, repeats = {repeats}"):
            host.reference_us(units=units, repeats=repeats)


def test_tick_benchmark_measures_the_dispatch_floor(capsys):
    """--floor replays the same inputs with every system doing only its Drake reads and
    writes: the same ticks, none of the controller's parts, a fraction of the full tick;
    the systems' own methods are back afterwards. Without --alone it is refused."""
    import pytest

    from sewb_drake.diagram import systems
    from sewb_drake.model import predictor

    own = (systems.TaskSequencer._sequence, systems.NominalController._calc,
           systems.SewbController._tick, predictor.ObstaclePredictor._do_update)
    tick = _tick_module()
    assert tick.main(["--duration", "0.4", "--alone", "--floor", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    alone, floor = out["controller_alone"], out["dispatch_floor"]
    assert floor["ticks"] == alone["ticks"] == 201
    for part in ("kinematics", "distances", "nominal", "primary_qp"):
        assert floor["parts"][part]["max"] == 0.0 < alone["parts"][part]["max"]
    assert 0 < floor["tick"]["p50"] and 0 < alone["tick"]["p50"]  # (how much less: a figure
    # for the benchmark to print, not a test's: the machines are shared)
    assert (systems.TaskSequencer._sequence, systems.NominalController._calc,
            systems.SewbController._tick, predictor.ObstaclePredictor._do_update) == own
    with pytest.raises(SystemExit) as raised:
        tick.main(["--duration", "0.1", "--floor"])
    assert raised.value.code == 2
    assert "give --alone too" in capsys.readouterr().err
