"""The landing barrier (sewb_drake/control/landing.py): where a falling ball meets the deck plane,
its gradient against finite differences, its row, and a ball dropped onto the deck."""

import dataclasses as dc
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from sewb_drake.app.run import simulate
from sewb_drake.control.constraints import URGENCY_FLOOR_M, BaseLanding, Memory, Tick
from sewb_drake.control.landing import (
    BaseFootprint,
    StaticFootprints,
    along_track_clearance,
    escape_clearance,
    escape_sense,
    falling_ball,
    landing_barriers,
    time_to_height,
)
from sewb_drake.control.scene_barriers import Barriers
from sewb_drake.diagram.controller import MakeController
from sewb_drake.model.kinematics import Kinematics
from sewb_drake.model.robot import NU, input_map
from sewb_drake.model.world_model import WorldModel
from sewb_drake.scene.obstacles import Box, Cylinder
from sewb_drake.scene.scenario import ControllerConfig, load_scenario, project_root, with_controller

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


def test_escape_clearance_is_the_least_distance_from_the_path_in_time():
    """A ball coming straight down on the deck centre from tau 0.2 s to 0.4 s: backing at
    1.5 m/s the deck centre is 0.3 m off it when it gets to the deck plane (0.2 m inside
    rho = 0.5) and 0.6 m off when it lands; with 0.25 m of room, 0.25 m off throughout."""
    args = ((0.0, 0.0), (0.0, 0.0), 0.2, 0.4, 0.5, 1.5)
    assert escape_clearance(*args, -1.0, math.inf) == pytest.approx(-0.2)
    assert escape_clearance(*args, -1.0, 0.25) == pytest.approx(-0.25)
    assert escape_clearance(*args, 1.0, math.inf) == pytest.approx(-0.2)  # the same ahead
    # a path 0.45 m ahead coming back at 1.7 m/s: backing keeps 0.445 m - rho; driving
    # ahead meets it
    path = ((0.45, 0.0), (-1.7, 0.0), 0.35, 0.5, 0.4, 1.5)
    assert escape_clearance(*path, -1.0, math.inf) == pytest.approx(0.195 + 0.75 - 0.4)
    assert escape_clearance(*path, 1.0, math.inf) < -0.3


def test_the_escape_retreats_from_the_ball_when_that_makes_it():
    """A ball from ahead coming down on the deck: backing clears it in time and draws the
    arm back from it, so back, though ahead would clear the deck too if the ball came
    down slower."""
    rho, v = 0.4, 1.5
    assert escape_sense((0.45, 0.0), (-1.7, 0.0), 0.35, 0.5, rho, v) == -1.0
    # from behind, the retreat is ahead
    assert escape_sense((-0.45, 0.0), (1.7, 0.0), 0.35, 0.5, rho, v) == 1.0


def test_the_escape_does_not_drive_into_a_wall_when_the_other_way_makes_it():
    rho, v = 0.5, 1.5
    # coming down 0.1 m behind the deck centre, drifting back at 0.2 m/s, at the deck plane
    # 0.5 s from now: both ways make it (back keeps 0.15 m, ahead 0.35 m); the retreat
    # (the way it drifts: back) is taken
    drop = ((-0.1, 0.0), (-0.2, 0.0), 0.5, 0.65, rho, v)
    assert escape_clearance(*drop, -1.0, math.inf) == pytest.approx(0.15)
    assert escape_sense(*drop) == -1.0
    assert escape_sense(*drop, room=(0.1, math.inf)) == 1.0  # ...not into the crate
    # neither makes it: the one that keeps more clearance
    assert escape_sense(*drop, room=(0.1, 0.2)) == 1.0  # back 0.5 m short, ahead 0.2 m
    assert escape_sense(*drop, room=(0.35, 0.1)) == -1.0  # back 0.28 m short, ahead 0.3 m
    # sooner, only ahead makes it
    assert escape_sense((-0.1, 0.0), (-0.2, 0.0), 0.3, 0.45, rho, v) == 1.0
    # straight down, no drift: no way is a retreat, the one that keeps more (ahead)
    assert escape_sense((-0.1, 0.0), (0.0, 0.0), 0.5, 0.65, rho, v) == 1.0


