"""SEWB's primary QP (paper Eq. QP): min |u - u_d|^2 subject to every constraint family.

:class:`SewbPolicy` is the controller's math without Drake systems: given the tick's
kinematics, barriers and nominal command it fills a QP of fixed shape (built once), solves
it, checks the answer, and falls back when it must. First, while a pole's sweep would hit
the base where it stands, the nominal's (v, omega) is set to the steering's arc
(escape.py, ``escape_steer_kinds``); the QP filters it as any nominal, and with
``steer_commit`` the base is held to the arc, the steered obstacles' base rows left out
(a backup maneuver: escape.py). Then:

1. the full QP (CBF + ACI + joint limits + self collision + velocity bounds). With
   ``aci_soft_weight`` > 0 (the default) the ACI rows are soft, l.u + s >= T with s >= 0
   at cost rho s^2: Theorem 1 makes CBF + ACI feasible on their own, but the joint-limit
   and reach barriers can still leave no room for the ACI's push; the CBF rows stay hard;
2. on failure, the same without the arm's ACI row ("no_arm_aci"): Theorem 1 covers one
   CBF + ACI pair, and the arm's and the base's ACI can ask for opposite base motions;
3. on failure, without any ACI row ("cbf_only");
4. on failure, a braking QP with the remaining rows made soft ("soft_brake"):
   min |u|^2 + rho |s|^2 s.t. G u + s >= h, s >= 0 and the velocity bounds. It always has
   a solution; when the rows cannot all hold (an obstacle faster than the robot's escape,
   two threats squeezing the robot), it violates them the least. A plain stop would wait
   for the ball. With ``brake_urgency`` (the default) each CBF row is weighed by
   1 / its distance first, the closing speed relative to the distance (the base's rows
   by 1 / h_b; the arm's by 1 / d^2, h_m being about d^2 / 2, so that its row is about
   d grad d): otherwise the arm's row, a tenth as steep at 0.1 m, looks cheap to violate
   and the nearer threat is the one let through;
5. if even that fails, zero velocity ("stop"), which satisfies every static CBF row while
   h >= 0.

The command is never NaN, never the raw nominal, and always inside the velocity bounds.
"""

from __future__ import annotations

import dataclasses as dc
import enum
import math

import numba
import numpy as np

from sewb_drake.control.constraints import (
    Memory,
    Rows,
    Tick,
    directional_rows,
    make_families,
    max_rows,
)
from sewb_drake.control.drive_plan import DrivePlan
from sewb_drake.control.escape import STEER_BAND
from sewb_drake.control.methods import directional_families, plugins_of
from sewb_drake.control.qp import INF, QpProblem, SoftBrakeSolver, make_solver
from sewb_drake.control.scene_barriers import ArmBarrier, Barriers
from sewb_drake.errors import NoSolutionFound
from sewb_drake.model.kinematics import Kinematics
from sewb_drake.model.robot import NQ, NU, RobotLimits
from sewb_drake.scene.scenario import ControllerConfig, PredictorConfig

FEASIBILITY_TOL = 1e-6
REACH_SHARE = 0.9  # a row out of the drives' reach is asked for this share of their range
_PROBLEM_FIELDS = tuple(f.name for f in dc.fields(QpProblem))  # H, f, lb, ub, A, ...


class Fallback(enum.IntEnum):
    NONE = 0
    NO_ARM_ACI = 1  # the arm's ACI row dropped
    CBF_ONLY = 2  # every ACI row dropped
    SOFT_BRAKE = 3  # the rows softened: the least violation, then the least motion
    STOP = 4


@dc.dataclass
class Outcome:
    u: np.ndarray  # (9,) the command
    fallback: Fallback
    status: str  # the solver's status of the last attempt
    active: dict[str, int]  # active rows per family
    num_rows: int
    aci_relaxation: float = 0.0  # sum of the soft ACI rows' slacks
    escape_arc: int = 0  # the brake's escape arc that bounded the command (index + 1), 0 none
    steer_arc: int = 0  # the arc the nominal's base command was set to (index + 1), 0 none


