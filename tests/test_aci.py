"""Tests of sewb_drake.control.aci: the ACI direction l*, Theorem 1, the base side lock, and the
2-D point-robot pseudo-equilibrium example (paper §3.3, §4.1)."""

import math
from pathlib import Path

import numpy as np
import pytest

from sewb_drake.control.aci import (
    arm_l_star,
    base_l_star,
    circulation_sense,
    closed_form_l_star,
    sample_directions,
    sampled_l_star,
)
from sewb_drake.control.qp import DaqpSolver, QpProblem


def _unit(v):
    return v / np.linalg.norm(v)


def _perp_samples(n, rng, count):
    """``count`` random unit vectors orthogonal to the unit vector n."""
    d = rng.normal(size=(count, len(n)))
    d -= np.outer(d @ n, n)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _refine(n, w, l0, rng, iters=400, batch=64):
    """Derivative-free hill climbing of l . w over unit l orthogonal to n, from l0.

    Independent of the closed form: random perturbations, kept when they improve."""
    dim = len(n)
    ell, score, step = l0, float(l0 @ w), 0.3
    for _ in range(iters):
        c = ell + step * rng.normal(size=(batch, dim))
        c -= np.outer(c @ n, n)
        c /= np.linalg.norm(c, axis=1, keepdims=True)
        s = c @ w
        j = int(np.argmax(s))
        if s[j] > score:
            ell, score = c[j], float(s[j])
        else:
            step *= 0.7
    return ell, score


# --------------------------------------------------------------------------- closed form
@pytest.mark.parametrize("dim", [2, 3, 7, 9])
@pytest.mark.parametrize("seed", range(3))
def test_closed_form_l_star_is_the_constrained_maximum(dim, seed):
    rng = np.random.default_rng(1000 * dim + seed)
    n = _unit(rng.normal(size=dim))
    w = _unit(rng.normal(size=dim)) * rng.uniform(0.5, 2.0)
    ell = closed_form_l_star(n, w)
    assert ell is not None
    assert np.linalg.norm(ell) == pytest.approx(1.0, abs=1e-12)
    assert abs(ell @ n) < 1e-12
    samples = _perp_samples(n, rng, 20000)
    best_i = int(np.argmax(samples @ w))
    best = float(samples[best_i] @ w)
    assert ell @ w >= best - 1e-9
    # Uniform samples get within 1e-3 of the maximum only in low dimension (in 7 or 9,
    # the orthogonal sphere is 6- or 8-dimensional); refine the best sample there.
    if dim > 3:
        _, best = _refine(n, w, samples[best_i], rng)
        assert ell @ w >= best - 1e-9
    assert ell @ w - best < 1e-3


@pytest.mark.parametrize("dim", [2, 3, 9])
def test_closed_form_l_star_degenerate_w_parallel_to_n(dim):
    rng = np.random.default_rng(dim)
    n = _unit(rng.normal(size=dim))
    for w in (2.5 * n, -0.7 * n, np.zeros(dim)):
        ell = closed_form_l_star(n, w)
        assert ell is not None
        assert np.linalg.norm(ell) == pytest.approx(1.0, abs=1e-9)
        assert abs(ell @ n) < 1e-9
        np.testing.assert_array_equal(ell, closed_form_l_star(n, w))  # deterministic
        for _ in range(5):
            l_prev = rng.normal(size=dim)
            l2 = closed_form_l_star(n, w, l_prev)
            assert np.linalg.norm(l2) == pytest.approx(1.0, abs=1e-9)
            assert abs(l2 @ n) < 1e-9
            assert l2 @ l_prev > 0
            # ...it is l_prev's own direction within n-perp.
            np.testing.assert_allclose(l2, _unit(l_prev - (l_prev @ n) * n), atol=1e-9)


def test_closed_form_l_star_ignores_l_prev_when_not_degenerate():
    n = np.array([1.0, 0.0, 0.0])
    w = np.array([0.3, 1.0, 0.0])
    np.testing.assert_allclose(closed_form_l_star(n, w, np.array([0.0, -1.0, 0.0])),
                               [0.0, 1.0, 0.0])


