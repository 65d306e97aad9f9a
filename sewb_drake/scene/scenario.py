"""Scenarios: typed dataclasses loaded from YAML with ``yaml_load_typed``.

A scenario file in ``diagrams/`` names everything a run needs: the robot's limits, the
start pose (drawn from ``random_seed``), the EE targets, the obstacles, the controller's
parameters and the station driver. A typo is an error naming the field; a bad value is a
:class:`~sewb_drake.errors.ScenarioError` naming the field and what was expected.

Units: SI throughout (m, rad, s, m/s, rad/s). Frames: W is the world (z up, floor z = 0).
"""


import dataclasses as dc
import math
import typing
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from sewb_drake.errors import ScenarioError
from sewb_drake.scene.clutter import Clutter, draw_clutter
from sewb_drake.scene.faults import Faults, fault_errors
from sewb_drake.scene.fci_driver import FciDriver, validate_fci_driver
from sewb_drake.scene.obstacles import (
    SPHERE_KINDS,
    Box,
    Cylinder,
    SphereObstacle,
    realize_motion,
    shaft_length,
    shaft_links,
)
from sewb_drake.scene.ros2_driver import Ros2Driver, validate_ros2_driver
from sewb_drake.scene.ros_driver import RosDriver, validate_ros_driver
from sewb_drake.scene.timing import StationTiming, validate_timing
from sewb_drake.scene.yaml_fields import misfit, not_a_document

HOME_ARM_Q = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]  # Franka "ready"


@dc.dataclass
class PredictorConfig:
    """Parameters of the obstacle predictor (loadable with ``yaml_load_typed``)."""

    horizon_s: float = 0.25  # prediction horizon Δt of the paper [s]
    rate_hz: float = 100.0  # filter update rate = measurement rate [Hz]
    measurement_noise_m: float = 0.005  # position measurement std assumed by the filter [m]
    process_noise: float = 50.0  # white-jerk spectral density of the CA model [m^2/s^5]
    max_jump_m: float = 0.5  # innovation gate: reject a measurement this far from prediction [m]
    stale_after_s: float = 0.3  # no accepted measurement for this long -> track invalid [s]
    drop_below_height_m: float | None = None  # estimate below this z -> track dropped [m]
    # The gains a track's updates take from its reset on, precomputed until they converge,
    # then the steady-state filter; a period without an accepted measurement goes back to
    # the full filter until its gain converges again. false: the full filter throughout.
    # Converged: the covariance P is a fixed point of the update, to the bit (then the
    # steady state is the full filter to the bit), or, with steady_state_tol > 0, K changes
    # by at most that much, relative to its largest entry, from one update to the next.
    steady_state: bool = True
    steady_state_tol: float = 0.0

    def validate(self) -> None:
        """Raises ValueError naming the first invalid field, its value and the expectation."""

        def check(name: str, ok: bool, expected: str) -> None:
            if not ok:
                value = getattr(self, name)
                raise ValueError(f"PredictorConfig.{name} = {value!r}: expected {expected}")

        def real(name: str) -> float:
            value = getattr(self, name)
            check(
                name,
                isinstance(value, (int, float)) and not isinstance(value, bool),
                "a real number",
            )
            check(name, math.isfinite(value), "a finite number")
            return float(value)

        check("horizon_s", real("horizon_s") >= 0.0, ">= 0")
        check("rate_hz", real("rate_hz") > 0.0, "> 0")
        check("measurement_noise_m", real("measurement_noise_m") > 0.0, "> 0")
        check("process_noise", real("process_noise") > 0.0, "> 0")
        check("max_jump_m", real("max_jump_m") > 0.0, "> 0")
        check("stale_after_s", real("stale_after_s") > 0.0, "> 0")
        if self.drop_below_height_m is not None:
            real("drop_below_height_m")
        check("steady_state", isinstance(self.steady_state, bool), "true or false")
        check("steady_state_tol", real("steady_state_tol") >= 0.0, ">= 0")


@dc.dataclass
class RobotConfig:
    """The mobile manipulator's model and limits."""

    model: str = "models/mobile_panda.urdf"  # URDF, relative to the project root or absolute
    base_v_max: float = 1.5  # forward speed limit |v| [m/s]
    base_omega_max: float = 2.0  # yaw rate limit |omega| [rad/s]
    arm_velocity_scale: float = 1.0  # fraction of the Panda's joint velocity limits in use


@dc.dataclass
class StartConfig:
    """Start pose: base (x, y, phi) drawn uniformly from the ranges with the scenario seed."""

    x_range: list[float] = dc.field(default_factory=lambda: [-0.2, 0.2])  # [m]
    y_range: list[float] = dc.field(default_factory=lambda: [-0.2, 0.2])  # [m]
    yaw_range: list[float] = dc.field(default_factory=lambda: [0.0, 2 * math.pi])  # [rad]
    arm_q: list[float] = dc.field(default_factory=lambda: list(HOME_ARM_Q))  # [rad]


@dc.dataclass
class TaskConfig:
    """EE position targets in W [m], visited in order."""

    targets: list[list[float]] = dc.field(default_factory=list)
    tolerance_m: float = 0.05  # the next target is taken when the EE is this close [m]
    settle_s: float = 0.0  # ...and has stayed within tolerance this long [s]
    # The run goes on after the last target is reached, the EE servoing it, until the time
    # limit (Exp 2 and 3: the threats keep coming); without it the run ends there.
    hold_last: bool = False
    # After the last target the first is served again, and so on until the time limit (a
    # soak; ``targets_reached`` counts every target reached, success is the first round).
    repeat: bool = False
    # The run ends early (not a success, ``stalled`` in metrics.json) once the EE has come
    # no closer than its best distance to the current target, less ``stall_progress_m``, for
    # this long [s]: a controller stuck at a pseudo-equilibrium need not run to the time
    # limit. None: every run goes to the time limit.
    stall_timeout_s: float | None = None
    stall_progress_m: float = 0.02  # [m]