class SewbPolicy:
    """Builds and solves the primary QP; see the module docstring."""

    def __init__(self, *, config: ControllerConfig, limits: RobotLimits, num_obstacles: int,
                 escape=None, predictor_horizon_s: float = PredictorConfig.horizon_s,
                 plan: DrivePlan | None = None, failure_rate: float = 0.0,
                 failure_seed: int = 0, num_spheres: int | None = None,
                 separation: np.ndarray | None = None):
        self.config = config
        # an injected fault (faults.solver_failure_rate): the QP solves of a tick fail with
        # this probability, drawn once per tick from a generator seeded by the run's seed
        self._failure_rate = float(failure_rate)
        self._failures = np.random.default_rng([failure_seed, 53])
        self._fail_tick = False
        self.failures_injected = 0  # ticks whose solves were made to fail
        self.plan = plan  # planning within the drives (control/drive_plan.py), or None
        self.rows_out_of_reach = 0  # rows the drives could not meet, braked along instead
        # the brake's escape and the nominal's steering (escape.BrakeEscape), or None
        self.escape = escape
        self.limits = limits
        # num_spheres: the moving obstacles come first (the rest are the map's; with the
        # route the base ACI leaves those to it)
        # separation: per obstacle index, whether its base rows keep the speed-and-separation
        # bound (controller.separation_kinds)
        self.families = make_families(config, limits, predictor_horizon_s, plan, num_spheres,
                                      separation)
        # the directional families (soft with aci_soft_weight, dropped by the fallbacks:
        # the arm's first, then both) and a plug-in's shaped reference (control.methods)
        self._base_directional, self._arm_directional = directional_families(config)
        self._soft_families = self._base_directional + self._arm_directional
        # the QPs tried in turn: the full one, then (fallback "cascade") without the arm's
        # ACI row, then without any directional row
        self._attempts = ((Fallback.NONE, ()),) + (() if config.fallback == "stop" else (
            (Fallback.NO_ARM_ACI, self._arm_directional),
            (Fallback.CBF_ONLY, self._soft_families)))
        shapers = [p.shape_reference for p in plugins_of(config) if p.shape_reference]
        if len(shapers) > 1:
            raise ValueError(f"controller: {len(shapers)} plug-ins shape the reference: "
                             "expected at most one")
        self._shape_reference = shapers[0] if shapers else None
        # Variables: u (9), then one slack per possible ACI row (num_obstacles base + 1 arm)
        # when the ACI rows are soft (aci_soft_weight > 0): l.u + s >= T, s >= 0, cost rho s^2.
        self._num_slack = (directional_rows(config, num_obstacles)
                           if config.aci_soft_weight > 0 else 0)
        nx = NU + self._num_slack
        self.problem = QpProblem.allocate(nx, max_rows(config, num_obstacles))
        self.problem.H = np.diag(np.concatenate([np.full(NU, 2.0),
                                                 np.full(self._num_slack,
                                                         2.0 * config.aci_soft_weight)]))
        self.problem.lb[:NU], self.problem.ub[:NU] = -limits.u_max, limits.u_max
        self.problem.lb[NU:] = self.problem.ub[NU:] = 0.0
        self._solver = make_solver(config.solver, nx, self.problem.num_rows)
        self._soft = SoftBrakeSolver(nx, self.problem.num_rows)
        self._soft_ub = self.problem.ub.copy()  # the soft brake's: no slack columns open
        self._soft_ub[NU:] = 0.0
        self._urgency = np.ones(self.problem.num_rows)  # row weights of the soft brake
        self._num_used = 0  # rows used by the last build_qp, from row 0
        self._layout: tuple = ()  # (family, rows) per block of the last build_qp
        self._family_names: list[str] = []  # family index -> name, as the rows come
        self._family_index: dict[str, int] = {}
        self._row_family = np.zeros(self.problem.num_rows, np.int64)  # family index per row
        self._margin = np.zeros(self.problem.num_rows)
        self._x = np.zeros(nx)
        self._counts = np.zeros(0, np.int64)
        self._directional = np.zeros(0, bool)  # per family index: dropped by the fallbacks
        # Compiled loops compile (or load from numba's cache) here, not in the first control
        # tick: each family once on a robot at rest, with nothing near and with the arm
        # inside its ACI's distance (the arm's l*), and the checks.
        at_rest = Kinematics.make(np.zeros(NQ), np.zeros(3), np.zeros((6, NU)))
        arm = ArmBarrier(h=0.0, grad=np.ones(NU), grad_predicted=np.ones(NU), dh_dt=0.0,
                         min_distance=0.1)
        for bars in (Barriers([], None), Barriers([], arm)):
            self.rows(Tick(at_rest, bars, np.zeros(NU),
                           Memory.view(np.zeros(Memory.size(num_obstacles)), num_obstacles)))
        _linear_cost(np.zeros(NU), np.zeros(nx))
        _violation(self.problem.A, self.problem.lower, self.problem.lb, self.problem.ub,
                   self._x, 0, self._margin, self._x.copy())
        _first_nonfinite(self.problem.A, self.problem.lower, 0)
        _count_active(self._margin[:0], self._row_family, self.problem.lb, self.problem.ub,
                      self._x, self._counts)
        _clamp_to_reach(self.problem.A, self.problem.lower.copy(), self.problem.lb,
                        self.problem.ub, 0, self._row_family, np.zeros(1, bool), REACH_SHARE)
        _out_of_reach(self.problem.A, self.problem.lower, self.problem.lb, self.problem.ub, 0,
                      self._row_family, np.zeros(1, bool), FEASIBILITY_TOL)
        # the last failure (for diagnosis, see last_failure) and its problem's numbers
        self._failure: NoSolutionFound | None = None
        self._failure_problem = QpProblem.allocate(nx, self.problem.num_rows)

    def bound_views(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lb, ub, the soft brake's ub) of the command (9 each), views to write the
        bounds of the next solves into in place (drive_plan.plan_tick: the drives' reach)."""
        return self.problem.lb[:NU], self.problem.ub[:NU], self._soft_ub[:NU]

    def rows(self, tick: Tick) -> list[Rows]:
        return [f.compute_qp_inequalities(tick) for f in self.families]

    def build_qp(self, tick: Tick, blocks: list[Rows], skip: tuple[str, ...] = ()) -> QpProblem:
        """The blocks' rows from row 0 on, those of the families in ``skip`` left out; rows
        past them unused (lower = -inf). Each soft row gets its own slack column."""
        p = self.problem
        u_ref = tick.u_d
        if self._shape_reference is not None:  # a plug-in's (the double CBF's) reference
            u_ref = self._shape_reference(tick, self.config)
        _linear_cost(u_ref, p.f)
        used, layout, k = [], [], 0  # one pass: the blocks used, their layout, their rows
        for b in blocks:
            r = len(b.h)
            if r and b.family not in skip:
                used.append(b)
                layout.append((b.family, r))
                k += r
        A, lower, was = p.A, p.lower, self._num_used
        if was > k:  # rows the last problem used and this one does not
            A[k:was] = 0.0
            lower[k:was] = -INF
        if used:  # two copies for every block (the rows' upper bounds stay +inf)
            np.concatenate([b.G for b in used], out=A[:k, :NU])
            np.concatenate([b.h for b in used], out=lower[:k])
        layout = tuple(layout)
        if layout != self._layout:  # the rows' families and slack columns, when they changed
            self._write_layout(layout, max(k, was))
        self._num_used = k
        return p

    def _write_layout(self, layout: tuple, rows: int) -> None:
        """Each row's family index and, with soft directional rows, the slack columns
        (one per soft row, in row order; the others' columns zero): both follow from the
        layout alone, and nothing else writes them."""
        p = self.problem
        row, s = 0, NU
        if self._num_slack:
            p.A[:rows, NU:] = 0.0
            p.ub[NU:] = 0.0
        for family, r in layout:
            self._row_family[row:row + r] = self._index_of(family)
            if self._num_slack and family in self._soft_families:
                for i in range(r):
                    p.A[row + i, s] = 1.0
                    p.ub[s] = INF
                    s += 1
            row += r
        self._layout = layout

    def _index_of(self, family: str) -> int:
        index = self._family_index.get(family)
        if index is None:
            index = self._family_index[family] = len(self._family_names)
            self._family_names.append(family)
            self._counts = np.zeros(len(self._family_names), np.int64)
            self._directional = np.array([f in self._soft_families for f in self._family_names])
        return index

    def _row_urgency(self, blocks: list[Rows], skip: tuple[str, ...]) -> np.ndarray | None:
        """The soft brake's row weights, in build_qp's row order (None: unweighted)."""
        if not self.config.brake_urgency:
            return None
        w = self._urgency
        w[:] = 1.0
        k = 0
        for block in blocks:
            if block.family in skip:
                continue
            if block.urgency is not None:
                w[k:k + len(block.h)] = block.urgency
            k += len(block.h)
        return w

    def _solve_checked(self, p: QpProblem) -> tuple[np.ndarray, np.ndarray, float]:
        """The solution x = (u, s), the margin of the used rows (all rows G x >= h) and the
        slacks' sum."""
        if self._fail_tick:
            raise NoSolutionFound(self._solver.name, "failure injected (faults)")
        x = self._solver.solve(p)
        clipped = self._x  # rounding only when the check below passes
        worst, scale, slack = _violation(p.A, p.lower, p.lb, p.ub, x, self._num_used,
                                         self._margin, clipped)
        if worst > FEASIBILITY_TOL * (1.0 + scale):
            raise NoSolutionFound(self._solver.name, f"violation {worst:.2e}")
        return clipped.copy(), self._margin[:self._num_used], slack

    def __call__(self, tick: Tick) -> Outcome:
        if self._failure_rate > 0:
            self._fail_tick = bool(self._failures.random() < self._failure_rate)
            self.failures_injected += self._fail_tick
        steer = -1
        if self.escape is not None and self.escape.steer_ignored is not None:
            steer, v_arc, w_arc = self.escape.steer(tick)  # a pole's sweep: an arc
            if steer >= 0:
                u_d = tick.u_d.copy()
                u_d[0], u_d[1] = v_arc, w_arc
                tick = dc.replace(tick, u_d=u_d)
        if steer >= 0 and self.config.steer_commit:
            outcome = self._solve_committed(tick, v_arc, w_arc)
        else:
            outcome = self._solve(tick)
        outcome.steer_arc = steer + 1
        return outcome

    def _solve_committed(self, tick: Tick, v_arc: float, w_arc: float) -> Outcome:
        """The tick's QP with the base held to the steering's arc (``steer_commit``): its
        (v, omega) bounds narrowed to STEER_BAND about (v_arc, w_arc), within this tick's
        (the drives' reach: where the arc's command is out of it, the bound nearest it),
        and the base's barriers of the steered obstacles left out (the arc was scored
        against them). The bounds are put back after the solve."""
        steered = self.escape.steered  # per sphere, this tick's; the statics (after them) not
        n = len(steered)
        bars = tick.barriers
        tick = dc.replace(tick, barriers=dc.replace(
            bars, base=[b for b in bars.base if b.obstacle >= n or not steered[b.obstacle]],
            closest=[b for b in bars.closest if b.obstacle >= n or not steered[b.obstacle]]))
        p = self.problem
        saved = (p.lb[:2].copy(), p.ub[:2].copy(), self._soft_ub[:2].copy())
        for i, (target, band) in enumerate(((v_arc, STEER_BAND[0]), (w_arc, STEER_BAND[1]))):
            lo, hi = p.lb[i], p.ub[i]
            p.lb[i] = min(max(target - band, lo), hi)
            p.ub[i] = self._soft_ub[i] = min(max(target + band, lo), hi)
        try:
            return self._solve(tick)
        finally:
            p.lb[:2], p.ub[:2], self._soft_ub[:2] = saved

    def _solve(self, tick: Tick) -> Outcome:
        blocks = self.rows(tick)
        status = ""
        p = self.build_qp(tick, blocks)
        bad = _first_nonfinite(p.A, p.lower, self._num_used)
        if bad >= 0:  # a barrier that could not be evaluated: the solvers would skip its row
            family = self._family_names[self._row_family[bad]]
            self._keep_failure(NoSolutionFound("rows", f"row {bad} ({family}) not finite"), p)
            return Outcome(np.zeros(NU), Fallback.STOP, f"{family} row not finite", {},
                           self._num_used)
        if self.plan is not None:  # a row the drives cannot meet this tick: braking along
            # it at REACH_SHARE of the most they can (drive_plan.py)
            self.rows_out_of_reach += _clamp_to_reach(
                p.A, p.lower, p.lb, p.ub, self._num_used, self._row_family, self._directional,
                REACH_SHARE)
        row = _out_of_reach(p.A, p.lower, p.lb, p.ub, self._num_used, self._row_family,
                            self._directional, FEASIBILITY_TOL)
        if row >= 0:  # a row every QP below keeps that no command within the bounds meets
            family = self._family_names[self._row_family[row]]
            self._keep_failure(NoSolutionFound("bounds", f"row {row} ({family}) out of reach"),
                               p)
        else:
            for fallback, skip in self._attempts:
                if skip and not any(b.family in skip and len(b.h) for b in blocks):
                    continue  # nothing to drop: the same QP again would fail again
                if skip:
                    p = self.build_qp(tick, blocks, skip)
                try:
                    x, margin, slack = self._solve_checked(p)
                except NoSolutionFound as e:
                    status = e.status
                    self._keep_failure(e, p)
                    continue
                tick.memory.brake_ticks[0] = 0.0
                return Outcome(x[:NU], fallback, self._solver.last_status,
                               self._active(p, x, margin), self._num_used, slack)
        if self.config.fallback == "stop":  # no fallback: zero velocity, counted as a stop
            return Outcome(np.zeros(NU), Fallback.STOP, status or "no solution", {},
                           self._num_used)
        # The soft brake: the rows built last (the full QP's, or the CBF-only fallback's)
        # but the directional ones, in their order, with no slack columns of the primary
        # QP: the problem the build without the directional families gives, without that
        # build (and the slack columns' rewrites it and the next tick's build would make).
        skip = self._soft_families
        rows = np.flatnonzero(~self._directional[self._row_family[:self._num_used]])
        tick.memory.brake_ticks[0] += 1.0
        arc = self.escape.bounds(tick) if self.escape is not None else None
        try:
            x = self._soft.solve(p, self._row_urgency(blocks, skip), arc, rows, self._soft_ub)
            return Outcome(x[:NU], Fallback.SOFT_BRAKE, self._soft.last_status, {}, len(rows),
                           escape_arc=int(tick.memory.escape_arc[0]) if arc is not None else 0)
        except NoSolutionFound as e:
            status = e.status
        return Outcome(np.zeros(NU), Fallback.STOP, status, {}, len(rows))

    @property
    def last_failure(self) -> tuple[NoSolutionFound, QpProblem] | None:
        """The last failure and a copy of its problem, for diagnosis (None: no failure
        yet); each read is a copy of its own."""
        if self._failure is None:
            return None
        p = self._failure_problem
        return self._failure, dc.replace(
            p, **{name: getattr(p, name).copy() for name in _PROBLEM_FIELDS})

    def _keep_failure(self, error: NoSolutionFound, p: QpProblem) -> None:
        """Keeps the failure and its problem's numbers (copied into arrays of the policy's
        own: a fallback tick's copy is 7 array copies, not 7 new arrays and a problem).
        The error is kept without its traceback: its frames reach the Drake update that
        called the policy, and would keep that update's Context and DiscreteValues
        wrappers alive past the simulator that owns them (a use after free: a later
        controller built in the same process crashed)."""
        self._failure = error.with_traceback(None)
        kept = self._failure_problem  # p is self.problem: the same shapes
        for name in _PROBLEM_FIELDS:
            np.copyto(getattr(kept, name), getattr(p, name))

    def _active(self, p: QpProblem, x: np.ndarray, margin: np.ndarray) -> dict[str, int]:
        """Rows at their bound per family (a soft ACI row counts while it is relaxed too)."""
        counts = self._counts
        bounds = _count_active(margin, self._row_family, p.lb, p.ub, x, counts)
        active = {self._family_names[i]: c for i, c in enumerate(counts.tolist()) if c}
        if bounds:
            active["velocity_bounds"] = bounds
        return active


@numba.njit(cache=True)
def _linear_cost(u_ref, f):
    """f[:9] = -2 u_ref: |u - u_ref|^2 = u.u - 2 u_ref.u + const (the slacks' f stays)."""
    for i in range(NU):
        f[i] = -2.0 * u_ref[i]


@numba.njit(cache=True)
def _violation(A, lower, lb, ub, x, n, margin, clipped):
    """(the largest violation by x of a used row (the first n, G x >= h) or a bound, the
    largest |h| of the used rows, the sum of the clipped slacks x[NU:]); the rows' margins
    and x clipped to the bounds into ``margin`` and ``clipped``."""
    worst = scale = slack = 0.0
    for i in range(n):
        total = 0.0
        for j in range(x.shape[0]):
            total += A[i, j] * x[j]
        margin[i] = total - lower[i]
        worst = max(worst, -margin[i])
        scale = max(scale, abs(lower[i]))
    for j in range(x.shape[0]):
        clipped[j] = min(max(x[j], lb[j]), ub[j])
        worst = max(worst, abs(x[j] - clipped[j]))
        if j >= NU:
            slack += clipped[j]
    return worst, scale, slack


@numba.njit(cache=True)
def _count_active(margin, family, lb, ub, x, counts):
    """Per family the rows at their bound (margin <= 1e-6) into ``counts``; returns how
    many of the 9 inputs are at a velocity bound."""
    counts[:] = 0
    for i in range(margin.shape[0]):
        if margin[i] <= 1e-6:
            counts[family[i]] += 1
    bounds = 0
    for j in range(NU):
        if x[j] <= lb[j] + 1e-7 or x[j] >= ub[j] - 1e-7:
            bounds += 1
    return bounds


@numba.njit(cache=True)
def _first_nonfinite(A, lower, n):
    """The first of the n used rows G x >= h with a NaN or an infinite entry, -1 when there
    is none (a used row's h is finite: only unused rows have -inf). DAQP and the answer
    check would pass over such a row, leaving its constraint out."""
    for i in range(n):
        if not math.isfinite(lower[i]):
            return i
        for j in range(A.shape[1]):
            if not math.isfinite(A[i, j]):
                return i
    return -1


@numba.njit(cache=True)
def _row_range(A, i, lb, ub):
    """(lo, hi, |G|_1) of row i's G u over the bounds lb <= u <= ub (its first NU columns)."""
    hi = lo = g1 = 0.0
    for j in range(NU):
        g = A[i, j]
        hi += g * ub[j] if g > 0.0 else g * lb[j]
        lo += g * lb[j] if g > 0.0 else g * ub[j]
        g1 += abs(g)
    return lo, hi, g1


@numba.njit(cache=True)
def _clamp_to_reach(A, lower, lb, ub, n, family, directional, share):
    """Each of the n used rows G u >= h of a family the fallbacks keep whose h no u within
    the bounds [lb, ub] (the drives' reach this tick) meets gets h = lo + share (hi - lo),
    [lo, hi] the range of G u over the bounds: as far along the row as the drives take it,
    with room for the other rows. Returns how many rows it changed."""
    changed = 0
    for i in range(n):
        if directional[family[i]]:
            continue
        lo, hi, _ = _row_range(A, i, lb, ub)
        if lower[i] > hi:
            lower[i] = lo + share * (hi - lo)
            changed += 1
    return changed


@numba.njit(cache=True)
def _out_of_reach(A, lower, lb, ub, n, family, directional, tol):
    """The first of the n used rows G u >= h of a family the fallbacks keep (not
    ``directional``) that no u within the bounds [lb, ub] meets: its largest G u falls
    short of h by more than tol (1 + max |h|) (1 + |G|_1), more than the answer check
    forgives; -1 when there is none. Then the full QP and every fallback with the same
    rows fail: the policy goes to the soft brake without solving them."""
    scale = 0.0
    for i in range(n):
        scale = max(scale, abs(lower[i]))
    slack = tol * (1.0 + scale)
    for i in range(n):
        if directional[family[i]]:
            continue
        _, best, g1 = _row_range(A, i, lb, ub)
        if best < lower[i] - slack * (1.0 + g1):
            return i
    return -1