def test_closed_form_l_star_in_one_dimension_is_none():
    assert closed_form_l_star(np.array([1.0]), np.array([2.0])) is None


def _arm_l_star_reference(grad, grad_predicted, u_d, zeta, kappa, base_columns, l_prev):
    """ArmAci's l*_m written out with numpy (the paper's M with the continuity term)."""
    mask = np.ones(9)
    if not base_columns:
        mask[:2] = 0.0
    g = grad * mask
    if np.linalg.norm(g) < 1e-6:
        return None
    n = g / np.linalg.norm(g)
    w = (zeta * grad_predicted + (1 - zeta) * u_d) * mask
    prev = l_prev if l_prev.any() else None
    if prev is not None and kappa > 0:
        w = w + kappa * np.linalg.norm(w) * prev
    if base_columns:
        return closed_form_l_star(n, w, prev)
    arm = closed_form_l_star(n[2:], w[2:], None if prev is None else prev[2:])  # in R^7
    return None if arm is None else np.r_[0.0, 0.0, arm]


@pytest.mark.parametrize("base_columns", [True, False])
@pytest.mark.parametrize("kappa", [0.0, 0.5])
@pytest.mark.parametrize("seed", range(4))
def test_arm_l_star_is_the_closed_form_of_the_arm_aci(base_columns, kappa, seed):
    """The compiled l*_m (one call per tick) against the same math in numpy: masked
    inputs, the continuity term, and the degenerate w parallel to n (l_prev kept)."""
    rng = np.random.default_rng(seed)
    grad, grad_predicted, u_d = rng.normal(size=(3, 9))
    l_prev = np.zeros(9) if seed % 2 else _unit(rng.normal(size=9) * np.r_[
        float(base_columns), float(base_columns), np.ones(7)])
    cases = [(grad, grad_predicted, u_d)]
    cases.append((grad, grad, grad))  # w parallel to n: the previous l* (or an axis)
    for g, gp, ud in cases:
        out = np.full(9, np.nan)
        ok = arm_l_star(g, gp, ud, 0.7, kappa, base_columns, l_prev, out)
        ref = _arm_l_star_reference(g, gp, ud, 0.7, kappa, base_columns, l_prev)
        assert ok == (ref is not None)
        np.testing.assert_allclose(out, ref, atol=1e-12)
        if not base_columns:
            assert out[0] == out[1] == 0.0
    # no gradient: no direction, and ``out`` untouched
    out = np.full(9, 7.0)
    assert not arm_l_star(np.zeros(9), grad_predicted, u_d, 0.7, kappa, base_columns,
                          l_prev, out)
    assert np.all(out == 7.0)


# --------------------------------------------------------------------------- sampled
@pytest.mark.parametrize("seed", range(10))
def test_sampled_l_star_2d_is_the_better_perpendicular(seed):
    rng = np.random.default_rng(seed)
    n = _unit(rng.normal(size=2))
    w = rng.normal(size=2)
    ell = sampled_l_star(n, w, sample_directions(2, 8, seed))
    perp = np.array([-n[1], n[0]])
    assert abs(ell @ n) < 1e-12
    assert np.allclose(ell, perp) or np.allclose(ell, -perp)
    assert ell @ w == pytest.approx(max(perp @ w, -perp @ w))
    np.testing.assert_allclose(ell, closed_form_l_star(n, w), atol=1e-9)


def test_sampled_l_star_high_dimension_is_orthogonal_and_close_to_closed_form():
    rng = np.random.default_rng(5)
    n, w = _unit(rng.normal(size=9)), rng.normal(size=9)
    ell = sampled_l_star(n, w, sample_directions(9, 4000, 0))
    assert np.linalg.norm(ell) == pytest.approx(1.0)
    assert abs(ell @ n) < 1e-12
    assert ell @ w <= closed_form_l_star(n, w) @ w + 1e-12
    assert ell @ w > 0.5 * closed_form_l_star(n, w) @ w  # a sensible, if suboptimal, choice


