"""The brake's escape (sewb_drake/control/escape.py): its geometry against hand-computed values,
its choice of arc, its rows, and the soft brake held to them."""

import dataclasses as dc
import math

import numpy as np
import pytest

from sewb_drake.control.constraints import Memory, Tick
from sewb_drake.control.escape import (
    ARC_TURNS,
    AT_ONCE,
    STEER_CLEAR_M,
    STEER_FRACTIONS,
    BrakeEscape,
    EscapeModel,
    _arc_clearance,
    _point,
    _static_distance,
    accelerations,
    choose_arc,
)
from sewb_drake.control.landing import SENSE_SWITCH_M, LandingBarrier, StaticFootprints
from sewb_drake.control.scene_barriers import Barriers, BaseBarrier
from sewb_drake.control.sewb import Fallback, SewbPolicy
from sewb_drake.diagram.controller import MakeController
from sewb_drake.model.kinematics import Kinematics
from sewb_drake.model.robot import NU, RobotLimits
from sewb_drake.model.world_model import FAR_BELOW, BaseFootprint
from sewb_drake.scene.scenario import ControllerConfig, RobotConfig, load_scenario, project_root

DECK = BaseFootprint(offset_m=0.1, radius_m=0.35, top_m=0.4)
MARGIN = 0.05
NO_STATICS = StaticFootprints()
G2 = np.zeros(2)  # _static_distance's scratch


def _kin(x: float, y: float, phi: float) -> Kinematics:
    return Kinematics.make(np.array([x, y, phi] + [0.0] * 7), np.zeros(3), np.zeros((6, NU)))


def _model(radius=(0.1,), shaft_tip=(-1,), statics=NO_STATICS, horizon=1.0) -> EscapeModel:
    return EscapeModel(DECK, statics, np.array(radius, float), np.array(shaft_tip, np.int64),
                       v_max=1.5, omega_max=2.0, margin_m=MARGIN, horizon_s=horizon)


def _clearances(model, kin, p, v, a=None, skip=None):
    p, v = np.atleast_2d(np.asarray(p, float)), np.atleast_2d(np.asarray(v, float))
    a = np.zeros_like(p) if a is None else np.atleast_2d(np.asarray(a, float))
    out = np.empty(len(model.arcs))
    skip = np.zeros(len(p), bool) if skip is None else skip
    return model.clearances(kin, p, v, a, skip, out), out


def _arc(model, v_sign, turn):
    """The index of the arc (sign of v, omega / omega_max)."""
    for i, (v, w) in enumerate(model.arcs):
        if math.copysign(1.0, v) == v_sign and w == pytest.approx(turn * model.omega_max):
            return i
    raise AssertionError("no such arc")


def test_a_ball_s_distance_to_the_deck_is_to_its_side_below_the_top_and_its_rim_above():
    c = np.zeros(3)
    # beside the cylinder at (0, 0): 1 m off the axis, 0.2 m up
    assert _point(np.array([1.0, 0.0, 0.2]), c, c, 0.0, 0.0, 0.0, 0.35, 0.4, 0.1) == \
        pytest.approx(1.0 - 0.35 - 0.1)
    # above the rim: 0.3 m out, 0.4 m above the top
    d = _point(np.array([0.65, 0.0, 0.8]), c, c, 0.0, 0.0, 0.0, 0.35, 0.4, 0.1)
    assert d == pytest.approx(math.hypot(0.3, 0.4) - 0.1)
    # above the deck: straight down to it
    assert _point(np.array([0.1, 0.0, 0.9]), c, c, 0.0, 0.0, 0.0, 0.35, 0.4, 0.1) == \
        pytest.approx(0.5 - 0.1)
    # in time: 1 m/s towards it for 0.5 s, and a ball falls no further than the floor
    p, v = np.array([2.0, 0.0, 0.2]), np.array([-1.0, 0.0, -3.0])
    assert _point(p, v, c, 0.5, 0.0, 0.0, 0.35, 0.4, 0.1) == pytest.approx(1.5 - 0.45)
    # not seen: no threat
    nan = np.full(3, np.nan)
    assert _point(nan, c, c, 0.1, 0.0, 0.0, 0.35, 0.4, 0.1) == math.inf


def test_the_distance_to_the_map_is_to_the_outlines_grown_by_the_deck():
    cylinders = np.array([[2.0, 0.0, 0.3]])
    boxes = np.array([[0.0, 3.0, math.cos(0.3), math.sin(0.3), 0.5, 0.2]])
    assert _static_distance(0.0, 0.0, cylinders, np.zeros((0, 6)), 0.4, G2) == \
        pytest.approx(2.0 - 0.3 - 0.4)
    # the box, turned by 0.3 rad: a point on its local y axis 1 m out, and one at a corner
    n = np.array([-math.sin(0.3), math.cos(0.3)])
    q = np.array([0.0, 3.0]) + 1.0 * n
    assert _static_distance(q[0], q[1], np.zeros((0, 3)), boxes, 0.4, G2) == \
        pytest.approx(1.0 - 0.2 - 0.4)
    e = np.array([math.cos(0.3), math.sin(0.3)])
    corner = np.array([0.0, 3.0]) + 0.5 * e + 0.2 * n + 0.3 * e + 0.4 * n
    assert _static_distance(corner[0], corner[1], np.zeros((0, 3)), boxes, 0.0, G2) == \
        pytest.approx(0.5)
    inside = np.array([0.0, 3.0]) + 0.1 * n  # 0.1 m inside the nearer face
    assert _static_distance(inside[0], inside[1], np.zeros((0, 3)), boxes, 0.0, G2) == \
        pytest.approx(-0.1)
    assert _static_distance(0.0, 0.0, np.zeros((0, 3)), np.zeros((0, 6)), 0.4, G2) == math.inf


