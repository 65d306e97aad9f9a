"""Quadratic programs of fixed shape, built once, refilled per tick, solved by DAQP or Drake.

A :class:`QpProblem` is ``min 1/2 x^T H x + f^T x`` s.t. ``lb <= x <= ub`` and
``lower <= A x <= upper`` (rows with ``lower == upper`` are equalities; an unused row has
``lower = -inf``). Building the problem is separate from solving it, so that a test can
inspect what a tick asks for.

Solvers, all with ``solve(problem) -> x`` raising :class:`NoSolutionFound`:

- :class:`DaqpSolver` (default, as in the paper): the problem copied into one DAQP
  workspace, updated and solved there.
- :class:`DrakeSolver`: a ``MathematicalProgram`` built once for the shape (quadratic cost,
  bounding box, one linear constraint) whose coefficients are updated per solve with
  ``UpdateCoefficients``/``set_bounds``; solved by Drake's Clarabel or OSQP.
"""

from __future__ import annotations

import dataclasses as dc
import math

import daqp
import numba
import numpy as np
from pydrake.solvers import (
    ClarabelSolver,
    MathematicalProgram,
    OsqpSolver,
    SolverOptions,
)

from sewb_drake.control import daqp_c
from sewb_drake.errors import NoSolutionFound

INF = 1e30  # DAQP's infinity


@dc.dataclass
class QpProblem:
    H: np.ndarray  # (n, n) positive definite
    f: np.ndarray  # (n,)
    lb: np.ndarray  # (n,) variable bounds
    ub: np.ndarray
    A: np.ndarray  # (m, n)
    lower: np.ndarray  # (m,)
    upper: np.ndarray  # (m,)

    @staticmethod
    def allocate(n: int, m: int) -> QpProblem:
        return QpProblem(np.eye(n), np.zeros(n), np.full(n, -INF), np.full(n, INF),
                         np.zeros((m, n)), np.full(m, -INF), np.full(m, INF))

    @property
    def num_variables(self) -> int:
        return len(self.f)

    @property
    def num_rows(self) -> int:
        return len(self.lower)

    def clear_rows(self) -> None:
        self.A[:] = 0.0
        self.lower[:] = -INF
        self.upper[:] = INF

    def violation(self, x: np.ndarray) -> float:
        """Largest violation of any bound or row by x (0 when x is feasible)."""
        ax = self.A @ x
        used_lo = self.lower > -INF / 2
        used_hi = self.upper < INF / 2
        worst = 0.0
        if used_lo.any():
            worst = max(worst, float(np.max(self.lower[used_lo] - ax[used_lo], initial=0.0)))
        if used_hi.any():
            worst = max(worst, float(np.max(ax[used_hi] - self.upper[used_hi], initial=0.0)))
        worst = max(worst, float(np.max(self.lb - x, initial=0.0)),
                    float(np.max(x - self.ub, initial=0.0)))
        return worst