@pytest.mark.parametrize("l_star", ["closed_form", "sampling"])
def test_arm_aci_family_row_is_its_l_star_and_remembers_it(l_star):
    """ArmAci's row (1 x 9) is l*_m of its configured kind (the closed form, or the best
    of the fixed samples projected onto n-perp, arm-only), with T = k_m (d_m - h_m);
    the memory keeps it for the continuity term; out of the ACI's range, no row and the
    memory cleared."""
    import dataclasses as dc

    from sewb_drake.control.constraints import ArmAci, Memory, Tick
    from sewb_drake.control.scene_barriers import ArmBarrier, Barriers
    from sewb_drake.model.kinematics import Kinematics
    from sewb_drake.scene.scenario import ControllerConfig

    config = dc.replace(ControllerConfig(), l_star=l_star, arm_aci_inputs="arm_only")
    directions = sample_directions(9, config.l_star_samples) if l_star == "sampling" else None
    family = ArmAci(config, directions)
    rng = np.random.default_rng(4)
    kin = Kinematics.make(np.zeros(10), np.zeros(3), np.zeros((6, 9)))
    memory = Memory(np.zeros(1), np.zeros(9))
    for _ in range(3):
        grad, grad_predicted, u_d = rng.normal(size=(3, 9))
        arm = ArmBarrier(h=0.5 * config.d_m, grad=grad, grad_predicted=grad_predicted,
                         dh_dt=0.0, min_distance=0.2)
        prev = memory.arm_l_prev.copy()
        rows = family.compute_qp_inequalities(Tick(kin, Barriers([], arm), u_d, memory))
        assert rows.family == "arm_aci" and rows.G.shape == (1, 9)
        if l_star == "sampling":
            g = np.r_[0.0, 0.0, grad[2:]]
            w = config.zeta * grad_predicted + (1 - config.zeta) * u_d
            dirs = directions.copy()
            dirs[:, :2] = 0.0
            expected = sampled_l_star(g / np.linalg.norm(g), np.r_[0.0, 0.0, w[2:]], dirs)
        else:
            expected = np.empty(9)
            assert arm_l_star(grad, grad_predicted, u_d, config.zeta,
                              config.continuity_kappa, False, prev, expected)
        np.testing.assert_array_equal(rows.G[0], expected)
        assert rows.h[0] == config.aci_gain_arm * (config.d_m - arm.h)
        np.testing.assert_array_equal(memory.arm_l_prev, expected)
    far = arm._replace(h=config.d_m)
    rows = family.compute_qp_inequalities(Tick(kin, Barriers([], far), u_d, memory))
    assert len(rows.h) == 0 and not memory.arm_l_prev.any()


def test_sample_directions_is_deterministic_and_unit():
    a, b = sample_directions(9, 64, 3), sample_directions(9, 64, 3)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0)
    assert not np.allclose(a, sample_directions(9, 64, 4))


# --------------------------------------------------------------------------- Theorem 1
def test_theorem_1_beta_l_star_is_feasible():
    rng = np.random.default_rng(42)
    for _ in range(300):
        dim = int(rng.integers(2, 10))
        grad_h = rng.normal(size=dim) * rng.uniform(0.1, 3.0)
        n = grad_h / np.linalg.norm(grad_h)
        u_d = rng.normal(size=dim)
        grad_pred = grad_h + 0.5 * rng.normal(size=dim)
        zeta = rng.uniform(0.05, 0.95)
        w = zeta * grad_pred + (1 - zeta) * u_d
        if rng.random() < 0.1:
            w = rng.normal() * n  # also the degenerate case
        ell = closed_form_l_star(n, w)
        a, k, d = rng.uniform(0.1, 5.0), rng.uniform(0.1, 5.0), rng.uniform(0.05, 1.0)
        h = rng.uniform(0.0, 2.0) if rng.random() < 0.9 else 0.0
        T0 = k * d
        r = T0 * rng.uniform(1.01, 3.0)
        beta = rng.uniform(T0, r)
        u = beta * ell
        assert grad_h @ u >= -a * h - 1e-12 * np.linalg.norm(grad_h) * beta
        assert ell @ u >= k * (d - h) - 1e-12
        assert np.linalg.norm(u) <= r


