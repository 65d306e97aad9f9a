"""The landing barrier (sewb_drake/landing.py): where a falling ball meets the deck plane,
its gradient against finite differences, its row, and a ball dropped onto the deck."""

import dataclasses as dc
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from sewb_drake.constraints import URGENCY_FLOOR_M, BaseLanding, Memory, Tick
from sewb_drake.controller import MakeController
from sewb_drake.kinematics import Kinematics
from sewb_drake.landing import (
    SENSE_HYSTERESIS_M,
    BaseFootprint,
    along_track_clearance,
    escape_sense,
    falling_ball,
    landing_barriers,
    static_room,
    time_to_height,
)
from sewb_drake.robot import NU, input_map
from sewb_drake.run import simulate
from sewb_drake.scenario import ControllerConfig, load_scenario, project_root, with_controller
from sewb_drake.scene_barriers import Barriers
from sewb_drake.world_model import WorldModel

G = 9.81
DECK = BaseFootprint(offset_m=0.1, radius_m=0.35, top_m=0.4)
V_MAX = 1.5  # the base's top speed [m/s]


def _barriers(kin, p, v, a_z, radius, footprint, margin, escape_speed, horizon):
    """landing_barriers of the rows of p, v, a_z, radius that are falling balls."""
    balls = [falling_ball(k, p[k], v[k], float(a_z[k]), float(radius[k]), footprint, margin,
                          horizon) for k in range(len(p))]
    return landing_barriers(kin, [b for b in balls if b is not None], footprint, margin,
                            escape_speed, V_MAX)


def _kin(x: float, y: float, phi: float) -> Kinematics:
    return Kinematics.make(np.array([x, y, phi] + [0.0] * 7), np.zeros(3), np.zeros((6, NU)))


def test_time_to_height_is_the_falling_root_of_the_parabola():
    # dropped from rest: z_L = z - g tau^2 / 2
    assert time_to_height(1.0, 0.0, -G, 0.5, 2.0) == pytest.approx(math.sqrt(2 * 0.5 / G))
    # thrown up at 2 m/s from 0.7 m: the second (falling) crossing of 0.5 m
    tau = time_to_height(0.7, 2.0, -G, 0.5, 2.0)
    assert 0.7 + 2.0 * tau - 0.5 * G * tau ** 2 == pytest.approx(0.5)
    assert 2.0 - G * tau < 0  # coming down there
    assert time_to_height(0.7, -1.0, 0.0, 0.5, 2.0) == pytest.approx(0.2)  # no acceleration
    # thrown up at 3 m/s from 0.3 m, below the plane: the crossing after its apex, not the
    # one on its way up
    tau = time_to_height(0.3, 3.0, -G, 0.5, 2.0)
    assert tau == pytest.approx((3.0 + math.sqrt(9.0 - 2 * G * 0.2)) / G)
    assert 3.0 - G * tau < 0


@pytest.mark.parametrize("z, vz, az, horizon", [
    (0.4, -1.0, -G, 2.0),  # already below the plane: the CBF rows' job
    (0.3, 1.0, -G, 2.0),  # thrown up from below it, but its apex (0.35 m) is below it too
    (0.3, 3.0, -G, 0.3),  # over it and back down only after the horizon
    (1.0, 1.0, 0.0, 2.0),  # rising, never turned
    (1.0, 0.0, 2.0, 2.0),  # pushed up
    (3.0, 0.0, -G, 0.5),  # lands after the horizon
])
def test_time_to_height_is_none_when_it_does_not_come_down_in_time(z, vz, az, horizon):
    assert time_to_height(z, vz, az, 0.5, horizon) is None


