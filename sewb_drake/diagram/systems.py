"""The controller's LeafSystems, kept thin: they gather inputs, call the math, write state.

Measured robot state ``mm.state_measured`` is (q (10), v (10)): positions as in
robot.py, generalized velocities of the plant (planar joint in W, then the arm).
"""

from __future__ import annotations

import math
import time

import numba
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.systems.framework import (
    BasicVector,
    Context,
    DiscreteValues,
    LeafSystem,
)

import sewb_drake.baselines  # noqa: F401  (registers the baselines' methods and plug-ins)
from sewb_drake.control.constraints import Memory, Tick, cutoff_distance
from sewb_drake.control.drive_plan import DrivePlan, compile_drive_plan, plan_tick
from sewb_drake.control.escape import BrakeEscape, EscapeModel, compile_escape
from sewb_drake.control.landing import (
    StaticFootprints,
    compile_landing,
    falling_ball,
    landing_barriers,
)
from sewb_drake.control.methods import method_of
from sewb_drake.control.nominal import HolisticNominal
from sewb_drake.control.qp import all_finite
from sewb_drake.control.scene_barriers import PairBarriers, compile_barriers, evaluate_barriers
from sewb_drake.control.sewb import Fallback, Outcome, SewbPolicy
from sewb_drake.diagram.profiling import TickProfiler
from sewb_drake.model.arm_outline import ArmOutline
from sewb_drake.model.kinematics import KinematicsEvaluator, point_gradients
from sewb_drake.model.primitive_distances import PrimitiveDistances
from sewb_drake.model.robot import NQ, NU, RobotLimits
from sewb_drake.model.world_model import FAR_BELOW, WorldModel
from sewb_drake.scene.faults import Faults
from sewb_drake.scene.scenario import (
    ControllerConfig,
    Drives,
    NominalConfig,
    PredictorConfig,
    TaskConfig,
)

STATE_SIZE = 2 * NQ
MAX_PLAUSIBLE_Q = 1e6  # a measured position beyond this [m or rad] is a bad input

# sewb.status layout (a vector, so that it can be logged as is).
STATUS_FIELDS = (
    "solved",  # 1 when the full primary QP was solved
    "fallback",  # 0 none, 1 arm ACI dropped, 2 every ACI dropped, 3 soft brake, 4 stop
    "active_rows",  # rows of the primary QP at their bound
    "num_rows",  # rows used this tick
    "qp_failures",  # cumulative count of failed full solves
    "fallbacks",  # cumulative count of ticks with a fallback
    "h_b_min",  # smallest base distance in the cut-off [m] (the cut-off when none)
    "h_m",  # the arm's h_m [m^2] (large when none)
    "arm_distance_min",  # smallest arm distance in the cut-off [m]
    "nominal_ok",  # 1 when the nominal QP solved
    "bad_inputs",  # cumulative count of ticks with a non-finite or implausible measured state
    "base_aci_rows",  # ACI rows for the base this tick
    "arm_aci_rows",  # ACI rows for the arm this tick
    "active_cbf",  # active CBF rows (base + arm)
    "active_aci",  # active ACI rows
    "aci_relaxation",  # sum of the soft ACI rows' slacks this tick
    "escape_arc",  # the soft brake's escape arc this tick (escape.py): its index + 1, 0 none
    "steer_arc",  # the arc the nominal's base command was set to (escape.py), index + 1
)
STATUS = {name: i for i, name in enumerate(STATUS_FIELDS)}


# The fields by name, for the compiled writer (a field renamed in STATUS_FIELDS and not
# here fails at import).
(_SOLVED, _FALLBACK, _ACTIVE_ROWS, _NUM_ROWS, _QP_FAILURES, _FALLBACKS, _H_B_MIN, _H_M,
 _ARM_DISTANCE_MIN, _NOMINAL_OK, _BAD_INPUTS, _BASE_ACI_ROWS, _ARM_ACI_ROWS, _ACTIVE_CBF,
 _ACTIVE_ACI, _ACI_RELAXATION) = (STATUS[k] for k in (
    "solved", "fallback", "active_rows", "num_rows", "qp_failures", "fallbacks", "h_b_min",
    "h_m", "arm_distance_min", "nominal_ok", "bad_inputs", "base_aci_rows", "arm_aci_rows",
    "active_cbf", "active_aci", "aci_relaxation"))