def test_theorem_1_cbf_and_aci_rows_are_jointly_solvable():
    # The same statement through the QP: with both rows and a box |u_i| <= r, DAQP finds
    # a point (the theorem's u = beta l* is one, as |u|_inf <= |u|_2 < r).
    rng = np.random.default_rng(3)
    solver = DaqpSolver(9, 2)
    p = QpProblem.allocate(9, 2)
    p.H = 2 * np.eye(9)
    for _ in range(50):
        grad_h = rng.normal(size=9)
        n = grad_h / np.linalg.norm(grad_h)
        u_d = -3.0 * grad_h  # pushing into the obstacle
        ell = closed_form_l_star(n, 0.8 * grad_h + 0.2 * u_d)
        h = rng.uniform(0.0, 1.0)
        k, d, r = 1.0, 0.5, 1.0
        p.f[:] = -2 * u_d
        p.lb[:], p.ub[:] = -r, r
        p.A[0], p.lower[0] = grad_h, -1.0 * h
        p.A[1], p.lower[1] = ell, k * (d - h)
        u = solver.solve(p)
        assert p.violation(u) <= 1e-9


def _base_rows(config, grad_vw, h, u_d_base, p_WO=(0.8, 0.0)):
    """The deployed base rows (BaseCbf, BaseAci) of :func:`_base_tick`'s obstacle, static."""
    from sewb_drake.control.constraints import BaseAci, BaseCbf

    tick = _base_tick(p_WO, grad_vw, h, u_d_base)
    cbf = BaseCbf(config).compute_qp_inequalities(tick)
    cbf = (cbf.G.copy(), cbf.h.copy())
    aci = BaseAci(config).compute_qp_inequalities(tick)
    return cbf, (aci.G.copy(), aci.h.copy())


def test_theorem_1_holds_for_the_deployed_base_rows_of_the_papers_form():
    """The rows BaseCbf and BaseAci write, in the paper's form (witness l*, a static
    obstacle's CBF row): u = beta l*_b keeps both, for every beta >= T_b."""
    from sewb_drake.scene.scenario import ControllerConfig

    config = ControllerConfig(base_aci_point="witness", time_varying=False)
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(200):
        grad_vw = rng.normal(size=2) * rng.uniform(0.05, 2.0)
        h = rng.uniform(0.0, config.d_b - 1e-3)
        (G_cbf, h_cbf), (G_aci, T) = _base_rows(config, grad_vw, h, rng.normal(size=2))
        assert G_cbf.shape[0] == 1 and G_aci.shape[0] == 1
        ell = G_aci[0]
        assert np.linalg.norm(ell) == pytest.approx(1.0) and not ell[2:].any()
        for beta in (T[0], 2.0 * T[0], 10.0 * T[0]):
            u = beta * ell
            assert G_cbf[0] @ u >= h_cbf[0] - 1e-12
            assert ell @ u >= T[0] - 1e-12
            checked += 1
    assert checked == 600


def test_theorem_1_does_not_carry_over_to_the_lookahead_point():
    """docs/how-it-works.md, "Theorem 1": the lookahead l*_b is perpendicular to the normal at the
    control point, not to grad h_b. Beside and a little ahead of an obstacle it drives on
    along it, which closes h_b: large enough a beta breaks the CBF row."""
    from sewb_drake.scene.scenario import ControllerConfig

    config = ControllerConfig(base_aci_point="lookahead", time_varying=False)
    o = np.array([0.35, 0.6])
    grad_vw = np.array([-o[0] / np.linalg.norm(o), 0.0])  # round base: d h / d v only
    (G_cbf, h_cbf), (G_aci, T) = _base_rows(config, grad_vw, config.d_b - 0.1, (1.0, 0.0),
                                            p_WO=o)
    ell = G_aci[0]
    assert ell[0] == pytest.approx(1.0) and G_cbf[0] @ ell < 0
    u = 1.0 * ell  # inside the base's speed limit, and beta = 1 >= T_b
    assert ell @ u >= T[0]
    assert G_cbf[0] @ u < h_cbf[0]


