"""The route planner's LeafSystem: leads the nominal along the base's route (control/route.py).

.. pydrake_system::

    name: RoutePlanner
    input_ports:
    - mm.state_measured
    - task.target
    - map.static_obstacles
    output_ports:
    - route.target
    - route.status

``route.target`` (3) [m, W] is the nominal's target: the task's target p_WT while a goal is
in sight of the deck (the last leg: the nominal reaches as it always does), otherwise the
point ``route_lookahead_m`` along the route at the target's height. ``route.status``
(ROUTE_STATUS_FIELDS). ``map.static_obstacles`` (optional; a list of static obstacles,
scene/obstacles.py) replaces the scenario's map when connected, as a map topic would on
hardware: a new map is planned over at the next update.

With no route to a target the output holds the EE where it is and ``route.status``'s
``state`` is NO_ROUTE; :attr:`RoutePlanner.reason` says why (the run stops on it:
``stopped_by: no route (...)``).
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from sewb_drake.control.qp import all_finite
from sewb_drake.control.route import ArmReach, RouteMap, TargetRoute, route_to
from sewb_drake.diagram.profiling import TickProfiler
from sewb_drake.model.kinematics import KinematicsEvaluator
from sewb_drake.model.robot import ARM_REACH_M, NQ, SHOULDER_FRAME
from sewb_drake.model.world_model import WorldModel
from sewb_drake.scene.scenario import ControllerConfig

log = logging.getLogger(__name__)
STATE_SIZE = 2 * NQ
ROUTE_STATUS_FIELDS = (
    "state",  # FOLLOWING, IN_SIGHT, NO_MAP or NO_ROUTE
    "plans",  # plans made (per target, per map, per blocked corner)
    "replans",  # of them, after no progress or a new map
    "plan_ms",  # the last plan's wall time [ms]
    "remaining_m",  # the route's length left [m] (0 with no map)
    "carrot_x",  # the point led to [m, W]
    "carrot_y",
)
ROUTE_STATUS = {name: i for i, name in enumerate(ROUTE_STATUS_FIELDS)}
NO_ROUTE, NO_MAP, FOLLOWING, IN_SIGHT = -1.0, 0.0, 1.0, 2.0


class RoutePlanner(LeafSystem):
    """Plans the deck centre's route to each task target over the static map, and leads
    the nominal along it (see the module's docstring)."""

    def __init__(self, *, config: ControllerConfig, world: WorldModel, targets: list,
                 kinematics: KinematicsEvaluator, profiler: TickProfiler | None = None):
        super().__init__()
        footprint = world.base_footprint()
        if footprint is None:
            raise ValueError("controller.route = true: needs the base's collision geometry "
                             "to be one upright cylinder (the deck); set route: false for "
                             "this robot model")
        self._footprint = footprint
        self._grow = footprint.radius_m + config.safety_margin_m + config.route_clearance_m
        plant = world.plant
        context = plant.CreateDefaultContext()
        X = plant.CalcRelativeTransform(context, plant.GetBodyByName("base_link").body_frame(),
                                        plant.GetFrameByName(SHOULDER_FRAME)).translation()
        self._reach = ArmReach((float(X[0]), float(X[2])), ARM_REACH_M, config.reach_max_m,
                               footprint.offset_m)
        self._config = config
        self._targets = np.asarray(targets, float).reshape(-1, 3)
        self._kin = kinematics
        self._profiler = profiler
        self._route: TargetRoute | None = None
        self._target_key: tuple | None = None
        self._blocked: set[int] = set()
        self.reason: str | None = None  # why there is no route, while there is none
        self.plan_times_ms: list[float] = []  # every plan's wall time [ms]
        # The scenario's map and its targets' plans, made here (and the compiled loops
        # loaded), not in a tick; a target without a route is told of now, and stops the
        # run when it is the current one.
        self._statics = list(world.statics)
        self._map_source = self._statics
        self._map = RouteMap.of(self._statics, self._grow, footprint.top_m)
        self._plans: dict[tuple, TargetRoute] = {}
        for target in self._targets:
            route = self._plan(target)
            if route.plan is None:
                log.warning("route: no route (%s)", route.reason)
            else:  # the compiled loops loaded
                step = route.plan.follow(route.plan.goals[0])
                route.plan.carrot(step, config.route_lookahead_m)
        self._state_in = self.DeclareVectorInputPort("mm.state_measured", STATE_SIZE)
        self._target_in = self.DeclareVectorInputPort("task.target", 3)
        self._map_in = self.DeclareAbstractInputPort("map.static_obstacles",
                                                     AbstractValue.Make(list()))
        # the first target until the first update (at t = 0, read by the others' updates
        # at the same instant before it is made)
        self._target = self.DeclareDiscreteState(self._targets[0].copy() if len(self._targets)
                                                 else np.zeros(3))
        status = np.zeros(len(ROUTE_STATUS_FIELDS))
        status[ROUTE_STATUS["plans"]] = len(self.plan_times_ms)
        self._status = self.DeclareDiscreteState(status)
        # progress: the least route length left so far [m], and when it was reached [s]
        self._progress = self.DeclareDiscreteState(np.array([math.inf, 0.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / config.route_rate_hz, 0.0, self._update)
        self.DeclareStateOutputPort("route.target", self._target)
        self.DeclareStateOutputPort("route.status", self._status)

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        start = time.perf_counter_ns()
        self._lead(context, discrete_state)
        if self._profiler is not None:
            self._profiler.add("route", context.get_time(), time.perf_counter_ns() - start)

    def _lead(self, context: Context, discrete_state: DiscreteValues) -> None:
        q = self._state_in.Eval(context)[:NQ]
        target = np.array(self._target_in.Eval(context))
        out = discrete_state.get_mutable_value(self._target)
        status = discrete_state.get_mutable_value(self._status)
        progress = discrete_state.get_mutable_value(self._progress)
        if not (all_finite(q) and all_finite(target)):
            return  # the last output held
        statics = (self._map_in.Eval(context) if self._map_in.HasValue(context)
                   else self._statics)
        t = context.get_time()
        if statics is not self._map_source and statics != self._map_source:  # a new map
            self._map_source = list(statics)
            self._map = RouteMap.of(statics, self._grow, self._footprint.top_m)
            self._plans, self._route, self._blocked = {}, None, set()
            status[ROUTE_STATUS["replans"]] += 1
        key = tuple(target)
        if key != self._target_key:
            self._target_key, self._route, self._blocked = key, None, set()
            progress[:] = math.inf, t
        if len(self._map.polygons) == 0:  # nothing in the way; the arm's reach still counts
            self._route = self._route or self._plan(target)
            self.reason = self._route.reason or None
            out[:] = target if self.reason is None else self._kin.ee_position(q)
            status[ROUTE_STATUS["state"]] = NO_MAP if self.reason is None else NO_ROUTE
            return
        c = q[:2] + self._footprint.offset_m * np.array([math.cos(q[2]), math.sin(q[2])])
        step = self._follow(target, c, status)
        if step is None and self._blocked:  # every way left was blocked: try them again
            self._route, self._blocked = None, set()
            step = self._follow(target, c, status)
        if step is None:
            self.reason = self._route.reason or (
                f"{self._label(target)}: the static obstacles close every way to it for the "
                f"base (the deck's outline {2 * self._footprint.radius_m:.2f} m across, each "
                f"obstacle grown by {self._grow:.2f} m)")
            out[:] = self._kin.ee_position(q)  # hold
            status[ROUTE_STATUS["state"]] = NO_ROUTE
            return
        self.reason = None
        if step.direct:
            out[:] = target
            status[ROUTE_STATUS["state"]] = IN_SIGHT
            progress[:] = math.inf, t
        else:
            carrot = self._route.plan.carrot(step, self._config.route_lookahead_m)
            out[:2], out[2] = carrot, target[2]
            status[ROUTE_STATUS["state"]] = FOLLOWING
            if step.length < progress[0] - self._config.route_progress_m:
                progress[:] = step.length, t
            elif t - progress[1] > self._config.route_stuck_s and step.node < len(
                    self._map.corners):
                self._blocked.add(step.node)  # the corner it leads to: off the graph
                self._route = None
                progress[:] = math.inf, t
                status[ROUTE_STATUS["replans"]] += 1
        status[ROUTE_STATUS["remaining_m"]] = step.length
        status[ROUTE_STATUS["carrot_x"]:ROUTE_STATUS["carrot_y"] + 1] = out[:2]

    def _plan(self, target: np.ndarray) -> TargetRoute:
        """The target's plan over the map without the blocked corners (kept: a target served
        again, with ``task.repeat``, is not planned again), timed."""
        key = (tuple(target), frozenset(self._blocked))
        if key not in self._plans:
            start = time.perf_counter()
            self._plans[key] = route_to(self._map, target, self._reach, self._label(target),
                                        self._blocked)
            self.plan_times_ms.append(1e3 * (time.perf_counter() - start))
        return self._plans[key]

    def _follow(self, target: np.ndarray, c: np.ndarray, status: np.ndarray):
        """The step from c along the target's route, planned first if it is not."""
        if self._route is None:
            planned = len(self.plan_times_ms)
            self._route = self._plan(target)
            if len(self.plan_times_ms) > planned:
                status[ROUTE_STATUS["plans"]] += 1
                status[ROUTE_STATUS["plan_ms"]] = self.plan_times_ms[-1]
        if self._route.plan is None:
            return None
        return self._route.plan.follow(c)

    def _label(self, target: np.ndarray) -> str:
        """'target k of n at [x, y, z]' (k counted from 1, the first of the task's targets
        at that place)."""
        at = np.nonzero(np.all(np.abs(self._targets - target) < 1e-9, axis=1))[0]
        which = f"target {at[0] + 1} of {len(self._targets)}" if len(at) else "target"
        return f"{which} at [{target[0]:.2f}, {target[1]:.2f}, {target[2]:.2f}]"