def test_an_arc_puts_the_deck_where_the_unicycle_drives_it():
    """A still ball 1 m from where the deck ends each arc: its clearance is then 1 m less
    the radii, the least over the arc when the ball lies beyond the arc's end."""
    R, r, T = DECK.radius_m, 0.1, 1.0
    for v, w, phi0 in ((1.5, 0.0, 0.3), (-1.5, 2.0, 0.0), (1.5, -1.0, 1.0)):
        phi = phi0 + w * T
        if w:
            x = v / w * (math.sin(phi) - math.sin(phi0))
            y = -v / w * (math.cos(phi) - math.cos(phi0))
        else:
            x, y = v * T * math.cos(phi0), v * T * math.sin(phi0)
        c = np.array([x + DECK.offset_m * math.cos(phi), y + DECK.offset_m * math.sin(phi)])
        start = np.array([DECK.offset_m * math.cos(phi0), DECK.offset_m * math.sin(phi0)])
        away = (c - start) / np.linalg.norm(c - start)
        ball = np.array([*(c + 1.0 * away), 0.2])[None, :]
        z = np.zeros((1, 3))
        C = _arc_clearance(v, w, 0.0, 0.0, phi0, DECK.offset_m, R, DECK.top_m, ball, z, z,
                           np.array([r]), np.full(1, -1, np.int64), np.zeros(1, bool),
                           np.zeros(1, bool), np.zeros((0, 3)), np.zeros((0, 6)), R, T, True,
                           np.zeros(2))
        assert C == pytest.approx(1.0 - R - r, abs=1e-9)


def test_a_ball_coming_along_the_heading_is_escaped_backwards():
    """A ball 1.5 m ahead of the deck centre coming back at 2 m/s at deck height: standing
    is hit; every arc back keeps more than every arc ahead; the rows ask for reverse at s
    with the turn within omega_L of the arc's."""
    model = _model()
    kin = _kin(0.0, 0.0, 0.0)
    stay, C = _clearances(model, kin, [1.6, 0.0, 0.3], [-2.0, 0.0, 0.0])
    assert stay < 0
    ahead = [C[_arc(model, 1.0, k)] for k in ARC_TURNS]
    back = [C[_arc(model, -1.0, k)] for k in ARC_TURNS]
    assert min(back) > max(ahead)
    arc = choose_arc(stay, C, -1)
    assert model.arcs[arc, 0] < 0

    config = ControllerConfig()
    family = BrakeEscape(model, config.landing_escape_speed, config.landing_turn_max, 0.25)
    memory = Memory(np.zeros(1), np.zeros(NU), brake_ticks=np.ones(1))
    p = np.array([[1.6, 0.0, 0.3]])
    v = np.array([[-2.0, 0.0, 0.0]])
    tick = Tick(kin, Barriers([], None, []), np.zeros(NU), memory, (p, v, p + 0.25 * v))
    box = family.bounds(tick)
    assert memory.escape_arc[0] == arc + 1  # kept for the next tick
    w, L = model.arcs[arc, 1], config.landing_turn_max
    assert box == pytest.approx((-1.5, -config.landing_escape_speed, max(w - L, -2.0),
                                 min(w + L, 2.0)))


def test_no_escape_while_standing_is_clear_or_the_landing_barrier_drives_out():
    model = _model()
    kin = _kin(0.0, 0.0, 0.0)
    config = ControllerConfig()
    family = BrakeEscape(model, config.landing_escape_speed, config.landing_turn_max, 0.25)
    # going away, or passing 1 m beside: clear standing
    for v in ([2.0, 0.0, 0.0], [0.0, 2.0, 0.0]):
        p = np.array([[1.6, -1.0 if v[1] else 0.0, 0.3]])
        vv = np.array([v])
        memory = Memory(np.zeros(1), np.zeros(NU), escape_arc=np.array([3.0]),
                        brake_ticks=np.ones(1))
        tick = Tick(kin, Barriers([], None, []), np.zeros(NU), memory, (p, vv, p + 0.25 * vv))
        assert family.bounds(tick) is None
        assert memory.escape_arc[0] == 0.0  # the lock is let go
    # coming at it, but the landing barrier drives the deck out of that ball's path
    p, v = np.array([[1.6, 0.0, 0.3]]), np.array([[-2.0, 0.0, 0.0]])
    landing = LandingBarrier(0, -0.1, -0.2, 0.3, np.zeros(NU), np.zeros(2))
    memory = Memory(np.zeros(1), np.zeros(NU), brake_ticks=np.ones(1))
    tick = Tick(kin, Barriers([], None, [], [landing]), np.zeros(NU), memory,
                (p, v, p + 0.25 * v))
    assert family.bounds(tick) is None
    # beside a wall, with no ball: standing is no threat (the wall only scores the arcs)
    walled = _model(statics=StaticFootprints(cylinders=np.array([[0.5, 0.0, 0.1]])))
    stay, C = _clearances(walled, kin, [[np.nan] * 3], [[np.nan] * 3])
    assert stay == math.inf and C[_arc(walled, 1.0, 0.0)] < 0
    # balls not thrown yet, parked far below the floor (the predictor's FAR_BELOW), under
    # the base: not in the scene (the floor would otherwise lift them up to it)
    two = _model(radius=(0.1, 0.1), shaft_tip=(-1, -1))
    parked = np.tile(FAR_BELOW, (2, 1))
    stay, _ = _clearances(two, _kin(0.0, 0.0, 0.0), parked, np.zeros((2, 3)))
    assert stay == math.inf
    with pytest.raises(ValueError, match=r"\(2, 3\) each"):  # read unchecked: refused
        _clearances(two, _kin(0.0, 0.0, 0.0), parked[:1], np.zeros((1, 3)))
    # a ball with a landing row that clears is left to it: the other ball alone counts
    stay, _ = _clearances(model, kin, [[1.6, 0.0, 0.3]], [[-2.0, 0.0, 0.0]],
                          skip=np.array([True]))
    assert stay == math.inf


def test_the_arc_is_kept_until_another_is_clearly_better():
    C = np.array([0.1, 0.15, -0.3, 0.12])
    assert choose_arc(-0.1, C, -1) == 1
    assert choose_arc(-0.1, C, 3) == 3  # 0.15 < 0.12 + SENSE_SWITCH_M
    C[1] = 0.12 + SENSE_SWITCH_M + 0.01
    assert choose_arc(-0.1, C, 3) == 1
    assert choose_arc(0.0, C, 3) == -1  # standing clear: none


