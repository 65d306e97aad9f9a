"""The oracle of the physical limit: could the robot have kept off a threat at all?

For each threat of a run (a thrown ball's flight, a pole's stab or swing: the ``threats``
of its metrics.json), an offline check that knows the obstacle's TRUE path (log.csv's
``obs{k}_x/y/z``) answers: could ANY command sequence within the robot's limits have kept
every part of the robot off that obstacle (a pole: its tip and its shaft) over the threat's
window [t_seen, end_s], starting from the robot's true state at t_seen (the threat's
``start_s``, when the obstacle first is on its attacking path)? The label is
``avoidable``: ``True``, ``False`` or ``"unknown"``.

The robot's limits: the velocity limits of :class:`sewb_drake.model.robot.RobotLimits`
(|u_i| <= u_max_i), the arm's joint position limits, and the sim driver's drives
(``scenario.driver``, a :class:`SimDriver`): for ``robot: ideal`` the robot takes any
velocity within u_max at once (a maneuver is a constant command); for ``robot:
realistic`` each input keeps its current velocity during its command latency
(``*_command_latency_s``), then changes it at most at its acceleration limit
(``Drives.acceleration_limits``), and the robot moves at that velocity through the
drives' first-order lag (``*_lag_s``). The jerk limits are ignored (the arm's reach its
acceleration within 2-3 ms): the maneuvers are a little more agile than the realistic
robot is (a witness slightly optimistic).

How each threat is labelled, in this order:

1. **The run itself.** If the run kept the robot off the obstacle over the window
   (``closest_approach_m`` > 0, the monitor's ground truth at every control tick), the
   label is ``True`` with the run as the witness: its commands were within the limits.
2. **A reachable-set proof** (``False``). The parts of the robot that only the base moves
   (the base's upright collision cylinder, the capsules of ``panda_link0``) can move only
   horizontally, and a point of them at horizontal distance rho from the base's origin
   moves at most D_v(tau) + rho min(D_omega(tau), 2) in time tau, with D_v (D_omega) the
   largest distance (angle) reachable from the current speed |v_0| (|omega_0|) under the
   velocity and acceleration limits: int_0^tau min(v_max, |v_0| + a_max t) dt (ideal:
   v_max tau). The latency is not credited (the velocity may change from t = 0), nor is
   the direction of the current velocity. If at some log row of the window the
   obstacle's true centre (a shaft: points along its axis, each the centre of a sphere
   inside the capsule) is so close to where such a part was at the start that, moved by
   that bound in the worst direction, the part still overlaps the obstacle (by more than
   the log's rounding, ``PROOF_MARGIN_M``), every command sequence collides: ``False``
   with the proof. The bound starts at the log row at or before t_seen (the run's own
   motion from there to t_seen is one of the motions it covers), and when log.csv has no
   true velocities (``v0..v8``) the current speeds are taken as the limits (the worst
   case). The arm is not given such a bound: one sums every joint's reachable angle
   times its lever and is vacuous over the tenths of a second a throw or a stab takes.
3. **A search** (``True`` with a witness, else ``"unknown"``). A dense family of escape
   maneuvers from the state at t_seen, simulated every ``SEARCH_DT_S`` over the window
   with the project's closed-form distances (:mod:`sewb_drake.model.primitive_distances`,
   the run monitor's ground truth), against the obstacle's true path (log.csv's rows,
   linearly interpolated; continued linearly for up to one row interval where the
   obstacle enters or leaves the scene). Base maneuvers: each of (v, omega) driven at
   its acceleration limit to a target velocity in {-1, -1/2, 0, 1/2, 1} u_max, or at
   1/2 of the limit towards +-u_max, or held at its current value (all pairs);
   arm maneuvers: brake to zero, hold the current joint velocities, full speed along
   +-e_i for joints 1, 2 and 4 (the others braked), and ``ARM_RANDOM_DIRECTIONS``
   seeded pseudo-random directions; joints brake at their acceleration limit so as to
   stop at their position limits. Every base x arm pair is tried (1024 for the
   realistic robot), a pair dropped as soon as it collides. The ``WITNESS_CANDIDATES``
   clearest that stay clear at every step are simulated again every ``WITNESS_DT_S``;
   the clearest that still keeps min distance > 0 is the witness (``True``). If none
   does, ``"unknown"``, with the best (least negative) clearance of the family (branch
   and bound). A search's clearances are capped at ``CUTOFF_M`` (the distance query's
   cut-off); the run's own (step 1) are the monitor's.

Completeness: a witness makes ``True`` certain up to the model's simplifications (jerk
ignored; the witness's clearance sampled every ``WITNESS_DT_S``; the initial
velocity the commanded one when log.csv has no true velocities); ``False`` is certain
(by the reachable-set proof only); everything else is ``"unknown"``: the search is a
finite family of maneuvers (constant targets from t_seen on, no switching), so an
``"unknown"`` threat may well be avoidable. Only the threat's own obstacle is checked:
a witness may drive into a static obstacle or another ball. When the run ended before
the threat's window did, only the logged part of the window is judged (``truncated``).

API: :func:`label_threats` (one dict per threat of metrics.json) and :func:`write_labels`
(the labels into metrics.json); ``sewb oracle RUN_DIR`` on the command line.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numba
import numpy as np
from pydrake.geometry import Capsule as CapsuleShape
from pydrake.geometry import Cylinder as CylinderShape

from sewb_drake.errors import RunFolderError
from sewb_drake.model.primitive_distances import PrimitiveDistances, pairs_into
from sewb_drake.model.robot import NQ, NU, RobotLimits, integrate_into
from sewb_drake.model.world_model import WorldModel, arm_joints_moving
from sewb_drake.scene.obstacles import shaft_links
from sewb_drake.scene.scenario import Scenario, SimDriver, load_scenario

SEARCH_DT_S = 0.01  # the search's step [s]
WITNESS_DT_S = 0.001  # a witness's clearance is sampled this finely [s]
WITNESS_CANDIDATES = 8  # the clearest maneuvers checked at WITNESS_DT_S, at most
ARM_RANDOM_DIRECTIONS = 8  # seeded pseudo-random arm directions in the search
ARM_AXIS_JOINTS = (1, 2, 4)  # the joints whose +-e_i are arm maneuvers (1-based)
SEED = 0  # of the random arm directions
PROOF_MARGIN_M = 1e-4  # a proof's overlap must exceed this (log.csv's 6 digits) [m]
PROOF_TIME_PAD_S = 1e-4  # ... and its reach is taken this much later (the rows' times) [s]
SHAFT_POINTS = 21  # points along a shaft's axis in the proof
CUTOFF_M = 1.0  # the distance query's cut-off [m]: a search's clearances are capped here
_PARKED = (0.0, 0.0, -1000.0)  # a sphere out of the check [m]


# -- reading a run folder -----------------------------------------------------------------

class _Log:
    """log.csv's columns as arrays: t (N,), q (N, 10), u (N, 9) commanded, v (N, 9) true
    velocities or None, and per sphere its true centres (N, 3; NaN when absent)."""

    def __init__(self, path: Path, num_spheres: int):
        if not path.is_file():
            raise RunFolderError(f"{path}: no such file; expected the run's log.csv (what "
                                 "`sewb run` writes)")
        try:
            with open(path, encoding="utf-8") as f:
                header = f.readline().strip().split(",")
                f.read()  # the rest is text too (np.loadtxt below would raise otherwise)
        except UnicodeDecodeError as e:
            raise RunFolderError(f"{path}: byte {e.start} is not UTF-8 text; expected the "
                                 "run's log.csv") from e
        need = (["t"] + [f"q{i}" for i in range(NQ)] + [f"u{i}" for i in range(NU)]
                + [f"obs{k}_{c}" for k in range(num_spheres) for c in "xyz"])
        missing = [c for c in need if c not in header]
        if missing:
            raise RunFolderError(f"{path}: no column(s) {', '.join(missing[:6])}"
                                 f"{' ...' if len(missing) > 6 else ''}; expected a run log "
                                 f"with t, q0..q{NQ - 1}, u0..u{NU - 1} and obs<k>_x/y/z for "
                                 f"the scenario's {num_spheres} spheres")
        try:
            data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        except ValueError as e:
            what = " ".join(str(e).split())
            raise RunFolderError(f"{path}: {what}; expected rows of {len(header)} numbers") from e
        if data.shape[0] < 2 or data.shape[1] != len(header):
            raise RunFolderError(f"{path}: {data.shape[0]} row(s) of {data.shape[1]} values; "
                                 f"expected at least 2 rows of {len(header)} numbers")
        col = {name: i for i, name in enumerate(header)}
        self.t = data[:, col["t"]]
        if not (np.all(np.isfinite(self.t)) and np.all(np.diff(self.t) > 0)):
            raise RunFolderError(f"{path}: column t is not finite and increasing; expected "
                                 "the rows' times [s]")
        self.q = data[:, [col[f"q{i}"] for i in range(NQ)]]
        self.u = data[:, [col[f"u{i}"] for i in range(NU)]]
        if not np.all(np.isfinite(self.q)):
            raise RunFolderError(f"{path}: non-finite robot positions q; expected numbers")
        has_v = all(f"v{i}" in col for i in range(NU))
        self.v = data[:, [col[f"v{i}"] for i in range(NU)]] if has_v else None
        self.p = [data[:, [col[f"obs{k}_{c}"] for c in "xyz"]] for k in range(num_spheres)]
        self.dt = float(np.median(np.diff(self.t)))

    def state_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(q (10), u (9)) at time t, linearly interpolated; u the true velocities if the
        log has them, else the commanded ones."""
        vel = self.v if self.v is not None else self.u
        q = np.array([np.interp(t, self.t, self.q[:, i]) for i in range(NQ)])
        u = np.array([np.interp(t, self.t, vel[:, i]) for i in range(NU)])
        return q, u

    def track(self, k: int, times: np.ndarray) -> np.ndarray:
        """Sphere k's true centre at ``times`` (S, 3): interpolated between two rows where
        it is in the scene, continued linearly from the two nearest rows for up to one row
        interval where it enters or leaves it, else NaN."""
        p = self.p[k]
        n = len(self.t)
        i = np.clip(np.searchsorted(self.t, times, side="right") - 1, 0, n - 1)
        j = np.minimum(i + 1, n - 1)
        ok = np.all(np.isfinite(p), axis=1)
        span = np.where(j > i, self.t[j] - self.t[i], 1.0)
        s = np.clip((times - self.t[i]) / span, 0.0, None)[:, None]
        out = np.full((len(times), 3), np.nan)
        both = ok[i] & ok[j]
        out[both] = (p[i] + s * (p[j] - p[i]))[both]
        # leaving: i and the row before are in, j is not (or there is no later row)
        h = np.maximum(i - 1, 0)
        leaving = ~both & ok[i] & ok[h] & (h < i) & (times - self.t[i] <= 1.01 * self.dt)
        rate = (p[i] - p[h]) / np.where(h < i, self.t[i] - self.t[h], 1.0)[:, None]
        out[leaving] = (p[i] + (times - self.t[i])[:, None] * rate)[leaving]
        # entering: j and the row after are in, i is not
        g = np.minimum(j + 1, n - 1)
        entering = (~both & ~leaving & ok[j] & ok[g] & (g > j)
                    & (self.t[j] - times <= 1.01 * self.dt))
        rate = (p[g] - p[j]) / np.where(g > j, self.t[g] - self.t[j], 1.0)[:, None]
        out[entering] = (p[j] - (self.t[j] - times)[:, None] * rate)[entering]
        return out