# --------------------------------------------------------------------------- side lock
# A differential-drive base at the origin heading +x; an obstacle straight ahead.
PHI = 0.0
LOOKAHEAD = 0.35
P_CONTROL = np.array([LOOKAHEAD, 0.0, 0.0])
P_OBSTACLE = np.array([1.2, 0.0, 0.0])


def _sense(ell):
    return circulation_sense(ell, PHI, P_CONTROL, P_OBSTACLE, LOOKAHEAD)


def test_circulation_sense():
    assert _sense(np.array([1.0, 0.0])) == 0.0  # straight at it: undecided
    assert _sense(np.array([0.0, 1.0])) == -1.0  # turning left, obstacle ahead: clockwise
    assert _sense(np.array([0.0, -1.0])) == 1.0
    # Obstacle ahead-left, driving straight: passes it on the right, counter-clockwise.
    assert circulation_sense(np.array([1.0, 0.0]), PHI, P_CONTROL, np.array([1.2, 0.5, 0.0]),
                             LOOKAHEAD) == 1.0


def _head_on():
    grad = np.array([-1.0, 0.0])  # driving forward lowers h_b; turning does not (at first)
    n = grad / np.linalg.norm(grad)
    u_d = np.array([1.0, 0.0])
    w = 0.8 * grad + 0.2 * u_d  # parallel to n: both members of L score the same
    return grad, n, w


def test_base_l_star_tie_circulates_counter_clockwise():
    grad, n, w = _head_on()
    ell, side = base_l_star(n, w, grad_predicted=grad, locked_side=0.0, sense_of=_sense,
                          switch_margin=0.3, use_lock=True)
    assert abs(ell @ n) < 1e-12
    assert side == 1.0
    assert _sense(ell) == 1.0
    np.testing.assert_allclose(ell, [0.0, -1.0])


def test_base_l_star_without_lock_is_the_argmax():
    grad, n, _ = _head_on()
    w = 0.8 * grad + 0.2 * np.array([1.0, 0.6])  # the nominal pulls to omega > 0
    ell, side = base_l_star(n, w, grad_predicted=grad, locked_side=1.0, sense_of=_sense,
                          switch_margin=0.3, use_lock=False)
    np.testing.assert_allclose(ell, [0.0, 1.0])
    assert side == 0.0


def test_base_l_star_lock_holds_against_the_nominal():
    grad, n, _ = _head_on()
    for pull in (0.1, 1.0, 10.0):
        w = 0.8 * grad + 0.2 * np.array([1.0, pull])  # favours (0, 1), sense -1
        ell, side = base_l_star(n, w, grad_predicted=grad, locked_side=1.0, sense_of=_sense,
                              switch_margin=0.3, use_lock=True)
        np.testing.assert_allclose(ell, [0.0, -1.0])
        assert side == 1.0
        # Unlocked, the same w takes the other side: the lock is what held it.
        l_free, side_free = base_l_star(n, w, grad_predicted=grad, locked_side=0.0,
                                        sense_of=_sense, switch_margin=0.3, use_lock=True)
        np.testing.assert_allclose(l_free, [0.0, 1.0])
        assert side_free == -1.0


def test_base_l_star_lock_reopened_by_the_predicted_obstacle():
    grad, n, _ = _head_on()
    grad_predicted = np.array([-0.2, 1.0])  # the obstacle will come round the locked side
    w = 0.8 * grad_predicted + 0.2 * np.array([1.0, 0.0])
    ell, side = base_l_star(n, w, grad_predicted=grad_predicted, locked_side=1.0,
                          sense_of=_sense, switch_margin=0.3, use_lock=True)
    np.testing.assert_allclose(ell, [0.0, 1.0])
    assert side == -1.0
    # A small difference does not reopen it.
    grad_predicted = np.array([-1.0, 0.1])
    w = 0.8 * grad_predicted + 0.2 * np.array([1.0, 0.0])
    ell, side = base_l_star(n, w, grad_predicted=grad_predicted, locked_side=1.0,
                          sense_of=_sense, switch_margin=0.3, use_lock=True)
    np.testing.assert_allclose(ell, [0.0, -1.0])
    assert side == 1.0


