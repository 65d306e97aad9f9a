"""Command fuzz: the controller's tick fed random inputs, counting what must never happen.

    python benchmarks/fuzz_ticks.py [--ticks 1000000] [--controllers all] [--seed 0]
                                    [--scenarios exp2_flying_balls,exp3b_two_poles]

Each controller preset's SEWB system (SEWB's policy, or NEO's or the MPC's in its place:
``diagram.systems.SewbController``) is built alone for a scenario and its periodic update
is called tick after tick, its memory carried from one tick to the next, with its inputs
drawn anew each tick from a seeded generator:

- the measured robot state: the base anywhere near the origin at any heading, the arm's
  joints inside their limits or up to 0.5 rad outside, velocities up to twice the
  limits; now and then a NaN, an inf or a huge value;
- the obstacle estimates (position, velocity, prediction per sphere): near the robot,
  inside it (at the EE, at the base's centre), coincident with another, parked far
  below, far away, or NaN or inf in any entry;
- the nominal command (random, up to twice the limits, sometimes NaN, its "ok" flag
  either way) and the task's target (sometimes NaN).

It counts, per controller: ticks whose command is not finite, ticks whose command is
outside the velocity limits (|u_i| > u_max_i + 1e-9), and ticks that raised. The goal is
0, 0, 0. It also gives the ticks solved without a fallback and those that stopped (an
implausible state, a row that is not finite): the share of the inputs that reached the
QPs. The ticks are split between the scenarios (Exp 2's balls and map, Exp 3b's poles
and shafts, on the realistic robot: the drive plan's bounds and prediction run too) and
between the controllers; the MPC, a hundred times slower a tick, gets a twentieth of a
share. ``tests/test_fuzz_ticks.py`` runs 10^4 ticks of it.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import traceback
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pydrake.common.value import AbstractValue  # noqa: E402
from pydrake.geometry import QueryObject  # noqa: E402

from sewb_drake import baselines  # noqa: E402, F401  (registers the baselines' methods)
from sewb_drake.diagram.systems import STATUS, SewbController  # noqa: E402
from sewb_drake.model.kinematics import KinematicsEvaluator  # noqa: E402
from sewb_drake.model.robot import ARM_Q_LOWER, ARM_Q_UPPER, NQ, NU, RobotLimits  # noqa: E402
from sewb_drake.model.world_model import FAR_BELOW, WorldModel  # noqa: E402
from sewb_drake.scene.scenario import (  # noqa: E402
    CONTROLLER_PRESETS,
    drives_of,
    load_scenario,
    project_root,
    with_controller,
)

SCENARIOS = ("exp2_flying_balls", "exp3b_two_poles")
SLOW = {"mpc": 0.05}  # a controller's share of the ticks, relative to the others


class Fuzzer:
    """One controller's SEWB system alone, with its context, fed random inputs."""

    def __init__(self, scenario, rng: np.random.Generator):
        self.rng = rng
        world = WorldModel(robot=scenario.robot, spheres=scenario.obstacles,
                           statics=scenario.static_obstacles, with_predicted=True)
        self.limits = RobotLimits.from_config(scenario.robot)
        kin = KinematicsEvaluator(world.plant, world.robot_instance, world.ee_frame)
        self.system = SewbController(
            config=scenario.controller, limits=self.limits, world=world, kinematics=kin,
            nominal=scenario.nominal, predictor_horizon_s=scenario.predictor.horizon_s,
            drives=drives_of(scenario))
        self.context = self.system.CreateDefaultContext()
        self.n = world.num_spheres
        s = self.system
        self.ports = {name: s.GetInputPort(name) for name in (
            "mm.state_measured", "nominal.command", "task.target", "obstacles.estimate")}
        s.GetInputPort("model.query").FixValue(self.context, AbstractValue.Make(QueryObject()))
        self.u_out = s.GetOutputPort("mm.velocity_commanded")
        self.status_out = s.GetOutputPort("sewb.status")

    def _state(self) -> np.ndarray:
        r, u_max = self.rng, self.limits.u_max
        q = np.empty(NQ)
        q[:2] = r.uniform(-3.0, 3.0, 2)
        q[2] = r.uniform(-math.pi, math.pi)
        out = 0.5 if r.random() < 0.3 else 0.0  # joints outside their limits
        q[3:] = r.uniform(ARM_Q_LOWER - out, ARM_Q_UPPER + out)
        v = np.empty(NQ)
        v[:3] = r.uniform(-2.0, 2.0, 3) * np.array([u_max[0], u_max[0], u_max[1]])
        v[3:] = r.uniform(-2.0, 2.0, 7) * u_max[2:]
        x = np.concatenate([q, v])
        return _spoil(r, x, 0.005)

    def _obstacles(self, q: np.ndarray) -> np.ndarray:
        r, n = self.rng, self.n
        p, v = np.empty((n, 3)), r.normal(0.0, 2.0, (n, 3))
        for k in range(n):
            what = r.random()
            if what < 0.45:  # near the robot
                p[k] = [q[0], q[1], 0.0] + r.uniform([-1.5, -1.5, 0.0], [1.5, 1.5, 1.6])
            elif what < 0.6:  # inside it: at the base's centre, at the hand
                p[k] = ([q[0], q[1], 0.2] if r.random() < 0.5
                        else [q[0] + 0.45 * math.cos(q[2]), q[1] + 0.45 * math.sin(q[2]), 0.85])
            elif what < 0.7 and k:  # coincident with another
                p[k] = p[r.integers(0, k)]
            elif what < 0.8:
                p[k] = FAR_BELOW
            else:
                p[k] = r.uniform(-50.0, 50.0, 3)
        pred = p + 0.25 * v if r.random() < 0.7 else p + r.normal(0.0, 1.0, (n, 3))
        return _spoil(r, np.concatenate([p.ravel(), v.ravel(), pred.ravel()]), 0.005)

    def _nominal(self) -> np.ndarray:
        r = self.rng
        u = r.uniform(-2.0, 2.0, NU) * self.limits.u_max
        return np.concatenate([_spoil(r, u, 0.005), [float(r.random() < 0.9)]])

    def tick(self) -> np.ndarray:
        """One update from fresh inputs; the context then holds its result. The command."""
        c, r = self.context, self.rng
        state = self._state()
        self.ports["mm.state_measured"].FixValue(c, state)
        q = np.nan_to_num(state[:NQ], nan=0.0, posinf=0.0, neginf=0.0)
        self.ports["obstacles.estimate"].FixValue(c, self._obstacles(q))
        self.ports["nominal.command"].FixValue(c, self._nominal())
        target = r.uniform([-3.0, -3.0, 0.0], [3.0, 3.0, 1.5])
        self.ports["task.target"].FixValue(c, _spoil(r, target, 0.02))
        c.SetTime(c.get_time() + 0.002)
        update = self.system.EvalUniquePeriodicDiscreteUpdate(c)
        c.SetDiscreteState(update)
        return self.u_out.Eval(c)


