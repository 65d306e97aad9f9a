"""The tick fuzz (benchmarks/fuzz_ticks.py) at 10^4 ticks: random robot states, obstacle
sets with NaN, inf, coincident obstacles and obstacles inside the robot, random nominal
commands, for every controller preset. No command is non-finite or outside the velocity
limits, no tick raises or makes a NaN of what is not finite (numpy's RuntimeWarning, an
error here), and most ticks reach a QP (the inputs are not all refused)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))

import pytest  # noqa: E402
from fuzz_ticks import SCENARIOS, fuzz, shares  # noqa: E402

from sewb_drake.scene.scenario import CONTROLLER_PRESETS  # noqa: E402


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_ten_thousand_fuzzed_ticks_give_finite_bounded_commands_and_no_exception():
    total = solved = 0
    for i, (controller, scenario, ticks) in enumerate(
            shares(list(CONTROLLER_PRESETS), list(SCENARIOS), 10_000)):
        counts = fuzz(controller, scenario, ticks, seed=i)
        assert counts["exceptions"] == 0, (controller, scenario, counts["first_error"])
        assert counts["nonfinite"] == 0 and counts["out_of_bounds"] == 0, (controller, counts)
        total += counts["ticks"]
        solved += counts["solved"]
    assert total >= 10_000 and solved > 0.5 * total