def _read_metrics(path: Path) -> dict:
    if not path.is_file():
        raise RunFolderError(f"{path}: no such file; expected the run's metrics.json")
    try:
        metrics = json.loads(path.read_text())
    except ValueError as e:
        raise RunFolderError(f"{path}: not JSON ({e}); expected the run's metrics") from e
    if not isinstance(metrics, dict) or not isinstance(metrics.get("threats", []), list):
        raise RunFolderError(f"{path}: expected an object with a 'threats' list")
    return metrics


def _read_scenario(run_dir: Path) -> Scenario:
    path = run_dir / "scenario.yaml"
    if not path.is_file():
        raise RunFolderError(f"{path}: no such file; expected the scenario as run")
    return load_scenario(path)


# -- the drives -----------------------------------------------------------------------------

def _drives(scenario: Scenario, source: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """(acceleration limits (9; inf: none), command latencies (9) [s], robot kind)."""
    driver = scenario.driver
    if not isinstance(driver, SimDriver):
        raise RunFolderError(f"{source}: driver is a {type(driver).__name__}; the oracle "
                             "judges simulated runs (driver: !SimDriver), whose log holds "
                             "the obstacles' true paths")
    if driver.robot == "ideal":
        return np.full(NU, math.inf), np.zeros(NU), "ideal"
    d = driver.drives
    latency = np.array([d.base_command_latency_s] * 2 + [d.arm_command_latency_s] * 7)
    return np.array(d.acceleration_limits(), float), latency, driver.robot


# -- the reachable-set proof ------------------------------------------------------------------

def _reach(tau: float, w0: float, w_max: float, a_max: float) -> float:
    """The most distance (or angle) int_0^tau |w| dt under |w| <= w_max, |dw/dt| <= a_max,
    from |w(0)| = w0."""
    w0 = min(abs(w0), w_max)
    if not math.isfinite(a_max):
        return w_max * tau
    t_sat = (w_max - w0) / a_max
    if tau <= t_sat:
        return w0 * tau + 0.5 * a_max * tau * tau
    return w0 * t_sat + 0.5 * a_max * t_sat * t_sat + w_max * (tau - t_sat)


def _base_rigid_parts(world: WorldModel) -> list[tuple]:
    """The robot's collision shapes that only the base moves, in the base frame (the
    robot at the origin, heading +x): ("cylinder", axis xy (2), radius, z_low, z_high)
    for an upright cylinder, ("capsule", a (3), b (3), radius) for a capsule."""
    plant = world.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, world.robot_instance, np.zeros(NQ))
    inspector = world.scene_graph.model_inspector()
    parts = []
    for body in world.robot_bodies:
        if arm_joints_moving(body.name()) != 0:
            continue
        X_WB = plant.EvalBodyPoseInWorld(context, body)
        for gid in plant.GetCollisionGeometriesForBody(body):
            shape = inspector.GetShape(gid)
            X = X_WB.multiply(inspector.GetPoseInFrame(gid))
            R, p = X.rotation().matrix(), X.translation()
            if isinstance(shape, CylinderShape) and abs(R[2, 2] - 1.0) < 1e-9:
                half = shape.length() / 2
                parts.append(("cylinder", p[:2].copy(), shape.radius(), p[2] - half,
                              p[2] + half))
            elif isinstance(shape, CapsuleShape):
                half = shape.length() / 2
                parts.append(("capsule", p - half * R[:, 2], p + half * R[:, 2],
                              shape.radius()))
    return parts


