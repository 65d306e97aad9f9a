"""Tests of sewb_drake.control.qp: DAQP and Drake's Clarabel / OSQP agree on the same problems,
including the primary QP as SewbPolicy builds it."""

import dataclasses as dc
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from sewb_drake.control import daqp_c
from sewb_drake.control.barriers import arm_barrier, softmin_margin
from sewb_drake.control.constraints import Memory, Tick, max_rows
from sewb_drake.control.qp import INF, DaqpSolver, DrakeSolver, QpProblem, all_finite, make_solver
from sewb_drake.control.scene_barriers import ArmBarrier, Barriers, BaseBarrier, evaluate_barriers
from sewb_drake.control.sewb import Fallback, SewbPolicy
from sewb_drake.errors import NoSolutionFound
from sewb_drake.model.kinematics import point_gradients
from sewb_drake.model.robot import NU, RobotLimits
from sewb_drake.model.world_model import ARM, BASE, PairSet
from sewb_drake.scene.scenario import HOME_ARM_Q, ControllerConfig, RobotConfig

PYPROJECT = Path(__file__).resolve().parent.parent / "pyproject.toml"
SOLVERS = ("daqp", "clarabel", "osqp")
AGREE = 1e-5


def _random_feasible(rng, n=9, m=20) -> tuple[QpProblem, np.ndarray]:
    """H = 2I, random rows (two-sided, one-sided and free) around a known feasible point."""
    p = QpProblem.allocate(n, m)
    p.H = 2.0 * np.eye(n)
    p.f[:] = rng.normal(0.0, 3.0, n)  # the unconstrained minimum is usually infeasible
    x0 = rng.normal(0.0, 0.5, n)
    p.lb[:] = x0 - rng.uniform(0.05, 1.0, n)
    p.ub[:] = x0 + rng.uniform(0.05, 1.0, n)
    p.A[:] = rng.normal(size=(m, n))
    ax = p.A @ x0
    kind = rng.integers(0, 4, m)  # 0: lower only, 1: upper only, 2: both, 3: unused
    lo = ax - rng.uniform(0.0, 0.5, m)
    hi = ax + rng.uniform(0.0, 0.5, m)
    p.lower[:] = np.where((kind == 0) | (kind == 2), lo, -INF)
    p.upper[:] = np.where((kind == 1) | (kind == 2), hi, INF)
    p.A[kind == 3] = rng.normal(size=(int(np.sum(kind == 3)), n))
    assert p.violation(x0) == 0.0
    return p, x0


def test_allocate_shape_and_defaults():
    p = QpProblem.allocate(9, 20)
    assert p.num_variables == 9 and p.num_rows == 20
    assert p.H.shape == (9, 9) and p.A.shape == (20, 9)
    np.testing.assert_array_equal(p.f, 0.0)
    assert np.all(p.lb <= -INF) and np.all(p.ub >= INF)
    assert np.all(p.lower <= -INF) and np.all(p.upper >= INF)
    np.testing.assert_array_equal(p.A, 0.0)
    assert p.violation(np.full(9, 123.0)) == 0.0  # nothing is constrained
    p.A[:] = 1.0
    p.lower[:] = 5.0
    p.upper[:] = 6.0
    p.clear_rows()
    np.testing.assert_array_equal(p.A, 0.0)
    assert np.all(p.lower <= -INF) and np.all(p.upper >= INF)


def test_violation_values():
    p = QpProblem.allocate(2, 2)
    p.lb[:], p.ub[:] = -1.0, 1.0
    p.A[0], p.lower[0] = [1.0, 1.0], 1.0
    p.A[1], p.upper[1] = [1.0, -1.0], 0.5
    assert p.violation(np.array([0.5, 0.5])) == 0.0
    assert p.violation(np.array([0.0, 0.0])) == pytest.approx(1.0)  # row 0 short by 1
    assert p.violation(np.array([1.0, -0.5])) == pytest.approx(1.0)  # row 1 over by 1
    assert p.violation(np.array([1.5, 1.2])) == pytest.approx(0.5)  # x_0 over ub by 0.5


def test_make_solver():
    assert isinstance(make_solver("daqp", 3, 2), DaqpSolver)
    assert isinstance(make_solver("clarabel", 3, 2), DrakeSolver)
    assert make_solver("osqp", 3, 2).name == "osqp"
    with pytest.raises(ValueError, match="foo"):
        make_solver("foo", 3, 2)


# Clarabel runs with Drake's default tolerances (DrakeSolver sets none for it): at vertex
# solutions with weakly determined multipliers it lands up to ~3.3e-5 from the optimum
# (problem 23 of the seed below; objective 5e-8 above it, the default gap tolerance).
# DAQP and OSQP agree to 1e-13 there. See test_clarabel_agrees_to_1e_5_on_a_vertex_qp.
CLARABEL_AGREE = 1e-4


