"""The metrics monitor: reads ground truth (and only it reads it) and logs the run.

Per control tick it computes the true minimum distance robot-obstacle (base and arm
apart; < 0 is a collision and the run goes on), the EE path length, and keeps log rows at
``log_rate_hz``. A log row's distances are queried out to ``TRUTH_CUTOFF_M``; between
rows only as far as a running minimum can still change (:meth:`RunMonitor.cutoff_needed`),
which gives the same metrics for a fraction of the query's cost.

The distances are ground truth: the true robot state and the true obstacle positions,
never the controller's. With ``monitor_distances: analytic`` (the default) they are the
closed forms of ``primitive_distances.py`` at every tick: exact while apart (to 1e-13 m
where a minimum along a segment is searched), and tested against an independent
certificate. Every log row also queries SceneGraph (out to ``TRUTH_CHECK_CUTOFF_M``), the
implementation independent of the controller's, and compares the two
(``truth_check_above_m`` and ``truth_check_below_m`` in the metrics: the most a closed
form's (part, obstacle) minimum lay above or below SceneGraph's; a warning beyond
``TRUTH_ABOVE_TOL_M`` or ``TRUTH_BELOW_TOL_M``). SceneGraph is exact with a sphere; with
a box or a cylinder its GJK converges from above, so the closed forms lie up to its
tolerance below it, never above. A tick where the closed forms see a pair in contact
takes SceneGraph's values (its penetration depth; the closed forms' is measured
differently, see primitive_distances.py). The query at every tick cost the simulation
about 90 us of wall time a tick and slowed the controller's next tick, whose data it
pushed out of the caches (docs/speed.md). With ``monitor_distances: scenegraph``, or a
shape the closed forms do not cover, every tick queries SceneGraph.

:meth:`RunMonitor.metrics` turns the record into metrics.json.

Threats (a thrown ball's flight, a pole's stab or swing: ``obstacles.threats_of``) are
reported one by one: the closest approach of that obstacle to the robot during its window
(of a pole: its tip or its shaft, whichever is closer);
the largest EE error (to the current target) from the window's start until the EE is back;
the recovery time, from the window's end until the EE is within ``RECOVERY_TOLERANCE_M`` of
its target (None if it never is before the run ends). A window ends early when its
obstacle leaves the scene (a thrown ball has landed: its ``end_s`` is only a bound).
"""

from __future__ import annotations

import dataclasses as dc
import logging
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.systems.framework import Context, DiscreteValues, InputPort, LeafSystem

from sewb_drake.control.qp import all_finite
from sewb_drake.control.sewb import Fallback
from sewb_drake.diagram.route import FOLLOWING, ROUTE_STATUS, ROUTE_STATUS_FIELDS
from sewb_drake.diagram.spool import Spool
from sewb_drake.diagram.systems import STATUS, STATUS_FIELDS
from sewb_drake.model.kinematics import KinematicsEvaluator
from sewb_drake.model.primitive_distances import PrimitiveDistances
from sewb_drake.model.robot import NQ, NU
from sewb_drake.model.world_model import ARM, BASE, WorldModel
from sewb_drake.scene.obstacles import Threat, is_absent

log = logging.getLogger("sewb")
TRUTH_CUTOFF_M = 3.0  # distances beyond this are reported as this [m]
MIN_CUTOFF_M = 0.01  # the narrowest query between log rows [m] (RunMonitor.cutoff_needed)
# SceneGraph's distance of a pair apart not involving a sphere comes from GJK, which
# converges from above: the closed forms may lie below it by its tolerance (about 1e-5 m at
# 0.1 m, 1e-3 m at 2.4 m in Exp 1), never above it by more than rounding [m].
TRUTH_ABOVE_TOL_M = 1e-6
TRUTH_BELOW_TOL_M = 5e-3
TRUTH_CHECK_CUTOFF_M = 0.5  # a log row's check compares the pairs within this [m]
RECOVERY_TOLERANCE_M = 0.01  # the EE is back when within this of its target [m]
LOGGED_STATUS = ("solved", "fallback", "active_rows", "num_rows", "h_b_min", "h_m",
                 "active_cbf", "active_aci", "base_aci_rows", "arm_aci_rows", "escape_arc",
                 "steer_arc")