_ESCAPE_ARC, _STEER_ARC = STATUS["escape_arc"], STATUS["steer_arc"]


@numba.njit("void(f8[:], f8, f8, f8, f8, f8, f8, f8, f8, f8[:], f8[:], f8, f8, f8)",
            cache=True)  # one signature: ints and floats alike, no compile in a tick
def _write_status(status, solved, fallback, active_rows, num_rows, h_b_min, h_m,
                  arm_distance_min, nominal_ok, base_side, arm_l_prev, active_cbf, active_aci,
                  aci_relaxation):
    """The tick's status into ``status`` (STATUS_FIELDS): the counters grow by one when the
    tick fell back; the ACI rows are counted from the memory (a base sense held per engaged
    obstacle, a previous l*_m while the arm's row is on). ``bad_inputs`` is left as it is
    (it counts the ticks refused before the policy ran)."""
    failed = 0.0 if fallback == 0 else 1.0
    base_rows = 0.0
    for k in range(base_side.shape[0]):
        base_rows += base_side[k] != 0.0
    arm_rows = 0.0
    for k in range(arm_l_prev.shape[0]):
        if arm_l_prev[k] != 0.0:
            arm_rows = 1.0
    status[_SOLVED], status[_FALLBACK] = solved, fallback
    status[_ACTIVE_ROWS], status[_NUM_ROWS] = active_rows, num_rows
    status[_QP_FAILURES] += failed
    status[_FALLBACKS] += failed
    status[_H_B_MIN], status[_H_M], status[_ARM_DISTANCE_MIN] = h_b_min, h_m, arm_distance_min
    status[_NOMINAL_OK] = nominal_ok
    status[_BASE_ACI_ROWS], status[_ARM_ACI_ROWS] = base_rows, arm_rows
    status[_ACTIVE_CBF], status[_ACTIVE_ACI] = active_cbf, active_aci
    status[_ACI_RELAXATION] = aci_relaxation


class TaskSequencer(LeafSystem):
    """Serves EE targets in order; the next when the EE has been within tolerance.

    .. pydrake_system::

        name: TaskSequencer
        input_ports:
        - mm.state_measured
        output_ports:
        - task.target
        - task.index

    Notation: ``task.target`` p_WT (3) [m] in W; ``task.index`` the number of targets
    reached so far (equal to the count of targets when the task is done). With
    ``task.repeat`` target k is targets[k mod n] and the index goes on counting.
    """

    def __init__(self, *, task: TaskConfig, kinematics: KinematicsEvaluator, rate_hz: float,
                 profiler: TickProfiler | None = None):
        super().__init__()
        self._profiler = profiler  # told the wall time of each update (its "task" part)
        self._targets = np.asarray(task.targets, dtype=float)
        self._target_points = self._targets.tolist()  # as math.dist reads them
        self._tol = task.tolerance_m
        self._settle = task.settle_s
        self._repeat = task.repeat
        self._kin = kinematics
        self._state_in = self.DeclareVectorInputPort("mm.state_measured", STATE_SIZE)
        # state: the index, the time the EE entered the tolerance (-1: outside), and the
        # current target, each a group of its own: the index and the target are output as
        # they are (no Python in their readers' evaluation, at every step)
        self._index = self.DeclareDiscreteState(1)
        self._since = self.DeclareDiscreteState(np.array([-1.0]))
        self._target = self.DeclareDiscreteState(self._targets[0].copy())
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self.DeclareStateOutputPort("task.target", self._target)
        self.DeclareStateOutputPort("task.index", self._index)

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        start = time.perf_counter_ns()
        self._sequence(context, discrete_state)
        if self._profiler is not None:
            self._profiler.add_task(context.get_time(), time.perf_counter_ns() - start)

    def _sequence(self, context: Context, discrete_state: DiscreteValues) -> None:
        index = discrete_state.get_mutable_value(self._index)
        k = int(index[0])
        n = len(self._targets)
        if k >= n and not self._repeat:
            return
        entered = discrete_state.get_mutable_value(self._since)
        since = float(entered[0])
        q = self._state_in.Eval(context)[:NQ]
        if not all_finite(q):
            return
        p_WE = self._kin.ee_position(q)
        if math.dist(p_WE.tolist(), self._target_points[k % n]) <= self._tol:
            t = context.get_time()
            since = t if since < 0 else since
            if t - since >= self._settle:
                k, since = k + 1, -1.0  # after the last, task.target stays on it
        else:
            since = -1.0
        if since == entered[0] and k == index[0]:  # most ticks (the update starts from it)
            return
        if k != int(index[0]) and (k < n or self._repeat):  # after the last, it stays on it
            discrete_state.get_mutable_vector(self._target).SetFromVector(self._targets[k % n])
        index[0], entered[0] = k, since