def test_solvers_agree_on_random_feasible_qps():
    rng = np.random.default_rng(2024)
    solvers = {name: make_solver(name, 9, 20) for name in SOLVERS}  # reused: refilled
    active_seen = 0
    for _ in range(30):
        p, _ = _random_feasible(rng)
        x = {name: s.solve(p) for name, s in solvers.items()}
        objective = {name: 0.5 * v @ p.H @ v + p.f @ v for name, v in x.items()}
        for name in SOLVERS:
            assert p.violation(x[name]) <= 1e-6, name
            tol = CLARABEL_AGREE if name == "clarabel" else AGREE
            np.testing.assert_allclose(x[name], x["daqp"], atol=tol, err_msg=name)
            assert objective[name] == pytest.approx(objective["daqp"], abs=1e-6)
        x_free = -p.f / 2.0  # the unconstrained minimum
        if np.linalg.norm(x["daqp"] - x_free) > 1e-3:
            active_seen += 1
    assert active_seen >= 25  # the constraints mattered in most problems


def test_clarabel_agrees_to_1e_5_on_a_vertex_qp():
    rng = np.random.default_rng(2024)
    for _ in range(24):
        p, _ = _random_feasible(rng)  # the 24th problem of the sweep above
    x_daqp = make_solver("daqp", 9, 20).solve(p)
    np.testing.assert_allclose(make_solver("osqp", 9, 20).solve(p), x_daqp, atol=1e-9)
    np.testing.assert_allclose(make_solver("clarabel", 9, 20).solve(p), x_daqp, atol=AGREE)


def test_solvers_agree_with_kkt_on_equality_constrained_qp():
    rng = np.random.default_rng(15)
    n, m_eq = 15, 6
    p = QpProblem.allocate(n, m_eq)
    p.H = np.diag(rng.uniform(1.0, 4.0, n))
    p.f[:] = rng.normal(size=n)
    p.A[:] = rng.normal(size=(m_eq, n))
    p.lower[:] = p.upper[:] = rng.normal(size=m_eq)
    # KKT: [H A^T; A 0] [x; -lambda] = [-f; b].
    K = np.block([[p.H, p.A.T], [p.A, np.zeros((m_eq, m_eq))]])
    x_kkt = np.linalg.solve(K, np.concatenate([-p.f, p.lower]))[:n]
    for name in SOLVERS:
        x = make_solver(name, n, m_eq).solve(p)
        assert p.violation(x) <= 1e-6, name
        np.testing.assert_allclose(x, x_kkt, atol=AGREE, err_msg=name)


def test_solvers_agree_on_mixed_equality_and_inequality_rows():
    rng = np.random.default_rng(16)
    n, m = 15, 20
    for _ in range(5):
        p, x0 = _random_feasible(rng, n, m)
        p.lower[:5] = p.upper[:5] = p.A[:5] @ x0  # five equalities through x0
        x = {name: make_solver(name, n, m).solve(p) for name in SOLVERS}
        for name in SOLVERS:
            assert p.violation(x[name]) <= 1e-6, name
            np.testing.assert_allclose(p.A[:5] @ x[name], p.lower[:5], atol=1e-6)
            np.testing.assert_allclose(x[name], x["daqp"], atol=AGREE, err_msg=name)


def _infeasible() -> QpProblem:
    p = QpProblem.allocate(3, 2)
    p.H = 2.0 * np.eye(3)
    p.A[0, 0], p.lower[0] = 1.0, 1.0  # x_0 >= 1
    p.A[1, 0], p.upper[1] = 1.0, -1.0  # x_0 <= -1
    return p


@pytest.mark.parametrize("name", SOLVERS)
def test_infeasible_problem_raises(name):
    p = _infeasible()
    with pytest.raises(NoSolutionFound) as info:
        make_solver(name, 3, 2).solve(p)
    assert info.value.solver == name
    assert info.value.status
    assert name in str(info.value)
    assert p.violation(np.zeros(3)) == pytest.approx(1.0)  # infeasible everywhere
    assert p.violation(np.array([1.0, 0.0, 0.0])) == pytest.approx(2.0)


@pytest.mark.parametrize("name", SOLVERS)
def test_infeasible_bounds_raise(name):
    p = QpProblem.allocate(3, 1)
    p.lb[:], p.ub[:] = 1.0, -1.0
    with pytest.raises(NoSolutionFound):
        make_solver(name, 3, 1).solve(p)


def test_daqp_crossed_row_bounds_raise():
    p = QpProblem.allocate(3, 1)
    p.H = 2.0 * np.eye(3)
    p.A[0, 0], p.lower[0], p.upper[0] = 1.0, 1.0, -1.0  # 1 <= x_0 <= -1: empty
    with pytest.raises(NoSolutionFound):
        x = DaqpSolver(3, 1).solve(p)
        assert p.violation(x) > 0  # reached only when nothing was raised


def test_daqp_c_path_is_used_with_the_pinned_daqp():
    pinned = [d for d in tomllib.loads(PYPROJECT.read_text())["project"]["dependencies"]
              if d.startswith("daqp")]
    assert pinned == [f"daqp=={daqp_c.LAYOUT_VERSION}"]
    assert daqp_c.installed_version() == daqp_c.LAYOUT_VERSION
    assert daqp_c.available()  # the layout check on a small problem passed
    assert DaqpSolver(3, 1)._direct


