"""Each CBF-based controller keeps its own guarantee in closed loop: at every tick solved
without the braking fallback, the command satisfies every safety row of that tick (the
CBF rows of base and arm, the joint-limit and self-collision barriers) and the velocity
bounds; the directional rows (ACI, circulation) hold too when the tick kept them hard.

The rows are the ones the policy built at that tick, copied by a wrapper around
``SewbPolicy.rows``; the policy itself is not changed. On the realistic robot the bounds
are the drives' reach that tick (control/drive_plan.py), and a safety row no command
within them meets holds as the policy asks for it instead: at REACH_SHARE of the most
the drives can do along it.
"""

import dataclasses as dc

import numpy as np
import pytest

from sewb_drake.app.run import simulate
from sewb_drake.control.sewb import REACH_SHARE, Fallback, SewbPolicy
from sewb_drake.scene.scenario import load_scenario, project_root, with_controller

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
        ticks.append((self._recorded_blocks, outcome, self.problem.lb[:9].copy(),
                      self.problem.ub[:9].copy()))
        return outcome

    monkeypatch.setattr(SewbPolicy, "rows", recording_rows)
    monkeypatch.setattr(SewbPolicy, "__call__", recording_call)
    return ticks


def _within_reach(G: np.ndarray, h: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """The rows' h as the policy keeps them within the bounds: a row no u in [lb, ub] meets
    is asked for REACH_SHARE of its range over them."""
    hi = np.where(G > 0, G * ub, G * lb).sum(axis=1)
    lo = np.where(G > 0, G * lb, G * ub).sum(axis=1)
    return np.where(h > hi, lo + REACH_SHARE * (hi - lo), h)


def _check(ticks, hard_directional: bool) -> dict:
    """Checks every tick; returns the ticks solved and the safety rows checked per family."""
    counts = {"solved": 0, "out_of_reach": 0, **{family: 0 for family in SAFETY}}
    for blocks, outcome, lb, ub in ticks:
        u = outcome.u
        assert np.all(np.isfinite(u)) and np.all(u >= lb - 1e-9) and np.all(u <= ub + 1e-9)
        assert "not finite" not in outcome.status  # every row of every tick was finite
        if outcome.fallback in (Fallback.SOFT_BRAKE, Fallback.STOP):
            continue
        counts["solved"] += 1
        for b in blocks:
            if not len(b.h):
                continue
            scale = 1 + np.abs(b.h)
            if b.family in SAFETY:
                h = _within_reach(b.G, b.h, lb, ub)
                counts[b.family] += len(b.h)
                counts["out_of_reach"] += int(np.sum(h != b.h))
                slack = b.G @ u - h
                assert np.all(slack >= -TOL * scale), (b.family, slack.min(), outcome.fallback)
            elif hard_directional and outcome.fallback == Fallback.NONE:
                slack = b.G @ u - b.h
                assert np.all(slack >= -TOL * scale), (b.family, slack.min())
    return counts


@pytest.mark.parametrize("robot", ["ideal", "realistic"])
@pytest.mark.parametrize("controller", ["sewb", "sewb_paper", "cbf", "cbf_aci_b",
                                        "circulation_cbf", "double_cbf"])
def test_safety_rows_hold_at_every_solved_tick_in_experiment_1(controller, robot,
                                                               monkeypatch):
    ticks = _record(monkeypatch)
    scenario = with_controller(load_scenario(DIAGRAMS / "exp1_dynamic.yaml",
                                             overrides=f"driver: !SimDriver {{robot: {robot}}}"),
                               controller)
    simulate(scenario, duration_s=3.0)
    counts = _check(ticks, hard_directional=False)
    assert counts["solved"] > 0.9 * len(ticks) > 1000  # 500 Hz for 3 s
    # the obstacles came near base and arm: their rows were checked, not only the limits'
    assert counts["base_cbf"] > 0 and counts["arm_cbf"] > 0, counts
    if robot == "ideal":  # the bounds are the velocity limits: every row within reach
        assert counts["out_of_reach"] == 0


@pytest.mark.parametrize("robot", ["ideal", "realistic"])
def test_hard_aci_rows_hold_too_when_the_tick_kept_them(robot, monkeypatch):
    """With aci_soft_weight = 0 (the paper's hard rows), every row of a tick solved without
    a fallback holds: CBF, ACI and the barriers (an attack of Experiment 3a)."""
    ticks = _record(monkeypatch)
    scenario = load_scenario(DIAGRAMS / "exp3a_single_pole.yaml",
                             overrides=f"driver: !SimDriver {{robot: {robot}}}")
    scenario = dc.replace(with_controller(scenario, "sewb"),
                          controller=dc.replace(scenario.controller, aci_soft_weight=0.0))
    simulate(scenario, duration_s=3.5)
    counts = _check(ticks, hard_directional=True)
    assert counts["solved"] > 0.5 * len(ticks)
    aci_ticks = sum(1 for blocks, outcome, *_ in ticks if outcome.fallback == Fallback.NONE
                    and any(b.family in ("arm_aci", "base_aci") and len(b.h) for b in blocks))
    assert aci_ticks > 0  # the attack engaged the ACI


def test_a_row_that_is_not_finite_stops_the_robot_instead_of_being_left_out():
    """A barrier that could not be evaluated (a NaN h_b, or a NaN obstacle velocity in the
    time-varying term) makes a row that DAQP and the answer check would pass over, so that
    the command would be the nominal's: the policy stops instead, naming the row."""
    from sewb_drake.control.constraints import Memory, Tick
    from sewb_drake.control.scene_barriers import Barriers, BaseBarrier
    from sewb_drake.model.kinematics import Kinematics
    from sewb_drake.model.robot import NU, RobotLimits
    from sewb_drake.scene.scenario import ControllerConfig, RobotConfig

    policy = SewbPolicy(config=ControllerConfig(), limits=RobotLimits.from_config(RobotConfig()),
                        num_obstacles=1)
    q = np.array([0.0, 0.0, 0.0, 0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    kin = Kinematics.make(q, np.zeros(3), np.zeros((6, NU)))  # the arm inside its limits
    grad = np.zeros(NU)
    grad[0] = -1.0  # driving ahead closes h_b: the row is -v >= -a h_b + n . v_obstacle
    u_d = np.zeros(NU)
    u_d[0] = 1.0

    def command(h, v_obstacle):
        base = BaseBarrier(0, h, grad, grad, np.array([-1.0, 0.0, 0.0]),
                           np.array([0.6, 0.0, 0.3]), np.asarray(v_obstacle, float))
        return policy(Tick(kin, Barriers([base], None, [base]), u_d,
                           Memory(np.zeros(1), np.zeros(NU))))

    held = command(0.1, [0.0, 0.0, 0.0])
    assert held.fallback == Fallback.NONE and held.u[0] == pytest.approx(0.2)  # a h_b
    for h, v in ((np.nan, [0.0, 0.0, 0.0]), (0.1, [np.nan, 0.0, 0.0])):
        out = command(h, v)
        assert out.fallback == Fallback.STOP and not out.u.any(), (h, v, out.u)
        assert "base_cbf" in out.status
        error, _ = policy.last_failure
        assert "row 0 (base_cbf) not finite" in str(error)
    assert command(0.1, [0.0, 0.0, 0.0]).u[0] == pytest.approx(0.2)  # and back