def test_with_drives_the_escape_counts_the_braking_before_the_base_can_back():
    """A ball coming straight down 0.1 m ahead of the deck centre at 0.5-0.65 s. A robot
    that takes any speed at once clears it best backing (0.35 m against 0.15 m ahead). A
    base driving ahead at 1.2 m/s with 3 m/s^2 is still going ahead at 0.5 s if it backs,
    and stops under the ball; driving on clears it: ahead."""
    rho, v = 0.5, 1.5
    drop = ((0.1, 0.0), (0.0, 0.0), 0.5, 0.65, rho, v)
    assert escape_clearance(*drop, -1.0, math.inf) == pytest.approx(0.35)
    assert escape_sense(*drop) == -1.0
    drives = (1.2, 3.0)
    assert escape_clearance(*drop, -1.0, math.inf, *drives) < -0.3
    assert escape_clearance(*drop, 1.0, math.inf, *drives) == pytest.approx(0.135)
    assert escape_sense(*drop, drive=drives) == 1.0
    # standing, the drives only delay either way: backing still keeps more
    assert escape_sense(*drop, drive=(0.0, 3.0)) == -1.0


def test_a_ball_coming_at_the_robot_is_retreated_from_though_ahead_clears_the_deck():
    """Exp 2 seed 147's ball: 0.83 m ahead of the deck centre now, travelling back at
    2.2 m/s, over the deck when it comes down to the deck plane (0.47 s). Backing at
    1.5 m/s the deck model falls 9 cm short, driving ahead clears the deck by 41 cm; but
    ahead goes through the ball's path above the deck (the front, the arm), so back, also
    against last tick's way; ahead only when a wall behind cuts the retreat short."""
    rho, v = 0.5, 1.5
    ball = ((-0.2, -0.1), (-2.2, 0.0), 0.47, 0.63, rho, v)
    assert escape_clearance(*ball, -1.0, math.inf) == pytest.approx(-0.094, abs=1e-3)
    assert escape_clearance(*ball, 1.0, math.inf) == pytest.approx(0.411, abs=1e-3)
    assert escape_sense(*ball) == -1.0
    assert escape_sense(*ball, locked=1.0) == -1.0
    assert escape_sense(*ball, room=(0.1, math.inf)) == 1.0  # the crate behind
    assert escape_sense(*ball, room=(0.1, math.inf), locked=-1.0) == 1.0
    # the same from behind: the retreat is ahead
    assert escape_sense((0.2, 0.1), (2.2, 0.0), 0.47, 0.63, rho, v, locked=-1.0) == 1.0


def test_a_falling_ball_s_path_takes_g_not_the_estimate():
    """Once the estimate says "falling" (below -g/2), the path's times are g's: the
    filter's estimate lags it for the first 0.1-0.2 s of the flight."""
    p, v = np.array([0.5, 0.0, 1.2]), np.array([0.0, 0.0, 0.5])
    with_g = falling_ball(0, p, v, -G, 0.1, DECK, 0.05, 2.0)
    lagging = falling_ball(0, p, v, -6.0, 0.1, DECK, 0.05, 2.0)
    assert lagging.tau_deck == with_g.tau_deck and lagging.tau_floor == with_g.tau_floor
    z_L = DECK.top_m + 0.1 + 0.05
    assert with_g.tau_deck == pytest.approx((0.5 + math.sqrt(0.25 + 2 * G * (1.2 - z_L))) / G)
    assert falling_ball(0, p, v, -4.0, 0.1, DECK, 0.05, 2.0) is None  # not falling
    for i in range(3):  # a position or a velocity not finite: no path to read
        for bad in (math.nan, math.inf):
            assert falling_ball(0, np.where(np.arange(3) == i, bad, p), v, -G, 0.1, DECK,
                                0.05, 2.0) is None
            assert falling_ball(0, p, np.where(np.arange(3) == i, bad, v), -G, 0.1, DECK,
                                0.05, 2.0) is None