def test_the_path_below_the_deck_plane_gives_its_nearest_point_and_clearance():
    """A ball lobbed across the base from its right, 0.1 m behind the deck centre: the path
    from the deck plane down to the floor crosses the heading's line, where the base has
    the farthest to drive (forward, away from the ball's side) to clear it."""
    kin = _kin(1.0, 2.0, 0.0)  # deck centre c = (1.1, 2.0)
    r, margin, s = 0.1, 0.05, 1.0
    p = np.array([[1.0, 1.2, 0.9]])
    v = np.array([[0.0, 1.6, 1.0]])
    (b,) = _barriers(kin, p, v, np.array([-G]), np.array([r]), DECK, margin, s, 2.0)
    z_L = DECK.top_m + r + margin
    tau1 = (1.0 + math.sqrt(1.0 + 2 * G * (0.9 - z_L))) / G  # down to the deck plane
    tau2 = (1.0 + math.sqrt(1.0 + 2 * G * (0.9 - r))) / G  # down to the floor
    y1, y2 = 1.2 + 1.6 * tau1, 1.2 + 1.6 * tau2
    assert y1 < 2.0 < y2  # the path crosses the heading's line
    np.testing.assert_allclose(b.p_P, [1.0, 2.0], atol=1e-12)
    assert b.tau_P == pytest.approx((2.0 - 1.2) / 1.6)
    assert b.h_L == pytest.approx(0.1 - (0.35 + r + margin))  # drive rho - 0.1 forward
    np.testing.assert_allclose(b.grad[:2], [1.0, 0.0], atol=1e-12)
    assert b.H == pytest.approx(b.h_L + s * b.tau_P)


def test_a_ball_landing_short_of_the_base_is_measured_at_its_end_nearest_the_base():
    kin = _kin(0.0, 0.0, 0.0)  # c = (0.1, 0)
    p = np.array([[2.0, 0.0, 1.0]])
    v = np.array([[-0.5, 0.0, 0.0]])  # dropped, drifting towards the base
    (b,) = _barriers(kin, p, v, np.array([-G]), np.array([0.1]), DECK, 0.05, 1.0, 2.0)
    tau2 = math.sqrt(2 * (1.0 - 0.1) / G)
    np.testing.assert_allclose(b.p_P, [2.0 - 0.5 * tau2, 0.0])
    assert b.tau_P == pytest.approx(tau2) and b.h_L > 1.0
    np.testing.assert_allclose(b.grad[:2], [-1.0, 0.0])  # backing away opens it


def test_a_ball_landing_beside_the_centre_is_escaped_along_the_heading():
    """Where the Euclidean distance's gradient has no (v, omega) part (the point is
    straight left of the centre), the along-track clearance still says: drive."""
    rho = 0.5
    h, g_v, _ = along_track_clearance(0.0, 0.3, 0.1, rho, 1.0)
    assert h == pytest.approx(-math.sqrt(rho ** 2 - 0.3 ** 2)) and g_v == 1.0
    h, g_v, _ = along_track_clearance(0.0, 0.3, 0.1, rho, -1.0)
    assert h == pytest.approx(-0.4) and g_v == -1.0
    # continuous at the band's edge, and outside it the distance to its corner point
    inside = along_track_clearance(0.2, rho - 1e-9, 0.1, rho, -1.0)[0]
    outside = along_track_clearance(0.2, rho + 1e-9, 0.1, rho, -1.0)[0]
    assert inside == pytest.approx(0.2, abs=1e-4) and outside == pytest.approx(0.2, abs=1e-6)
    assert along_track_clearance(0.3, rho + 0.4, 0.1, rho, 1.0)[0] == pytest.approx(0.5)


def test_the_escape_goes_away_from_the_path_or_on_the_way_it_is_driving():
    rho, reach = 0.5, 2.0
    assert escape_sense(0.3, 0.0, rho, reach, 0.0) == -1.0  # away: back
    assert escape_sense(-0.3, 0.0, rho, reach, 0.0) == 1.0  # away: ahead
    assert escape_sense(0.3, 0.0, rho, reach, 1.0) == -1.0  # far ahead: back, however driving
    assert escape_sense(0.5 * SENSE_HYSTERESIS_M, 0.0, rho, reach, 1.0) == 1.0  # near: on
    assert escape_sense(-0.5 * SENSE_HYSTERESIS_M, 0.0, rho, reach, -0.7) == -1.0


def test_the_escape_keeps_its_way_while_both_ways_make_it():
    """The estimate of the path wanders: a way once chosen is kept while it does not fall
    short, even with the path now on its side."""
    rho, reach = 0.5, 2.0
    assert escape_sense(0.2, 0.0, rho, reach, 1.0, locked=1.0) == 1.0
    assert escape_sense(0.2, 0.0, rho, 0.6, 1.0, locked=1.0) == -1.0  # ahead 0.7 m: short