def test_a_shaft_sweeping_through_the_deck_counts_though_its_tip_passes_beside():
    """A pole's tip passes 1 m to the side while its shaft (tip to marker) lies across the
    deck's path: the shaft's points make standing unsafe."""
    model = _model(radius=(0.04, 0.015), shaft_tip=(-1, 0))
    kin = _kin(0.0, 0.0, 0.0)
    tip, hands = [0.1, 1.2, 0.3], [0.1, -1.2, 0.3]  # the shaft crosses the deck centre
    stay, _ = _clearances(model, kin, [tip, hands], [[0.0, 0.0, 0.0]] * 2)
    assert stay == pytest.approx(-DECK.radius_m - 0.015 - MARGIN, abs=0.02)
    tip_only = _model(radius=(0.04,), shaft_tip=(-1,))
    stay_tip, _ = _clearances(tip_only, kin, [tip], [[0.0, 0.0, 0.0]])
    assert stay_tip > 0.5


def test_a_wall_behind_makes_the_way_ahead_the_escape():
    """A ball coming from ahead, a wall 0.2 m behind the deck: the arcs back run into the
    wall, so an arc ahead (turning out of the ball's path) is chosen."""
    # the wall's face 0.2 m behind the deck's rear (deck centre 0.1, radius 0.35)
    statics = StaticFootprints(boxes=np.array([[-0.5, 0.0, 1.0, 0.0, 0.05, 2.0]]))
    model = _model(statics=statics)
    kin = _kin(0.0, 0.0, 0.0)
    stay, C = _clearances(model, kin, [2.4, 0.0, 0.3], [-2.0, 0.0, 0.0])
    assert stay < 0
    arc = choose_arc(stay, C, -1)
    assert model.arcs[arc, 0] > 0 and model.arcs[arc, 1] != 0.0
    assert max(C[_arc(model, -1.0, k)] for k in ARC_TURNS) < 0


def test_the_acceleration_read_back_from_the_prediction_and_its_cap():
    p = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    v = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    a_true = np.array([[0.0, 0.0, -9.81], [100.0, 0.0, 0.0]])
    dt = 0.25
    pred = p + v * dt + 0.5 * a_true * dt * dt
    a = accelerations(p, v, pred, dt, np.empty_like(p))
    np.testing.assert_allclose(a[0], a_true[0], atol=1e-12)
    np.testing.assert_allclose(a[1], [12.0, 0.0, 0.0], atol=1e-12)  # capped
    with pytest.raises(ValueError, match="accelerations"):  # the loop reads them unchecked
        accelerations(p, v, pred[:1], dt, np.empty_like(p))