def test_daqp_c_path_off_with_another_daqp_version(monkeypatch, caplog):
    """Another daqp version: no C path, a warning naming both versions, and the solver
    answers through daqp.Model; asking for the C path then is an error naming them."""
    monkeypatch.setattr(daqp_c, "_LIB", None)
    monkeypatch.setattr(daqp_c, "_CHECKED", [])
    monkeypatch.setattr(daqp_c, "installed_version", lambda: "9.9.9")
    with caplog.at_level("WARNING", logger="sewb_drake.control.daqp_c"):
        assert not daqp_c.available()
    assert "9.9.9" in caplog.text and daqp_c.LAYOUT_VERSION in caplog.text
    solver = DaqpSolver(9, 20)
    assert not solver._direct
    p, _ = _random_feasible(np.random.default_rng(5))
    assert p.violation(solver.solve(p)) <= 1e-9
    with pytest.raises(ValueError, match="9.9.9"):
        DaqpSolver(9, 20, direct=True)


def test_daqp_c_path_off_when_its_layout_is_wrong(monkeypatch, caplog):
    """A layout that does not fit the library (here the upper and the lower bounds' pointers
    swapped: the same sizes, so nothing is read out of bounds) fails the check against
    daqp.Model on its small problem: no C path, a warning naming both versions and the
    failed check, and the solver answers through daqp.Model."""
    monkeypatch.setattr(daqp_c, "_CHECKED", [])
    monkeypatch.setattr(daqp_c, "_PROBLEM_POINTERS", ("H", "f", "A", "bl", "bu", "sense"))
    with caplog.at_level("WARNING", logger="sewb_drake.control.daqp_c"):
        assert not daqp_c.available()
    assert daqp_c.installed_version() in caplog.text and daqp_c.LAYOUT_VERSION in caplog.text
    assert "layout check failed" in caplog.text
    solver = DaqpSolver(9, 20)
    assert not solver._direct
    p, _ = _random_feasible(np.random.default_rng(6))
    assert p.violation(solver.solve(p)) <= 1e-9


def test_daqp_call_benchmark_prints_both_paths():
    out = subprocess.run([sys.executable, str(PYPROJECT.parent / "benchmarks" / "daqp_call.py"),
                          "--problems", "5", "--repeats", "1"],
                         capture_output=True, text=True, timeout=120, check=True).stdout
    assert "daqp.Model" in out and "C path" in out and " x)" in out


def _solve_or_status(solver, p):
    try:
        return solver.solve(p)
    except NoSolutionFound as e:
        return str(e)


def test_daqp_c_path_answers_bitwise_as_the_wrapper():
    """A sequence through one workspace each: feasible and infeasible problems, equality
    rows, crossed row bounds, H changed now and then, a non-convex H that fails the
    factorization and a set-up afresh after it. The C path and daqp.Model give the same
    answers, bit for bit."""
    rng = np.random.default_rng(11)
    direct, wrapper = DaqpSolver(9, 20), DaqpSolver(9, 20, direct=False)
    failures = 0
    for k in range(300):
        p, x0 = _random_feasible(rng)
        if k % 9 == 0:
            p.H = np.diag(rng.uniform(0.5, 3.0, 9))
        if k % 5 == 0:  # an equality row through the feasible point
            p.lower[3] = p.upper[3] = float(p.A[3] @ x0)
        if k % 13 == 0:  # a row no point within the bounds meets
            p.A[4] = 0.0
            p.A[4, 0] = 1.0
            p.lower[4], p.upper[4] = p.ub[0] + 1.0, INF
        if k in (50, 51):
            p.H = -np.eye(9)
        if k % 17 == 0:  # crossed row bounds: refused before DAQP, the workspace kept
            p.lower[5], p.upper[5] = 1.0, -1.0
        a, b = _solve_or_status(direct, p), _solve_or_status(wrapper, p)
        if isinstance(a, str):
            failures += 1
            assert a == b
        else:
            assert a.tobytes() == b.tobytes()
            assert direct.last_status == wrapper.last_status == "1"
    failing = {k for k in range(300) if k % 13 == 0 or k % 17 == 0} | {50, 51}
    assert failures >= len(failing)  # the unreachable rows, the crossed, the non-convex H


@pytest.mark.parametrize("direct", [True, False])
def test_daqp_non_finite_answer_raises(direct):
    """A NaN in f: DAQP exits with 1 (solved) and a NaN answer; the solver raises."""
    p = QpProblem.allocate(3, 1)
    p.H = 2.0 * np.eye(3)
    p.A[0, 0], p.lower[0] = 1.0, -1.0
    p.f[:] = [np.nan, 0.0, 0.0]
    with pytest.raises(NoSolutionFound, match="status 1"):
        DaqpSolver(3, 1, direct=direct).solve(p)


def test_daqp_answer_is_a_copy():
    p, _ = _random_feasible(np.random.default_rng(3))
    solver = DaqpSolver(9, 20)
    x = solver.solve(p)
    x_again = x.copy()
    p.f[:] = -p.f
    solver.solve(p)
    np.testing.assert_array_equal(x, x_again)  # the next solve did not write into it