# --------------------------------------------------------------------------- 2-D example
# Single integrator x' = u in R^2; goal (5, 0); disc obstacle of radius 1 at (2.5, 0).
GOAL = np.array([5.0, 0.0])
CENTRE = np.array([2.5, 0.0])
RADIUS = 1.0
A_CBF, D_ACI, K_T, ZETA, K_NOM = 1.0, 0.5, 1.0, 0.8, 1.0
DT, DURATION = 0.01, 20.0


def _simulate(x0, aci: str | None):
    """Runs the CBF(-ACI)-QP; ``aci`` is None, "lock" (base_l_star) or "continuity"."""
    p = QpProblem.allocate(2, 2)
    p.H = 2 * np.eye(2)
    p.lb[:], p.ub[:] = -1.0, 1.0
    solver = DaqpSolver(2, 2)
    x = np.array(x0, float)
    side, l_prev = 0.0, None
    h_min, y_min, y_max, slowest, arrival = math.inf, math.inf, -math.inf, math.inf, None
    u = np.zeros(2)
    for i in range(int(round(DURATION / DT))):
        u_d = K_NOM * (GOAL - x)
        if np.linalg.norm(u_d) > 1.0:
            u_d /= np.linalg.norm(u_d)
        r = x - CENTRE
        h = float(np.linalg.norm(r)) - RADIUS
        grad = r / np.linalg.norm(r)
        p.clear_rows()
        p.f[:] = -2 * u_d
        p.A[0], p.lower[0] = grad, -A_CBF * h
        if aci is not None and h < D_ACI:
            w = ZETA * grad + (1 - ZETA) * u_d
            if aci == "lock":
                def sense(ell, r=r):
                    c = r[0] * ell[1] - r[1] * ell[0]
                    return float(np.sign(c)) if abs(c) > 1e-12 else 0.0

                ell, side = base_l_star(grad, w, grad_predicted=grad, locked_side=side,
                                      sense_of=sense, switch_margin=0.3, use_lock=True)
            else:
                ell = closed_form_l_star(grad, w, l_prev)
                if l_prev is not None and ell @ l_prev < 0:
                    ell = -ell
                l_prev = ell
            p.A[1], p.lower[1] = ell, K_T * (D_ACI - h)
        else:
            side, l_prev = 0.0, None
        u = solver.solve(p)
        assert p.violation(u) <= 1e-9
        x = x + DT * u
        h_min = min(h_min, float(np.linalg.norm(x - CENTRE)) - RADIUS)
        y_min, y_max = min(y_min, x[1]), max(y_max, x[1])
        if np.linalg.norm(x - GOAL) > 1.0:
            slowest = min(slowest, float(np.linalg.norm(u)))
        if arrival is None and np.linalg.norm(x - GOAL) < 0.05:
            arrival = (i + 1) * DT
    return dict(x=x, u=u, h_min=h_min, y_min=y_min, y_max=y_max, slowest=slowest,
                arrival=arrival)


def test_point_robot_cbf_alone_stalls_head_on():
    out = _simulate((0.0, 0.0), aci=None)
    assert np.linalg.norm(out["x"] - GOAL) > 1.0
    assert np.linalg.norm(out["u"]) < 1e-3
    assert out["h_min"] >= -1e-6
    assert out["arrival"] is None
    # The pseudo-equilibrium: on the line through the obstacle, on its boundary.
    np.testing.assert_allclose(out["x"], [CENTRE[0] - RADIUS, 0.0], atol=1e-3)