class DaqpSolver:
    """DAQP on copies of the problem's arrays (dense, dual active set).

    One DAQP workspace per solver, set up by the first solve and updated in place by the
    next ones: no allocation per solve but the answer's copy. With the pinned daqp
    version the workspace is DAQP's C struct, updated and solved in one compiled call
    (:mod:`sewb_drake.control.daqp_c`); with any other version it is a ``daqp.Model``, the same C
    calls through DAQP's Python wrapper (a few µs more a solve).

    Each solve starts from the rows' own senses (no warm start), so its answer does not
    depend on the previous problem: that is why every update passes the senses,
    unchanged or not. Without them DAQP starts from the last solve's working set, and on
    Exp 1's recorded primary QPs (failing ones among them) its answers then differ from
    the fresh ones, by up to 5e8.
    """

    name = "daqp"

    def __init__(self, n: int, m: int, direct: bool | None = None):
        """``direct``: the C path (default: when :func:`daqp_c.available`); False forces
        ``daqp.Model``."""
        self._w = daqp_c.Workspace(n, m)
        self._w.H[:] = np.nan  # no H held yet: the first problem's is new
        self._direct = daqp_c.available() if direct is None else direct
        if self._direct and not daqp_c.available():
            raise ValueError(f"DAQP's C path needs daqp {daqp_c.LAYOUT_VERSION}, whose "
                             f"struct layout it declares; installed: "
                             f"{daqp_c.installed_version()}")
        self._model = None if self._direct else daqp.Model()
        self._model_set_up = False
        self.last_status = ""
        # compiled (or loaded from numba's cache) here, not in the first control tick
        p = QpProblem.allocate(n, m)  # a throwaway problem into throwaway arrays
        _load(p.H, p.f, p.A, p.lb, p.ub, p.lower, p.upper, np.eye(n), np.zeros(n),
              np.zeros((m, n)), np.zeros(n + m), np.zeros(n + m), np.zeros(n + m, np.int32))
        if self._direct:  # bounds crossed: it returns before it reaches DAQP
            p.lb[:], p.ub[:] = 1.0, 0.0
            w = daqp_c.Workspace(n, m)
            _load_and_solve(p.H, p.f, p.A, p.lb, p.ub, p.lower, p.upper, w.H, w.f, w.A, w.bu,
                            w.bl, w.sense, w.workspace, w.problem, w.result, w.x)

    def solve(self, p: QpProblem) -> np.ndarray:
        w = self._w
        if self._direct and w.is_set_up:  # most solves: load and solve in one compiled call
            flags, flag, exitflag, finite = _load_and_solve(
                p.H, p.f, p.A, p.lb, p.ub, p.lower, p.upper, w.H, w.f, w.A, w.bu, w.bl,
                w.sense, w.workspace, w.problem, w.result, w.x)
            if flags & _CROSSED:
                raise NoSolutionFound(self.name, "crossed bounds")
            if flag < 0:
                w.release()  # set up afresh next time
                self._setup_failed(flag)
            return self._answer(exitflag, finite)
        flags = _load(p.H, p.f, p.A, p.lb, p.ub, p.lower, p.upper, w.H, w.f, w.A, w.bu, w.bl,
                      w.sense)
        if flags & _CROSSED:
            raise NoSolutionFound(self.name, "crossed bounds")
        if self._direct:
            return self._answer(*self._set_up_and_solve())
        exitflag = self._solve_model(flags & _NEW_H)
        return self._answer(exitflag, all_finite(w.x))

    def _answer(self, exitflag: int, finite: bool) -> np.ndarray:
        self.last_status = str(exitflag)
        if exitflag < 1 or not finite:
            raise NoSolutionFound(self.name, self.last_status)
        return self._w.x.copy()

    def _set_up_and_solve(self) -> tuple[int, bool]:
        """The C path's first solve, or the first after a failed one: DAQP's set-up reads
        every array, then the solve."""
        w = self._w
        flag = w.setup()
        if flag < 0:
            self._setup_failed(flag)
        # mask 0: no update, so no factorization that could fail (its flag is 0)
        _, exitflag, finite = daqp_c.update_and_solve(0, w.workspace, w.problem, w.result, w.x)
        return exitflag, finite

    def _solve_model(self, new_h: int) -> int:
        w, model = self._w, self._model
        if not self._model_set_up:
            flag, _ = model.setup(w.H, w.f, w.A, w.bu, w.bl, w.sense)
            self._model_set_up = flag >= 0
        elif new_h:  # H is refactored only when it changed
            flag = model.update(H=w.H, f=w.f, A=w.A, bupper=w.bu, blower=w.bl, sense=w.sense)
        else:
            flag = model.update(f=w.f, A=w.A, bupper=w.bu, blower=w.bl, sense=w.sense)
        if flag < 0:
            self._model_set_up = False  # set up afresh next time
            self._setup_failed(flag)
        x, _, exitflag, _ = model.solve()
        w.x[:] = x
        return exitflag

    def _setup_failed(self, flag: int):
        self._w.H[:] = np.nan  # the next set-up factorizes whatever H comes
        self.last_status = f"setup {flag}"
        raise NoSolutionFound(self.name, self.last_status)


_CROSSED, _NEW_H = 1, 2
_UPDATE_ALL_BUT_H = (daqp_c.UPDATE_A | daqp_c.UPDATE_F | daqp_c.UPDATE_BOUNDS
                     | daqp_c.UPDATE_SENSE)


@numba.njit(cache=True)
def _load_and_solve(H, f, A, lb, ub, lower, upper, H_held, f_held, A_held, bu, bl, sense,
                    workspace, problem, result, x):
    """_load, then (unless the bounds crossed) daqp_c.update_and_solve on a workspace that
    is set up: (_load's flags, the update's flag, DAQP's exit flag, x finite)."""
    flags = _load(H, f, A, lb, ub, lower, upper, H_held, f_held, A_held, bu, bl, sense)
    if flags & _CROSSED:
        return flags, 0, 0, False
    mask = _UPDATE_ALL_BUT_H | (daqp_c.UPDATE_H if flags & _NEW_H else 0)
    flag, exitflag, finite = daqp_c.update_and_solve(mask, workspace, problem, result, x)
    return flags, flag, exitflag, finite