def test_drake_solver_loads_numbers_into_its_program():
    rng = np.random.default_rng(8)
    p, _ = _random_feasible(rng, 4, 3)
    s = DrakeSolver(4, 3, "clarabel")
    n_constraints = len(s.program.GetAllConstraints())
    s.solve(p)
    s.solve(p)
    assert len(s.program.GetAllConstraints()) == n_constraints  # updated, not rebuilt


# --------------------------------------------------------------------------- recorded
CONFIG = ControllerConfig()
LIMITS = RobotLimits.from_config(RobotConfig())


def _q_home(x=0.0, y=0.0, phi=0.0):
    return np.array([x, y, phi, *HOME_ARM_Q])


def _hand_made_barriers(kin, rng):
    """One base barrier inside the ACI's range (obstacle ahead) and an arm barrier."""
    grad_b = np.zeros(NU)
    grad_b[:2] = [-0.95, 0.12]  # driving forward closes in, turning left opens a little
    base = BaseBarrier(obstacle=0, h=0.12, grad=grad_b, grad_predicted=grad_b.copy(),
                       nhat_W=np.array([-1.0, 0.0, 0.0]), p_WO=kin.p_axle + [0.8, 0.0, 0.2],
                       v_obstacle=np.zeros(3))
    grad_m = rng.normal(size=NU)
    arm = ArmBarrier(h=0.05, grad=grad_m, grad_predicted=grad_m + 0.3 * rng.normal(size=NU),
                     dh_dt=0.0, min_distance=0.3)
    return Barriers(base=[base], arm=arm)


def _pair_barriers(kin, num_obstacles):
    """Barriers from a hand-made PairSet through evaluate_barriers (obstacle 0 a sphere)."""
    p_WC = np.array([kin.p_axle + [0.45, 0.0, 0.2],  # base, front
                     kin.p_WE + [0.05, 0.0, 0.0],  # hand
                     kin.p_WE + [0.0, 0.0, -0.2]])  # link 6 or so
    nhat = np.array([[-1.0, 0.0, 0.0], [-0.6, 0.0, -0.8], [0.0, 0.0, 1.0]])
    pairs = PairSet(part=np.array([BASE, ARM, ARM]), obstacle=np.array([0, 0, 1]),
                    predicted=np.array([False, False, False]),
                    distance=np.array([0.2, 0.25, 0.3]), joints=np.array([0, 7, 6]),
                    p_WC=p_WC, nhat_W=nhat)
    grad = point_gradients(kin, pairs.p_WC, pairs.nhat_W, pairs.joints)
    v = np.zeros((num_obstacles, 3))
    v[0] = [1.0, 0.0, 0.0]
    return evaluate_barriers(pairs, grad, v[pairs.obstacle], CONFIG, m_arm=22,
                             num_spheres=1)


def test_families_write_their_rows_into_their_own_arrays(kin_eval):
    """Each family returns its rows in arrays it owns, the same ones at every call (no
    allocation per tick), with the numbers a fresh family gives for the same tick, also
    after a tick with other rows or none; a tick with more base rows than the arrays hold
    grows them."""
    from sewb_drake.control.constraints import make_families

    rng = np.random.default_rng(3)
    families = make_families(CONFIG, LIMITS)
    seen = {}
    for k in range(6):
        kin = kin_eval(_q_home(0.2 * k, -0.1 * k, 0.3 * k))
        bars = (Barriers(base=[], arm=None) if k == 2 else
                _hand_made_barriers(kin, rng) if k % 2 else _pair_barriers(kin, 2))
        if k == 5:  # three base rows: more than the one the base's arrays held so far
            bars.base = [bars.base[0]._replace(obstacle=i, h=0.1 + 0.02 * i)
                         for i in range(3)]
        u_d = rng.uniform(-1.0, 1.0, NU) * LIMITS.u_max
        for family, fresh in zip(families, make_families(CONFIG, LIMITS), strict=True):
            memory = Memory(np.zeros(2), np.zeros(NU))
            rows = family.compute_qp_inequalities(Tick(kin, bars, u_d, memory))
            expected = fresh.compute_qp_inequalities(
                Tick(kin, bars, u_d, Memory(np.zeros(2), np.zeros(NU))))
            assert rows.family == expected.family
            np.testing.assert_array_equal(rows.G, expected.G, rows.family)
            np.testing.assert_array_equal(rows.h, expected.h, rows.family)
            if expected.urgency is not None:
                np.testing.assert_array_equal(rows.urgency, expected.urgency)
            if len(rows.h):
                first = seen.setdefault(rows.family, rows.G)
                grown = rows.family == "base_cbf" and k == 5
                assert np.shares_memory(rows.G, first) != grown, (rows.family, k)
    assert {"base_cbf", "base_aci", "arm_cbf", "arm_aci", "joint_limits",
            "self_collision"} <= set(seen)