@dc.dataclass
class ControllerConfig:
    """SEWB's parameters (paper §5, §6) and the choice of constraint families.

    The paper's values: zeta = 0.8, d_b = 0.3, d_m = 0.25, gamma_jl = gamma_sc = 0.1. Where a
    default differs from the paper (aci_gain_base = 3, soft ACI rows, the lookahead base
    ACI, the time-varying term, the landing barrier, the escape, planning within the
    drives) docs/how-it-works.md says so, with the measured reason.
    """

    rate_hz: float = 500.0  # control rate [Hz]
    cbf_alpha: float = 2.0  # class-K gain a in alpha(h) = -a h [1/s]
    # Braking fallback: weigh each CBF row's violation by 1 / its distance (closing speed
    # relative to the distance), so the nearest threat is violated least (sewb.py).
    brake_urgency: bool = True
    safety_margin_m: float = 0.05  # distances enter h_b and h_m less this margin [m]
    aci_base: bool = True  # ACI rows for the base (paper Eq. aci with T_b)
    aci_arm: bool = True  # ACI rows for the arm (T_m)
    zeta: float = 0.8  # weight of the predicted-obstacle term in M(l) (Eq. M)
    d_b: float = 0.3  # base ACI threshold on h_b [m]
    d_m: float = 0.25  # arm ACI threshold on h_m [m^2] (h_m is a half squared distance)
    aci_gain_base: float = 3.0  # k in T_b = k (d_b - h_b) [1/s]
    aci_soft_weight: float = 1000.0  # rho of the ACI rows' slacks; 0 = hard rows (the paper)
    method: str = "sewb"  # "sewb" (primary QP after the nominal), "neo" or "mpc"
    mpc_rate_hz: float = 20.0  # the MPC's update rate in simulated time [Hz]
    mpc_horizon: int = 10  # N steps
    mpc_step_s: float = 0.1  # dt of a step [s]
    mpc_position_weight: float = 10.0  # w_p on the EE position error [1/m^2]
    mpc_input_weight: float = 0.01  # rho on |u|^2
    mpc_reach_speed: float = 1.5  # the target error is clipped to this speed * N * dt [m/s]
    mpc_solver: str = "clarabel"  # through Drake's MathematicalProgram; or "osqp", "daqp"
    neo_gain: float = 1.0  # xi of NEO's velocity dampers [m/s]
    neo_influence_m: float = 0.3  # d_i: dampers on for pairs closer than this [m]
    neo_stop_m: float = 0.05  # d_s: the distance the dampers hold [m]
    neo_joint_gain: float = 1.0  # eta of the joint dampers [rad/s]
    neo_joint_influence: float = 0.9  # rho_i [rad]
    neo_joint_stop: float = 0.1  # rho_s [rad]
    # Double CBF baseline (Reis et al.): u_d rotated towards the tangent near obstacles
    double_cbf: bool = False
    double_cbf_distance: float = 0.4  # d_D: the proximity region h < d_D [m]
    double_cbf_gain: float = 1.0  # k_D: rotation strength at the boundary
    # Circulation CBF baseline (Goncalves et al.): (Omega grad h) . u >= beta (1 - h / d_beta)
    circulation: bool = False
    circulation_gain: float = 0.5  # beta [1/s-ish, in the units of grad h . u]
    circulation_distance: float = 0.4  # d_beta: the row is on while h < d_beta [m]
    # Which distance the base ACI circulates on: "base" (the paper: the base's own h_b) or
    # "closest_part" (per obstacle the closest part of the robot, arm included, through the
    # base inputs: an arm held off a pillar by its CBF makes the base go round).
    base_aci_distance: str = "closest_part"
    # Where the base ACI's direction is taken: "lookahead" (a control point 0.35 m ahead of
    # the axle is made to go round: rotation when facing the obstacle, driving along it
    # once beside it) or "witness" (grad h_b of the base's closest point, as the paper;
    # for a differential-drive base that is mostly rotation; preset "sewb_paper").
    base_aci_point: str = "lookahead"
    aci_gain_arm: float = 1.0  # k in T_m = k (d_m - h_m) [1/s]
    l_star: str = "closed_form"  # "closed_form" or "sampling" (the paper's finite L)
    l_star_samples: int = 64  # size of the sampled L with l_star = "sampling"
    side_lock: bool = True  # base: hold the sense of circulation while h_b < d_b
    side_switch_margin: float = 0.3  # re-open the side when the other one scores this much better
    continuity_kappa: float = 1.0  # arm: weight of l*_prev in M (0 disables)
    softmin_z: float = 0.002  # softmin smoothing z [m^2]
    softmin_delta: float | None = None  # delta_s [m^2]; None: z ln m (the minimum)
    # Inputs the arm rows act on: "whole_body" (all 9: base motion also moves the arm) or
    # "arm_only" (the paper's (0, grad h_m) form). The CBF is a safety row, so whole-body by
    # default; the arm ACI on the arm alone cannot fight the base ACI over (v, omega).
    arm_cbf_inputs: str = "whole_body"
    arm_aci_inputs: str = "arm_only"
    # Add dh/dt of a moving obstacle (-nhat . v_obs, from the predictor) to the CBF rows.
    # The paper's Eq. cbf omits it (false); with it the CBF sees a ball coming.
    time_varying: bool = True
    # The landing barrier (sewb_drake/control/landing.py, not in the paper): a ball coming down on
    # the deck within landing_horizon_s gives a row that drives the base out from under
    # where it will land, at escape speed s = landing_escape_speed [m/s], from the throw on.
    base_landing: bool = True
    landing_escape_speed: float = 1.0  # s [m/s]; below the base's top speed
    landing_horizon_s: float = 1.0  # balls landing later than this add no row [s]
    # While a ball's path needs the deck to drive out of it, |omega| <= this [rad/s].
    # The barrier measures the way out along the heading; turning fast turns that way
    # itself (into a crate behind, say), which its first-order rows do not see.
    landing_turn_max: float = 0.5
    # Plan within the drives when the station has them (the realistic sim robot, ROS, FCI:
    # control/drive_plan.py): predict the state by the known delays, bound the command to
    # what the drives reach in one period, and bound each CBF row's closing speed to one
    # the robot can still brake from. false: the paper's velocity-level rows only.
    plan_drives: bool = True
    brake_fraction: float = 0.5  # f: the drives' deceleration the braking bound counts on
    # Speed and separation (with plan_drives; not in the paper): the base rows of these
    # kinds' obstacles also keep the robot able to stop before the obstacle reaches it if
    # it turned straight at the robot now, at its speed (ISO/TS 15066's separation): a
    # ball rolling past can come back. [] switches it off.
    separation_kinds: list[str] = dc.field(default_factory=lambda: ["ground"])
    # The brake's escape (sewb_drake/control/escape.py, not in the paper): once the soft brake has
    # steered for escape_after_s, if a moving obstacle would hit the base where it stands
    # within escape_horizon_s, the brake's (v, omega) is bounded to the constant-command
    # arc that keeps the deck clearest over that horizon: at least landing_escape_speed
    # along it, omega within landing_turn_max of the arc's.
    brake_escape: bool = True
    escape_horizon_s: float = 1.0  # how far ahead the arcs are scored [s]
    escape_after_s: float = 0.05  # the brake has steered this long in a row first [s]
    # The obstacle kinds it reads (SPHERE_KINDS): thrown and rolled balls, whose paths the
    # predictor's constant-acceleration model follows; a hand-held pole's is a guess.
    escape_kinds: list[str] = dc.field(default_factory=lambda: ["airborne", "ground"])
    # The nominal's steering (escape.py, not in the paper): while an obstacle of these
    # kinds would hit the robot where it stands within escape_horizon_s (the deck, and
    # with escape_arm the arm as it is), the nominal's (v, omega) is the arc that keeps
    # the robot clearest. A pole with its shaft is read as a rigid body turning about its
    # hands: a swing's sweep, which the CBF rows (normal to the shaft) do not see coming.
    # The balls are in since the arm is: on the realistic robot Exp 1's air ball hit the
    # arm in 3 of 50 runs while the base turned on the spot, and 0 with the steering.
    escape_steer_kinds: list[str] = dc.field(
        default_factory=lambda: ["pole", "shaft", "airborne", "ground"])
    # While the steering drives an arc, the base keeps to it: its (v, omega) within
    # escape.STEER_BAND of the arc's command, and the base's CBF and ACI rows of the steered
    # obstacles give way to the arc, which is scored against them over the horizon with
    # the drives' accelerations (a backup maneuver). The arm's rows, the other obstacles'
    # and the joint and reach barriers still hold. false: the arc is only the nominal's,
    # and the rows filter it (with drives, they turned the base into the sweep: Exp 3b).
    steer_commit: bool = True
    # The steering also reads each obstacle of separation_kinds (a ball that rolls) as
    # turning back now, its velocity reversed, and scores standing and its arcs against
    # the worse of the two (escape.py): stopped in a sweep the ball takes back, the base
    # is hit, though the separation bound let it close on the ball. false: as estimated.
    steer_turnback: bool = True
    # The steering's look ahead moves a pole's hands (its marker) at most this far from
    # where they are now [m]: a person's hands reach only so far, about an arm's length,
    # before they stop. Carried on without end (.inf), a stab made every arc back look
    # caught within the second, and the steering drove ahead beside its line into it
    # (Exp 3b seed 9). A prior about people, not the scene's: its stabs go 1.4 m.
    pole_lunge_m: float = 0.8
    # The escape's and the steering's look ahead (the arcs, and standing) carries the
    # arm's capsules along with the deck (model/arm_outline.py): a way out of a sweep at
    # the deck can drive the arm into a pole (Exp 3b), and a ball at the arm is no threat
    # to the deck alone (Exp 1). false: the deck alone.
    escape_arm: bool = True
    gamma_jl: float = 0.1  # joint-limit barrier gain (Eq. jl) [1/s]
    gamma_sc: float = 0.1  # self-collision reach barrier gain (Eq. sc) [1/s]
    reach_max_m: float = 0.85  # p_max of the reach barrier [m]
    cutoff_m: float = 1.2  # distance beyond which pairs are culled from the query [m]
    # Where the robot-obstacle distances come from: "analytic" (sewb_drake/
    # primitive_distances.py: the pairs from the robot's capsules and base cylinder in one
    # compiled loop, exact; primitive shapes only) or "scenegraph" (the model SceneGraph's
    # signed-distance query: any shape, slower).
    distance_backend: str = "analytic"
    solver: str = "daqp"  # "daqp", "clarabel" or "osqp"
    # What a tick does when the primary QP has no solution: "cascade" (sewb.py: drop the
    # arm's ACI row, then every ACI row, then the least-violation soft brake) or "stop"
    # (zero velocity at once, counted: the paper gives no fallback; preset "paper")
    fallback: str = "cascade"
    # The base's route over the static map (control/route.py, diagram/route.py; not in the
    # paper, whose rows are local): the nominal is led along the shortest way round the
    # static obstacles, each grown by the deck's radius, safety_margin_m and
    # route_clearance_m; SEWB's rows still keep the robot off everything. A target no base
    # position within the arm's reach of can be driven to stops the run ("no route").
    # false: the nominal servos the task's target straight (the paper). Presets other than
    # sewb and sewb_paper switch it off: the paper's baselines have no route.
    route: bool = True
    # kept beyond the deck's radius and the margin from each obstacle's outline [m]: the
    # preferred way keeps route_clearance_m (h_b above d_b: off the ACI's reach), the
    # tight one route_clearance_min_m; the tight way is taken where the preferred one is
    # closed or longer by more than route_detour_m
    route_clearance_m: float = 0.3
    route_clearance_min_m: float = 0.1
    route_detour_m: float = 3.0  # [m]
    route_lookahead_m: float = 1.2  # the route's point led towards, this far along it [m]
    route_rate_hz: float = 20.0  # the route's updates [Hz]
    # No progress along the route (its length left down by route_progress_m) for
    # route_stuck_s: the corner it leads to is taken off the graph and the route planned
    # again (a gap the rows do not let the robot through, a pocket).
    route_stuck_s: float = 3.0  # [s]
    route_progress_m: float = 0.1  # [m]
    route_max_replans: int = 5  # per target; then the way stays (the stall detector ends it)