def _to_world(q: np.ndarray, xy: np.ndarray) -> np.ndarray:
    c, s = math.cos(q[2]), math.sin(q[2])
    return np.array([q[0] + c * xy[0] - s * xy[1], q[1] + s * xy[0] + c * xy[1]])


def _overlap_bound(part: tuple, q: np.ndarray, reach_v: float, reach_w: float,
                   p: np.ndarray, r: float) -> float:
    """An upper bound on the signed distance between the sphere (centre p, radius r) and
    the base-rigid ``part`` of a robot that was at q and has since moved its origin at most
    ``reach_v`` [m] and turned at most ``reach_w`` [rad] (the part moves horizontally)."""
    turn = min(reach_w, 2.0)  # a chord: 2 rho |sin(dphi / 2)| <= rho min(|dphi|, 2)
    if part[0] == "cylinder":
        _, axis, radius, z_lo, z_hi = part
        move = reach_v + float(np.hypot(*axis)) * turn
        rho = float(np.hypot(*(p[:2] - _to_world(q, axis)))) + move
        dz = max(z_lo - p[2], p[2] - z_hi, 0.0)
        return math.hypot(max(rho - radius, 0.0), dz) - r
    _, a, b, radius = part
    best = math.inf
    for s in np.linspace(0.0, 1.0, 11):  # any point of the segment gives a bound
        c = a + s * (b - a)
        move = reach_v + float(np.hypot(c[0], c[1])) * turn
        rho = float(np.hypot(*(p[:2] - _to_world(q, c[:2])))) + move
        best = min(best, math.hypot(rho, p[2] - c[2]) - radius - r)
    return best