def test_the_escape_does_not_drive_into_a_wall_when_the_other_way_is_open():
    rho, lx, reach = 0.5, -0.02, 1.0  # backing needs 0.52 m, going ahead 0.48 m
    assert escape_sense(lx, 0.0, rho, reach, -1.0) == -1.0  # keeps backing...
    assert escape_sense(lx, 0.0, rho, reach, -1.0, room=(0.24, 1.3)) == 1.0  # ...not into it
    assert escape_sense(lx, 0.0, rho, reach, -1.0, room=(0.24, 0.22)) == -1.0  # both as shut
    # away is shut, but ahead is too far to make in time: the shorter shortfall, back
    assert escape_sense(0.34, 0.0, rho, 0.58, -0.6, room=(0.08, 2.0)) == -1.0
    assert escape_sense(0.3, 0.0, rho, 1.0, 0.0, room=(0.1, 2.0)) == 1.0  # ahead makes it


def test_static_room_is_the_drive_left_before_each_wall():
    class B:  # the fields of a BaseBarrier that static_room reads
        def __init__(self, obstacle, h, g_v):
            self.obstacle, self.h, self.grad = obstacle, h, np.array([g_v] + [0.0] * 8)

    bars = [B(0, 0.1, 1.0),  # a ball: not a wall
            B(3, 0.18, 0.72),  # behind (driving back closes it): 0.25 m
            B(4, 0.6, 0.5), B(5, 1.1, -0.84)]  # behind, farther; ahead: 1.31 m
    back, ahead = static_room(bars, num_spheres=2)
    assert back == pytest.approx(0.25) and ahead == pytest.approx(1.1 / 0.84)
    assert static_room([], 2) == (math.inf, math.inf)


@pytest.mark.parametrize("sense", [1.0, -1.0])
@pytest.mark.parametrize("lx, ly", [(0.1, 0.2), (-0.3, -0.35), (0.2, 0.7), (-0.4, -0.9)])
def test_along_track_gradient_matches_the_motion_of_the_point(lx, ly, sense):
    """dh/dt from (d lx/dt, d ly/dt) = (omega ly - v, -omega (lx + o)) by finite steps."""
    o, rho, eps = 0.1, 0.5, 1e-7
    h, g_v, g_w = along_track_clearance(lx, ly, o, rho, sense)
    for v, w in ((1.0, 0.0), (0.0, 1.0), (-0.6, 0.8)):
        lx2, ly2 = lx + eps * (w * ly - v), ly + eps * (-w * (lx + o))
        fd = (along_track_clearance(lx2, ly2, o, rho, sense)[0] - h) / eps
        assert g_v * v + g_w * w == pytest.approx(fd, abs=1e-5)


def test_a_ball_thrown_from_below_the_deck_plane_gives_its_barrier_while_it_rises():
    """A ball leaves the hand at 0.3 m, below the deck plane, rising towards the robot: its
    barrier starts at the throw, not once it has risen above the plane (0.1 s later, of the
    0.6 s the base has to get out from under it)."""
    kin = _kin(0.0, 0.0, 0.0)
    p = np.array([[1.2, 0.0, 0.3]])
    v = np.array([[-1.5, 0.0, 3.0]])
    (b,) = _barriers(kin, p, v, np.array([-G]), np.array([0.1]), DECK, 0.05, 1.0, 2.0)
    z_L = DECK.top_m + 0.1 + 0.05
    tau1 = (3.0 + math.sqrt(9.0 - 2 * G * (z_L - 0.3))) / G  # down through it, after the apex
    tau2 = (3.0 + math.sqrt(9.0 - 2 * G * (0.1 - 0.3))) / G  # on the floor
    assert tau1 < b.tau_P <= tau2 + 1e-12
    assert 1.2 - 1.5 * tau2 - 1e-9 <= b.p_P[0] <= 1.2 - 1.5 * tau1 + 1e-9  # on that path
    assert b.h_L < 0  # it comes down on the deck unless the base drives


def test_balls_that_come_down_late_or_are_no_balls_add_no_barrier():
    kin = _kin(0.0, 0.0, 0.0)
    p = np.array([[0.5, 0.0, 3.0], [0.5, 0.0, 1.0], [0.5, 0.0, 0.3]])
    v = np.zeros((3, 3))
    a_z = np.full(3, -G)
    radius = np.array([0.1, 0.0, 0.1])  # far up; a shaft; level with the base already
    assert _barriers(kin, p, v, a_z, radius, DECK, 0.05, 1.0, 0.5) == []


