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
in sight of the deck (the last leg: the nominal reaches as it always does), otherwise a
point towards the route's point ``route_lookahead_m`` ahead (the carrot), at the target's
height, put ``lead_m`` from the deck (beyond the nominal's posture_far_m: the arm keeps its
carrying posture while the base travels). ``route.status``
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
    "carrot_x",  # the route's point led towards [m, W]
    "carrot_y",
    "clearance_m",  # the clearance of the way followed [m]
)
ROUTE_STATUS = {name: i for i, name in enumerate(ROUTE_STATUS_FIELDS)}
NO_ROUTE, NO_MAP, FOLLOWING, IN_SIGHT = -1.0, 0.0, 1.0, 2.0
# While following, the nominal's target is this much beyond the nominal's posture_far_m
# from the deck (the EE is some 0.3 m ahead of the deck centre in its carrying posture).
ROUTE_LEAD_BEYOND_M = 0.5  # [m]
# A deck with no way in sight on its target's map after it had one: the sight lines from
# it leave out the outlines within this of it [m] (the tight map's growth beyond the
# deck's radius and margin, and some)
ESCAPE_SLACK_M = 0.3


class RoutePlanner(LeafSystem):
    """Plans the deck centre's route to each task target over the static map, and leads
    the nominal along it (see the module's docstring).

    Two maps: the obstacles grown by the deck's radius, the safety margin and
    ``route_clearance_m`` (the preferred way, off the ACI's reach), and by
    ``route_clearance_min_m`` instead (gaps the first closes). A target's way is the
    first map's unless it has none or it is longer than the second's by more than
    ``route_detour_m``; it is chosen when the target is taken and again after a replan."""

    def __init__(self, *, config: ControllerConfig, world: WorldModel, targets: list,
                 kinematics: KinematicsEvaluator, lead_m: float,
                 profiler: TickProfiler | None = None):
        super().__init__()
        footprint = world.base_footprint()
        if footprint is None:
            raise ValueError("controller.route = true: needs the base's collision geometry "
                             "to be one upright cylinder (the deck); set route: false for "
                             "this robot model")
        self._footprint = footprint
        self._margin = config.safety_margin_m
        base = footprint.radius_m + config.safety_margin_m
        self._clearances = sorted({config.route_clearance_m, config.route_clearance_min_m},
                                  reverse=True)  # [m], the preferred first
        self._grows = [base + c for c in self._clearances]
        plant = world.plant
        context = plant.CreateDefaultContext()
        X = plant.CalcRelativeTransform(context, plant.GetBodyByName("base_link").body_frame(),
                                        plant.GetFrameByName(SHOULDER_FRAME)).translation()
        self._reach = ArmReach((float(X[0]), float(X[2])), ARM_REACH_M, config.reach_max_m,
                               footprint.offset_m)
        self._config = config
        self._lead_m = max(lead_m, config.route_lookahead_m)
        self._targets = np.asarray(targets, float).reshape(-1, 3)
        self._kin = kinematics
        self._profiler = profiler
        self._target_key: tuple | None = None
        self._found = False
        self._replans = 0
        self._level: int | None = None  # the map the current target's way is on
        self._blocked: list[set[int]] = [set() for _ in self._grows]
        self.reason: str | None = None  # why there is no route, while there is none
        self.plan_times_ms: list[float] = []  # every plan's wall time [ms]
        # The scenario's map and its targets' plans, made here (and the compiled loops
        # loaded), not in a tick; a target without a route is told of now, and stops the
        # run when it is the current one.
        self._statics = list(world.statics)
        self._set_map(self._statics)
        for target in self._targets:
            route = self._plan(len(self._grows) - 1, target)
            if route.plan is None:
                log.warning("route: no route (%s)", route.reason)
            else:  # the compiled loops loaded
                step = route.plan.follow(route.plan.goals[0])
                route.plan.carrot(step, config.route_lookahead_m)
            self._plan(0, target)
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

    def _set_map(self, statics: list) -> None:
        # the scenario's own list kept as it is: an unconnected map port's updates then
        # see the same object and compare nothing (a topic's map is copied)
        self._map_source = statics if statics is self._statics else list(statics)
        core = self._footprint.radius_m + self._margin
        self._maps = [RouteMap.of(statics, grow, self._footprint.top_m, core)
                      for grow in self._grows]
        self._plans: dict[tuple, TargetRoute] = {}
        self._level = None
        self._blocked = [set() for _ in self._grows]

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
            self._set_map(statics)
            status[ROUTE_STATUS["replans"]] += 1
            progress[:] = math.inf, t
        key = tuple(target)
        if key != self._target_key:
            self._target_key, self._level = key, None
            self._blocked = [set() for _ in self._grows]
            self._found = False  # a way from the deck found for this target yet
            self._replans = 0
            progress[:] = math.inf, t
        planned = len(self.plan_times_ms)
        if len(self._maps[0].polygons) == 0:  # nothing in the way; the arm's reach counts
            self.reason = self._plan(0, target).reason or None
            out[:] = target if self.reason is None else self._kin.ee_position(q)
            status[ROUTE_STATUS["state"]] = NO_MAP if self.reason is None else NO_ROUTE
            self._count_plans(status, planned)
            return
        c = q[:2] + self._footprint.offset_m * np.array([math.cos(q[2]), math.sin(q[2])])
        step = self._step(target, c)
        if step is None and any(self._blocked):  # every way left was blocked: try again
            self._blocked = [set() for _ in self._grows]
            self._level = None
            step = self._step(target, c)
        if step is None and self._found:
            # The deck is where no corner it sees leads on (squeezed in among grown
            # outlines, by a ball or the rows): the sight lines leave out what is near it.
            step = self._step(target, c, ESCAPE_SLACK_M)
        self._count_plans(status, planned)
        if step is None and self._found:  # hold the last way while the deck finds one
            return
        if step is None:
            tight = self._plan(len(self._grows) - 1, target)
            self.reason = tight.reason or (
                f"{self._label(target)}: the static obstacles close every way to it for the "
                f"base (the deck's outline {2 * self._footprint.radius_m:.2f} m across, each "
                f"obstacle grown by {self._grows[-1]:.2f} m)")
            out[:] = self._kin.ee_position(q)  # hold
            status[ROUTE_STATUS["state"]] = NO_ROUTE
            return
        self.reason = None
        self._found = True
        status[ROUTE_STATUS["clearance_m"]] = self._clearances[self._level]
        if step.direct:
            out[:] = target
            status[ROUTE_STATUS["state"]] = IN_SIGHT
            progress[:] = math.inf, t
        else:
            plan = self._plan(self._level, target).plan
            carrot = plan.carrot(step, self._config.route_lookahead_m)
            way = carrot - c  # led beyond the carrot along the way to it: the arm is carried
            reach = float(np.hypot(way[0], way[1]))
            out[:2] = c + way * (self._lead_m / reach) if reach > 1e-9 else carrot
            out[2] = target[2]
            status[ROUTE_STATUS["state"]] = FOLLOWING
            if step.length < progress[0] - self._config.route_progress_m:
                progress[:] = step.length, t
            elif (t - progress[1] > self._config.route_stuck_s
                  and self._replans < self._config.route_max_replans
                  and step.node < len(self._maps[self._level].corners)):
                self._blocked[self._level].add(step.node)  # its corner: off the graph
                self._level = None
                self._replans += 1
                progress[:] = math.inf, t
                status[ROUTE_STATUS["replans"]] += 1
            status[ROUTE_STATUS["carrot_x"]:ROUTE_STATUS["carrot_y"] + 1] = carrot
        status[ROUTE_STATUS["remaining_m"]] = step.length

    def _step(self, target: np.ndarray, c: np.ndarray, slack_m: float = 0.0):
        """The step from c along the target's way: on the chosen map, else on the map
        chosen now (see the class's docstring); None when neither has a way. ``slack_m``:
        see RoutePlan.follow."""
        if self._level is not None:
            route = self._plan(self._level, target)
            step = route.plan.follow(c, slack_m) if route.plan is not None else None
            if step is not None:
                return step
        steps = []
        for level in range(len(self._grows)):
            route = self._plan(level, target)
            steps.append(route.plan.follow(c, slack_m) if route.plan is not None else None)
        first, last = steps[0], steps[-1]
        if first is not None and (last is None
                                  or first.length <= last.length + self._config.route_detour_m):
            self._level = 0
        elif last is not None:
            self._level = len(self._grows) - 1
        else:
            self._level = None
            return None
        return steps[self._level]

    def _plan(self, level: int, target: np.ndarray) -> TargetRoute:
        """The target's plan over map ``level`` without its blocked corners (kept: a target
        served again, with ``task.repeat``, is not planned again), timed."""
        key = (level, tuple(target), frozenset(self._blocked[level]))
        if key not in self._plans:
            start = time.perf_counter()
            self._plans[key] = route_to(self._maps[level], target, self._reach,
                                        self._label(target), self._blocked[level])
            self.plan_times_ms.append(1e3 * (time.perf_counter() - start))
        return self._plans[key]

    def _count_plans(self, status: np.ndarray, before: int) -> None:
        if len(self.plan_times_ms) > before:
            status[ROUTE_STATUS["plans"]] += len(self.plan_times_ms) - before
            status[ROUTE_STATUS["plan_ms"]] = self.plan_times_ms[-1]

    def _label(self, target: np.ndarray) -> str:
        """'target k of n at [x, y, z]' (k counted from 1, the first of the task's targets
        at that place)."""
        at = np.nonzero(np.all(np.abs(self._targets - target) < 1e-9, axis=1))[0]
        which = f"target {at[0] + 1} of {len(self._targets)}" if len(at) else "target"
        return f"{which} at [{target[0]:.2f}, {target[1]:.2f}, {target[2]:.2f}]"