@numba.njit(cache=True)
def _load(H, f, A, lb, ub, lower, upper, H_held, f_held, A_held, bu, bl, sense):
    """The problem into DAQP's arrays: ``f`` and ``A`` copied; the bounds (variables
    first, then rows) into ``bu`` and ``bl``; the senses (5: an equality row) into
    ``sense``; ``H`` into ``H_held`` when it differs. Returns the flags _CROSSED (a lower
    bound above its upper) and _NEW_H."""
    n, flags = lb.shape[0], 0
    for i in range(n):
        f_held[i] = f[i]
        bu[i], bl[i] = ub[i], lb[i]
        if lb[i] > ub[i]:
            flags |= _CROSSED
    A_held[:, :] = A
    for i in range(lower.shape[0]):
        bu[n + i], bl[n + i] = upper[i], lower[i]
        sense[n + i] = 5 if upper[i] <= lower[i] else 0
        if lower[i] > upper[i]:
            flags |= _CROSSED
    for i in range(n):
        for j in range(n):
            if H[i, j] != H_held[i, j]:
                H_held[:, :] = H
                return flags | _NEW_H
    return flags


class DrakeSolver:
    """A MathematicalProgram of the problem's shape, solved by Drake's Clarabel or OSQP."""

    def __init__(self, n: int, m: int, solver: str = "clarabel"):
        self.name = solver
        self._prog = MathematicalProgram()
        self._x = self._prog.NewContinuousVariables(n, "x")
        self._cost = self._prog.AddQuadraticCost(np.eye(n), np.zeros(n), self._x,
                                                 is_convex=True)
        self._box = self._prog.AddBoundingBoxConstraint(-np.inf, np.inf, self._x)
        self._rows = self._prog.AddLinearConstraint(np.zeros((m, n)), np.full(m, -np.inf),
                                                    np.full(m, np.inf), self._x)
        self._solver = ClarabelSolver() if solver == "clarabel" else OsqpSolver()
        self._options = SolverOptions()
        if solver == "clarabel":
            for key in ("tol_gap_abs", "tol_gap_rel", "tol_feas"):
                self._options.SetOption(ClarabelSolver.id(), key, 1e-10)
        if solver == "osqp":
            for key, value in (("eps_abs", 1e-7), ("eps_rel", 1e-7), ("polishing", 1),
                               ("max_iter", 20000)):
                self._options.SetOption(OsqpSolver.id(), key, value)
        self.last_status = ""

    @property
    def program(self) -> MathematicalProgram:
        return self._prog

    def load(self, p: QpProblem) -> None:
        """Writes the problem's numbers into the program (no new constraints)."""
        self._cost.evaluator().UpdateCoefficients(p.H, p.f, 0.0, is_convex=True)
        self._box.evaluator().set_bounds(_inf(p.lb), _inf(p.ub))
        self._rows.evaluator().UpdateCoefficients(p.A, _inf(p.lower), _inf(p.upper))

    def solve(self, p: QpProblem) -> np.ndarray:
        self.load(p)
        result = self._solver.Solve(self._prog, None, self._options)
        self.last_status = result.get_solution_result().name
        x = result.GetSolution(self._x)
        if not result.is_success() or not all_finite(x):
            raise NoSolutionFound(self.name, self.last_status)
        return np.asarray(x)