@pytest.mark.parametrize("phi", [0.3, 2.0, -2.5])
def test_landing_gradient_matches_finite_differences_of_the_base_motion(phi):
    rng = np.random.default_rng(int(phi * 10) % 7)
    q = np.array([0.2, -0.4, phi])
    p = np.array([[0.5, 0.1, 1.2]])
    v = np.array([[-0.5, 0.3, 0.0]])

    def h(q3):
        (b,) = _barriers(_kin(*q3), p, v, np.array([-G]), np.array([0.1]), DECK, 0.05,
                                1.0, 2.0)
        return b

    g = h(q).grad
    assert np.all(g[2:] == 0.0)
    for _ in range(3):
        u = np.zeros(NU)
        u[:2] = rng.normal(size=2)
        eps = 1e-6
        qdot = input_map(phi)[:3, :2] @ u[:2]
        fd = (h(q + eps * qdot).h_L - h(q - eps * qdot).h_L) / (2 * eps)
        assert g @ u == pytest.approx(fd, abs=1e-6)


def test_the_landing_row_asks_the_base_out_from_under_the_ball():
    """A ball dropped 0.1 m behind the deck centre: the row asks for forward speed, the
    more the less time is left, and weighs it by 1 / H in the braking fallback."""
    config = ControllerConfig()
    family = BaseLanding(config)

    def row(tau):
        kin = _kin(0.0, 0.0, 0.0)  # c = (0.1, 0)
        z_L = DECK.top_m + 0.1 + config.safety_margin_m
        p = np.array([[0.0, 0.0, z_L + 0.5 * G * tau ** 2]])  # at rest, tau above z_L
        bars = _barriers(kin, p, np.zeros((1, 3)), np.array([-G]),
                                np.array([0.1]), DECK, config.safety_margin_m,
                                config.landing_escape_speed, config.landing_horizon_s)
        tick = Tick(kin, Barriers([], None, [], bars), np.zeros(NU),
                    Memory(np.zeros(1), np.zeros(NU)))
        return family.compute_qp_inequalities(tick), bars[0]

    (early, b_early), (late, _) = row(0.6), row(0.3)
    np.testing.assert_allclose(early.G[0, :2], [1.0, 0.0])  # forward, away from the ball
    s, alpha = config.landing_escape_speed, config.cbf_alpha
    assert early.h[0] == pytest.approx(s - alpha * b_early.H)
    assert late.h[0] > early.h[0] > 0  # forward speed needed, more when later
    assert early.urgency[0] == pytest.approx(1.0 / max(b_early.H, URGENCY_FLOOR_M))
    assert early.family == "base_landing"


def test_while_a_ball_comes_down_the_base_turns_no_faster_than_landing_turn_max():
    """The landing family adds |omega| <= landing_turn_max while a ball's path needs the
    deck to drive out of it (so the way out stays along the heading it measures), weighed
    in the brake as the nearest obstacle; nothing for a ball that comes down clear of the
    deck, or when no ball is coming down."""
    config = ControllerConfig(landing_turn_max=0.4)
    family = BaseLanding(config)
    kin = _kin(0.0, 0.0, 0.0)
    p = np.array([[0.0, 0.0, 1.2], [3.0, 0.0, 1.2]])
    bars = _barriers(kin, p, np.zeros((2, 3)), np.full(2, -G), np.full(2, 0.1), DECK,
                     config.safety_margin_m, config.landing_escape_speed,
                     config.landing_horizon_s)
    assert len(bars) == 2

    def rows(bars):
        tick = Tick(kin, Barriers([], None, [], bars), np.zeros(NU),
                    Memory(np.zeros(2), np.zeros(NU)))
        return family.compute_qp_inequalities(tick)

    r = rows(bars)
    assert r.G.shape == (4, NU)
    turn = np.zeros((2, NU))
    turn[0, 1], turn[1, 1] = 1.0, -1.0
    np.testing.assert_array_equal(r.G[2:], turn)
    np.testing.assert_array_equal(r.h[2:], [-0.4, -0.4])
    np.testing.assert_array_equal(r.urgency[2:], [1.0 / URGENCY_FLOOR_M] * 2)
    for w, ok in ((0.4, True), (-0.4, True), (0.41, False), (-0.41, False)):
        u = np.zeros(NU)
        u[1] = w
        assert bool(np.all(r.G[2:] @ u >= r.h[2:] - 1e-12)) == ok
    assert bars[0].h_L < 0 < bars[1].h_L  # on the deck; 3 m ahead
    clear = rows(bars[1:])
    assert len(clear.h) == 1 and clear.G[0, 1] != 1.0  # its landing row, no turn rows
    assert len(rows([]).h) == 0  # no ball coming down: the base turns as it likes