@pytest.mark.parametrize("case", ["empty", "hand_made", "pairs"])
@pytest.mark.parametrize("controller", ["sewb", "cbf"])
def test_recorded_primary_qps_daqp_vs_clarabel(kin_eval, case, controller):
    rng = np.random.default_rng(77)
    config = CONFIG if controller == "sewb" else dc.replace(CONFIG, aci_base=False,
                                                             aci_arm=False)
    num_obstacles = 2
    policy = SewbPolicy(config=config, limits=LIMITS, num_obstacles=num_obstacles)
    clarabel = make_solver("clarabel", policy.problem.num_variables, policy.problem.num_rows)
    daqp = make_solver("daqp", policy.problem.num_variables, policy.problem.num_rows)
    assert policy.problem.num_rows == max_rows(config, num_obstacles)
    for k in range(4):
        kin = kin_eval(_q_home(0.3 * k, -0.2 * k, 0.5 * k))
        if case == "empty":
            bars = Barriers(base=[], arm=None)
        elif case == "hand_made":
            bars = _hand_made_barriers(kin, rng)
        else:
            bars = _pair_barriers(kin, num_obstacles)
        u_d = rng.uniform(-1.0, 1.0, NU) * LIMITS.u_max
        memory = Memory(np.zeros(num_obstacles), np.zeros(NU))
        tick = Tick(kin=kin, barriers=bars, u_d=u_d, memory=memory)
        blocks = policy.rows(tick)
        p = policy.build_qp(tick, blocks)
        used = int(np.sum(p.lower > -INF / 2))
        assert used == sum(len(b.h) for b in blocks)
        assert used >= 8  # joint limits (7) and the reach barrier (1) at least
        if case != "empty":
            assert any(b.family == "base_cbf" and len(b.h) for b in blocks)
            if controller == "sewb":
                assert any(b.family.endswith("_aci") and len(b.h) for b in blocks)
        np.testing.assert_array_equal(p.f[:NU], -2.0 * u_d)  # then the ACI slacks' zeros
        np.testing.assert_array_equal(p.f[NU:], 0.0)
        x_daqp = daqp.solve(p)
        x_clarabel = clarabel.solve(p)
        assert p.violation(x_daqp) <= 1e-6
        assert p.violation(x_clarabel) <= 1e-6
        np.testing.assert_allclose(x_daqp, x_clarabel, atol=AGREE)
        # ...and the policy's own solve (fresh memory: rows() writes the ACI's memory).
        tick2 = Tick(kin=kin, barriers=bars, u_d=u_d,
                     memory=Memory(np.zeros(num_obstacles), np.zeros(NU)))
        out = policy(tick2)
        assert out.fallback == Fallback.NONE
        np.testing.assert_allclose(out.u, x_daqp[:NU], atol=1e-7)
        assert np.all(np.abs(out.u) <= LIMITS.u_max)


def test_build_qp_in_a_sequence_equals_a_fresh_build(kin_eval):
    """build_qp rewrites the slack columns only when the rows' layout changes: through a
    sequence of layouts (rows coming and going, fallbacks skipping the directional
    families, the same layout twice) every problem equals a fresh policy's build of the
    same blocks."""
    from sewb_drake.control.constraints import ARM_DIRECTIONAL, BASE_DIRECTIONAL

    rng = np.random.default_rng(8)
    num_obstacles = 2
    policy = SewbPolicy(config=CONFIG, limits=LIMITS, num_obstacles=num_obstacles)
    assert policy._num_slack > 0  # the default: soft ACI rows, one slack column each
    cases = ["hand_made", "hand_made", "empty", "pairs", "hand_made", "pairs", "empty"]
    skips = [(), ARM_DIRECTIONAL, ARM_DIRECTIONAL + BASE_DIRECTIONAL]
    for k, case in enumerate(cases):
        kin = kin_eval(_q_home(0.2 * k, 0.1 * k, 0.4 * k))
        bars = (Barriers(base=[], arm=None) if case == "empty" else
                _hand_made_barriers(kin, rng) if case == "hand_made" else
                _pair_barriers(kin, num_obstacles))
        u_d = rng.uniform(-1.0, 1.0, NU) * LIMITS.u_max
        for skip in skips:
            tick = Tick(kin=kin, barriers=bars, u_d=u_d,
                        memory=Memory(np.zeros(num_obstacles), np.zeros(NU)))
            blocks = policy.rows(tick)
            p = policy.build_qp(tick, blocks, skip)
            fresh = SewbPolicy(config=CONFIG, limits=LIMITS, num_obstacles=num_obstacles)
            q = fresh.build_qp(tick, blocks, skip)
            for name in ("A", "lower", "upper", "lb", "ub", "f", "H"):
                np.testing.assert_array_equal(getattr(p, name), getattr(q, name), name)
            assert ([policy._family_names[i] for i in policy._row_family[:policy._num_used]]
                    == [fresh._family_names[i] for i in fresh._row_family[:fresh._num_used]])


def test_pair_barriers_values_and_time_varying_term(kin_eval):
    kin = kin_eval(_q_home())
    bars = _pair_barriers(kin, 2)
    margin = CONFIG.safety_margin_m
    assert len(bars.base) == 1 and bars.base[0].obstacle == 0
    assert bars.base[0].h == pytest.approx(0.2 - margin)
    # The obstacle's witness point: p_WC - d nhat, 0.2 m further along +x.
    np.testing.assert_allclose(bars.base[0].p_WO, kin.p_axle + [0.45 + 0.2, 0.0, 0.2])
    assert bars.arm is not None
    assert bars.arm.min_distance == pytest.approx(0.25)
    d = np.array([0.25, 0.3]) - margin
    z, m = CONFIG.softmin_z, 22
    h, _, dh_dd = arm_barrier(d, np.zeros((2, NU)), z, m, softmin_margin(z, m))
    assert bars.arm.h == pytest.approx(h)
    # Sphere 0 moves at +x; the hand pair's nhat (obstacle -> robot) has x = -0.6, so the
    # sphere moves away: d' = -nhat . v = +0.6. Obstacle 1 does not move.
    assert bars.arm.dh_dt == pytest.approx(dh_dd[0] * 0.6)