@dc.dataclass
class NominalConfig:
    """Holistic whole-body nominal controller (Eq. QP_v)."""

    gain: float = 2.0  # proportional EE position gain [1/s]
    ee_speed_max: float = 1.5  # saturation of the EE velocity command [m/s]
    weight_base_v: float = 0.05  # H entry for v
    weight_base_omega: float = 0.05  # H entry for omega
    weight_arm: float = 0.1  # H entries for the arm joints
    weight_slack_linear: float = 100.0  # H entries for the positional slack
    weight_slack_angular: float = 0.01  # H entries for the angular slack (orientation is free)
    manipulability_gain: float = 0.01  # weight of -grad(manipulability) in g
    heading_gain: float = 0.3  # weight of the base-heading term in g
    # Posture: far from the target the arm holds a carrying posture and the base does the
    # travelling; the pull fades out as the EE error drops from posture_far_m to
    # posture_near_m, so the arm is free for the reach.
    posture: list[float] = dc.field(default_factory=lambda: list(HOME_ARM_Q))  # [rad]
    posture_gain: float = 1.0  # P gain towards the posture when far [1/s]
    posture_arm_weight: float = 10.0  # factor on the arm's H entries when far
    posture_near_m: float = 0.8  # EE error below which the posture term is off [m]
    posture_far_m: float = 1.5  # EE error above which it is fully on [m]


# The Panda's (FER) joint limits: libfranka's rate_limiting.h (kMaxJointAcceleration,
# kMaxJointJerk), the values of Franka's datasheet.
PANDA_ACCELERATION_LIMITS = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]  # [rad/s^2]
PANDA_JERK_LIMITS = [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0]  # [rad/s^3]
SIM_ROBOTS = ("realistic", "ideal")