def test_the_footprint_is_read_from_the_model():
    world = WorldModel(robot=load_scenario(project_root() / "diagrams/exp1_dynamic.yaml").robot,
                       spheres=[], statics=[], with_predicted=False)
    urdf = ET.parse(project_root() / "models/mobile_panda.urdf")
    col = urdf.find(".//link[@name='base_link']/collision")
    x, _, z = map(float, col.find("origin").get("xyz").split())
    cyl = col.find("geometry/cylinder")
    radius, length = float(cyl.get("radius")), float(cyl.get("length"))
    assert world.base_footprint() == BaseFootprint(pytest.approx(x), pytest.approx(radius),
                                                   pytest.approx(z + length / 2))


def _drop_on_deck(landing: bool):
    """The robot holds its EE; a ball drops from above onto the rear of its deck. The
    distance's normal points up, so moving the base does not change it to first order. The
    arm's rows act on the arm alone here (``arm_only``), so that only the base's own rows
    can move the base (whole-body, the arm's row pushes the base clear of this ball too)."""
    scenario = load_scenario(project_root() / "diagrams/exp2_flying_balls.yaml", overrides=(
        "{start: {x_range: [-1.9, -1.9], y_range: [-1.5, -1.5], yaw_range: [0.0, 0.0]}, "
        "task: {targets: [[-1.5, -1.5, 1.1]]}, static_obstacles: [], "
        "obstacles: [{name: drop, radius: 0.1, kind: airborne, motion: !Ballistic "
        "{launch_position: [-2.1, -1.5, 1.6], launch_velocity: [0.0, 0.0, 0.0], "
        "launch_time_s: 0.3, end_height_m: 0.15}}], "
        f"controller: {{base_landing: {str(landing).lower()}, arm_cbf_inputs: arm_only}}}}"))
    _, metrics = simulate(with_controller(scenario, "sewb"), duration_s=1.2)
    return metrics


def test_a_ball_dropped_onto_the_deck_is_dodged_only_with_the_landing_barrier():
    without, with_ = _drop_on_deck(False), _drop_on_deck(True)
    assert without["min_base_distance_m"] < 0  # the CBF rows cannot move a base sideways
    assert with_["collisions"] == 0 and with_["min_obstacle_distance_m"] > 0


def test_a_base_that_is_no_upright_cylinder_is_refused_with_the_switch_named(tmp_path):
    urdf = (project_root() / "models/mobile_panda.urdf").read_text()
    boxed = urdf.replace('<collision name="base_cylinder"><origin xyz="0.1 0 0.2" rpy="0 0 0"/>'
                         '<geometry><cylinder radius="0.35" length="0.4"/></geometry>',
                         '<collision name="base_box"><origin xyz="0.1 0 0.2" rpy="0 0 0"/>'
                         '<geometry><box size="0.7 0.6 0.4"/></geometry>')
    assert boxed != urdf
    (tmp_path / "boxed.urdf").write_text(boxed)
    # SceneGraph's distances: the analytic backend wants the base an upright cylinder too
    model = (f"robot: {{model: {tmp_path / 'boxed.urdf'}}}\n"
             "controller: {distance_backend: scenegraph}")
    scenario = load_scenario(project_root() / "diagrams/exp1_dynamic.yaml", overrides=model)
    with pytest.raises(ValueError, match="base_landing"):
        MakeController(scenario)
    MakeController(with_controller(scenario, "neo"))  # the baselines have no landing rows
    off = dc.replace(scenario, controller=dc.replace(scenario.controller, base_landing=False))
    MakeController(off)
