"""Each CBF-based controller keeps its own guarantee in closed loop: at every tick solved
without the braking fallback, the command satisfies every safety row of that tick (the
CBF rows of base and arm, the joint-limit and self-collision barriers) and the velocity
bounds; the directional rows (ACI, circulation) hold too when the tick kept them hard.

The rows are the ones the policy built at that tick, copied by a wrapper around
``SewbPolicy.rows``; the policy itself is not changed.
"""

import dataclasses as dc

import numpy as np
import pytest

from sewb_drake.run import simulate
from sewb_drake.scenario import load_scenario, project_root, with_controller
from sewb_drake.sewb import Fallback, SewbPolicy

DIAGRAMS = project_root() / "diagrams"
SAFETY = ("base_cbf", "arm_cbf", "joint_limits", "self_collision")
TOL = 1e-6


def _record(monkeypatch) -> list:
    ticks = []
    rows, call = SewbPolicy.rows, SewbPolicy.__call__

    def recording_rows(self, tick):
        blocks = rows(self, tick)
        # copies: a family's rows are views of its own arrays, valid until its next call
        self._recorded_blocks = [b._replace(G=b.G.copy(), h=b.h.copy()) for b in blocks]
        return blocks

    def recording_call(self, tick):
        outcome = call(self, tick)
        ticks.append((self._recorded_blocks, outcome, self.limits.u_max.copy()))
        return outcome

    monkeypatch.setattr(SewbPolicy, "rows", recording_rows)
    monkeypatch.setattr(SewbPolicy, "__call__", recording_call)
    return ticks


def _check(ticks, hard_directional: bool) -> dict:
    counts = {"solved": 0, "safety_rows": 0}
    for blocks, outcome, u_max in ticks:
        u = outcome.u
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= u_max * (1 + 1e-9))
        if outcome.fallback in (Fallback.SOFT_BRAKE, Fallback.STOP):
            continue
        counts["solved"] += 1
        for b in blocks:
            if not len(b.h):
                continue
            slack = b.G @ u - b.h
            scale = 1 + np.abs(b.h)
            if b.family in SAFETY:
                counts["safety_rows"] += len(b.h)
                assert np.all(slack >= -TOL * scale), (b.family, slack.min(), outcome.fallback)
            elif hard_directional and outcome.fallback == Fallback.NONE:
                assert np.all(slack >= -TOL * scale), (b.family, slack.min())
    return counts


@pytest.mark.parametrize("controller", ["sewb", "sewb_paper", "cbf", "cbf_aci_b",
                                        "circulation_cbf", "double_cbf"])
def test_safety_rows_hold_at_every_solved_tick_in_experiment_1(controller, monkeypatch):
    ticks = _record(monkeypatch)
    scenario = with_controller(load_scenario(DIAGRAMS / "exp1_dynamic.yaml"), controller)
    simulate(scenario, duration_s=3.0)
    counts = _check(ticks, hard_directional=False)
    assert counts["solved"] > 0.9 * len(ticks) > 1000  # 500 Hz for 3 s
    assert counts["safety_rows"] > 0  # obstacles and limits were near: rows were checked


def test_hard_aci_rows_hold_too_when_the_tick_kept_them(monkeypatch):
    """With aci_soft_weight = 0 (the paper's hard rows), every row of a tick solved without
    a fallback holds: CBF, ACI and the barriers (an attack of Experiment 3a)."""
    ticks = _record(monkeypatch)
    scenario = load_scenario(DIAGRAMS / "exp3a_single_pole.yaml")
    scenario = dc.replace(with_controller(scenario, "sewb"),
                          controller=dc.replace(scenario.controller, aci_soft_weight=0.0))
    simulate(scenario, duration_s=3.5)
    counts = _check(ticks, hard_directional=True)
    assert counts["solved"] > 0.5 * len(ticks)
    aci_ticks = sum(1 for blocks, outcome, _ in ticks if outcome.fallback == Fallback.NONE
                    and any(b.family in ("arm_aci", "base_aci") and len(b.h) for b in blocks))
    assert aci_ticks > 0  # the attack engaged the ACI