def test_arm_grad_predicted_includes_static_obstacles(kin_eval):
    # Obstacle 0 a sphere (no predicted pair in range), obstacle 1 static, as SewbController
    # calls it: v_obstacles of shape (num_spheres + num_static, 3).
    kin = kin_eval(_q_home())
    bars = _pair_barriers(kin, 2)
    d_static = np.array([0.3 - CONFIG.safety_margin_m])
    p_WC = np.array([kin.p_WE + [0.0, 0.0, -0.2]])
    grad_static = point_gradients(kin, p_WC, np.array([[0.0, 0.0, 1.0]]), np.array([6]))
    z, m = CONFIG.softmin_z, 22
    expected = arm_barrier(d_static, grad_static, z, m, softmin_margin(z, m))[1]
    assert np.linalg.norm(expected) > 1e-6
    np.testing.assert_allclose(bars.arm.grad_predicted, expected, atol=1e-12)


def test_policy_falls_back_when_the_full_qp_is_infeasible(kin_eval):
    # A base barrier already violated (h < 0) with the only way out blocked by the ACI row:
    # the checked policy must not return the raw nominal or NaN.
    kin = kin_eval(_q_home())
    policy = SewbPolicy(config=CONFIG, limits=LIMITS, num_obstacles=1)
    grad = np.zeros(NU)
    grad[0] = -1.0  # only reversing increases h_b
    base = BaseBarrier(obstacle=0, h=-2.0, grad=grad, grad_predicted=grad.copy(),
                       nhat_W=np.array([-1.0, 0.0, 0.0]), p_WO=np.array([0.5, 0.0, 0.2]),
                       v_obstacle=np.zeros(3))
    u_d = np.zeros(NU)
    u_d[0] = 1.0
    tick = Tick(kin=kin, barriers=Barriers([base], None), u_d=u_d,
                memory=Memory(np.zeros(1), np.zeros(NU)))
    out = policy(tick)  # -u_0 >= 4 needs u_0 <= -4 but |u_0| <= 1.5: infeasible
    # The soft brake violates the row the least: full reverse, nothing else moves.
    assert out.fallback == Fallback.SOFT_BRAKE
    np.testing.assert_allclose(out.u, np.r_[-1.5, np.zeros(NU - 1)], atol=1e-6)
    assert np.all(np.isfinite(out.u)) and np.all(np.abs(out.u) <= LIMITS.u_max + 1e-12)
    assert policy.last_failure is not None


def test_the_paper_s_stop_where_the_qp_has_no_solution(kin_eval):
    """``fallback: stop`` (the paper preset's): the same infeasible tick as above stops at
    once, zero velocity, without the soft brake; a feasible tick is solved as ever."""
    kin = kin_eval(_q_home())
    policy = SewbPolicy(config=dc.replace(CONFIG, fallback="stop"), limits=LIMITS,
                        num_obstacles=1)
    grad = np.zeros(NU)
    grad[0] = -1.0
    u_d = np.zeros(NU)
    u_d[0] = 1.0

    def tick(h):
        base = BaseBarrier(obstacle=0, h=h, grad=grad, grad_predicted=grad.copy(),
                           nhat_W=np.array([-1.0, 0.0, 0.0]), p_WO=np.array([0.5, 0.0, 0.2]),
                           v_obstacle=np.zeros(3))
        return Tick(kin=kin, barriers=Barriers([base], None), u_d=u_d,
                    memory=Memory(np.zeros(1), np.zeros(NU)))

    out = policy(tick(-2.0))
    assert out.fallback == Fallback.STOP and not out.u.any()
    clear = policy(tick(5.0))  # -u_0 >= -10: the nominal holds
    assert clear.fallback == Fallback.NONE
    np.testing.assert_allclose(clear.u[0], 1.0, atol=1e-6)