def test_the_soft_brake_drives_the_escape_s_arc():
    """A base CBF row that cannot hold (its obstacle closing faster than the base can
    back off), and a ball coming along the heading: the brake's command backs at no less
    than s, turning within omega_L of the arc's turn (without the escape the least
    violation spins the base at its yaw limit)."""
    config = ControllerConfig(aci_base=False, aci_arm=False)
    limits = RobotLimits.from_config(RobotConfig())
    model = _model()
    escape = BrakeEscape(model, config.landing_escape_speed, config.landing_turn_max, 0.25)
    q = np.array([0.0, 0.0, 0.0, 0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    kin = Kinematics.make(q, np.zeros(3), np.zeros((6, NU)))  # the arm inside its limits
    p, v = np.array([[1.6, 0.0, 0.3]]), np.array([[-2.0, 0.0, 0.0]])
    grad = np.zeros(NU)
    grad[0], grad[1] = -1.0, 0.3  # backing and turning both open the distance
    # closing at 3 m/s: the row asks grad . u >= 2.9, and 2.1 is the most the bounds give
    base = BaseBarrier(0, 0.05, grad, grad, np.array([-1.0, 0.0, 0.0]), np.zeros(3),
                       np.array([-3.0, 0.0, 0.0]))

    def command(with_escape):
        policy = SewbPolicy(config=config, limits=limits, num_obstacles=1,
                            escape=escape if with_escape else None)
        tick = Tick(kin, Barriers([base], None, [base]), np.zeros(NU),
                    Memory(np.zeros(1), np.zeros(NU)), (p, v, p + 0.25 * v))
        return policy(tick)

    out = command(True)
    assert out.fallback == Fallback.SOFT_BRAKE
    stay, C = _clearances(model, kin, p, v)
    w = model.arcs[choose_arc(stay, C, -1), 1]
    assert out.u[0] <= -config.landing_escape_speed + 1e-6
    assert abs(out.u[1] - w) <= config.landing_turn_max + 1e-6
    plain = command(False)
    assert plain.fallback == Fallback.SOFT_BRAKE
    assert abs(plain.u[1]) == pytest.approx(limits.u_max[1])  # spins at its limit


def test_the_escape_acts_once_the_brake_has_steered_long_enough_and_counts_anew():
    """With after_ticks = 3 the first two brake ticks are the plain brake's; the third is
    held to the arc. A tick the full QP solves sets the count back to zero."""
    config = ControllerConfig(aci_base=False, aci_arm=False)
    limits = RobotLimits.from_config(RobotConfig())
    escape = BrakeEscape(_model(), config.landing_escape_speed, config.landing_turn_max, 0.25,
                         after_ticks=3)
    policy = SewbPolicy(config=config, limits=limits, num_obstacles=1, escape=escape)
    q = np.array([0.0, 0.0, 0.0, 0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    kin = Kinematics.make(q, np.zeros(3), np.zeros((6, NU)))
    p, v = np.array([[1.6, 0.0, 0.3]]), np.array([[-2.0, 0.0, 0.0]])
    grad = np.zeros(NU)
    grad[0], grad[1] = -1.0, 0.3
    memory = Memory(np.zeros(1), np.zeros(NU))

    def tick(closing):
        base = BaseBarrier(0, 0.05, grad, grad, np.array([-1.0, 0.0, 0.0]), np.zeros(3),
                           np.array([-closing, 0.0, 0.0]))
        return policy(Tick(kin, Barriers([base], None, [base]), np.zeros(NU), memory,
                           (p, v, p + 0.25 * v)))

    first = [tick(3.0) for _ in range(2)]
    assert [abs(o.u[1]) for o in first] == pytest.approx([limits.u_max[1]] * 2)
    assert memory.escape_arc[0] == 0 and [o.escape_arc for o in first] == [0, 0]
    third = tick(3.0)
    u = third.u
    assert memory.brake_ticks[0] == 3 and memory.escape_arc[0] > 0
    assert third.escape_arc == memory.escape_arc[0]  # what sewb.status reports
    v_arc, w_arc = escape.model.arcs[int(memory.escape_arc[0]) - 1]
    assert v_arc < 0 and u[0] <= -config.landing_escape_speed + 1e-9
    assert abs(u[1] - w_arc) <= config.landing_turn_max + 1e-9
    assert tick(0.0).fallback == Fallback.NONE  # closing at 0: the full QP solves
    assert memory.brake_ticks[0] == 0
    assert abs(tick(3.0).u[1]) == pytest.approx(limits.u_max[1])  # counting again


def test_the_escape_reads_the_kinds_it_is_given():
    """By default the brake's escape reads thrown and rolled balls and the nominal's
    steering the poles, their shafts and the balls, each pole as a rigid body: Exp 3b's
    poles are steered by and not braked for, Exp 2's balls braked for and steered by;
    with the poles' kinds added the brake reads the poles and their shafts too."""
    root = project_root() / "diagrams"
    poles = load_scenario(root / "exp3b_two_poles.yaml")
    steering = MakeController(poles).sewb.policy.escape
    assert steering.ignored.all() and not steering.steer_ignored.any()
    assert steering.model.rigid.all()  # two tips, two shafts
    balls = MakeController(load_scenario(root / "exp2_flying_balls.yaml")).sewb.policy.escape
    assert balls is not None and not balls.ignored.any() and not balls.steer_ignored.any()
    assert not balls.model.rigid.any()
    unsteered = load_scenario(root / "exp3b_two_poles.yaml",
                              overrides="controller: {escape_steer_kinds: []}")
    assert MakeController(unsteered).sewb.policy.escape is None
    every = load_scenario(root / "exp3b_two_poles.yaml",
                          overrides="controller: {escape_kinds: [pole, shaft]}")
    escape = MakeController(every).sewb.policy.escape
    assert escape is not None and not escape.ignored.any()
    tips = load_scenario(root / "exp3b_two_poles.yaml",
                         overrides="controller: {escape_kinds: [pole]}")
    escape = MakeController(tips).sewb.policy.escape
    kinds = [o.kind for o in tips.obstacles]
    np.testing.assert_array_equal(escape.ignored, [k != "pole" for k in kinds])
    brake_off = load_scenario(root / "exp2_flying_balls.yaml",
                              overrides="controller: {brake_escape: false}")
    assert MakeController(brake_off).sewb.policy.escape.ignored.all()  # the steering's alone
    off = load_scenario(root / "exp2_flying_balls.yaml",
                        overrides="controller: {brake_escape: false, escape_steer_kinds: []}")
    assert MakeController(off).sewb.policy.escape is None


# ------------------------------------------------------------ the nominal's steering
def _rigid_model(horizon=1.0) -> EscapeModel:
    """A pole: its tip (0, 4 cm) and its shaft (1, 1.5 cm) to the marker at the hands."""
    return EscapeModel(DECK, NO_STATICS, np.array([0.04, 0.015]), np.array([-1, 0], np.int64),
                       v_max=1.5, omega_max=2.0, margin_m=MARGIN, horizon_s=horizon,
                       rigid=np.array([True, True]))


def _carried_kin() -> Kinematics:
    """The robot at (-0.1, 0) facing +x, its arm in the ready posture and the EE carried by
    the base (its point Jacobian the base's alone: the reach row is 0.u)."""
    q = np.array([-0.1, 0.0, 0.0, 0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    p_WE = np.array([0.3, 0.0, 0.8])
    J_u = np.zeros((6, NU))
    J_u[2, 1], J_u[3, 0], J_u[4, 1] = 1.0, 1.0, p_WE[0] - q[0]
    return Kinematics.make(q, p_WE, J_u)


def _swing(theta_deg: float, hands=(-1.0, -0.9), length=1.3, speed=1.5, height=0.25):
    """A horizontal swing about the hands, counter-clockwise: (p, v) of tip and marker."""
    th = math.radians(theta_deg)
    hx, hy = hands
    tip = [hx + length * math.cos(th), hy + length * math.sin(th), height]
    v_tip = [-speed * math.sin(th), speed * math.cos(th), 0.0]
    return np.array([tip, [hx, hy, height]]), np.array([v_tip, [0.0, 0.0, 0.0]])


def test_a_rigid_pole_turns_about_its_hands_and_a_stab_runs_along_its_shaft():
    """The tip of a pole turning at omega = |r x v| / |r|^2 about the still hands is at the
    hands + R(omega tau) r; a pole pushed along its shaft grows at that speed. The deck
    placed 1 m beyond that tip, on the line from the hands, is that far from it."""
    from sewb_drake.control.escape import _rigid_distance, _rigid_pose

    def _rigid_shaft(pt, vt, pe, ve, tau, bx, by, R, top, r_tip, r_shaft):
        """The pole's distance to the deck at tau, as the escape reads it (inf: not in
        the scene)."""
        g = np.empty((1, 1, 6))
        if not _rigid_pose(pt, vt, pe, ve, tau, g[0, 0]):
            return math.inf
        return _rigid_distance(g, 0, 0, bx, by, R, top, r_tip, r_shaft)

    R = DECK.radius_m
    pe, ve = np.array([0.0, 0.0, 0.25]), np.zeros(3)
    pt, vt = np.array([1.3, 0.0, 0.25]), np.array([0.0, 1.5, 0.0])
    omega = 1.5 / 1.3
    for tau in (0.2, 0.5, 1.0):
        a = omega * tau
        bx, by = 2.3 * math.cos(a), 2.3 * math.sin(a)
        d = _rigid_shaft(pt, vt, pe, ve, tau, bx, by, R, DECK.top_m, 0.04, 0.015)
        assert d == pytest.approx(1.0 - R - 0.04, abs=1e-9)
    vt = np.array([1.5, 0.0, 0.0])  # a thrust along the shaft
    for tau in (0.2, 0.5):
        bx = 1.3 + 1.5 * tau + 1.0
        d = _rigid_shaft(pt, vt, pe, ve, tau, bx, 0.0, R, DECK.top_m, 0.04, 0.015)
        assert d == pytest.approx(1.0 - R - 0.04, abs=1e-9)
    moving = _rigid_shaft(pt, vt, pe + [0.0, 0.0, -1000.0], ve, 0.5, 0.0, 0.0, R, DECK.top_m,
                          0.04, 0.015)
    assert moving == math.inf  # a parked marker: the pole is not in the scene


def test_a_stab_s_hands_stop_after_the_lunge_and_a_swing_s_still_hands_do_not_matter():
    """A pole pushed along its shaft at 1.5 m/s, the hands with it: read with a lunge of
    0.8 m the hands (and the tip, 1.3 m ahead of them) move on until they are 0.8 m on,
    then hold; without one they go on. A swing about still hands turns as before."""
    from sewb_drake.control.escape import _rigid_pose

    pe, pt = np.array([0.0, 0.0, 0.25]), np.array([1.3, 0.0, 0.25])
    v = np.array([1.5, 0.0, 0.0])
    g = np.empty(6)
    for tau, hands in ((0.2, 0.3), (0.5, 0.75), (0.6, 0.8), (1.0, 0.8)):
        assert _rigid_pose(pt, v, pe, v, tau, g, 0.8)
        np.testing.assert_allclose(g, [hands, 0.0, 0.25, 1.3, 0.0, 0.0], atol=1e-12)
    assert _rigid_pose(pt, v, pe, v, 1.0, g)  # no lunge given: without end
    np.testing.assert_allclose(g[:3], [1.5, 0.0, 0.25], atol=1e-12)
    swing = np.array([0.0, 1.5, 0.0])
    turned, held = np.empty(6), np.empty(6)
    assert _rigid_pose(pt, swing, pe, np.zeros(3), 0.7, turned)
    assert _rigid_pose(pt, swing, pe, np.zeros(3), 0.7, held, 0.8)
    np.testing.assert_array_equal(turned, held)


def test_a_swing_at_the_base_is_escaped_out_of_its_sweep_not_along_it():
    """The hands 1.35 m behind-left of the deck, the tip 50 degrees before it, sweeping
    at 1.5 m/s: standing is hit within the horizon; read as a rigid pole, the chosen arc
    keeps the deck clear and leaves the swept disc (ends farther from the hands than the
    pole's reach plus the deck); read by its ends' constant velocity, standing looks clear
    (the tip passes by on its tangent), so the CBF rows would be all there is."""
    kin = _kin(-0.1, 0.0, 0.0)  # deck centre at the origin
    p, v = _swing(math.degrees(math.atan2(0.9, 1.0)) - 50.0)
    rigid = _rigid_model()
    stay, C = _clearances(rigid, kin, p, v)
    assert stay < 0.0
    arc = choose_arc(stay, C, -1)
    assert C[arc] > 0.0
    v_arc, w_arc = rigid.arcs[arc]
    phi = w_arc * 1.0
    if abs(w_arc) > 1e-9:
        x = -0.1 + v_arc / w_arc * math.sin(phi)
        y = -v_arc / w_arc * (math.cos(phi) - 1.0)
    else:
        x, y = -0.1 + v_arc, 0.0
    end = np.array([x + DECK.offset_m * math.cos(phi), y + DECK.offset_m * math.sin(phi)])
    assert np.linalg.norm(end - p[1, :2]) > 1.3 + DECK.radius_m
    ends = dc.replace(rigid, rigid=np.zeros(2, bool))
    stay_ends, _ = _clearances(ends, kin, p, v)
    assert stay_ends > stay


def test_the_steering_sets_the_base_s_nominal_to_its_arc_and_lets_go_when_clear():
    """With a swing coming, the policy's base command is the chosen arc's where no row
    objects (the arm's nominal kept), ``steer_arc`` reports it and the memory keeps it;
    with the pole far, the nominal is untouched and the command is the plain policy's."""
    config = ControllerConfig(aci_base=False, aci_arm=False)
    limits = RobotLimits.from_config(RobotConfig())
    model = _rigid_model()
    escape = BrakeEscape(model, config.landing_escape_speed, config.landing_turn_max, 0.25,
                         ignored=np.ones(2, bool), steer_ignored=np.zeros(2, bool))
    steered = SewbPolicy(config=config, limits=limits, num_obstacles=2, escape=escape)
    plain = SewbPolicy(config=config, limits=limits, num_obstacles=2)
    kin = _carried_kin()
    u_d = np.zeros(NU)
    u_d[2:] = 0.1
    p, v = _swing(math.degrees(math.atan2(0.9, 1.0)) - 50.0)
    memory = Memory(np.zeros(2), np.zeros(NU))
    tick = Tick(kin, Barriers([], None), u_d, memory, (p, v, p + 0.25 * v))
    arc, v_cmd, w_cmd = escape.steer(dc.replace(tick, memory=Memory(np.zeros(2),
                                                                    np.zeros(NU))))
    out = steered(tick)
    assert out.steer_arc == arc + 1 > 0 and memory.steer_arc[0] == out.steer_arc
    np.testing.assert_allclose(out.u[:2], [v_cmd, w_cmd], atol=1e-6)
    np.testing.assert_allclose(out.u[2:], u_d[2:], atol=1e-6)
    fraction = v_cmd / model.arcs[arc, 0]  # the arc's path, at full speed or slower
    assert min(abs(fraction - f) for f in (*STEER_FRACTIONS, 1.0)) < 1e-12
    assert w_cmd == pytest.approx(fraction * model.arcs[arc, 1])
    far = p + [10.0, 0.0, 0.0]
    memory = Memory(np.zeros(2), np.zeros(NU))
    out = steered(Tick(kin, Barriers([], None), u_d, memory, (far, v, far + 0.25 * v)))
    ref = plain(Tick(kin, Barriers([], None), u_d, Memory(np.zeros(2), np.zeros(NU)),
                     (far, v, far + 0.25 * v)))
    assert out.steer_arc == 0 and memory.steer_arc[0] == 0
    np.testing.assert_array_equal(out.u, ref.u)
    unseen = steered(Tick(kin, Barriers([], None), u_d, Memory(np.zeros(2), np.zeros(NU))))
    assert unseen.steer_arc == 0  # a tick without the estimates: no steering
    np.testing.assert_array_equal(unseen.u, ref.u)


@pytest.mark.parametrize("steer", [True, False])
def test_exp3b_seed_23_s_base_swing_is_dodged_with_the_steering(tmp_path, steer):
    """Exp 3b seed 23: the base pole swung from behind-left (the hands 1.3 m off). With
    the steering the base drives out of the sweep and is not hit; without it, it backs
    into the sweep and is hit (-0.114 m when measured). On the ideal robot: on the
    realistic one, whose base takes half a second to reach a steered arc, it is hit
    either way (docs/results.md)."""
    from sewb_drake.app.run import simulate

    overrides = ("{driver: !SimDriver {robot: ideal}, controller: {escape_steer_kinds: "
                 + ("[pole, shaft]" if steer else "[]") + "}}")
    scenario = load_scenario(project_root() / "diagrams" / "exp3b_two_poles.yaml",
                             overrides=overrides)
    scenario = dc.replace(scenario, random_seed=23)
    _, metrics = simulate(scenario, duration_s=4.5)
    if steer:
        assert metrics["collisions"] == 0 and metrics["min_obstacle_distance_m"] > 0.0
    else:
        assert metrics["min_obstacle_distance_m"] < 0.0


def test_a_pole_not_seen_or_with_a_nan_velocity_is_no_threat_to_steer_from():
    """Estimates a tick can bring (NaN while a track is lost, parked far below before it
    starts): the rigid pole is out of the scene, standing is clear, no arc is steered."""
    kin = _kin(-0.1, 0.0, 0.0)
    model = _rigid_model()
    p, v = _swing(math.degrees(math.atan2(0.9, 1.0)) - 50.0)
    escape = BrakeEscape(model, 1.0, 0.5, 0.25, ignored=np.ones(2, bool),
                         steer_ignored=np.zeros(2, bool))
    for bad_p, bad_v in ((np.where([[False], [True]], np.nan, p), v),  # the marker lost
                         (p, np.where([[True], [False]], np.nan, v)),  # the tip's velocity
                         (p + FAR_BELOW, v)):  # parked
        assert model.standing(kin, bad_p, bad_v, np.zeros_like(p), np.zeros(2, bool)) \
            == math.inf
        memory = Memory(np.zeros(2), np.zeros(NU))
        tick = Tick(kin, Barriers([], None), np.zeros(NU), memory,
                    (bad_p, bad_v, bad_p + 0.25 * bad_v))
        assert escape.steer(tick)[0] == -1 and memory.steer_arc[0] == 0


def test_the_steering_drives_its_arc_slower_when_that_keeps_the_deck_clear_enough():
    """A swing still 50 degrees off at 0.9 m/s (standing is hit late in the horizon): the
    command is the chosen arc's path at a third of its speed, whose clearance is still
    STEER_CLEAR_M; the same swing 30 degrees off at 1.5 m/s gets the arc at full speed."""
    kin = _kin(-0.1, 0.0, 0.0)
    model = _rigid_model()
    escape = BrakeEscape(model, 1.0, 0.5, 0.25, ignored=np.ones(2, bool),
                         steer_ignored=np.zeros(2, bool))
    results = {}
    for name, theta, speed in (("late", -50.0, 0.9), ("close", -30.0, 1.5)):
        p, v = _swing(math.degrees(math.atan2(0.9, 1.0)) + theta, speed=speed)
        memory = Memory(np.zeros(2), np.zeros(NU))
        arc, v_cmd, w_cmd = escape.steer(Tick(kin, Barriers([], None), np.zeros(NU), memory,
                                              (p, v, p + 0.25 * v)))
        assert arc >= 0
        results[name] = v_cmd / model.arcs[arc, 0]
        out = np.empty(1)
        model.clearances_of(np.array([[v_cmd, w_cmd]]), kin, p, v, np.zeros_like(p),
                            np.zeros(2, bool), out)
        if results[name] < 1.0:
            assert out[0] >= STEER_CLEAR_M
    assert results["late"] == pytest.approx(STEER_FRACTIONS[0]) and results["close"] == 1.0


def test_the_arcs_carry_the_arm_and_standing_reads_the_deck_alone(robot_world):
    """A ball held still at the hand's height 0.5 m ahead of it, above the deck: the arcs
    ahead reach it with the arm outline (model/arm_outline.py) and pass under it without;
    the arcs back keep clear either way, and standing (the deck alone) is the same."""
    from sewb_drake.model.arm_outline import ArmOutline

    outline = ArmOutline(robot_world)
    q = np.array([0.0, 0.0, 0.0, 0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    kin = Kinematics.make(q, np.zeros(3), np.zeros((6, NU)))
    hand = outline.spheres(q)[:, :3]
    front = hand[np.argmax(hand[:, 0])]
    p = np.array([[front[0] + 0.5, front[1], front[2]]])
    v = np.zeros((1, 3))
    deck = _model()
    armed = dc.replace(deck, arm_outline=outline)
    stay_deck, deck_c = _clearances(deck, _kin(0.0, 0.0, 0.0), p, v)
    stay_armed, armed_c = _clearances(armed, kin, p, v)
    assert stay_deck == stay_armed > 0.2
    ahead, back = _arc(deck, 1.0, 0.0), _arc(deck, -1.0, 0.0)
    assert deck_c[ahead] > 0.2 and armed_c[ahead] < 0.0
    assert armed_c[back] > 0.2 and armed_c[back] <= deck_c[back]


@pytest.mark.parametrize("commit", [True, False])
def test_a_committed_steering_holds_the_base_to_its_arc_through_the_pole_s_base_rows(commit):
    """A swing coming and the pole's base barrier asking the base to drive against the
    steered arc: with ``steer_commit`` the base's command stays within STEER_BAND of the
    steering's (the arc was scored against the pole) and the arm's nominal is kept;
    without it the barrier's row holds and the base goes the other way."""
    from sewb_drake.control.escape import STEER_BAND

    config = ControllerConfig(aci_base=False, aci_arm=False, steer_commit=commit)
    limits = RobotLimits.from_config(RobotConfig())
    model = _rigid_model()
    escape = BrakeEscape(model, config.landing_escape_speed, config.landing_turn_max, 0.25,
                         ignored=np.ones(2, bool), steer_ignored=np.zeros(2, bool))
    policy = SewbPolicy(config=config, limits=limits, num_obstacles=2, escape=escape)
    kin = _carried_kin()
    u_d = np.zeros(NU)
    u_d[2:] = 0.1
    p, v = _swing(math.degrees(math.atan2(0.9, 1.0)) - 50.0)
    probe = Tick(kin, Barriers([], None), u_d, Memory(np.zeros(2), np.zeros(NU)),
                 (p, v, p + 0.25 * v))
    arc, v_cmd, w_cmd = escape.steer(probe)
    assert arc >= 0 and abs(v_cmd) > 0.3
    grad = np.zeros(NU)
    grad[0] = -math.copysign(1.0, v_cmd)  # the row: -sign(v_cmd) v >= -alpha h
    barrier = BaseBarrier(0, 0.05, grad, grad, np.array([1.0, 0.0, 0.0]), p[0], v[0])
    out = policy(Tick(kin, Barriers([barrier], None), u_d, Memory(np.zeros(2), np.zeros(NU)),
                      (p, v, p + 0.25 * v)))
    assert out.steer_arc == arc + 1
    if commit:
        assert abs(out.u[0] - v_cmd) <= STEER_BAND[0] + 1e-9
        assert abs(out.u[1] - w_cmd) <= STEER_BAND[1] + 1e-9
        np.testing.assert_allclose(out.u[2:], u_d[2:], atol=1e-6)
    else:
        assert -math.copysign(1.0, v_cmd) * out.u[0] >= -config.cbf_alpha * 0.05 - 1e-6
    # the bounds are the policy's again after the tick
    lb, ub, soft_ub = policy.bound_views()
    np.testing.assert_array_equal(ub, limits.u_max)
    np.testing.assert_array_equal(lb, -limits.u_max)
    np.testing.assert_array_equal(soft_ub, limits.u_max)


@pytest.mark.parametrize("seed, override, hit", [
    (0, "{}", False),
    (0, "{controller: {steer_commit: false}}", True),
    (65, "{}", False),
    (65, "{controller: {escape_arm: false}}", True),
    (9, "{}", False),
    (9, "{controller: {pole_lunge_m: .inf}}", True)])
def test_exp3b_on_the_realistic_robot_the_committed_steering_and_the_arm_outline(
        seed, override, hit):
    """Exp 3b on the realistic robot (drives' limits and delays). Seed 0, a pole swung at
    the base from the side: the committed steering drives out of the sweep; with the rows
    filtering the arc instead they turn the base into it (-0.066 m when measured). Seed
    65, a swing at the deck and a stab at the arm: with the arm carried along the arcs the
    base's way out keeps the arm off the other pole; with the deck alone it drives the arm
    into the stab (-0.073 m when measured). Seed 9, two stabs from ahead: with the hands
    read to stop after an arm's length the steering backs out of both; carried on
    without end, every arc back looks caught and it drives ahead beside their lines into
    the one at the deck (-0.090 m when measured)."""
    from sewb_drake.app.run import simulate

    scenario = load_scenario(project_root() / "diagrams" / "exp3b_two_poles.yaml",
                             overrides=override)
    _, metrics = simulate(dc.replace(scenario, random_seed=seed), duration_s=4.5)
    if hit:
        assert metrics["min_obstacle_distance_m"] < 0.0
    else:
        assert metrics["collisions"] == 0 and metrics["min_obstacle_distance_m"] > 0.0


def test_a_committed_steering_keeps_the_base_rows_of_what_it_does_not_steer_from():
    """The statics' barriers (indexed after the spheres) and an unsteered ball's stay rows
    of the committed QP; only the steered pole's base row gives way."""
    config = ControllerConfig(aci_base=False, aci_arm=False)
    limits = RobotLimits.from_config(RobotConfig())
    model = dc.replace(_rigid_model(), radius=np.array([0.04, 0.015, 0.1]),
                       shaft_tip=np.array([-1, 0, -1], np.int64),
                       rigid=np.array([True, True, False]))
    escape = BrakeEscape(model, config.landing_escape_speed, config.landing_turn_max, 0.25,
                         ignored=np.ones(3, bool),
                         steer_ignored=np.array([False, False, True]))
    policy = SewbPolicy(config=config, limits=limits, num_obstacles=4, escape=escape)
    kin = _carried_kin()
    p, v = _swing(math.degrees(math.atan2(0.9, 1.0)) - 50.0)
    p = np.vstack([p, [[5.0, 5.0, 0.5]]])  # the ball, far
    v = np.vstack([v, [[0.0, 0.0, 0.0]]])
    grad = np.zeros(NU)
    grad[1] = 1e-3  # rows that any command near the arc meets
    far = 1.0

    def barrier(k):
        return BaseBarrier(k, far, grad, grad, np.array([1.0, 0.0, 0.0]), p[0], v[0])

    rows = {}
    for name, obstacles in (("pole", [0]), ("all", [0, 2, 3])):
        out = policy(Tick(kin, Barriers([barrier(k) for k in obstacles], None), np.zeros(NU),
                          Memory(np.zeros(4), np.zeros(NU)), (p, v, p + 0.25 * v)))
        assert out.steer_arc > 0 and out.fallback == Fallback.NONE
        rows[name] = out.num_rows
    assert rows["all"] == rows["pole"] + 2  # the ball's and the static's rows, not the pole's


def test_standing_skips_the_look_ahead_only_when_nothing_can_come_near(robot_world):
    """The bound that spares most ticks the standing check (escape._none_near) is never
    wrong: on random balls and rigid poles around the robot, wherever it says none comes
    near, the full look ahead (deck and arm) finds standing clear."""
    from sewb_drake.control.escape import _arc_clearance, _none_near
    from sewb_drake.model.arm_outline import ArmOutline

    outline = ArmOutline(robot_world)
    rng = np.random.default_rng(11)
    skipped = checked = 0
    for _ in range(400):
        q = np.concatenate([rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi, 1),
                            [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]])
        kin = Kinematics.make(q, np.zeros(3), np.zeros((6, NU)))
        ball = np.concatenate([q[:2] + rng.uniform(-6, 6, 2), rng.uniform(0.1, 1.5, 1)])
        hands = np.concatenate([q[:2] + rng.uniform(-6, 6, 2), [1.0]])
        tip = hands + rng.normal(0, 1, 3) * [1, 1, 0.2]
        p = np.array([ball, tip, hands])
        v = rng.normal(0, 1.0, (3, 3))
        a = rng.normal(0, 1.0, (3, 3))
        model = EscapeModel(DECK, NO_STATICS, np.array([0.1, 0.04, 0.015]),
                            np.array([-1, -1, 1], np.int64), v_max=1.5, omega_max=2.0,
                            margin_m=MARGIN, horizon_s=1.0, rigid=np.array([False, True, True]),
                            arm_outline=outline, standing_arm=True)
        arm = outline.spheres(q)
        skip = np.zeros(3, bool)
        full = _arc_clearance(0.0, 0.0, *model._scene(kin, p, v, a, skip), False, np.zeros(2),
                              AT_ONCE.copy(), arm)
        near = not _none_near(p, v, a, skip, model.reach, model.shaft_tip, q[0], q[1],
                              DECK.offset_m + DECK.radius_m, arm, 1.0)
        checked += near
        if not near:
            skipped += 1
            assert full > 0.0 and model.standing(kin, p, v, a, skip) == math.inf
        else:
            assert model.standing(kin, p, v, a, skip) == full
    assert skipped > 50 and checked > 50  # both ways taken


def test_the_steering_leaves_a_ball_to_the_landing_barrier_only_while_it_has_a_row():
    """A ball coming at the deck: with a landing row this tick the steering leaves it to
    the barrier (not steered from); with only a way kept in the air from an earlier tick
    (landing_sense set, no row: a level ball whose estimate once dipped) it steers."""
    config = ControllerConfig(aci_base=False, aci_arm=False)
    model = _model()
    escape = BrakeEscape(model, config.landing_escape_speed, config.landing_turn_max, 0.25,
                         ignored=np.ones(1, bool), steer_ignored=np.zeros(1, bool))
    kin = _kin(0.0, 0.0, 0.0)
    p, v = np.array([[1.2, 0.0, 0.3]]), np.array([[-2.0, 0.0, 0.0]])  # at the deck, 2 m/s
    row = LandingBarrier(obstacle=0, H=0.2, h_L=0.1, tau_P=0.3, grad=np.zeros(NU),
                         p_P=np.zeros(2))
    for landing, sense, steered in (([row], 0.0, False), ([], 1.0, True), ([], 0.0, True)):
        memory = Memory(np.zeros(1), np.zeros(NU), landing_sense=np.array([sense]))
        bars = Barriers([], None, landing=landing)
        arc, _, _ = escape.steer(Tick(kin, bars, np.zeros(NU), memory, (p, v, p + 0.25 * v)))
        assert (arc >= 0) == steered and bool(escape.steered[0]) == steered


def _rolling(turnback: bool) -> BrakeEscape:
    return BrakeEscape(_model(), 1.0, 0.5, 0.25, ignored=np.ones(1, bool),
                       steer_ignored=np.zeros(1, bool),
                       turnback=np.ones(1, bool) if turnback else None)


def _steer(escape: BrakeEscape, kin, p, v) -> int:
    p, v = np.array([p], float), np.array([v], float)
    memory = Memory(np.zeros(1), np.zeros(NU))
    arc, _, _ = escape.steer(Tick(kin, Barriers([], None), np.zeros(NU), memory,
                                  (p, v, p + 0.25 * v)))
    assert memory.steer_arc[0] == arc + 1
    return arc


def test_the_steering_reads_a_rolling_ball_as_turning_back_too():
    """A ball rolling away along the base's heading, 0.7 m clear of the deck: standing is
    clear as it is estimated, so there is no steering without the turned-back hypothesis;
    with it, the ball coming back at 1.5 m/s hits the standing deck within the horizon, and
    the base steers the arc clearest against both ways. A ball coming at the base is
    steered from either way, on the same arc (its turned-back self, rolling away, is the
    lesser threat); one rolling away beyond reach is no threat either way."""
    kin = _kin(0.0, 0.0, 0.0)
    ball, away = (1.3, 0.0, 0.1), (1.5, 0.0, 0.0)
    assert _steer(_rolling(False), kin, ball, away) == -1
    arc = _steer(_rolling(True), kin, ball, away)
    assert arc >= 0
    p, v = np.array([ball]), np.array([away])
    back = -v
    _, as_is = _clearances(_model(), kin, p, v)
    stay, turned = _clearances(_model(), kin, p, back)
    assert stay < 0.0  # standing, the turned-back ball hits the deck
    worse = np.minimum(as_is, turned)
    assert worse[arc] == pytest.approx(worse.max(), abs=SENSE_SWITCH_M)
    coming = (-1.5, 0.0, 0.0)
    assert _steer(_rolling(True), kin, ball, coming) == _steer(_rolling(False), kin, ball,
                                                                coming) >= 0
    assert _steer(_rolling(True), kin, (4.0, 0.0, 0.1), away) == -1


def test_the_turned_back_hypothesis_reads_the_separation_kinds_and_can_be_switched_off():
    """clutter.yaml's ground ball (separation_kinds: [ground]) is read turned back;
    steer_turnback: false, or no separation kinds, reads it as estimated only; a mask of
    the wrong size is refused with both shapes named."""
    scene = project_root() / "diagrams" / "clutter.yaml"
    escape = MakeController(load_scenario(scene)).sewb.policy.escape
    np.testing.assert_array_equal(escape.turnback, [True])
    for override in ("controller: {steer_turnback: false}",
                     "controller: {separation_kinds: []}"):
        escape = MakeController(load_scenario(scene, overrides=override)).sewb.policy.escape
        assert escape.turnback is None
    with pytest.raises(ValueError, match=r"turnback \(2,\): expected \(1,\)"):
        BrakeEscape(_model(), 1.0, 0.5, 0.25, turnback=np.ones(2, bool))