@dc.dataclass
class ThreatRecord:
    """What one threat did to the run (see the module docstring)."""

    obstacle: int
    name: str
    threat: Threat
    started: bool = False
    closest_m: float = math.inf
    max_ee_deviation_m: float = 0.0
    recovered_at_s: float | None = None
    closest_base_m: float = math.inf  # the closest approach to the base's parts [m]
    closest_arm_m: float = math.inf  # ...to the arm's [m]
    # the parts the obstacle touched in the window ("base", "arm"), by first contact
    hit_parts: list = dc.field(default_factory=list)
    seen: bool = False  # the obstacle has been in the scene during the window
    left_at_s: float | None = None  # ...and left it (a thrown ball landed): the threat ended

    @property
    def end_s(self) -> float:
        """The window's end: the threat's own, or when its obstacle left the scene."""
        return self.threat.end_s if self.left_at_s is None else min(self.threat.end_s,
                                                                    self.left_at_s)

    def update(self, t: float, distance: float, ee_err: float, present: bool = True,
               base_m: float = math.inf, arm_m: float = math.inf) -> None:
        """One tick: ``distance`` the obstacle's least true distance to the robot [m],
        ``base_m`` and ``arm_m`` the same to the base's and to the arm's parts."""
        th = self.threat
        if t < th.start_s or self.recovered_at_s is not None:
            return
        self.started = True
        if present:
            self.seen = True
        elif self.seen and self.left_at_s is None:
            self.left_at_s = t
        self.max_ee_deviation_m = max(self.max_ee_deviation_m, ee_err)
        if t <= self.end_s:
            self.closest_m = min(self.closest_m, distance)
            self.closest_base_m = min(self.closest_base_m, base_m)
            self.closest_arm_m = min(self.closest_arm_m, arm_m)
            if base_m < 0.0 or arm_m < 0.0:  # in contact: the deeper part first
                for part, d in sorted((("base", base_m), ("arm", arm_m)), key=lambda x: x[1]):
                    if d < 0.0 and part not in self.hit_parts:
                        self.hit_parts.append(part)
        elif ee_err <= RECOVERY_TOLERANCE_M:
            self.recovered_at_s = t

    def report(self, last_time_s: float) -> dict:
        th = self.threat
        return {
            "obstacle": self.name, "kind": th.kind, "start_s": float(th.start_s),
            "end_s": float(self.end_s), "aim": th.aim, "speed_m_s": th.speed_m_s,
            "passed": bool(self.end_s <= last_time_s),
            "closest_approach_m": self.closest_m if self.started else None,
            "closest_base_m": _finite_or_none(self.closest_base_m) if self.started else None,
            "closest_arm_m": _finite_or_none(self.closest_arm_m) if self.started else None,
            "hit_parts": list(self.hit_parts),
            "max_ee_deviation_m": self.max_ee_deviation_m if self.started else None,
            "recovered": self.recovered_at_s is not None,
            "recovery_time_s": (float(self.recovered_at_s - self.end_s)
                                if self.recovered_at_s is not None else None),
        }


def _finite_or_none(x: float) -> float | None:
    """x, or None where no pair of that part came within the query's cut-off."""
    return float(x) if math.isfinite(x) else None


def threat_totals(reports: list[dict]) -> dict:
    """Run totals over the threats' reports (None where no threat gives a value)."""
    closest = [r["closest_approach_m"] for r in reports if r["closest_approach_m"] is not None]
    deviation = [r["max_ee_deviation_m"] for r in reports if r["max_ee_deviation_m"] is not None]
    recovery = [r["recovery_time_s"] for r in reports if r["recovery_time_s"] is not None]
    return {
        "threats_total": len(reports),
        "threats_passed": sum(r["passed"] for r in reports),
        "threats_recovered": sum(r["recovered"] for r in reports),
        "threat_closest_approach_m": min(closest) if closest else None,
        "threat_max_ee_deviation_m": max(deviation) if deviation else None,
        "threat_recovery_time_mean_s": float(np.mean(recovery)) if recovery else None,
        "threat_recovery_time_max_s": max(recovery) if recovery else None,
    }