def test_the_escape_keeps_its_way_while_it_makes_it():
    """The estimate of the path wanders: a way once chosen is kept while it makes it, even
    if the other keeps more, and left only when it does not and the other does better by
    SENSE_SWITCH_M."""
    rho, v = 0.5, 1.5
    drop = ((-0.1, 0.0), (-0.2, 0.0), 0.5, 0.65, rho, v)
    assert escape_sense(*drop, locked=-1.0) == -1.0  # back makes it (ahead keeps more)
    assert escape_sense(*drop, locked=1.0) == 1.0
    assert escape_sense(*drop, room=(0.1, math.inf), locked=-1.0) == 1.0  # shut: ahead
    assert escape_sense(*drop, room=(0.2, 0.0), locked=-1.0) == -1.0  # 3 cm: not enough
    assert escape_sense(*drop, room=(0.2, 0.1), locked=-1.0) == 1.0  # ahead 13 cm less short


def _disc_box_distance(c, box):
    x, y, yaw, hx, hy = box
    cs, sn = math.cos(yaw), math.sin(yaw)
    px, py = cs * (c[0] - x) + sn * (c[1] - y), -sn * (c[0] - x) + cs * (c[1] - y)
    return math.hypot(max(abs(px) - hx, 0.0), max(abs(py) - hy, 0.0))


def test_static_room_is_how_far_the_deck_slides_to_each_outline():
    """Against hand-computed slides (a cylinder ahead, a box's face behind, a box's rounded
    corner), and against marching the disc in 0.5 mm steps past random turned boxes."""
    rho = 0.4
    statics = [Cylinder(center_xy=[2.0, 0.0], radius=0.3),
               Box(center=[-1.5, 0.0, 0.3], size=[0.5, 0.5, 0.6]),
               Box(center=[0.0, 3.0, 1.5], size=[0.5, 0.5, 0.4])]  # above the deck: no outline
    feet = StaticFootprints.from_statics(statics, deck_top_m=0.4)
    assert len(feet.cylinders) == 1 and len(feet.boxes) == 1
    back, ahead = feet.room(np.zeros(2), np.array([1.0, 0.0]), rho)
    assert ahead == pytest.approx(2.0 - 0.3 - rho) and back == pytest.approx(1.5 - 0.25 - rho)
    corner = StaticFootprints.from_statics([Box(center=[-1.5, 0.5, 0.3], size=[0.5, 0.5, 0.6])],
                                           0.4)
    back, ahead = corner.room(np.zeros(2), np.array([1.0, 0.0]), rho)
    assert back == pytest.approx(1.25 - math.sqrt(rho ** 2 - 0.25 ** 2)) and ahead == math.inf
    assert feet.room(np.array([1.5, 0.0]), np.array([1.0, 0.0]), rho)[1] == 0.0  # touching
    assert StaticFootprints().room(np.zeros(2), np.array([0.0, 1.0]), rho) == (math.inf,) * 2

    rng = np.random.default_rng(3)
    for _ in range(20):
        box = (float(rng.uniform(-1, 1)), float(rng.uniform(1.0, 2.0)),
               float(rng.uniform(-math.pi, math.pi)), float(rng.uniform(0.05, 0.4)),
               float(rng.uniform(0.05, 0.4)))
        x, y, yaw, hx, hy = box
        feet = StaticFootprints.from_statics(
            [Box(center=[x, y, 0.3], size=[2 * hx, 2 * hy, 0.6], yaw=yaw)], deck_top_m=0.4)
        heading = np.array([0.0, 1.0])
        ahead = feet.room(np.zeros(2), heading, rho)[1]
        t = next((k * 5e-4 for k in range(8000)
                  if _disc_box_distance(k * 5e-4 * heading, box) <= rho), math.inf)
        assert ahead == pytest.approx(t, abs=6e-4)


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
    p = np.array([[0.5, 0.0, 3.0], [0.5, 0.0, 1.0], [0.5, 0.0, 0.3], [0.5, 0.0, 0.6]])
    v = np.zeros((4, 3))
    a_z = np.array([-G, -G, -G, -2.0])
    # far up; a shaft; level with the base already; carried, sinking at 2 m/s^2 (no free
    # fall: Exp 1's ball at arm height, its estimate's noise)
    radius = np.array([0.1, 0.0, 0.1, 0.1])
    assert _barriers(kin, p, v, a_z, radius, DECK, 0.05, 1.0, 0.5) == []
    a_z[3] = -G  # the same ball falling: a barrier
    assert len(_barriers(kin, p, v, a_z, radius, DECK, 0.05, 1.0, 0.5)) == 1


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