def _prove_unavoidable(log: _Log, t0: float, t1: float, balls: list[tuple[np.ndarray, float]],
                       parts: list[tuple], u_max: np.ndarray, accel: np.ndarray,
                       true_velocity: bool, names: dict) -> str | None:
    """The proof (a sentence) that every motion from the state at t0 collides with the
    obstacle in [t0, t1], or None (step 2 of the module docstring). ``balls``: the spheres
    inside the obstacle (:func:`_obstacle_balls`); ``parts``: :func:`_base_rigid_parts`;
    ``true_velocity``: log.v holds the true velocities (else the limits are taken)."""
    r0 = int(np.searchsorted(log.t, t0 + 1e-9, side="right") - 1)
    r0 = max(r0, 0)
    q = log.q[r0]
    v0 = abs(log.v[r0, 0]) if true_velocity else u_max[0]
    w0 = abs(log.v[r0, 1]) if true_velocity else u_max[1]
    for row in range(r0, len(log.t)):
        t = log.t[row]
        if t < t0 - 1e-9:
            continue
        if t > t1 + 1e-9:
            break
        tau = t - log.t[r0] + PROOF_TIME_PAD_S
        reach_v = _reach(tau, v0, u_max[0], accel[0])
        reach_w = _reach(tau, w0, u_max[1], accel[1])
        for centres, radius, what in balls:
            p_row = centres[row]
            for p in p_row:
                if not np.all(np.isfinite(p)):
                    continue
                for part in parts:
                    bound = _overlap_bound(part, q, reach_v, reach_w, p, radius)
                    if bound < -PROOF_MARGIN_M:
                        return (f"at t = {t:.3f} s {what} (centre {np.round(p, 3).tolist()}, "
                                f"radius {radius:.3f} m) overlaps the base's "
                                f"{names[part[0]]} by at least {-bound:.3f} m wherever the "
                                f"base is: from t = {log.t[r0]:.3f} s it can have moved at "
                                f"most {reach_v:.3f} m and turned at most {reach_w:.3f} rad")
    return None