class NominalController(LeafSystem):
    """The holistic whole-body nominal controller u_d (Eq. QP_v).

    .. pydrake_system::

        name: NominalController
        input_ports:
        - mm.state_measured
        - task.target
        output_ports:
        - nominal.velocity
        - nominal.ok
        - nominal.command

    Notation: ``nominal.velocity`` u_d (9) = (v [m/s], omega [rad/s], qdot [rad/s]);
    ``nominal.ok`` 1 when its QP solved (else u_d = 0); ``nominal.command`` (10) the two
    together, for a reader of both (the SEWB system): one port read instead of two.
    """

    def __init__(self, *, config: NominalConfig, limits: RobotLimits,
                 kinematics: KinematicsEvaluator, profiler: TickProfiler | None = None):
        super().__init__()
        self._nominal = HolisticNominal(config=config, limits=limits)
        self._kin = kinematics
        self._state_in = self.DeclareVectorInputPort("mm.state_measured", STATE_SIZE)
        self._target_in = self.DeclareVectorInputPort("task.target", 3)
        # The command is computed in its port's calc (Drake keeps the port's value until an
        # input changes); the other two read it.
        inputs = {self.all_input_ports_ticket()}
        self._command = self.DeclareVectorOutputPort("nominal.command", NU + 1, self._calc,
                                                     inputs)
        self.DeclareVectorOutputPort("nominal.velocity", NU, self._out_u, inputs)
        self.DeclareVectorOutputPort("nominal.ok", 1, self._out_ok, inputs)

    def _calc(self, context: Context, output: BasicVector) -> None:
        q = self._state_in.Eval(context)[:NQ]
        target = self._target_in.Eval(context)
        out = output.get_mutable_value()  # (u_d, ok), written in place
        if all_finite(q) and all_finite(target):
            u_d, ok = self._nominal(self._kin(q), target)
            out[:NU], out[NU] = u_d, float(ok)
        else:
            out[:] = 0.0

    def _out_u(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._command.Eval(context)[:NU])

    def _out_ok(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._command.Eval(context)[NU:])


class ModelPositions(LeafSystem):
    """Positions of the controller's model plant: robot from the measured state, spheres at
    the estimated and the predicted obstacle positions.

    .. pydrake_system::

        name: ModelPositions
        input_ports:
        - mm.state_measured
        - obstacles.position_estimated
        - obstacles.position_predicted
        output_ports:
        - model.positions

    A non-finite measured state leaves the robot at the last finite one (the SEWB system
    refuses such a tick anyway); nothing non-finite reaches SceneGraph.
    """

    def __init__(self, *, world: WorldModel):
        super().__init__()
        self._world = world
        n = world.num_spheres
        self._state_in = self.DeclareVectorInputPort("mm.state_measured", STATE_SIZE)
        self._p_in = self.DeclareVectorInputPort("obstacles.position_estimated", 3 * n)
        self._pred_in = self.DeclareVectorInputPort("obstacles.position_predicted", 3 * n)
        self._q = world.default_positions()
        self.DeclareVectorOutputPort("model.positions", world.num_positions, self._calc)

    def _calc(self, context: Context, output: BasicVector) -> None:
        n = self._world.num_spheres
        q = self._state_in.Eval(context)[:NQ]
        p = _finite_rows(self._p_in.Eval(context).reshape(n, 3))
        pred = _finite_rows(self._pred_in.Eval(context).reshape(n, 3))
        robot = q if all_finite(q) else self._q[:NQ]
        self._world.write_positions(self._q, robot, p, pred)
        output.SetFromVector(self._q)