class SoftBrakeSolver:
    """min |x|^2 + rho |s|^2 s.t. A x + s >= lower, s >= 0, lb <= x <= ub (DAQP, slacks).

    The fallback of the primary QP: with rho large this is the point of least violation
    of the rows closest to zero velocity. Only rows with a finite lower bound are used.
    """

    name = "daqp_soft"

    def __init__(self, n: int, m: int, rho: float = 1e4):
        self._n, self._m, self._rho = n, m, rho
        self._inner = DaqpSolver(n + m, m)
        self._p = QpProblem.allocate(n + m, m)
        self._p.H = np.diag(np.concatenate([np.full(n, 2.0), np.full(m, 2.0 * rho)]))
        self._p.A[:, n:] = np.eye(m)
        self._p.lb[n:] = 0.0
        self._ones = np.ones(m)
        self._all_rows = np.arange(m)
        self.last_status = ""
        # compiled (or loaded from numba's cache) here, not in the first fallback tick
        _soft_rows(self._p.A[:, :n].copy(), np.full(m, -INF), self._all_rows, self._ones,
                   np.zeros((m, n + m)), np.zeros(m), np.zeros(n + m), n)

    def solve(self, p: QpProblem, row_weight: np.ndarray | None = None,
              base_box: tuple[float, float, float, float] | None = None,
              rows: np.ndarray | None = None, ub: np.ndarray | None = None) -> np.ndarray:
        """``row_weight`` (m,) scales rows (A and lower alike): the same constraint, its
        violation costing that much more. ``base_box`` (v_lo, v_hi, omega_lo, omega_hi)
        narrows the bounds of x_0 and x_1 (the base's inputs) to it, within p's.
        ``rows``: the rows of p to take, in their order (int array; None: all of them),
        weighted by row_weight's first len(rows) entries; the problem is the same as one
        whose first rows are these and whose others are unused. ``ub`` (n,): x's upper
        bounds instead of p's."""
        n, q = self._n, self._p
        w = self._ones if row_weight is None else row_weight
        q.lb[:n], q.ub[:n] = p.lb, p.ub if ub is None else ub
        if base_box is not None:
            v_lo, v_hi, w_lo, w_hi = base_box
            for i, lo, hi in ((0, v_lo, v_hi), (1, w_lo, w_hi)):
                if not (lo <= q.ub[i] and hi >= q.lb[i]):  # out of the drives' reach this
                    lo = hi = q.ub[i] if hi > q.ub[i] else q.lb[i]  # tick: towards it at
                q.lb[i], q.ub[i] = max(q.lb[i], lo), min(q.ub[i], hi)  # their most
        _soft_rows(p.A, p.lower, self._all_rows if rows is None else rows, w, q.A, q.lower,
                   q.ub, n)
        x = self._inner.solve(q)
        self.last_status = self._inner.last_status
        return np.clip(x[:n], q.lb[:n], q.ub[:n])


@numba.njit(cache=True)
def _soft_rows(A, lower, rows, w, qA, q_lower, q_ub, n):
    """The soft brake's rows: row i of q is row rows[i] of (A, lower) scaled by w[i], for i
    < len(rows), the others unused; a used row (finite lower bound) gets its slack (upper
    bound +inf), an unused one none (0)."""
    k = rows.shape[0]
    for i in range(qA.shape[0]):
        used = False
        if i < k:
            r = rows[i]
            for j in range(n):
                qA[i, j] = A[r, j] * w[i]
            used = lower[r] > -INF / 2
            q_lower[i] = lower[r] * w[i] if used else -INF
        else:
            for j in range(n):
                qA[i, j] = 0.0
            q_lower[i] = -INF
        q_ub[n + i] = INF if used else 0.0


def solve_checked(solver, p: QpProblem, tol: float = 1e-6) -> np.ndarray:
    """``solver.solve(p)``, raising NoSolutionFound also when the answer violates a row or a
    bound by more than ``tol`` (relative to the largest finite row bound)."""
    x = solver.solve(p)
    scale = 1 + float(np.abs(p.lower[p.lower > -INF / 2]).max(initial=0.0))
    if p.violation(x) > tol * scale:
        raise NoSolutionFound(solver.name, f"violation {p.violation(x):.2e}")
    return np.clip(x, p.lb, p.ub)  # rounding only: the check passed


def all_finite(x: np.ndarray) -> bool:
    """True when no entry of x is NaN or infinite. A float array is checked in one
    compiled loop (a seventh of a numpy reduction's cost, about ten times a tick), flat;
    anything else by its sum (a finite sum beyond 1.8e308 also reads as non-finite, on the
    safe side)."""
    if x.dtype is _FLOAT64:
        return _all_finite_vector(x if x.ndim == 1 else x.ravel())
    return math.isfinite(float(np.add.reduce(x, axis=None)))


_FLOAT64 = np.dtype(np.float64)  # a singleton: ``is`` is the cheap test


@numba.njit(cache=True)
def _all_finite_vector(x):
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    return True


# compiled (or loaded from numba's cache) on import, for contiguous and strided vectors
_all_finite_vector(np.zeros(1))
_all_finite_vector(np.zeros(2)[::2])


def _inf(b: np.ndarray) -> np.ndarray:
    out = b.copy()
    out[out >= INF / 2] = np.inf
    out[out <= -INF / 2] = -np.inf
    return out


def make_solver(name: str, n: int, m: int):
    if name == "daqp":
        return DaqpSolver(n, m)
    if name in ("clarabel", "osqp"):
        return DrakeSolver(n, m, name)
    raise ValueError(f"solver {name!r}: expected 'daqp', 'clarabel' or 'osqp'")