def _obstacle_balls(log: _Log, scenario: Scenario, k: int, shafts: dict[int, int]
                    ) -> list[tuple]:
    """Spheres inside the threat's obstacle at every log row: (centres (N, m, 3), radius,
    name): the tip's centre; along each of its shafts SHAFT_POINTS points of its axis."""
    obstacles = scenario.obstacles
    out = [(log.p[k][:, None, :], float(obstacles[k].radius),
            f"the obstacle {obstacles[k].name!r}")]
    s = np.linspace(0.0, 1.0, SHAFT_POINTS)[None, :, None]
    for j, pole in shafts.items():
        if pole == k:
            tip, end = log.p[k][:, None, :], log.p[j][:, None, :]
            out.append((tip + s * (end - tip), float(obstacles[j].radius),
                        f"the shaft {obstacles[j].name!r}"))
    return out


# -- the search ---------------------------------------------------------------------------------

@numba.njit(cache=True)
def _min_distance(q, slot_R, slot_t, ka, used, cutoff):
    """The least signed distance robot-obstacle slots at q (``cutoff`` if none nearer);
    ``ka``: PrimitiveDistances.kernel_arrays() (its slot poses replaced by these)."""
    n = pairs_into(q, ka[0], ka[1], ka[2], ka[3], ka[4], ka[5], ka[6], ka[7], ka[8], ka[9],
                   ka[10], ka[11], ka[12], ka[13], ka[14], ka[15], slot_R, slot_t, ka[18],
                   ka[19], ka[20], ka[21], ka[22], ka[23], ka[24], ka[25], ka[26], ka[27],
                   ka[28], ka[29], ka[30], ka[31], ka[32], ka[33], used, cutoff)
    d = cutoff
    distance = ka[27]
    for i in range(n):
        if distance[i] < d:
            d = distance[i]
    return d


@numba.njit(cache=True)
def _simulate(q0, u0, targets, scales, accel, latency, u_max, q_lower, q_upper, dt, R_all,
              t_all, ka, used, cutoff, prune_below, bound, out_min, keep):
    """Each maneuver m (per input a target velocity ``targets[m]`` approached at
    ``scales[m] * accel``, after ``latency``), from (q0, u0), simulated over the samples
    of the obstacle poses (R_all, t_all: S x K x ..., one every dt from t_seen); its least
    distance into ``out_min[m]``. A maneuver is dropped once below ``prune_below`` (its
    value is then some distance below that); with ``bound`` the threshold rises to the best
    maneuver's so far (branch and bound: the largest value is still exact). The robot
    moves at the drives' lagged velocity w: w follows the shaped u through a first-order
    lag, w <- keep w + (1 - keep) mean(u) per step (keep = exp(-dt / T); 0: no lag)."""
    S = t_all.shape[0]
    q, q_next = np.empty(NQ), np.empty(NQ)
    u, u_mean = np.empty(NU), np.empty(NU)
    w, w_mean = np.empty(NU), np.empty(NU)
    for m in range(targets.shape[0]):
        q[:] = q0
        u[:] = u0
        w[:] = u0
        best = _min_distance(q, R_all[0], t_all[0], ka, used, cutoff)
        for s in range(1, S):
            if best < prune_below:
                break
            t_a = (s - 1) * dt
            for i in range(NU):
                a = accel[i] * scales[m, i]
                target = targets[m, i]
                if i >= 2 and math.isfinite(a):  # brake to stop at the joint's limits
                    j = i - 2
                    up = math.sqrt(2.0 * a * max(q_upper[j] - q[i + 1], 0.0))
                    lo = -math.sqrt(2.0 * a * max(q[i + 1] - q_lower[j], 0.0))
                    target = min(max(target, lo), up)
                target = min(max(target, -u_max[i]), u_max[i])
                hold = min(max(latency[i] - t_a, 0.0), dt)  # still the old velocity
                ramp = dt - hold
                du = target - u[i]
                if ramp <= 0.0 or du == 0.0:
                    u_mean[i] = u[i]
                    continue
                reach = abs(du) / a if math.isfinite(a) else 0.0
                if reach >= ramp:
                    end = u[i] + math.copysign(a * ramp, du)
                    u_mean[i] = (u[i] * hold + 0.5 * (u[i] + end) * ramp) / dt
                else:
                    end = target
                    u_mean[i] = (u[i] * hold + 0.5 * (u[i] + target) * reach
                                 + target * (ramp - reach)) / dt
                u[i] = end
            for i in range(NU):
                w_next = keep[i] * w[i] + (1.0 - keep[i]) * u_mean[i]
                w_mean[i] = 0.5 * (w[i] + w_next)
                w[i] = w_next
            integrate_into(q, w_mean, dt, q_lower, q_upper, q_next)
            q[:] = q_next
            d = _min_distance(q, R_all[s], t_all[s], ka, used, cutoff)
            if d < best:
                best = d
        out_min[m] = best
        if bound and best > prune_below:
            prune_below = best