@pytest.mark.parametrize("rule", ["lock", "continuity"])
def test_point_robot_cbf_aci_reaches_goal_head_on(rule):
    out = _simulate((0.0, 0.0), aci=rule)
    assert np.linalg.norm(out["x"] - GOAL) < 0.05
    assert out["h_min"] >= -1e-6
    assert out["arrival"] is not None
    # It went round the obstacle (on one side), not through it.
    assert max(-out["y_min"], out["y_max"]) > 0.9 * RADIUS
    if rule == "lock":
        assert out["y_min"] < -0.9 * RADIUS  # the tie circulates counter-clockwise: below
        assert out["y_max"] < 1e-6


def test_point_robot_offset_start_cbf_alone_is_much_slower():
    cbf = _simulate((0.0, 0.05), aci=None)
    sewb = _simulate((0.0, 0.05), aci="lock")
    assert cbf["h_min"] >= -1e-6 and sewb["h_min"] >= -1e-6
    assert sewb["arrival"] is not None
    # Observed: the CBF alone creeps round the obstacle (down to ~0.09 m/s, arriving at
    # ~12.2 s) while CBF + ACI keeps >= 0.35 m/s and arrives at ~9.6 s.
    assert cbf["arrival"] is None or cbf["arrival"] > sewb["arrival"] + 1.5
    assert cbf["slowest"] < 0.15
    assert sewb["slowest"] > 0.3


# --- the base ACI on a control point ahead of the axle ("lookahead") ----------------------

def _base_tick(p_WO, grad_vw, h, u_d_base, v_obstacle=(0.0, 0.0)):
    """A tick with one obstacle at the base: the base at the origin heading +x, the
    obstacle's closest point at ``p_WO`` (x, y) [m] moving at ``v_obstacle`` [m/s], h_b
    = ``h`` with the gradient ``grad_vw`` in (v, omega)."""
    from sewb_drake.control.constraints import Memory, Tick
    from sewb_drake.control.scene_barriers import Barriers, BaseBarrier
    from sewb_drake.model.kinematics import Kinematics
    from sewb_drake.model.robot import NU

    kin = Kinematics.make(np.zeros(10), np.array([0.3, 0.0, 1.0]), np.zeros((6, NU)))
    o = np.array([*p_WO, 0.2])
    grad = np.zeros(NU)
    grad[:2] = grad_vw
    b = BaseBarrier(obstacle=0, h=h, grad=grad, grad_predicted=grad.copy(),
                    nhat_W=-o / np.linalg.norm(o), p_WO=o, v_obstacle=np.array([*v_obstacle, 0.0]))
    u_d = np.zeros(NU)
    u_d[:2] = u_d_base
    return Tick(kin, Barriers([b], None, [b]), u_d, Memory(np.zeros(1), np.zeros(NU)))


def _base_aci_row(point: str, obstacle_xy, u_d_base, v_obstacle=(0.0, 0.0), horizon_s=0.25):
    """The base ACI row for a round base at the origin heading +x, with an obstacle whose
    closest point is at ``obstacle_xy``, 0.1 m inside d_b, moving at ``v_obstacle`` [m/s]
    (static by default); ``horizon_s``: the predictor's Δt."""
    from sewb_drake.control.constraints import BaseAci
    from sewb_drake.scene.scenario import ControllerConfig

    config = ControllerConfig(base_aci_point=point)
    nhat = -np.asarray(obstacle_xy) / np.linalg.norm([*obstacle_xy, 0.2])
    # d h / d v = nhat . heading; d h / d omega = 0 for a base round the axle
    tick = _base_tick(obstacle_xy, (nhat[0], 0.0), config.d_b - 0.1, u_d_base, v_obstacle)
    rows = BaseAci(config, horizon_s=horizon_s).compute_qp_inequalities(tick)
    return rows.G[:, :2], rows.h