def _finite_rows(p: np.ndarray) -> np.ndarray:
    if all_finite(p):
        return p
    bad = ~np.all(np.isfinite(p), axis=1)
    if bad.any():
        p = p.copy()
        p[bad] = FAR_BELOW
    return p


class SewbController(LeafSystem):
    """SEWB: the primary CBF-QP with ACI for base and arm (Eq. QP), at a fixed rate.

    .. pydrake_system::

        name: SewbController
        input_ports:
        - mm.state_measured
        - model.query
        - nominal.command
        - task.target
        - obstacles.estimate
        output_ports:
        - mm.velocity_commanded
        - sewb.status

    Notation: ``mm.velocity_commanded`` u (9) = (v [m/s], omega [rad/s], qdot [rad/s]),
    held between ticks (zero-order hold of the discrete state). With ``config.method``
    "neo" or "mpc" the same system runs that baseline's QP instead (it reads
    ``task.target``; the nominal's output is then not evaluated). ``nominal.command`` is
    the nominal's (u_d (9), ok (1)). ``model.query`` is the
    QueryObject of the controller's own SceneGraph, read only with
    ``distance_backend: scenegraph`` (the default measures the distances itself,
    sewb_drake/model/primitive_distances.py). ``sewb.status`` is laid out as
    :data:`STATUS_FIELDS`. ``obstacles.estimate`` (9N) is the predictor's: the spheres'
    estimated positions, velocities and predicted positions, stacked.
    """

    def __init__(self, *, config: ControllerConfig, limits: RobotLimits, world: WorldModel,
                 kinematics: KinematicsEvaluator, profiler: TickProfiler | None = None,
                 nominal: NominalConfig | None = None,
                 predictor_horizon_s: float = PredictorConfig.horizon_s,
                 drives: Drives | None = None, faults: Faults | None = None,
                 seed: int = 0):
        super().__init__()
        self._config = config
        # Baselines with the same ports and world model: NEO's single QP or the MPC instead
        # of SEWB's nominal + primary QP.
        method = method_of(config)  # a baseline's policy (registered by sewb_drake.baselines)
        self._baseline = None if method is None else method.make(
            config=config, limits=limits, nominal=nominal, num_spheres=world.num_spheres)
        # The landing barrier reads the predictor's vertical acceleration back from its
        # prediction, a_z = 2 (p_pred - p - v dt)_z / dt^2, dt = the predictor's horizon.
        landing = config.base_landing and self._baseline is None  # SEWB's rows only
        self._footprint = world.base_footprint() if landing else None
        if landing and self._footprint is None:
            raise ValueError("controller.base_landing = true: needs the base's collision "
                             "geometry to be one upright cylinder on its axis (the deck); "
                             "set base_landing: false for this robot model")
        self._statics = (None if self._footprint is None else
                         StaticFootprints.from_statics(world.statics, self._footprint.top_m))
        if landing:
            compile_landing()  # here, not in a tick
        if not predictor_horizon_s > 0:
            raise ValueError(f"SewbController: predictor_horizon_s = {predictor_horizon_s!r}: "
                             "expected > 0 [s]")
        self._horizon = float(predictor_horizon_s)
        self._v_max = float(limits.u_max[0])
        # The balls in free flight (kind "airborne"); none without the barrier.
        self._airborne = [] if self._footprint is None else [
            k for k, kind in enumerate(world.sphere_kinds) if kind == "airborne"]
        self._world = world
        self._kin = kinematics
        # The analytic backend leaves model.query unevaluated: the model SceneGraph's poses
        # are not updated in the tick.
        primitives = (PrimitiveDistances(world)
                      if config.distance_backend == "analytic" else None)
        compile_barriers(config)  # the barriers' compiled loop, here and not in a tick
        self._profiler = profiler
        n_spheres = world.num_spheres
        self._num_obstacles = n_spheres + world.num_static
        # Planning within the drives (control/drive_plan.py): SEWB's, when the station's
        # robot has drives (drives_of) and the config asks for it.
        self._plan = (DrivePlan.make(drives, limits.u_max, 1.0 / config.rate_hz,
                                     config.brake_fraction)
                      if drives is not None and config.plan_drives and self._baseline is None
                      else None)
        if self._plan is not None:
            compile_drive_plan()
            self._x_pred = np.zeros(STATE_SIZE)
            self._p_lead = np.zeros((world.num_spheres, 3))
            self._pred_lead = np.zeros((world.num_spheres, 3))
            _lead_into(self._p_lead, self._p_lead, self._p_lead, 0.0, self._p_lead.copy(),
                       self._p_lead.copy())  # compiled here, not in a tick
        # per obstacle index: the spheres of separation_kinds (the statics after them: none)
        separation = np.zeros(self._num_obstacles, bool)
        separation[:world.num_spheres] = [kind in config.separation_kinds
                                          for kind in world.sphere_kinds]
        self._policy = SewbPolicy(config=config, limits=limits,
                                  num_obstacles=self._num_obstacles,
                                  escape=self._make_escape(config, world, limits),
                                  predictor_horizon_s=self._horizon, plan=self._plan,
                                  failure_rate=faults.solver_failure_rate if faults else 0.0,
                                  failure_seed=seed, num_spheres=world.num_spheres,
                                  separation=separation if separation.any() else None)
        if self._plan is not None:  # where the tick writes the command's bounds
            self._bounds = self._policy.bound_views()
        self._cutoff = cutoff_distance(config)
        self._m_arm = max(1, world.num_arm_geometries * self._num_obstacles)
        # with the analytic backend, the pairs, their gradients and velocities and the
        # barriers' sorting in one compiled call (scene_barriers.PairBarriers)
        self._pair_barriers = (PairBarriers(primitives, world, config, self._m_arm)
                               if primitives is not None else None)
        self._v_obstacles = np.zeros((self._num_obstacles, 3))
        self._state_in = self.DeclareVectorInputPort("mm.state_measured", STATE_SIZE)
        self._query_in = self.DeclareAbstractInputPort("model.query",
                                                       AbstractValue.Make(QueryObject()))
        self._nominal_in = self.DeclareVectorInputPort("nominal.command", NU + 1)  # (u_d, ok)
        self._target_in = self.DeclareVectorInputPort("task.target", 3)
        self._estimate_in = self.DeclareVectorInputPort("obstacles.estimate", 9 * n_spheres)
        _plausible(np.zeros(STATE_SIZE), MAX_PLAUSIBLE_Q)  # compiled here, not in a tick
        # Three discrete state groups: the command (held between ticks), the memory
        # (Memory.view) and the status; the command and the status are output as they are.
        self._u_state = self.DeclareDiscreteState(NU)
        self._memory_state = self.DeclareDiscreteState(Memory.size(self._num_obstacles))
        self._status_state = self.DeclareDiscreteState(len(STATUS_FIELDS))
        # the commands sent, one row per tick, newest at the head (the drive plan's history)
        history = self._plan.history if self._plan is not None else 1
        self._history_state = self.DeclareDiscreteState(history * NU + 1)
        rate = getattr(config, method.rate_field) if method is not None else config.rate_hz
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate, 0.0, self._update)
        self.DeclareStateOutputPort("mm.velocity_commanded", self._u_state)
        self.DeclareStateOutputPort("sewb.status", self._status_state)

    def _make_escape(self, config: ControllerConfig, world: WorldModel,
                     limits: RobotLimits) -> BrakeEscape | None:
        """The brake's escape and the nominal's steering (escape.py), if either is on and
        has obstacles of its kinds, for SEWB with a deck-shaped base. A pole whose tip and
        shaft are both steered by is read as a rigid body turning about its marker."""
        kinds = world.sphere_kinds
        read = np.array([config.brake_escape and kind in config.escape_kinds
                         for kind in kinds], bool)
        steer = np.array([kind in config.escape_steer_kinds for kind in kinds], bool)
        # the steered obstacles that may turn back (the rolling balls: separation_kinds)
        turnback = steer & np.array([config.steer_turnback and kind in config.separation_kinds
                                     for kind in kinds], bool)
        if self._baseline is not None or not (read | steer).any():
            return None
        footprint = world.base_footprint()
        if footprint is None:
            raise ValueError("controller.brake_escape = true or escape_steer_kinds: needs the "
                             "base's collision geometry to be one upright cylinder on its "
                             "axis; set brake_escape: false and escape_steer_kinds: [] for "
                             "this robot model")
        tip = np.full(world.num_spheres, -1, np.int64)
        rigid = np.zeros(world.num_spheres, bool)
        for k, pole in world.shafts.items():
            tip[k] = pole
            rigid[k] = rigid[pole] = steer[k] and steer[pole]
        model = EscapeModel(footprint, StaticFootprints.from_statics(world.statics,
                                                                     footprint.top_m),
                            world.obstacle_radius, tip, float(limits.u_max[0]),
                            float(limits.u_max[1]), config.safety_margin_m,
                            config.escape_horizon_s, rigid,
                            # with drives, the arcs start from the base's velocity at the
                            # predicted state (the delays are in the prediction)
                            base_acceleration=None if self._plan is None else (
                                float(self._plan.a_max[0]), float(self._plan.a_max[1])),
                            arm_outline=ArmOutline.of(world) if config.escape_arm else None,
                            standing_arm=config.escape_arm,
                            lunge_m=float(config.pole_lunge_m))
        compile_escape()
        return BrakeEscape(model, config.landing_escape_speed, config.landing_turn_max,
                           self._horizon, max(1, round(config.escape_after_s * config.rate_hz)),
                           ignored=~read, steer_ignored=~steer if steer.any() else None,
                           turnback=turnback if turnback.any() else None)

    def _landing(self, kin, p: np.ndarray, pred: np.ndarray, senses: np.ndarray,
                 u_prev: np.ndarray) -> list:
        """The landing barriers of the balls that come down on the deck plane within the
        horizon (sewb_drake/control/landing.py); ``senses`` (memory) keeps each ball's way while it
        is in the air, also through ticks where the estimate, still settling, does not
        bring it down on the deck plane."""
        c, dt = self._config, self._horizon
        v, radius = self._v_obstacles, self._world.sphere_radius
        balls = []
        for k in self._airborne:
            a_z = 2.0 * (float(pred[k, 2]) - float(p[k, 2]) - float(v[k, 2]) * dt) / (dt * dt)
            ball = falling_ball(k, p[k], v[k], a_z, float(radius[k]), self._footprint,
                                c.safety_margin_m, c.landing_horizon_s)
            if ball is not None:
                balls.append(ball)
            elif not float(p[k, 2]) > float(radius[k]):  # landed, dropped or not seen
                senses[k] = 0.0
        if not balls:  # most ticks
            return []
        drive = (None if self._plan is None
                 else (float(u_prev[0]), float(self._plan.a_max[0])))
        return landing_barriers(kin, balls, self._footprint, c.safety_margin_m,
                                c.landing_escape_speed, self._v_max, self._statics, senses,
                                drive)

    @property
    def policy(self) -> SewbPolicy:
        return self._policy

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        prof = self._profiler
        if prof is not None:
            prof.begin(context.get_time())
        # The update's state starts as the current one; the tick writes the memory and the
        # status in place (Memory.view), then the command.
        memory = Memory.view(discrete_state.get_mutable_value(self._memory_state),
                             self._num_obstacles)
        status = discrete_state.get_mutable_value(self._status_state)
        u_state = discrete_state.get_mutable_value(self._u_state)
        history = discrete_state.get_mutable_value(self._history_state)
        u = self._tick(context, memory, status, prof, u_state, history)
        u_state[:] = u
        if self._plan is not None:  # the command joins the history (a ring, newest at head)
            k = self._plan.history
            head = (int(history[-1]) + 1) % k
            history[-1] = head
            history[head * NU:(head + 1) * NU] = u
        if prof is not None:
            prof.end()

    def _tick(self, context: Context, memory: Memory, status: np.ndarray,
              prof: TickProfiler | None, u_prev: np.ndarray,
              history: np.ndarray) -> np.ndarray:
        """One tick: the command u (9); ``status`` (last tick's) is updated in place;
        ``u_prev`` is the last command, ``history`` the drive plan's ring of commands."""
        lap = prof.lap if prof is not None else _no_lap
        state = self._state_in.Eval(context)
        if not _plausible(state, MAX_PLAUSIBLE_Q):
            status[_BAD_INPUTS] += 1
            status[_FALLBACK] = Fallback.STOP
            status[_FALLBACKS] += 1
            return np.zeros(NU)
        plan = self._plan
        if plan is not None:  # the state when this command takes effect; the reachable bounds
            plan_tick(state, history, plan.period_s, plan.window_s, plan.a_max, plan.u_max,
                      u_prev, self._x_pred, *self._bounds)
            state = self._x_pred
            escape = self._policy.escape
            if escape is not None:  # its arcs start from the base's velocity
                escape.model.set_base_velocity(float(u_prev[0]), float(u_prev[1]))
        q = state[:NQ]
        kin = self._kin(q)
        lap("kinematics")
        n = self._world.num_spheres
        p, v, pred = self._estimate_in.Eval(context).reshape(3, n, 3)  # one read for the three
        if plan is not None and n:  # the obstacles when the command takes effect
            p, pred = _lead_into(p, v, pred, plan.lead_s, self._p_lead, self._pred_lead)
        self._v_obstacles[:n] = v if all_finite(v) else np.nan_to_num(v)
        if self._pair_barriers is not None:  # the pairs to the barriers in one compiled call
            pairs, grad, v_pairs, bars = self._pair_barriers(kin, q, self._cutoff, p,
                                                             self._v_obstacles, pred)
            lap("distances")
        else:
            query = self._query_in.Eval(context)
            pairs = self._world.read_pairs(query, self._cutoff, p, pred)
            lap("distances")
            grad = point_gradients(kin, pairs.p_WC, pairs.nhat_W, pairs.joints)
            v_pairs = self._world.pair_velocities(pairs, self._v_obstacles, p, pred)
            bars = evaluate_barriers(pairs, grad, v_pairs, self._config, self._m_arm, n)
        if self._airborne:
            bars.landing = self._landing(kin, p, pred, memory.landing_sense, u_prev)
        lap("gradients")
        if self._baseline is not None:
            u, ok = self._baseline(kin, self._target_in.Eval(context), pairs, grad, v_pairs)
            nominal_ok = 1.0  # no nominal: the baseline's own QP
            lap("primary_qp")
            outcome = Outcome(u, Fallback.NONE if ok else Fallback.SOFT_BRAKE, "", {}, 0)
        else:
            nominal = self._nominal_in.Eval(context)
            u_d, nominal_ok = nominal[:NU], float(nominal[NU])
            lap("nominal")
            outcome = self._policy(Tick(kin, bars, u_d, memory, (p, v, pred)))
            lap("primary_qp")
        active, arm = outcome.active, bars.arm
        base = bars.base
        _write_status(
            status, float(outcome.fallback == Fallback.NONE), int(outcome.fallback),
            sum(active.values()), outcome.num_rows,
            min(b.h for b in base) if base else self._cutoff,
            arm.h if arm is not None else 1e3,
            arm.min_distance if arm is not None else self._cutoff,
            nominal_ok, memory.base_side, memory.arm_l_prev,
            active.get("base_cbf", 0) + active.get("arm_cbf", 0),
            active.get("base_aci", 0) + active.get("arm_aci", 0), outcome.aci_relaxation)
        status[_ESCAPE_ARC], status[_STEER_ARC] = outcome.escape_arc, outcome.steer_arc
        u = outcome.u
        if not all_finite(u):  # cannot happen after the policy's checks; belt and braces
            u = np.zeros(NU)
        return u


def _no_lap(part: str) -> None:
    pass


@numba.njit(cache=True)
def _lead_into(p, v, pred, lead, p_out, pred_out):
    """The obstacles' positions and predictions moved on by v lead [s] (a NaN velocity:
    not moved), into the outputs; returns them."""
    for k in range(p.shape[0]):
        for i in range(3):
            step = v[k, i] * lead if math.isfinite(v[k, i]) else 0.0
            p_out[k, i] = p[k, i] + step
            pred_out[k, i] = pred[k, i] + step
    return p_out, pred_out


@numba.njit(cache=True)
def _plausible(state: np.ndarray, max_q: float) -> bool:
    """True when the measured state (q, v) is finite and every |q_i| < max_q."""
    for i in range(state.shape[0]):
        if not math.isfinite(state[i]) or (i < NQ and not abs(state[i]) < max_q):
            return False
    return True