@dc.dataclass
class Drives(StationTiming):
    """How the realistic sim robot's drives answer a velocity command (``!SimDriver``'s
    ``drives``), each input u_i = (v, omega, qdot_1..7): the command waits
    ``*_command_latency_s``, is shaped by the drives' limiter (|u_i| <= the robot's
    velocity limit, |du_i/dt| <= acceleration, |d2u_i/dt2| <= jerk: the code the ROS and
    FCI drivers run, model/drives.py), then followed through a first-order lag of time
    constant ``*_lag_s``. The measurements come late: the robot's state by
    ``*_state_latency_s`` plus up to ``*_state_jitter_s`` (uniform), the obstacles by
    ``mocap_latency_s`` plus up to ``mocap_jitter_s`` (the lags and latencies are
    StationTiming's, scene/timing.py). The controller plans with the same numbers
    (ControllerConfig.plan_drives). Sources in docs/scenarios.md, "The sim robot".
    """

    # the base's (v [m/s^2], omega [rad/s^2]); the ROS driver's defaults
    base_acceleration: list[float] = dc.field(default_factory=lambda: [3.0, 6.0])
    # the base's jerk limits (v [m/s^3], omega [rad/s^3]); empty: none (a diff-drive
    # controller's velocity smoother limits the acceleration only)
    base_jerk: list[float] = dc.field(default_factory=list)
    arm_acceleration: list[float] = dc.field(
        default_factory=lambda: list(PANDA_ACCELERATION_LIMITS))  # [rad/s^2]
    arm_jerk: list[float] = dc.field(default_factory=lambda: list(PANDA_JERK_LIMITS))  # [rad/s^3]

    def acceleration_limits(self) -> list[float]:
        """The 9 inputs' acceleration limits [SI]."""
        return [*self.base_acceleration, *self.arm_acceleration]

    def jerk_limits(self) -> list[float]:
        """The 9 inputs' jerk limits [SI]; inf where there is none."""
        base = self.base_jerk if self.base_jerk else [math.inf, math.inf]
        return [*base, *self.arm_jerk]


@dc.dataclass
class SimDriver:
    """The simulated station: the robot integrated through q' = N(phi) u after its drives
    (``robot``: "realistic", the default, with ``drives``; "ideal": the commanded u within
    one step, the paper's kinematic simulation), and scripted obstacles seen by a motion
    capture."""

    time_step_s: float = 0.002  # integration step of the robot [s]
    measurement_rate_hz: float = 100.0  # obstacle measurement ("motion capture") rate [Hz]
    measurement_noise_m: float = 0.003  # std of the obstacle position noise [m]
    measurement_dropout: float = 0.0  # probability that one measurement is NaN
    robot: str = "realistic"  # "realistic" (drives below) or "ideal" (the paper's)
    drives: Drives = dc.field(default_factory=Drives)


def drives_of(scenario: "Scenario") -> Drives | None:
    """The drives the station's robot has, as the controller plans with them: the
    realistic sim robot's; a hardware driver's (its acceleration and jerk limits, its
    ``timing``'s lags and latencies); None for the ideal sim robot."""
    d = scenario.driver
    if isinstance(d, SimDriver):
        return None if d.robot == "ideal" else d.drives
    if isinstance(d, RosDriver):
        return Drives(base_acceleration=[d.base_acceleration_max,
                                         d.base_angular_acceleration_max],
                      arm_acceleration=list(d.arm_acceleration_max),
                      **dc.asdict(d.timing))
    if isinstance(d, FciDriver):
        base = (Drives().base_acceleration if d.base_source != "ros" else
                [d.ros.base_acceleration_max, d.ros.base_angular_acceleration_max])
        return Drives(base_acceleration=list(base),
                      arm_acceleration=list(d.joint_acceleration_limits),
                      arm_jerk=list(d.joint_jerk_limits), **dc.asdict(d.timing))
    return None


# A static_obstacles entry: YAML tags !Cylinder, !Box, !Clutter
StaticEntry = typing.Union[Cylinder, Box, Clutter]

# YAML tags !SimDriver, !RosDriver, !Ros2Driver, !FciDriver; an untagged driver: is the
# first, SimDriver. A Ros2Driver is a RosDriver (its fields and station, over ROS 2).
DriverConfig = typing.Union[SimDriver, Ros2Driver, RosDriver, FciDriver]  # subclass first


@dc.dataclass
class Scenario:
    """One run: robot, start, task, scene, controller and station."""

    name: str = "scenario"
    random_seed: int = 0
    time_limit_s: float = 60.0  # the run stops here if the task is not done [s]
    robot: RobotConfig = dc.field(default_factory=RobotConfig)
    start: StartConfig = dc.field(default_factory=StartConfig)
    task: TaskConfig = dc.field(default_factory=TaskConfig)
    obstacles: list[SphereObstacle] = dc.field(default_factory=list)
    # the map: boxes and cylinders, and !Clutter entries drawn from the seed when the
    # scenario is realized (scene/clutter.py)
    static_obstacles: list[StaticEntry] = dc.field(default_factory=list)
    controller: ControllerConfig = dc.field(default_factory=ControllerConfig)
    nominal: NominalConfig = dc.field(default_factory=NominalConfig)
    predictor: PredictorConfig = dc.field(default_factory=PredictorConfig)
    driver: DriverConfig = dc.field(default_factory=SimDriver)
    # faults injected on top of the station, unknown to the controller (scene/faults.py)
    faults: Faults = dc.field(default_factory=Faults)
    log_rate_hz: float = 50.0  # rows per second of log.csv [Hz]
    # How the run's monitor measures the robot-obstacle distances at every tick (the truth
    # in simulation, the measured scene on hardware; monitor.py): "analytic" (the closed
    # forms of primitive_distances.py; SceneGraph's query on a tick with a pair in contact,
    # and in simulation at every log row, checked against them) or "scenegraph" (its query
    # at every tick).
    monitor_distances: str = "analytic"
    # With a value, every randomized threat (Thrown, PoleAttack) comes at this speed [m/s]
    # instead of one drawn from its speed_range (the speed sweep sets it).
    threat_speed_m_s: float | None = None


# The ControllerConfig flags that switch on a baseline's plug-in to SEWB's QP
# (sewb_drake.control.methods): circulation rows, the double CBF's shaped reference.
PLUGIN_FLAGS = ("circulation", "double_cbf")