def _maneuvers(u0: np.ndarray, u_max: np.ndarray, robot: str
               ) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """(targets (M, 9), acceleration scales (M, 9), a description per maneuver)."""
    base = []  # (target v, target omega, scale v, scale omega, name)
    fractions = (-1.0, -0.5, 0.0, 0.5, 1.0)
    per_input = []
    for i in range(2):
        options = [(f * u_max[i], 1.0, f"{f:+g} x max" if f else "to zero") for f in fractions]
        if robot != "ideal":  # a constant acceleration of half the limit, saturated
            options += [(math.copysign(u_max[i], f), 0.5, f"{f:+g} x max at half the "
                         "acceleration") for f in (-1.0, 1.0)]
        options.append((u0[i], 1.0, "held"))
        per_input.append(options)
    for tv, sv, nv in per_input[0]:
        for tw, sw, nw in per_input[1]:
            base.append((tv, tw, sv, sw, {"v": nv, "omega": nw}))
    arm = [(np.zeros(7), "brake"), (u0[2:].copy(), "hold")]
    arm_max = u_max[2:]
    for joint in ARM_AXIS_JOINTS:
        for sign in (1.0, -1.0):
            target = np.zeros(7)
            target[joint - 1] = sign * arm_max[joint - 1]
            arm.append((target, f"{'+' if sign > 0 else '-'}q{joint} at full speed"))
    rng = np.random.default_rng(SEED)
    for n in range(ARM_RANDOM_DIRECTIONS):
        d = rng.normal(size=7)
        d /= np.linalg.norm(d)
        target = d / np.max(np.abs(d) / arm_max)
        arm.append((target, f"random direction {n} at full speed"))
    targets, scales, names = [], [], []
    for tv, tw, sv, sw, bname in base:
        for target, aname in arm:
            targets.append(np.concatenate([[tv, tw], target]))
            scales.append(np.concatenate([[sv, sw], np.ones(7)]))
            names.append({"base": bname, "arm": aname})
    return np.array(targets), np.array(scales), names


class _Checker:
    """The closed-form distances of the robot to the run's spheres (no static obstacles),
    and the maneuvers' simulation against one threat's obstacle at a time."""

    def __init__(self, scenario: Scenario):
        self.world = WorldModel(robot=scenario.robot, spheres=list(scenario.obstacles),
                                statics=[], with_predicted=False)
        self.distances = PrimitiveDistances(self.world)
        self.parts = _base_rigid_parts(self.world)
        self.limits = RobotLimits.from_config(scenario.robot)
        self.num_spheres = len(scenario.obstacles)
        d = scenario.driver
        self.lag_s = (np.array([d.drives.base_lag_s] * 2 + [d.drives.arm_lag_s] * 7)
                      if isinstance(d, SimDriver) and d.robot != "ideal" else np.zeros(NU))

    def poses(self, tracks: dict[int, np.ndarray], samples: int
              ) -> tuple[np.ndarray, np.ndarray]:
        """Slot poses (S, K, 3, 3), (S, K, 3) with the spheres in ``tracks`` ({index: (S,
        3) centres, NaN when absent}) and every other sphere out of the check."""
        n = self.num_spheres
        K = self.distances.num_slots
        R_all, t_all = np.zeros((samples, K, 3, 3)), np.zeros((samples, K, 3))
        p = np.tile(np.array(_PARKED), (n, 1))
        for s in range(samples):
            p[:] = _PARKED
            for k, track in tracks.items():
                if np.all(np.isfinite(track[s])):
                    p[k] = track[s]
            R, t = self.world.obstacle_poses(p, None)
            R_all[s], t_all[s] = R[:K], t[:K]
        return R_all, t_all

    def simulate(self, q0, u0, targets, scales, accel, latency, dt, tracks, samples,
                 prune_below=-math.inf, bound=False) -> np.ndarray:
        R_all, t_all = self.poses(tracks, samples)
        out = np.full(len(targets), math.inf)
        lim = self.limits
        _simulate(np.ascontiguousarray(q0, float), np.ascontiguousarray(u0, float),
                  np.ascontiguousarray(targets, float), np.ascontiguousarray(scales, float),
                  accel, latency, lim.u_max, lim.q_lower, lim.q_upper, float(dt), R_all, t_all,
                  self.distances.kernel_arrays(), self.distances.num_slots, CUTOFF_M,
                  float(prune_below), bool(bound), out,
                  np.where(self.lag_s > 0, np.exp(-float(dt) / np.maximum(self.lag_s, 1e-300)),
                           0.0))
        return out