@dc.dataclass
class RunRecord:
    # the log's rows (RunMonitor.columns), in fixed memory however long the run
    rows: Spool = dc.field(default_factory=lambda: Spool(1))
    min_distance: float = math.inf
    min_base: float = math.inf
    min_arm: float = math.inf
    collisions: int = 0
    time_in_collision_s: float = 0.0
    path_length_m: float = 0.0
    path_length_at_done_m: float | None = None
    done_time_s: float | None = None
    last_time_s: float = 0.0
    ticks: int = 0
    targets_reached: int = 0
    fallback_ticks: dict = dc.field(default_factory=dict)  # Fallback value -> monitor ticks
    threats: list[ThreatRecord] = dc.field(default_factory=list)
    # Stall detection (TaskConfig.stall_timeout_s): the best EE error to the current target
    # and when it was last bettered by the progress step.
    best_error_m: float = math.inf
    best_error_time_s: float = 0.0
    best_error_leg: tuple = ()  # the leg it is on (the target's index, the route's way)
    stalled_at_s: float | None = None
    # The closed forms against SceneGraph at the log rows (monitor_distances: analytic)
    truth_checks: int = 0
    truth_above_m: float = 0.0  # the most a closed form was above SceneGraph's [m]
    truth_below_m: float = 0.0  # the most a closed form was below SceneGraph's [m]