CONTROLLER_PRESETS: dict[str, dict[str, typing.Any]] = {
    "sewb": dict(aci_base=True, aci_arm=True),  # CBF + ACI(b, m)
    # the same with the paper's witness-point base ACI (docs/how-it-works.md)
    "sewb_paper": dict(aci_base=True, aci_arm=True, base_aci_point="witness"),
    # The paper's formulation as printed (docs/how-it-works.md, "The paper preset"): CBF
    # rows on each part's own inputs without the time-varying term, hard ACI rows with
    # T = d - h and l* at the witness point of the base's own distance, no margin on h_b,
    # nothing this project added (side lock, the arm's continuity term, the landing
    # barrier, the escape and the steering, the urgency weights, planning within the
    # drives and its speed and separation, the route), and a stop where the QP has no
    # solution; the nominal without its posture term (NOMINAL_PRESETS)
    "paper": dict(aci_base=True, aci_arm=True, base_aci_point="witness",
                  base_aci_distance="base", aci_gain_base=1.0, aci_gain_arm=1.0,
                  aci_soft_weight=0.0, side_lock=False, continuity_kappa=0.0,
                  arm_cbf_inputs="arm_only", arm_aci_inputs="arm_only", time_varying=False,
                  safety_margin_m=0.0, base_landing=False, brake_escape=False,
                  escape_steer_kinds=[], brake_urgency=False, plan_drives=False,
                  separation_kinds=[], fallback="stop", route=False),
    "cbf": dict(aci_base=False, aci_arm=False, route=False),  # CBF rows only
    "cbf_aci_b": dict(aci_base=True, aci_arm=False, route=False),  # ACI on the base only
    # Gonçalves et al.: a fixed-direction circulation row beside each CBF row
    "circulation_cbf": dict(aci_base=False, aci_arm=False, circulation=True,
                            route=False),
    # Reis, Aguiar & Tabuada: the nominal shaped near obstacles, the CBF rows kept
    "double_cbf": dict(aci_base=False, aci_arm=False, double_cbf=True, route=False),
    # Haviland & Corke: velocity dampers inside the holistic QP, extended to the base
    "neo": dict(method="neo", aci_base=False, aci_arm=False, route=False),
    # receding horizon over the linearized kinematics, distance rows along the horizon
    "mpc": dict(method="mpc", aci_base=False, aci_arm=False, route=False),
}


# A preset's nominal fields, where it has any (the others keep the scenario's)
NOMINAL_PRESETS: dict[str, dict[str, typing.Any]] = {
    # the paper's QP_v: H and g (manipulability, the base's heading), no posture term
    "paper": dict(posture_gain=0.0, posture_arm_weight=1.0),
}


# What sewb adds to the paper's formulation, in the order it stacks them: each addition's
# controller and nominal fields, switched to sewb's values (ControllerConfig's and
# NominalConfig's defaults). ``sewb ablate`` runs the paper preset, then the paper with the
# first k additions for each k: the last step is sewb (tests/test_scenario.py checks it).
ADDITIONS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "soft_aci": (("aci_soft_weight",), ()),
    "cascade": (("fallback",), ()),
    "aci_gain": (("aci_gain_base",), ()),
    "lookahead": (("base_aci_point",), ()),
    "closest_part": (("base_aci_distance",), ()),
    "side_lock": (("side_lock", "continuity_kappa"), ()),
    "whole_body_arm": (("arm_cbf_inputs",), ()),
    "time_varying": (("time_varying",), ()),
    "margin": (("safety_margin_m",), ()),
    "urgency": (("brake_urgency",), ()),
    "landing": (("base_landing",), ()),
    "brake_escape": (("brake_escape",), ()),
    "steering": (("escape_steer_kinds",), ()),
    "posture": ((), ("posture_gain", "posture_arm_weight")),
    "plan_drives": (("plan_drives",), ()),
    "separation": (("separation_kinds",), ()),
    "route": (("route",), ()),
}
ABLATION_PREFIX = "paper+"  # an ablation step's name: paper+<the last addition it has>


def ablation_steps() -> list[str]:
    """The ablation's steps, as controller names: ``paper``, then ``paper+<addition>`` for
    each addition in order (each with every addition before it)."""
    return ["paper"] + [ABLATION_PREFIX + name for name in ADDITIONS]


def is_controller(name: str) -> bool:
    """A preset's name or an ablation step's."""
    return name in CONTROLLER_PRESETS or name in ablation_steps()


def _ablation_fields(name: str) -> tuple[dict, dict]:
    """(controller fields, nominal fields) of an ablation step: the paper preset's, then
    sewb's values of every addition up to the step's."""
    controller = dict(CONTROLLER_PRESETS["paper"])
    nominal = dict(NOMINAL_PRESETS["paper"])
    sewb_c, sewb_n = ControllerConfig(), NominalConfig()
    last = name[len(ABLATION_PREFIX):]
    for addition, (c_fields, n_fields) in ADDITIONS.items():
        controller.update({f: getattr(sewb_c, f) for f in c_fields})
        nominal.update({f: getattr(sewb_n, f) for f in n_fields})
        if addition == last:
            break
    return controller, nominal


def project_root() -> Path:
    return Path(__file__).resolve().parents[2]


def load_scenario(filename: str | Path | None = None, *, overrides: str = "",
                  controller: str | None = None,
                  layers: typing.Sequence[tuple[str, str]] = (),
                  text: str | None = None) -> Scenario:
    """Loads a scenario file (or ``text``, the file's contents read elsewhere: a bench's
    trial on a cluster worker; errors still name ``filename``), then the named
    ``controller`` preset (``sewb``, ``cbf``, ...; None: the file's own controller fields),
    then YAML ``overrides`` on top (``--set`` text), then each of ``layers`` (source, YAML
    text; a fault row of ``sewb faults``, whose errors name its source), validated."""
    scenario = Scenario()
    if text is not None:
        scenario = _load_typed(text, str(filename), scenario)
    elif filename is not None:
        scenario = _load_typed(read_scenario_text(Path(filename)), str(filename), scenario)
    if controller is not None:
        scenario = with_controller(scenario, controller)
    if overrides.strip():
        scenario = _load_typed(overrides, "--set", scenario)
    for source, text in layers:
        if text.strip():
            scenario = _load_typed(text, source, scenario)
    validate_scenario(scenario)
    return scenario


def read_scenario_text(path: Path) -> str:
    """The scenario file's text; a ScenarioError (one line) for a file that is missing, a
    folder, unreadable or not UTF-8 text."""
    if not path.exists():
        raise ScenarioError(f"scenario file {str(path)!r} does not exist")
    if path.is_dir():
        raise ScenarioError(f"{path}: a folder, expected a scenario file (YAML)")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ScenarioError(f"{path}: cannot be read ({e.strerror}), expected a readable "
                            "scenario file") from e
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(f"{path}: byte {e.start} is not UTF-8 text, expected a YAML "
                            "scenario file") from e


def _load_typed(text: str, source: str, defaults: Scenario) -> Scenario:
    """``text`` read into a Scenario on top of ``defaults``; text that is no YAML mapping
    (yaml_fields.not_a_document) or a field that does not fit is a ScenarioError naming
    ``source`` (the file, or --set), the field, its value and what was expected
    (yaml_fields.misfit), else pydrake's own message on one line. Whatever the typed
    loader raises on a document it cannot read (a tag on a scalar where a mapping is
    expected, a key that is not a name) is such an error, not a traceback."""
    problem = not_a_document(text, source)
    if problem is not None:
        raise ScenarioError(problem)
    try:
        return yaml_load_typed(schema=Scenario, data=text, defaults=defaults)
    except Exception as e:  # noqa: BLE001 - any refusal of the typed loader is bad input
        found = misfit(Scenario, text)
        if found is None:
            what = " ".join(str(e).split()) or type(e).__name__
            found = f"{what}: expected the fields of a scenario (docs/scenarios.md)"
        raise ScenarioError(f"{source}: {found}") from e