def _drop_on_deck(landing: bool, escape: bool = False, robot: str = "ideal",
                  steer: bool = False):
    """The robot holds its EE; a ball drops from above onto the rear of its deck. The
    distance's normal points up, so moving the base does not change it to first order. The
    arm's rows act on the arm alone here (``arm_only``), so that only the base's own rows
    can move the base (whole-body, the arm's row pushes the base clear of this ball too).
    The nominal's steering (escape.py) reads the ball only with ``steer``."""
    scenario = load_scenario(project_root() / "diagrams/exp2_flying_balls.yaml", overrides=(
        "{start: {x_range: [-1.9, -1.9], y_range: [-1.5, -1.5], yaw_range: [0.0, 0.0]}, "
        "task: {targets: [[-1.5, -1.5, 1.1]]}, static_obstacles: [], "
        "obstacles: [{name: drop, radius: 0.1, kind: airborne, motion: !Ballistic "
        "{launch_position: [-2.1, -1.5, 1.6], launch_velocity: [0.0, 0.0, 0.0], "
        "launch_time_s: 0.3, end_height_m: 0.15}}], "
        f"controller: {{base_landing: {str(landing).lower()}, arm_cbf_inputs: arm_only, "
        f"brake_escape: {str(escape).lower()}"
        + ("" if steer else ", escape_steer_kinds: []")
        + f"}}, driver: !SimDriver {{robot: {robot}}}}}"))
    _, metrics = simulate(with_controller(scenario, "sewb"), duration_s=1.2)
    return metrics


def test_a_ball_dropped_onto_the_deck_is_dodged_only_with_the_landing_barrier():
    """... or with the brake's escape or the nominal's steering (escape.py), which look
    ahead too: the CBF rows alone cannot move the base out from under it. With the barrier
    and the escape, the landing barrier has the ball (the escape leaves it alone)."""
    without, with_ = _drop_on_deck(False), _drop_on_deck(True)
    assert without["min_base_distance_m"] < 0  # the CBF rows cannot move a base sideways
    assert with_["collisions"] == 0 and with_["min_obstacle_distance_m"] > 0
    # on the realistic robot too (its drives take 0.4 s of the ball's 0.47 s fall)
    realistic = _drop_on_deck(True, robot="realistic")
    assert realistic["collisions"] == 0 and realistic["min_obstacle_distance_m"] > 0
    escape_only = _drop_on_deck(False, escape=True)  # (ideal only: the escape's arcs
    # start too late on the realistic robot, which the ball hits)
    assert escape_only["collisions"] == 0 and escape_only["min_obstacle_distance_m"] > 0
    both = _drop_on_deck(True, escape=True)
    assert both["min_obstacle_distance_m"] == with_["min_obstacle_distance_m"]
    # the steering alone drives out from under it too (ideal only: on the realistic robot
    # its arcs, scored without the ball's fall being a landing, start late: -0.02 m)
    steer_only = _drop_on_deck(False, steer=True)
    assert steer_only["collisions"] == 0 and steer_only["min_obstacle_distance_m"] > 0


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
    with pytest.raises(ValueError, match="brake_escape"):  # the brake's escape reads it too
        MakeController(off)
    no_brake = dc.replace(off, controller=dc.replace(off.controller, brake_escape=False))
    with pytest.raises(ValueError, match="escape_steer_kinds"):  # and the steering
        MakeController(no_brake)
    no_steering = dc.replace(no_brake, controller=dc.replace(no_brake.controller,
                                                             escape_steer_kinds=[]))
    with pytest.raises(ValueError, match="route"):  # and the route plans for the deck
        MakeController(no_steering)
    MakeController(dc.replace(no_steering, controller=dc.replace(no_steering.controller,
                                                                 route=False)))
