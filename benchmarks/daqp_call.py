"""DAQP solve benchmark: the C path against daqp.Model's Python wrapper, same problems.

    python benchmarks/daqp_call.py [--rows 30] [--problems 200] [--repeats 50]

Times ``DaqpSolver.solve`` (the problem loaded into DAQP's arrays, updated, solved, the
answer checked and copied) on random feasible QPs of the primary QP's shape (9 inputs,
two-sided and one-sided rows around a feasible point), through the C path
(sewb_drake/control/daqp_c.py) and through ``daqp.Model``, alternated, and prints µs per solve
and their ratio. Both give the same answers bit for bit (tests/test_qp.py).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sewb_drake.control.qp import INF, DaqpSolver, QpProblem  # noqa: E402


def problems(n: int, m: int, count: int, seed: int = 0) -> list[QpProblem]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        p = QpProblem.allocate(n, m)
        p.H = 2.0 * np.eye(n)
        p.f[:] = rng.normal(0.0, 3.0, n)
        x0 = rng.normal(0.0, 0.3, n)
        p.lb[:], p.ub[:] = -1.0, 1.0
        p.A[:] = rng.normal(size=(m, n))
        ax = p.A @ x0
        p.lower[:] = ax - rng.uniform(0.0, 0.5, m)
        p.upper[:] = np.where(rng.random(m) < 0.5, ax + rng.uniform(0.0, 0.5, m), INF)
        out.append(p)
    return out


def per_solve_us(solver: DaqpSolver, qps: list[QpProblem], repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter_ns()
        for p in qps:
            solver.solve(p)
        best = min(best, (time.perf_counter_ns() - start) / len(qps) / 1e3)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=30)
    parser.add_argument("--problems", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    qps = problems(9, args.rows, args.problems)
    direct, wrapper = DaqpSolver(9, args.rows), DaqpSolver(9, args.rows, direct=False)
    t_direct, t_wrapper = [], []
    for _ in range(3):  # alternated
        t_wrapper.append(per_solve_us(wrapper, qps, args.repeats))
        t_direct.append(per_solve_us(direct, qps, args.repeats))
    a, b = min(t_direct), min(t_wrapper)
    print(f"{args.problems} QPs, 9 variables, {args.rows} rows: best of "
          f"{3 * args.repeats} passes per path")
    print(f"daqp.Model (Python wrapper): {b:6.2f} us per solve")
    print(f"C path (daqp_c):             {a:6.2f} us per solve   ({a / b:.2f} x)")


if __name__ == "__main__":
    main()