def _search(checker: _Checker, log: _Log, t0: float, t1: float, ids: list[int],
            accel: np.ndarray, latency: np.ndarray, robot: str) -> dict:
    """The search of step 3 (module docstring): {"witness", "best_clearance_m",
    "maneuvers"}."""
    q0, u0 = log.state_at(t0)
    u_max = checker.limits.u_max
    u0 = np.clip(u0, -u_max, u_max)
    targets, scales, names = _maneuvers(u0, u_max, robot)
    steps = max(1, int(math.ceil((t1 - t0) / SEARCH_DT_S - 1e-9)))
    dt = (t1 - t0) / steps
    times = t0 + dt * np.arange(steps + 1)
    tracks = {k: log.track(k, times) for k in ids}
    # the maneuvers that collide are no witnesses: dropped as soon as they do
    coarse = checker.simulate(q0, u0, targets, scales, accel, latency, dt, tracks, steps + 1,
                              prune_below=0.0)
    order = [int(m) for m in np.argsort(-coarse) if coarse[m] > 0.0][:WITNESS_CANDIDATES]
    fine_steps = max(1, int(math.ceil((t1 - t0) / WITNESS_DT_S - 1e-9)))
    fine_dt = (t1 - t0) / fine_steps
    if order:
        times = t0 + fine_dt * np.arange(fine_steps + 1)
        fine_tracks = {k: log.track(k, times) for k in ids}
        fine = checker.simulate(q0, u0, targets[order], scales[order], accel, latency, fine_dt,
                                fine_tracks, fine_steps + 1)
        m = int(np.argmax(fine))
        best = float(fine[m])
        if fine[m] > 0.0:
            chosen = order[m]
            witness = {"maneuver": "search", **names[chosen],
                       "command_targets": [float(x) for x in targets[chosen]],
                       "acceleration_fractions": [float(x) for x in scales[chosen]],
                       "clearance_m": best, "sampled_every_s": fine_dt}
            return {"witness": witness, "best_clearance_m": best, "maneuvers": len(targets)}
        # clear at every step, not at every WITNESS_DT_S: the best of those (<= 0)
        return {"witness": None, "best_clearance_m": best, "maneuvers": len(targets)}
    # no witness: the family's best (least negative) clearance, by branch and bound
    bounded = checker.simulate(q0, u0, targets, scales, accel, latency, dt, tracks, steps + 1,
                               bound=True)
    return {"witness": None, "best_clearance_m": float(bounded.max()),
            "maneuvers": len(targets)}


# -- the labels -----------------------------------------------------------------------------------