def _spoil(r: np.random.Generator, x: np.ndarray, rate: float) -> np.ndarray:
    """x with each entry, at ``rate``, replaced by NaN, +-inf or a huge number."""
    x = np.array(x, dtype=float)
    bad = r.random(x.shape) < rate
    if bad.any():
        x[bad] = r.choice([np.nan, np.inf, -np.inf, 1e12, -1e12], size=int(bad.sum()))
    return x


def fuzz(controller: str, scenario_name: str, ticks: int, seed: int = 0) -> dict:
    """Counts for ``ticks`` fuzzed ticks of one controller on one scenario."""
    scenario = with_controller(load_scenario(project_root() / "diagrams"
                                             / f"{scenario_name}.yaml"), controller)
    fuzzer = Fuzzer(scenario, np.random.default_rng(seed))
    u_max = fuzzer.limits.u_max
    counts = {"ticks": 0, "nonfinite": 0, "out_of_bounds": 0, "exceptions": 0, "solved": 0,
              "stopped": 0}
    first_error = ""
    for _ in range(ticks):
        counts["ticks"] += 1
        try:
            u = fuzzer.tick()
        except Exception:  # noqa: BLE001 - counted, the first kept
            counts["exceptions"] += 1
            first_error = first_error or traceback.format_exc(limit=3)
            continue
        if not np.all(np.isfinite(u)):
            counts["nonfinite"] += 1
        elif np.any(np.abs(u) > u_max + 1e-9):
            counts["out_of_bounds"] += 1
        status = fuzzer.status_out.Eval(fuzzer.context)
        counts["solved"] += int(status[STATUS["fallback"]] == 0)
        counts["stopped"] += int(status[STATUS["fallback"]] == 4)
    counts["first_error"] = first_error
    return counts


def shares(controllers: list[str], scenarios: list[str], ticks: int) -> list[tuple]:
    """(controller, scenario, ticks) for each pair: ``ticks`` split by SLOW's shares."""
    weight = {c: SLOW.get(c, 1.0) for c in controllers}
    unit = ticks / (sum(weight.values()) * len(scenarios))
    return [(c, s, max(1, math.ceil(unit * weight[c]))) for c in controllers
            for s in scenarios]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=1_000_000)
    ap.add_argument("--controllers", default="all",
                    help=f"comma-separated, or 'all' = {','.join(CONTROLLER_PRESETS)}")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    controllers = (list(CONTROLLER_PRESETS) if args.controllers == "all"
                   else args.controllers.split(","))
    total = {"ticks": 0, "nonfinite": 0, "out_of_bounds": 0, "exceptions": 0}
    print("| controller | scenario | ticks | non-finite | out of bounds | exceptions | solved "
          "| stopped | wall [s] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for i, (c, s, n) in enumerate(shares(controllers, args.scenarios.split(","), args.ticks)):
        wall = time.perf_counter()
        counts = fuzz(c, s, n, args.seed + i)
        print(f"| {c} | {s} | {counts['ticks']} | {counts['nonfinite']} | "
              f"{counts['out_of_bounds']} | {counts['exceptions']} | {counts['solved']} | "
              f"{counts['stopped']} | {time.perf_counter() - wall:.1f} |", flush=True)
        if counts["first_error"]:
            print(counts["first_error"], file=sys.stderr)
        for key in total:
            total[key] += counts[key]
    print(f"total: {total['ticks']} ticks, {total['nonfinite']} non-finite, "
          f"{total['out_of_bounds']} out of bounds, {total['exceptions']} exceptions")
    return 0 if total["nonfinite"] == total["out_of_bounds"] == total["exceptions"] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