def test_policy_keeps_a_failed_solve_without_its_frames(kin_eval):
    """Two CBF rows each within reach and not together (u_0 >= 1 and u_0 <= -1): the
    solves fail, and the failure is kept for diagnosis without the frames that raised it.
    In a diagram those frames reach the Drake update's Context and DiscreteValues, whose
    wrappers must not outlive the simulator (kept, a later controller built in the same
    process crashed)."""
    kin = kin_eval(_q_home())
    alpha = CONFIG.cbf_alpha
    bars = []
    for k, sign in enumerate((1.0, -1.0)):
        grad = np.zeros(NU)
        grad[0] = sign  # sign u_0 >= -alpha h = 1
        bars.append(BaseBarrier(obstacle=k, h=-1.0 / alpha, grad=grad,
                                grad_predicted=grad.copy(), nhat_W=np.array([sign, 0, 0.0]),
                                p_WO=np.array([-sign, 0.0, 0.2]), v_obstacle=np.zeros(3)))
    tick = Tick(kin=kin, barriers=Barriers(bars, None), u_d=np.zeros(NU),
                memory=Memory(np.zeros(2), np.zeros(NU)))
    policy = SewbPolicy(config=CONFIG, limits=LIMITS, num_obstacles=2)
    out = policy(tick)
    assert out.fallback == Fallback.SOFT_BRAKE
    assert abs(out.u[0]) < 1e-6  # the two violations balanced
    error, problem = policy.last_failure
    assert "out of reach" not in error.status  # a solve failed, it was not the bounds
    assert error.__traceback__ is None and error.__context__ is None
    assert problem is not policy.problem
    np.testing.assert_array_equal(problem.A, policy.problem.A)  # the failed problem's numbers
    np.testing.assert_array_equal(problem.lower, policy.problem.lower)
    # a later tick that solves (no rows) rewrites the policy's problem, not the kept one
    assert policy(Tick(kin=kin, barriers=Barriers([], None), u_d=np.zeros(NU),
                       memory=Memory(np.zeros(2), np.zeros(NU)))).fallback == Fallback.NONE
    assert not np.array_equal(policy.problem.A, problem.A)
    again = policy.last_failure[1]
    assert again is not problem
    np.testing.assert_array_equal(again.A, problem.A)
    np.testing.assert_array_equal(again.lower, problem.lower)


def test_policy_goes_to_the_brake_without_solving_when_a_cbf_row_is_out_of_reach(kin_eval):
    """A CBF row that no command within the velocity bounds meets makes the full QP and
    both fallbacks fail: the policy goes to the soft brake without solving them, with the
    command it gave after three failed solves."""
    kin = kin_eval(_q_home())
    grad = np.zeros(NU)
    grad[0] = -1.0

    def tick(h):
        base = BaseBarrier(obstacle=0, h=h, grad=grad, grad_predicted=grad.copy(),
                           nhat_W=np.array([-1.0, 0.0, 0.0]), p_WO=np.array([0.5, 0.0, 0.2]),
                           v_obstacle=np.zeros(3))
        u_d = np.zeros(NU)
        u_d[0] = 1.0
        return Tick(kin=kin, barriers=Barriers([base], None), u_d=u_d,
                    memory=Memory(np.zeros(1), np.zeros(NU)))

    policy = SewbPolicy(config=CONFIG, limits=LIMITS, num_obstacles=1)
    solves = []
    inner = policy._solver.solve
    policy._solver.solve = lambda p: solves.append(1) or inner(p)
    alpha = CONFIG.cbf_alpha
    out = policy(tick(-2.0))  # -u_0 >= 2 alpha needs u_0 <= -4 (alpha = 2): |u_0| <= 1.5
    assert out.fallback == Fallback.SOFT_BRAKE and not solves
    assert "out of reach" in policy.last_failure[0].status
    np.testing.assert_allclose(out.u, np.r_[-1.5, np.zeros(NU - 1)], atol=1e-6)
    # within reach (u_0 = -1.5 meets it, just): solved, no fallback
    out = policy(tick(-1.5 / alpha + 1e-3))
    assert out.fallback == Fallback.NONE and solves
    assert out.u[0] <= -1.5 + 2e-3 * alpha


def _squeezed_tick(kin):
    """A ball closing on the base from ahead (only backing off keeps its row: v <= -0.5)
    while a pole closes on the arm from behind (only driving forward keeps its row:
    v >= 0.5); the base's barrier is 0.3 m, the arm's distance 0.1 m after the margin.
    Either row alone is feasible, the two together are not."""
    grad_b = np.zeros(NU)
    grad_b[0] = -1.0
    base = BaseBarrier(obstacle=0, h=0.3, grad=grad_b, grad_predicted=grad_b.copy(),
                       nhat_W=np.array([-1.0, 0.0, 0.0]), p_WO=kin.p_axle + [0.7, 0.0, 0.2],
                       v_obstacle=np.array([-1.1, 0.0, 0.0]))  # -a h + nhat . v = -0.6 + 1.1
    grad_m = np.zeros(NU)
    grad_m[0] = 0.1  # about d grad d, d = 0.1 m
    arm = ArmBarrier(h=0.002, grad=grad_m, grad_predicted=grad_m.copy(), dh_dt=-0.054,
                     min_distance=0.1 + CONFIG.safety_margin_m)  # -a h - dh/dt = 0.05
    return Tick(kin=kin, barriers=Barriers([base], arm), u_d=np.zeros(NU),
                memory=Memory(np.zeros(1), np.zeros(NU)))