class RunMonitor(LeafSystem):
    """Ground-truth metrics and the time-series log.

    .. pydrake_system::

        name: RunMonitor
        input_ports:
        - truth.query
        - truth.state
        - truth.obstacle_position
        - mm.velocity_commanded
        - sewb.status
        - task.index
        - task.target
        - obstacles.position_predicted

    The record (rows and running extrema) is a sink kept by the system, like a logger.
    """

    def __init__(self, *, world: WorldModel, num_targets: int, rate_hz: float,
                 log_rate_hz: float, threats: list[tuple[int, str, Threat]] = (),
                 stall_timeout_s: float | None = None, stall_progress_m: float = 0.02,
                 monitor_distances: str = "analytic", tolerance_m: float = 0.05,
                 settle_s: float = 0.0):
        """``threats``: (sphere index, sphere name, threat) for every threat of the scene;
        ``stall_timeout_s``: see TaskConfig (checked on log ticks); ``monitor_distances``:
        see the module docstring; ``tolerance_m``, ``settle_s``: the task's (the true EE
        reached the last target when it has been this close this long)."""
        super().__init__()
        self._tolerance, self._settle = float(tolerance_m), float(settle_s)
        # the true EE's entry into the last target's tolerance [s], and the tick it had
        # stayed there settle_s with the path up to it (the run's end in truth)
        self._entered_s: float | None = None
        self._reached: tuple[float, float] | None = None
        self._reader = MonitorDistances(world, monitor_distances)
        self._num_obstacles = world.num_spheres + world.num_static
        self._stall = (stall_timeout_s, stall_progress_m)
        self._world = world
        self._n = world.num_spheres
        self._num_targets = num_targets
        self._dt = 1.0 / rate_hz
        self._log_every = max(1, int(round(rate_hz / log_rate_hz)))
        self._kin = KinematicsEvaluator(world.plant, world.robot_instance, world.ee_frame)
        self.record = RunRecord(rows=Spool(len(self.columns(self._n))),
                                threats=[ThreatRecord(k, name, th) for k, name, th in threats])
        self._last_ee: np.ndarray | None = None
        self._in_collision = False
        self._query = self.DeclareAbstractInputPort("truth.query",
                                                    AbstractValue.Make(QueryObject()))
        self._state = self.DeclareVectorInputPort("truth.state", 2 * NQ)
        self._p_true = self.DeclareVectorInputPort("truth.obstacle_position", 3 * self._n)
        self._u = self.DeclareVectorInputPort("mm.velocity_commanded", NU)
        self._status = self.DeclareVectorInputPort("sewb.status", len(STATUS_FIELDS))
        self._index = self.DeclareVectorInputPort("task.index", 1)
        self._target = self.DeclareVectorInputPort("task.target", 3)
        self._pred = self.DeclareVectorInputPort("obstacles.position_predicted", 3 * self._n)
        # optional: the controller's route (diagram/route.py); while it leads the base
        # round the map, progress is its length left, not the EE's error
        self._route = self.DeclareVectorInputPort("route.status", len(ROUTE_STATUS_FIELDS))
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)

    @staticmethod
    def columns(num_spheres: int) -> list[str]:
        cols = ["t"] + [f"q{i}" for i in range(NQ)] + [f"u{i}" for i in range(NU)]
        cols += [f"v{i}" for i in range(NU)]  # the robot's true u (after its drives)
        cols += ["ee_x", "ee_y", "ee_z", "target_index", "ee_err_x", "ee_err_y", "ee_err_z",
                 "ee_err", "min_distance", "min_distance_base", "min_distance_arm"]
        for k in range(num_spheres):
            cols += [f"obs{k}_x", f"obs{k}_y", f"obs{k}_z"]
            cols += [f"obs{k}_pred_x", f"obs{k}_pred_y", f"obs{k}_pred_z"]
        cols += [f"status_{s}" for s in LOGGED_STATUS]
        return cols

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        r = self.record
        t = context.get_time()
        q = np.array(self._state.Eval(context)[:NQ])
        p_true = np.array(self._p_true.Eval(context)).reshape(self._n, 3)
        log_row = r.ticks % self._log_every == 0
        cutoff = TRUTH_CUTOFF_M if log_row else self.cutoff_needed(t)
        distances = self._distances(context, q, p_true, cutoff, log_row)
        part, _, distance = distances
        if distance.size:
            d_base = float(distance[part == BASE].min(initial=cutoff))
            d_arm = float(distance[part == ARM].min(initial=cutoff))
        else:  # most ticks: no pair within the cut-off
            d_base = d_arm = cutoff
        d = min(d_base, d_arm)
        r.min_distance, r.min_base, r.min_arm = (min(r.min_distance, d),
                                                 min(r.min_base, d_base), min(r.min_arm, d_arm))
        if d < 0:
            r.time_in_collision_s += self._dt
            if not self._in_collision:
                r.collisions += 1
        self._in_collision = d < 0
        p_WE = self._reader.ee_position(self._kin, q)
        if r.threats or log_row:
            err = np.array(self._target.Eval(context)) - p_WE
        if r.threats:
            self._update_threats(t, distances, cutoff, float(np.linalg.norm(err)),
                                 ~is_absent(p_true))
        index = int(self._index.Eval(context)[0])
        r.targets_reached = index
        reached_now = (index == self._num_targets - 1 and self._reached is None
                       and self._last_target_reached(t, p_WE,
                                                     np.array(self._target.Eval(context))))
        if index >= self._num_targets and r.done_time_s is None:
            # The task sequencer took the last target (from the measured state, on the ideal
            # robot the true one: then at the previous tick); done when the true EE had.
            r.done_time_s, r.path_length_at_done_m = (
                self._reached if self._reached is not None
                else (r.last_time_s, r.path_length_m))
        if self._last_ee is not None and r.done_time_s is None:
            step = p_WE - self._last_ee
            r.path_length_m += math.sqrt(step.dot(step))  # np.linalg.norm's arithmetic
        if reached_now:  # with the path up to this tick
            self._reached = (t, r.path_length_m)
        self._last_ee = p_WE
        r.last_time_s = t
        if log_row and self._stall[0] is not None and index < self._num_targets:
            to_go, leg = float(np.linalg.norm(err)), (index,)
            if self._route.HasValue(context):
                route = self._route.Eval(context)
                following = route[ROUTE_STATUS["state"]] == FOLLOWING
                if following:
                    to_go = float(route[ROUTE_STATUS["remaining_m"]])
                # a new way (a replan) or the switch to the EE's error starts afresh
                leg = (index, float(route[ROUTE_STATUS["replans"]]), bool(following))
            self._check_stall(t, leg, to_go)
        if log_row:
            status = self._status.Eval(context)
            pred = np.array(self._pred.Eval(context)).reshape(self._n, 3)
            p_true[is_absent(p_true)] = np.nan  # out of the scene / no track: NaN
            pred[is_absent(pred)] = np.nan
            obs = np.hstack([p_true, pred]).reshape(-1) if self._n else np.zeros(0)
            x = self._state.Eval(context)
            c, s = math.cos(q[2]), math.sin(q[2])
            r.rows.append([t, *q, *self._u.Eval(context), c * x[NQ] + s * x[NQ + 1],
                           x[NQ + 2], *x[NQ + 3:], *p_WE, index, *err,
                           float(np.linalg.norm(err)), d, d_base, d_arm, *obs,
                           *(status[STATUS[s]] for s in LOGGED_STATUS)])
        kind = int(self._status.Eval(context)[STATUS["fallback"]])
        if kind:
            r.fallback_ticks[kind] = r.fallback_ticks.get(kind, 0) + 1
        r.ticks += 1

    def _distances(self, context: Context, q: np.ndarray, p_true: np.ndarray, cutoff: float,
                   log_row: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(part, obstacle, distance [m]) of the robot-obstacle pairs within ``cutoff``
        (MonitorDistances.read); on a log row the closed forms are also checked against
        SceneGraph's query out to TRUTH_CHECK_CUTOFF_M."""
        distances = self._reader.read(q, p_true, cutoff, self._query, context)
        closed = self._reader.last_closed_forms
        if log_row and closed is not None:
            check = min(cutoff, TRUTH_CHECK_CUTOFF_M)
            self._check_truth(self._world.read_distances(self._query.Eval(context), check),
                              closed, check)
        return distances

    def _check_truth(self, scenegraph: tuple, closed_forms: tuple, cutoff: float) -> None:
        """Records by how much the closed forms' (part, obstacle) minima apart lie above and
        below SceneGraph's (both cut off at ``cutoff``: the closed forms' may come from a
        wider query), and warns the first time either is out of tolerance."""
        a, b = (_pair_minima(d, cutoff, self._num_obstacles) for d in (scenegraph,
                                                                        closed_forms))
        apart = (a > 0.0) & (b > 0.0)
        above = float((b - a)[apart].max(initial=0.0))
        below = float((a - b)[apart].max(initial=0.0))
        r = self.record
        r.truth_checks += 1
        if ((above > TRUTH_ABOVE_TOL_M or below > TRUTH_BELOW_TOL_M)
                and r.truth_above_m <= TRUTH_ABOVE_TOL_M and r.truth_below_m <= TRUTH_BELOW_TOL_M):
            log.warning("truth distances at a log row: the closed forms lie %.3g m above and "
                        "%.3g m below SceneGraph's (tolerances %.0e, %.0e m)", above, below,
                        TRUTH_ABOVE_TOL_M, TRUTH_BELOW_TOL_M)
        r.truth_above_m = max(r.truth_above_m, above)
        r.truth_below_m = max(r.truth_below_m, below)

    def _check_stall(self, t: float, leg: tuple, error_m: float) -> None:
        """Stalled once ``error_m`` (what is left to go [m]) has not fallen by the progress
        step for the timeout, on one leg (the target, and the route's way to it)."""
        r = self.record
        timeout, progress = self._stall
        if leg != r.best_error_leg or error_m < r.best_error_m - progress:
            r.best_error_m, r.best_error_time_s, r.best_error_leg = error_m, t, leg
        elif t - r.best_error_time_s >= timeout and r.stalled_at_s is None:
            r.stalled_at_s = t

    @property
    def stalled(self) -> bool:
        return self.record.stalled_at_s is not None

    def cutoff_needed(self, t: float) -> float:
        """The query's cut-off on a tick that logs no row [m]: a distance beyond every
        running minimum (base, arm, each threat's and its parts' in its window) changes no
        metric. Never
        below ``MIN_CUTOFF_M`` > 0: after a collision the running minimum is negative, and
        the end of the collision (every distance >= 0 again) must still be seen."""
        r = self.record
        c = max(r.min_base, r.min_arm, MIN_CUTOFF_M)
        for th in r.threats:
            if th.threat.start_s <= t <= th.end_s and th.recovered_at_s is None:
                c = max(c, th.closest_m, th.closest_base_m, th.closest_arm_m)
        return min(TRUTH_CUTOFF_M, c)

    def _last_target_reached(self, t: float, p_WE: np.ndarray, target: np.ndarray) -> bool:
        """The sequencer's rule on the true EE: within tolerance_m for settle_s."""
        if not math.dist(p_WE.tolist(), target.tolist()) <= self._tolerance:
            self._entered_s = None
            return False
        self._entered_s = t if self._entered_s is None else self._entered_s
        return t - self._entered_s >= self._settle

    def _update_threats(self, t: float, distances: tuple, cutoff: float, ee_err: float,
                        present: np.ndarray) -> None:
        """``distances``: WorldModel.read_distances' (part, obstacle, distance)."""
        if not self.record.threats:
            return
        part, obstacle, distance = distances
        spheres = obstacle < self._n
        per_part = np.full((2, self._n), cutoff)  # rows: the base's parts, the arm's
        for row, kind in enumerate((BASE, ARM)):
            mask = spheres & (part == kind)
            np.minimum.at(per_part[row], obstacle[mask], distance[mask])
            for k, pole in self._world.shafts.items():  # a pole is its tip and its shaft
                per_part[row, pole] = min(per_part[row, pole], per_part[row, k])
        for threat in self.record.threats:
            base, arm = float(per_part[0, threat.obstacle]), float(per_part[1, threat.obstacle])
            threat.update(t, min(base, arm), ee_err, bool(present[threat.obstacle]), base, arm)

    def finish(self, t: float, targets_reached: int) -> None:
        """Closes the record at the end of the simulation (the last tick may not have run).
        A last target the task sequencer took at the monitor's last tick (which ended the
        run) was reached then, not at the end time ``t`` a step later."""
        r = self.record
        r.targets_reached = max(r.targets_reached, targets_reached)
        if r.targets_reached >= self._num_targets and r.done_time_s is None:
            r.done_time_s, r.path_length_at_done_m = (
                self._reached if self._reached is not None
                else (r.last_time_s, r.path_length_m))
        r.last_time_s = t

    def metrics(self, status: np.ndarray) -> dict:
        r = self.record
        threats = [th.report(r.last_time_s) for th in r.threats]
        return {
            "success": r.done_time_s is not None,
            "stalled": r.stalled_at_s is not None,  # ended early: no progress (stall_timeout_s)
            "stalled_at_s": r.stalled_at_s,
            "collision_free": r.collisions == 0,
            "targets_reached": r.targets_reached,
            "targets_total": self._num_targets,
            "total_time_s": r.done_time_s if r.done_time_s is not None else r.last_time_s,
            "ee_path_length_m": (r.path_length_at_done_m if r.path_length_at_done_m is not None
                                 else r.path_length_m),
            "min_obstacle_distance_m": r.min_distance,
            "min_base_distance_m": r.min_base,
            "min_arm_distance_m": r.min_arm,
            "collisions": r.collisions,
            "time_in_collision_s": r.time_in_collision_s,
            "qp_failures": int(status[STATUS["qp_failures"]]),
            "fallbacks": int(status[STATUS["fallbacks"]]),
            "bad_inputs": int(status[STATUS["bad_inputs"]]),
            # ticks (at the control rate) spent in each fallback, by name
            "fallback_ticks": {Fallback(k).name.lower(): v
                               for k, v in sorted(r.fallback_ticks.items())},
            **threat_totals(threats),
            "threats": threats,
            # how the true distances were measured at the ticks, and the check of the
            # closed forms against SceneGraph at the log rows (module docstring)
            "monitor_distances": self._reader.backend,
            "truth_checks": r.truth_checks,
            "truth_check_above_m": r.truth_above_m,
            "truth_check_below_m": r.truth_below_m,
        }


class MonitorDistances:
    """A monitor's robot-obstacle distances from the closed forms of primitive_distances.py
    (``backend`` "analytic"), for the ticks that need not query SceneGraph; see the module
    docstring. ``backend`` "scenegraph", or a shape the closed forms do not cover, leaves
    every tick to the query (:meth:`closed_forms` gives None)."""

    def __init__(self, world: WorldModel, backend: str = "analytic"):
        if backend not in ("analytic", "scenegraph"):
            raise ValueError(f"monitor_distances = {backend!r}: expected 'analytic' or "
                             "'scenegraph'")
        self._world = world
        self._closed = None
        self._posed: np.ndarray | None = None  # q of the last closed forms' call
        # that call's (part, obstacle, distance), also when read() used the query instead
        self.last_closed_forms: tuple | None = None
        if backend == "analytic":
            try:
                self._closed = PrimitiveDistances(world)
            except ValueError as e:  # a shape without a closed form
                log.info("monitor distances from SceneGraph at every tick: %s", e)
            else:  # its compiled loop compiles (or loads) here, not in a run
                self._closed.read_distances(np.zeros(NQ), 0.0,
                                            np.full((world.num_spheres, 3), -100.0))

    @property
    def backend(self) -> str:
        """The one in use: "analytic" or "scenegraph"."""
        return "scenegraph" if self._closed is None else "analytic"

    def closed_forms(self, q: np.ndarray, p_spheres: np.ndarray, cutoff: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(part, obstacle, distance [m]) of the pairs within ``cutoff`` for the robot at q
        (10) and the spheres at ``p_spheres`` (N x 3; a non-finite one is not in the scene),
        views overwritten by the next call; None without the closed forms or for a q not
        finite (SceneGraph's world keeps the last finite one)."""
        self._posed = self.last_closed_forms = None
        if self._closed is None or not all_finite(q):
            return None
        self.last_closed_forms = self._closed.read_distances(q, cutoff, p_spheres)
        self._posed = q
        return self.last_closed_forms

    def read(self, q: np.ndarray, p_spheres: np.ndarray, cutoff: float, query: InputPort,
             context: Context) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(part, obstacle, distance [m]) of the pairs within ``cutoff``: the closed forms'
        while no pair is in contact, else those of the QueryObject at ``query`` (its
        penetration depth; the closed forms' is measured differently)."""
        closed = self.closed_forms(q, p_spheres, cutoff)
        if closed is not None and not in_contact(closed):
            return closed
        return self._world.read_distances(query.Eval(context), cutoff)

    def ee_position(self, kin: KinematicsEvaluator, q: np.ndarray) -> np.ndarray:
        """p_WE (3) [m] at q: from the body poses of the last :meth:`closed_forms` when it
        was at this q (the same array), else ``kin``'s own forward kinematics."""
        if q is self._posed:
            p_WE = kin.ee_position_from(self._closed.last_body_poses())
            if p_WE is not None:
                return p_WE
        return kin.ee_position(q)


def in_contact(distances: tuple) -> bool:
    """Whether a pair of (part, obstacle, distance) is in contact (distance <= 0)."""
    d = distances[2]
    return d.size > 0 and bool((d <= 0.0).any())  # most ticks: no pair at all


def _pair_minima(distances: tuple, cutoff: float, num_obstacles: int) -> np.ndarray:
    """(2, num_obstacles): per part (BASE, ARM) and obstacle the least distance of the
    pairs, ``cutoff`` where there is none."""
    part, obstacle, distance = distances
    m = np.full((2, num_obstacles), cutoff)
    np.minimum.at(m, (part, obstacle), distance)
    return m