def label_threats(run_dir: Path, reaction_s: float = 0.0, jointly: bool = False) -> list[dict]:
    """One label per threat of the run folder's metrics.json, in its order (module
    docstring): {"avoidable": True | False | "unknown", "witness": dict | None,
    "best_clearance_m": float | None, "proof": str | None, plus "t_seen_s",
    "window_end_s", "truncated", "robot", "initial_velocity", "maneuvers", "time_s",
    "reaction_s"}. Raises RunFolderError (a SewbError) naming a missing or malformed file.

    ``reaction_s`` [s]: the search's maneuvers keep every input's velocity for that long
    after t_seen (on top of the drives' command latency) before they change it: could a
    controller that needs that long to see the threat for what it is (a filter settling
    on a thrown ball's path) still have kept off it? The proof (it credits no latency)
    and the run itself (a controller that reacted as it did) are witnesses for any.

    ``jointly``: a witness must keep off every moving obstacle of the scene over the
    threat's window, not only the threat's own (two poles attacking at once: an escape
    from one may run into the other). A proof still counts (what no motion avoids alone
    it avoids with others no better); the run itself counts only when it had no
    collision at all (``collision_free``: the monitor's ground truth at every tick)."""
    if not (math.isfinite(reaction_s) and reaction_s >= 0.0):
        raise ValueError(f"reaction {reaction_s!r} s: expected a finite time >= 0 [s]")
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunFolderError(f"{run_dir}: no such folder; expected a run folder (what "
                             "`sewb run` writes: scenario.yaml, log.csv, metrics.json)")
    metrics = _read_metrics(run_dir / "metrics.json")
    scenario = _read_scenario(run_dir)
    log = _Log(run_dir / "log.csv", len(scenario.obstacles))
    accel, latency, robot = _drives(scenario, run_dir / "scenario.yaml")
    index = {o.name: k for k, o in enumerate(scenario.obstacles)}
    shafts = shaft_links(scenario.obstacles)
    moving = list(range(len(scenario.obstacles)))
    run_clear = bool(metrics.get("collision_free", False))
    checker: _Checker | None = None
    labels = []
    for n, threat in enumerate(metrics.get("threats", [])):
        where = f"{run_dir / 'metrics.json'}: threats[{n}]"
        try:
            name = threat["obstacle"]
            t0, t_end = float(threat["start_s"]), float(threat["end_s"])
        except (KeyError, TypeError, ValueError) as e:
            raise RunFolderError(f"{where}: {e!r}; expected obstacle, start_s and end_s") from e
        if name not in index:
            raise RunFolderError(f"{where}.obstacle = {name!r}: expected one of the "
                                 f"scenario's spheres {sorted(index)}")
        k = index[name]
        t1 = min(t_end, float(log.t[-1]))
        label = {"avoidable": "unknown", "witness": None, "best_clearance_m": None,
                 "proof": None, "t_seen_s": t0, "window_end_s": t1,
                 "truncated": bool(t1 < t_end), "robot": robot,
                 "initial_velocity": "true" if log.v is not None else "commanded",
                 "maneuvers": 0, "reaction_s": float(reaction_s), "jointly": bool(jointly)}
        closest = threat.get("closest_approach_m")
        in_log = float(log.t[0]) <= t0 < t1
        shortcut = closest is not None and float(closest) > 0.0 and (run_clear or not jointly)
        if in_log and not shortcut and checker is None:
            checker = _Checker(scenario)  # built once, not timed with a threat
        started = time.perf_counter()
        if not in_log:
            label["window_end_s"] = t_end
            label["note"] = (f"the window [{t0:.3f}, {t_end:.3f}] s is not in the log "
                             f"[{log.t[0]:.3f}, {log.t[-1]:.3f}] s: nothing to judge")
        elif shortcut:
            label.update(avoidable=True, best_clearance_m=float(closest),
                         witness={"maneuver": "the run itself", "clearance_m": float(closest)})
        else:
            ids = moving if jointly else [k] + [j for j, pole in shafts.items() if pole == k]
            proof = _prove_unavoidable(
                log, t0, t1, _obstacle_balls(log, scenario, k, shafts), checker.parts,
                checker.limits.u_max, accel, log.v is not None,
                {"cylinder": "collision cylinder", "capsule": "arm-mount capsule"})
            if proof is not None:
                label.update(avoidable=False, proof=proof)
            else:
                found = _search(checker, log, t0, t1, ids, accel, latency + reaction_s,
                                robot)
                label.update(witness=found["witness"],
                             best_clearance_m=found["best_clearance_m"],
                             maneuvers=found["maneuvers"])
                if found["witness"] is not None:
                    label["avoidable"] = True
        label["time_s"] = time.perf_counter() - started
        labels.append(label)
    return labels


def read_threats(run_dir: Path) -> list[dict]:
    """The run folder's threats (metrics.json's ``threats``); RunFolderError as
    :func:`label_threats`."""
    return _read_metrics(Path(run_dir) / "metrics.json").get("threats", [])


def write_labels(run_dir: Path) -> tuple[dict, list[dict]]:
    """Labels the run's threats and writes them into its metrics.json: per threat
    "avoidable" and "oracle" (the rest of its label), and the counts "threats_avoidable",
    "threats_unavoidable", "threats_unknown"; every other key is kept. Returns (the
    metrics as written, the labels)."""
    run_dir = Path(run_dir)
    labels = label_threats(run_dir)
    path = run_dir / "metrics.json"
    metrics = _read_metrics(path)
    for threat, label in zip(metrics.get("threats", []), labels, strict=True):
        threat["avoidable"] = label["avoidable"]
        threat["oracle"] = {k: v for k, v in label.items() if k != "avoidable"}
    metrics["threats_avoidable"] = sum(1 for x in labels if x["avoidable"] is True)
    metrics["threats_unavoidable"] = sum(1 for x in labels if x["avoidable"] is False)
    metrics["threats_unknown"] = sum(1 for x in labels if x["avoidable"] == "unknown")
    path.write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics, labels