def test_braking_fallback_with_urgency_spares_the_nearer_threat(kin_eval):
    """Without weights the braking fallback's least violation favours the base's row (the
    arm's h_m row is about d grad d: at 0.1 m a tenth as steep, so its violation looks
    cheap) and the base backs off into the pole at the arm. With ``brake_urgency`` each
    CBF row counts per unit of closing speed relative to its distance, and the nearer
    threat, the arm's, is violated least."""
    kin = kin_eval(_q_home())
    assert CONFIG.brake_urgency  # the default
    plain = SewbPolicy(config=dc.replace(CONFIG, brake_urgency=False), limits=LIMITS,
                       num_obstacles=1)(_squeezed_tick(kin))
    urgent = SewbPolicy(config=CONFIG, limits=LIMITS, num_obstacles=1)(_squeezed_tick(kin))
    assert plain.fallback == urgent.fallback == Fallback.SOFT_BRAKE
    v_plain, v_urgent = plain.u[0], urgent.u[0]
    assert v_plain < -0.4  # the base's row nearly kept: the arm's short by 0.9 m/s
    assert v_urgent > 0.3  # the arm's row nearly kept
    arm_short, base_short = 0.5 - v_urgent, v_urgent + 0.5  # in closing speed [m/s]
    assert arm_short < 0.25 * base_short
    for out in (plain, urgent):
        assert np.all(np.isfinite(out.u)) and np.all(np.abs(out.u) <= LIMITS.u_max + 1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_soft_brake_takes_the_rows_built_but_the_directional_ones(kin_eval, seed):
    """A tick with a base row out of reach goes to the soft brake, which takes the rows
    of the build it has (the full QP's) but the directional ones, in their order: its
    command is, to the bit, that of the soft brake on a build without the directional
    families (the problem as it was made before), and so is its row count."""
    from sewb_drake.control.constraints import ARM_DIRECTIONAL, BASE_DIRECTIONAL

    rng = np.random.default_rng(40 + seed)
    skip = ARM_DIRECTIONAL + BASE_DIRECTIONAL
    kin = kin_eval(_q_home(0.3 * seed, -0.2 * seed, 0.5 * seed))
    bars = _hand_made_barriers(kin, rng)
    grad = np.zeros(NU)
    grad[0] = -1.0  # -u_0 >= 4: out of reach (|u_0| <= 1.5)
    bars.base.append(BaseBarrier(obstacle=1, h=-2.0, grad=grad, grad_predicted=grad.copy(),
                                 nhat_W=np.array([-1.0, 0.0, 0.0]),
                                 p_WO=kin.p_axle + [0.5, 0.0, 0.2], v_obstacle=np.zeros(3)))
    u_d = rng.uniform(-1.0, 1.0, NU) * LIMITS.u_max

    def tick():
        return Tick(kin=kin, barriers=bars, u_d=u_d, memory=Memory(np.zeros(2), np.zeros(NU)))

    policy = SewbPolicy(config=CONFIG, limits=LIMITS, num_obstacles=2)
    out = policy(tick())
    assert out.fallback == Fallback.SOFT_BRAKE
    ref = SewbPolicy(config=CONFIG, limits=LIMITS, num_obstacles=2)
    t = tick()
    blocks = ref.rows(t)
    assert any(b.family in skip and len(b.h) for b in blocks)  # rows to leave out
    p = ref.build_qp(t, blocks, skip)
    ref_ub = p.ub.copy()
    x = ref._soft.solve(p, ref._row_urgency(blocks, skip))
    np.testing.assert_array_equal(out.u, x[:NU])
    assert out.num_rows == ref._num_used
    np.testing.assert_array_equal(policy._soft_ub, ref_ub)  # no slack column open


def test_soft_brake_row_weights_scale_the_violation_not_the_rows():
    """Two rows that cannot both hold (x >= 1 and x <= -1, i.e. -x >= 1): equal weights
    split the violation, a heavier row is violated less; a feasible problem's answer does
    not depend on the weights."""
    from sewb_drake.control.qp import SoftBrakeSolver

    p = QpProblem.allocate(1, 2)
    p.lb[:], p.ub[:] = -5.0, 5.0
    p.A[:, 0] = [1.0, -1.0]
    p.lower[:] = [1.0, 1.0]
    soft = SoftBrakeSolver(1, 2)
    assert soft.solve(p)[0] == pytest.approx(0.0, abs=1e-6)
    x = soft.solve(p, np.array([3.0, 1.0]))[0]
    assert x == pytest.approx(0.8, abs=1e-3)  # min 9 (1 - x)^2 + (1 + x)^2
    p.lower[:] = [1.0, -3.0]  # x >= 1 and x <= 3: feasible, the least |x| is 1 (less
    # about 1 / rho: |x|^2 is traded against the slack's rho s^2)
    assert soft.solve(p, np.array([3.0, 1.0]))[0] == pytest.approx(1.0, abs=1e-4)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_all_finite_finds_any_non_finite_entry(bad):
    """The compiled check of float arrays (contiguous or strided, flat or not) and the
    sum of the rest agree on what is finite."""
    x = np.arange(12.0)
    assert all_finite(x) and all_finite(x[::3]) and all_finite(x.reshape(4, 3))
    assert all_finite(np.zeros(0)) and all_finite(np.arange(5))
    for i in (0, 5, 11):
        y = x.copy()
        y[i] = bad
        assert not all_finite(y)
        assert not all_finite(y.reshape(4, 3))
        assert not all_finite(y.reshape(4, 3).T)  # not contiguous: raveled as a copy
        assert not all_finite(y.astype(np.float32))  # not float64: by the sum
        assert all_finite(y[1::3]) == (i % 3 != 1)