def test_lookahead_aci_turns_in_front_of_an_obstacle_and_drives_along_beside_it():
    # head on: the control point goes round by turning
    G, T = _base_aci_row("lookahead", (0.8, 0.0), (1.0, 0.0))
    assert G.shape == (1, 2) and abs(G[0, 0]) < 1e-9 and abs(G[0, 1]) > 0.3
    assert T[0] == pytest.approx(3.0 * 0.1)
    # beside it (on the left): by driving along it, in the nominal's direction
    G, _ = _base_aci_row("lookahead", (0.35, 0.6), (1.0, 0.0))
    assert G[0, 0] == pytest.approx(1.0) and abs(G[0, 1]) < 1e-9
    G, _ = _base_aci_row("lookahead", (0.35, 0.6), (-1.0, 0.0))
    assert G[0, 0] == pytest.approx(-1.0)


def test_lookahead_aci_predicts_the_obstacle_by_the_predictors_horizon():
    """The lookahead ACI's predicted point is the obstacle's p_WO + Δt v, Δt the predictor's
    horizon, which the controller hands down from the scenario's ``predictor.horizon_s``."""
    from sewb_drake.control.constraints import BaseAci
    from sewb_drake.diagram.controller import MakeController
    from sewb_drake.scene.scenario import load_scenario

    # an obstacle ahead on the right, crossing to the left at 0.2 m/s: predicted 0.25 s
    # ahead the base turns one way round it, 0.5 s ahead the other; a static obstacle gives
    # the same row at any horizon
    crossing = [_base_aci_row("lookahead", (0.8, -0.3), (1.0, 0.0), (0.0, 0.2), dt)[0]
                for dt in (0.25, 0.5)]
    assert crossing[0][0, 1] > 0.2 and crossing[1][0, 1] < -0.2
    static = [_base_aci_row("lookahead", (0.8, -0.3), (1.0, 0.0), (0.0, 0.0), dt)[0]
              for dt in (0.25, 0.5)]
    np.testing.assert_array_equal(static[0], static[1])
    for horizon in (0.25, 0.4):
        scenario = load_scenario(Path(__file__).parents[1] / "diagrams" / "exp1_dynamic.yaml",
                                 overrides=f"predictor: {{horizon_s: {horizon}}}")
        families = MakeController(scenario).sewb.policy.families
        (base_aci,) = [f for f in families if isinstance(f, BaseAci)]
        assert base_aci.horizon_s == horizon


def test_witness_aci_has_no_direction_beside_an_obstacle():
    """The paper's form: grad h_b of a round base beside an obstacle is zero in (v, omega),
    so its ACI has no row there; in front of it, it can only turn."""
    G, _ = _base_aci_row("witness", (0.0, 0.6), (1.0, 0.0))
    assert G.shape == (0, 2)
    G, _ = _base_aci_row("witness", (0.8, 0.0), (1.0, 0.0))
    assert abs(G[0, 0]) < 1e-9 and abs(G[0, 1]) == pytest.approx(1.0)


def test_with_the_route_the_base_aci_leaves_the_maps_obstacles_to_it():
    """make_families with the route on and the scene's sphere count: an obstacle after the
    spheres (the map's) in the ACI's reach gets no base ACI row, a sphere still does; with
    the route off (the paper) both do."""
    from sewb_drake.control.constraints import BaseAci, make_families
    from sewb_drake.model.robot import RobotLimits
    from sewb_drake.scene.scenario import ControllerConfig, RobotConfig

    limits = RobotLimits.from_config(RobotConfig())
    for route, obstacle, rows in ((True, 0, 1), (True, 1, 0), (False, 1, 1)):
        config = ControllerConfig(route=route)
        (family,) = [f for f in make_families(config, limits, num_spheres=1)
                     if isinstance(f, BaseAci)]
        tick = _base_tick((0.8, 0.0), (-1.0, 0.0), config.d_b - 0.1, (1.0, 0.0))
        b = tick.barriers.base[0]._replace(obstacle=obstacle)
        tick.barriers.base[0] = tick.barriers.closest[0] = b
        tick.memory.base_side.resize(2, refcheck=False)
        assert len(family.compute_qp_inequalities(tick).h) == rows, (route, obstacle)