def with_controller(scenario: Scenario, name: str) -> Scenario:
    """A copy of ``scenario`` with a named controller preset (``sewb``, ``cbf``, ...) or an
    ablation step (``paper+<addition>``, :func:`ablation_steps`)."""
    if not is_controller(name):
        raise ScenarioError(
            f"controller {name!r} is unknown: expected one of {sorted(CONTROLLER_PRESETS)} "
            f"or an ablation step ({ABLATION_PREFIX}<addition>, additions: "
            f"{', '.join(ADDITIONS)})")
    if name.startswith(ABLATION_PREFIX):
        fields, nominal_fields = _ablation_fields(name)
    else:
        fields, nominal_fields = CONTROLLER_PRESETS[name], NOMINAL_PRESETS.get(name, {})
    controller = dc.replace(scenario.controller, **fields)
    nominal = dc.replace(scenario.nominal, **nominal_fields)
    return dc.replace(scenario, controller=controller, nominal=nominal)


def preset_of(controller: ControllerConfig) -> str | None:
    """The name of the controller preset that ``controller`` is (the one with the most
    fields, all of them as in ``controller``; the route aside), None when it is none of
    them. With the route switched from the preset's own, ``<preset>_route_on`` or
    ``<preset>_route_off``."""
    matching = [(len(fields), name) for name, fields in CONTROLLER_PRESETS.items()
                if all(getattr(controller, k) == v for k, v in fields.items()
                       if k != "route")]
    if not matching:
        return None
    name = max(matching)[1]
    own = CONTROLLER_PRESETS[name].get("route", ControllerConfig.route)
    return name if controller.route == own else (
        f"{name}_route_{'on' if controller.route else 'off'}")


def dump_scenario(scenario: Scenario) -> str:
    return yaml_dump_typed(scenario)


def draw_start_pose(scenario: Scenario) -> np.ndarray:
    """q0 (10): base (x, y, phi) from the seed, then the arm's start joints."""
    rng = np.random.default_rng(scenario.random_seed)
    s = scenario.start
    x = rng.uniform(*s.x_range) if s.x_range[1] > s.x_range[0] else s.x_range[0]
    y = rng.uniform(*s.y_range) if s.y_range[1] > s.y_range[0] else s.y_range[0]
    yaw = rng.uniform(*s.yaw_range) if s.yaw_range[1] > s.yaw_range[0] else s.yaw_range[0]
    return np.concatenate([[x, y, yaw], s.arm_q])


def realize_scenario(scenario: Scenario) -> Scenario:
    """The scenario with every randomized motion drawn from its seed (idempotent).

    Sphere k draws from ``default_rng([random_seed, 1 + k])``: the start pose keeps its
    own stream, and adding a sphere does not change the others' draws.
    """
    spheres = [dc.replace(o, motion=realize_motion(
        o.motion, np.random.default_rng([scenario.random_seed, 1 + k]),
        scenario.threat_speed_m_s)) for k, o in enumerate(scenario.obstacles)]
    for k, o in enumerate(spheres):
        o.validate(f"obstacles[{k}] (drawn with seed {scenario.random_seed})")
    return draw_statics(dc.replace(scenario, obstacles=spheres))


def draw_statics(scenario: Scenario) -> Scenario:
    """The scenario with each ``!Clutter`` entry of ``static_obstacles`` replaced by the
    obstacles it draws (idempotent). Entry k draws from ``default_rng([random_seed, 1000 +
    k])``; the obstacles keep clear of the start area's centre and the targets."""
    if not any(isinstance(o, Clutter) for o in scenario.static_obstacles):
        return scenario
    s = scenario.start
    keep = np.array([[0.5 * (s.x_range[0] + s.x_range[1]), 0.5 * (s.y_range[0] + s.y_range[1])]]
                    + [t[:2] for t in scenario.task.targets], float)
    statics: list = []
    for k, o in enumerate(scenario.static_obstacles):
        if isinstance(o, Clutter):
            statics += draw_clutter(o, np.random.default_rng([scenario.random_seed, 1000 + k]),
                                    keep, f"static_obstacles[{k}] (drawn with seed "
                                          f"{scenario.random_seed})")
        else:
            statics.append(o)
    return dc.replace(scenario, static_obstacles=statics)


def _check(cond: bool, field: str, value: typing.Any, expected: str) -> None:
    if not cond:
        raise ScenarioError(f"{field} = {value!r}: expected {expected}")


def _finite_pos(x: float) -> bool:
    return math.isfinite(x) and x > 0


def _real(x: typing.Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def validate_drives(d: Drives, where: str, predictor_horizon_s: float) -> None:
    """Every limit > 0 and finite; the lags and latencies as validate_timing checks them."""
    for key, n in (("base_acceleration", 2), ("arm_acceleration", 7), ("arm_jerk", 7),
                   ("base_jerk", 2)):
        values = getattr(d, key)
        if key == "base_jerk" and not values:
            continue
        _check(len(values) == n and all(_real(x) and x > 0 for x in values), f"{where}.{key}",
               values, f"{n} finite numbers > 0" + (" (or [] for none)" if key == "base_jerk"
                                                    else ""))
    validate_timing(d, where, predictor_horizon_s)


def _first_null(obj: typing.Any, path: str) -> str | None:
    """The path of the first field, in ``obj`` (a dataclass) and the dataclasses and lists
    in it, that is null where its type does not allow None (a YAML key with no value)."""
    if dc.is_dataclass(obj):
        for f in dc.fields(obj):
            value = getattr(obj, f.name)
            where = f"{path}.{f.name}" if path else f.name
            if value is None and "None" not in str(f.type):
                return where
            found = _first_null(value, where)
            if found is not None:
                return found
    elif isinstance(obj, list):
        for i, item in enumerate(obj):
            found = (f"{path}[{i}]" if item is None else _first_null(item, f"{path}[{i}]"))
            if found is not None:
                return found
    return None


def _default_of(f: dc.Field) -> typing.Any:
    if f.default is not dc.MISSING:
        return f.default
    if f.default_factory is not dc.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    return None


def _first_wrong_kind(obj: typing.Any, path: str) -> tuple[str, typing.Any, str] | None:
    """(path, value, expected) of the first field whose value is not of its default's kind
    (a section, a list, a number, a text), in ``obj`` (a dataclass) and the sections and
    lists in it: what the typed loader lets through when a section is given a scalar."""
    if not dc.is_dataclass(obj):
        return None
    for f in dc.fields(obj):
        value, default = getattr(obj, f.name), _default_of(f)
        where = f"{path}.{f.name}" if path else f.name
        if value is None or default is None:
            continue
        if dc.is_dataclass(default) and not dc.is_dataclass(value):
            return where, value, "a section (a mapping of fields)"
        if isinstance(default, list) and not isinstance(value, list):
            return where, value, "a list"
        if (isinstance(default, (int, float)) and not isinstance(default, bool)
                and (isinstance(value, bool) or not isinstance(value, (int, float)))):
            return where, value, "a number"
        if isinstance(default, str) and not isinstance(value, str):
            return where, value, "a text"
        items = value if isinstance(value, list) else [value]
        for i, item in enumerate(items):
            found = _first_wrong_kind(item, f"{where}[{i}]" if isinstance(value, list)
                                      else where)
            if found is not None:
                return found
    return None


def validate_scenario(s: Scenario) -> None:
    """Raises ScenarioError naming the first bad field."""
    null = _first_null(s, "")
    if null is not None:
        raise ScenarioError(f"{null} = null: expected a value (a key with nothing after "
                            "it reads as null)")
    wrong = _first_wrong_kind(s, "")
    if wrong is not None:
        raise ScenarioError(f"{wrong[0]} = {wrong[1]!r}: expected {wrong[2]}")
    try:
        _validate_fields(s)
    except ScenarioError:
        raise
    except Exception as e:  # noqa: BLE001 - a value the checks below cannot even compare
        what = " ".join(str(e).split()) or type(e).__name__
        raise ScenarioError(f"a field's value cannot be checked ({what}): expected the "
                            "fields of a scenario (docs/scenarios.md)") from e


def _validate_fields(s: Scenario) -> None:
    """validate_scenario's checks, field by field."""
    _check(_finite_pos(s.time_limit_s), "time_limit_s", s.time_limit_s, "> 0 [s]")
    _check(isinstance(s.random_seed, int) and not isinstance(s.random_seed, bool)
           and s.random_seed >= 0, "random_seed", s.random_seed, "an integer >= 0")
    _check(_finite_pos(s.log_rate_hz), "log_rate_hz", s.log_rate_hz, "> 0 [Hz]")
    _check(s.monitor_distances in ("analytic", "scenegraph"), "monitor_distances",
           s.monitor_distances, "'analytic' or 'scenegraph'")
    _check(s.threat_speed_m_s is None or _finite_pos(s.threat_speed_m_s), "threat_speed_m_s",
           s.threat_speed_m_s, "null or > 0 [m/s]")
    r = s.robot
    _check(_finite_pos(r.base_v_max), "robot.base_v_max", r.base_v_max, "> 0 [m/s]")
    _check(_finite_pos(r.base_omega_max), "robot.base_omega_max", r.base_omega_max, "> 0")
    _check(0 < r.arm_velocity_scale <= 1, "robot.arm_velocity_scale", r.arm_velocity_scale,
           "in (0, 1]")
    for key in ("x_range", "y_range", "yaw_range"):
        v = getattr(s.start, key)
        _check(len(v) == 2 and v[0] <= v[1], f"start.{key}", v, "[low, high] with low <= high")
    _check(len(s.start.arm_q) == 7 and all(map(math.isfinite, s.start.arm_q)), "start.arm_q",
           s.start.arm_q, "7 finite joint angles [rad]")
    _check(s.task.settle_s >= 0, "task.settle_s", s.task.settle_s, ">= 0 [s]")
    _check(not (s.task.repeat and s.task.hold_last), "task.repeat", s.task.repeat,
           "false with task.hold_last: true (the last target is held, or the task repeats)")
    if s.task.stall_timeout_s is not None:
        _check(_finite_pos(s.task.stall_timeout_s), "task.stall_timeout_s",
               s.task.stall_timeout_s, "> 0 [s] or null")
    _check(_finite_pos(s.task.stall_progress_m), "task.stall_progress_m",
           s.task.stall_progress_m, "> 0 [m]")
    _check(len(s.task.targets) > 0, "task.targets", s.task.targets, "at least one [x, y, z]")
    for i, t in enumerate(s.task.targets):
        _check(len(t) == 3 and all(map(math.isfinite, t)), f"task.targets[{i}]", t,
               "[x, y, z] in W [m]")
    _check(_finite_pos(s.task.tolerance_m), "task.tolerance_m", s.task.tolerance_m, "> 0 [m]")
    for i, o in enumerate(s.obstacles):
        o.validate(f"obstacles[{i}]")
    for i, o in enumerate(s.static_obstacles):
        o.validate(f"static_obstacles[{i}]")
    names = [o.name for o in s.obstacles] + [o.name for o in s.static_obstacles]
    dupes = sorted({n for n in names if names.count(n) > 1})
    _check(not dupes, "obstacles[].name", dupes, "unique names")
    for k, pole in shaft_links(s.obstacles).items():
        shaft_length(s.obstacles, k, pole)  # raises when there is no length
    c = s.controller
    _check(_finite_pos(c.rate_hz), "controller.rate_hz", c.rate_hz, "> 0 [Hz]")
    _check(0 < c.zeta < 1, "controller.zeta", c.zeta, "in (0, 1)")
    for key in ("cbf_alpha", "d_b", "d_m", "aci_gain_base", "aci_gain_arm", "softmin_z",
                "gamma_jl", "gamma_sc", "reach_max_m", "cutoff_m", "landing_escape_speed",
                "landing_horizon_s", "landing_turn_max", "escape_horizon_s"):
        _check(_finite_pos(getattr(c, key)), f"controller.{key}", getattr(c, key), "> 0")
    for field in ("escape_kinds", "escape_steer_kinds", "separation_kinds"):
        for i, kind in enumerate(getattr(c, field)):
            _check(kind in SPHERE_KINDS, f"controller.{field}[{i}]", kind,
                   f"one of {SPHERE_KINDS}")
    _check(c.pole_lunge_m > 0, "controller.pole_lunge_m", c.pole_lunge_m,
           "> 0 [m] (.inf: without end)")
    _check(c.escape_after_s >= 0 and math.isfinite(c.escape_after_s),
           "controller.escape_after_s", c.escape_after_s, ">= 0 [s]")
    _check(c.landing_escape_speed < s.robot.base_v_max, "controller.landing_escape_speed",
           c.landing_escape_speed, f"< robot.base_v_max = {s.robot.base_v_max} [m/s]")
    _check(c.distance_backend in ("scenegraph", "analytic"), "controller.distance_backend",
           c.distance_backend, "'scenegraph' or 'analytic'")
    _check(c.l_star in ("closed_form", "sampling"), "controller.l_star", c.l_star,
           "'closed_form' or 'sampling'")
    _check(c.l_star_samples >= 2, "controller.l_star_samples", c.l_star_samples, ">= 2")
    _check(c.fallback in ("cascade", "stop"), "controller.fallback", c.fallback,
           "'cascade' or 'stop'")
    _check(c.base_aci_point in ("witness", "lookahead"), "controller.base_aci_point",
           c.base_aci_point, "'witness' or 'lookahead'")
    _check(c.base_aci_distance in ("base", "closest_part"), "controller.base_aci_distance",
           c.base_aci_distance, "'base' or 'closest_part'")
    for key in ("arm_cbf_inputs", "arm_aci_inputs"):
        _check(getattr(c, key) in ("whole_body", "arm_only"), f"controller.{key}",
               getattr(c, key), "'whole_body' or 'arm_only'")
    _check(c.solver in ("daqp", "clarabel", "osqp"), "controller.solver", c.solver,
           "'daqp', 'clarabel' or 'osqp'")
    _check(c.softmin_delta is None or c.softmin_delta >= 0, "controller.softmin_delta",
           c.softmin_delta, "None or >= 0 [m^2]")
    _check(c.method in ("sewb", "neo", "mpc"), "controller.method", c.method,
           "'sewb', 'neo' or 'mpc'")
    _check(_finite_pos(c.mpc_rate_hz), "controller.mpc_rate_hz", c.mpc_rate_hz, "> 0 [Hz]")
    _check(c.mpc_horizon >= 1, "controller.mpc_horizon", c.mpc_horizon, ">= 1")
    _check(_finite_pos(c.mpc_step_s), "controller.mpc_step_s", c.mpc_step_s, "> 0 [s]")
    _check(c.mpc_solver in ("daqp", "clarabel", "osqp"), "controller.mpc_solver",
           c.mpc_solver, "'daqp', 'clarabel' or 'osqp'")
    _check(c.neo_influence_m > c.neo_stop_m >= 0, "controller.neo_influence_m",
           c.neo_influence_m, f"> neo_stop_m = {c.neo_stop_m} >= 0 [m]")
    _check(c.neo_joint_influence > c.neo_joint_stop >= 0, "controller.neo_joint_influence",
           c.neo_joint_influence, f"> neo_joint_stop = {c.neo_joint_stop} >= 0 [rad]")
    _check(_finite_pos(c.double_cbf_distance), "controller.double_cbf_distance",
           c.double_cbf_distance, "> 0 [m]")
    _check(c.double_cbf_gain >= 0, "controller.double_cbf_gain", c.double_cbf_gain, ">= 0")
    _check(isinstance(c.plan_drives, bool), "controller.plan_drives", c.plan_drives,
           "true or false")
    _check(isinstance(c.route, bool), "controller.route", c.route, "true or false")
    for key in ("route_clearance_m", "route_clearance_min_m", "route_progress_m",
                "route_detour_m"):
        _check(_real(getattr(c, key)) and getattr(c, key) >= 0, f"controller.{key}",
               getattr(c, key), ">= 0 [m]")
    _check(isinstance(c.route_max_replans, int) and not isinstance(c.route_max_replans, bool)
           and c.route_max_replans >= 0, "controller.route_max_replans",
           c.route_max_replans, "an integer >= 0")
    _check(c.route_clearance_min_m <= c.route_clearance_m, "controller.route_clearance_min_m",
           c.route_clearance_min_m, f"<= route_clearance_m = {c.route_clearance_m} [m]")
    for key, unit in (("route_lookahead_m", "m"), ("route_rate_hz", "Hz"),
                      ("route_stuck_s", "s")):
        _check(_real(getattr(c, key)) and getattr(c, key) > 0, f"controller.{key}",
               getattr(c, key), f"> 0 [{unit}]")
    _check(_real(c.brake_fraction) and 0 < c.brake_fraction <= 1, "controller.brake_fraction",
           c.brake_fraction, "in (0, 1]")
    _check(_finite_pos(c.circulation_gain), "controller.circulation_gain", c.circulation_gain,
           "> 0")
    _check(_finite_pos(c.circulation_distance), "controller.circulation_distance",
           c.circulation_distance, "> 0 [m]")
    _check(c.aci_soft_weight >= 0, "controller.aci_soft_weight", c.aci_soft_weight, ">= 0")
    _check(c.safety_margin_m >= 0, "controller.safety_margin_m", c.safety_margin_m, ">= 0 [m]")
    _check(c.continuity_kappa >= 0, "controller.continuity_kappa", c.continuity_kappa, ">= 0")
    n = s.nominal
    for f in dc.fields(n):
        if f.name == "posture":
            continue
        _check(math.isfinite(getattr(n, f.name)) and getattr(n, f.name) >= 0,
               f"nominal.{f.name}", getattr(n, f.name), ">= 0")
    _check(len(n.posture) == 7 and all(map(math.isfinite, n.posture)), "nominal.posture",
           n.posture, "7 finite joint angles [rad]")
    _check(n.posture_far_m > n.posture_near_m, "nominal.posture_far_m", n.posture_far_m,
           f"> posture_near_m = {n.posture_near_m}")
    for key in ("weight_base_v", "weight_base_omega", "weight_arm", "weight_slack_linear",
                "weight_slack_angular"):
        _check(getattr(n, key) > 0, f"nominal.{key}", getattr(n, key), "> 0 (H must be PD)")
    try:
        s.predictor.validate()
    except ValueError as e:
        # PredictorConfig.field = value: expected ..., as the scenario's field
        raise ScenarioError(str(e).replace("PredictorConfig.", "predictor.", 1)) from e
    d = s.driver
    if isinstance(d, SimDriver):
        _check(_finite_pos(d.time_step_s), "driver.time_step_s", d.time_step_s, "> 0 [s]")
        _check(_finite_pos(d.measurement_rate_hz), "driver.measurement_rate_hz",
               d.measurement_rate_hz, "> 0 [Hz]")
        _check(d.measurement_noise_m >= 0, "driver.measurement_noise_m", d.measurement_noise_m,
               ">= 0 [m]")
        _check(0 <= d.measurement_dropout < 1, "driver.measurement_dropout",
               d.measurement_dropout, "in [0, 1)")
        _check(d.robot in SIM_ROBOTS, "driver.robot", d.robot, f"one of {SIM_ROBOTS}")
        validate_drives(d.drives, "driver.drives", s.predictor.horizon_s)
    elif isinstance(d, RosDriver):
        (validate_ros2_driver if isinstance(d, Ros2Driver) else validate_ros_driver)(
            d, s.obstacles, "driver")
        validate_timing(d.timing, "driver.timing", s.predictor.horizon_s)
    elif isinstance(d, FciDriver):
        validate_fci_driver(d, s.obstacles)
        validate_timing(d.timing, "driver.timing", s.predictor.horizon_s)
        set_here = {k: v for k, v in dc.asdict(d.ros.timing).items()
                    if v != getattr(StationTiming(), k)}
        _check(not set_here, "driver.ros.timing", set_here, "nothing: the FCI driver plans "
               "with driver.timing (its base's lag and latencies too)")
    wrong = fault_errors(s.faults, [o.name for o in s.obstacles], isinstance(d, SimDriver),
                         s.controller.method)
    if wrong is not None:
        raise ScenarioError(wrong)
