"""The plant side: ``MakeStation(scenario)`` with the same ports for every driver.

.. pydrake_system::

    name: Station
    input_ports:
    - mm.velocity_commanded
    output_ports:
    - mm.state_measured
    - obstacles.measured
    - truth.state
    - truth.query
    - truth.obstacle_position
    - truth.obstacle_velocity
    - truth.positions

``truth.*`` exist only in simulation and are read by the metrics monitor and the viewer,
never by the controller. The driver is chosen by the scenario's tagged ``driver`` config,
dispatched in :func:`MakeStation` alone: ``!SimDriver`` here, ``!RosDriver`` in
:mod:`sewb_drake.drivers.ros_station` (ports ``mm.velocity_commanded`` in,
``mm.state_measured``, ``obstacles.measured`` and ``driver.status`` out; no truth).

The sim driver integrates the robot through q' = N(phi) u (exact unicycle arcs for the
base, joints stopped at their position limits), u what the drives make of the command:
the realistic robot's (``SimDriver.robot``, the default) wait a latency, pass the
drivers' own limiter (velocity, acceleration, jerk: model/drives.py) and lag; the ideal
robot's (the paper's simulation) are the command within the velocity limits, at once. It
moves the scripted obstacles and measures them like a motion capture system (Gaussian
noise, optional drop-outs, at ``measurement_rate_hz``; late by a jittered latency on the
realistic robot), and the realistic robot's state reaches the controller late too
(:class:`StateSensor`); ``truth.state`` is the state as it is.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.systems.framework import (
    BasicVector,
    Context,
    Diagram,
    DiagramBuilder,
    DiscreteValues,
    LeafSystem,
)

from sewb_drake.errors import ScenarioError
from sewb_drake.model import robot as robot_model
from sewb_drake.model.drives import DriveModel, drive_step
from sewb_drake.model.kinematics import KinematicsEvaluator
from sewb_drake.model.robot import NQ, NU, RobotLimits
from sewb_drake.model.world_model import RobotGeometry, WorldModel
from sewb_drake.scene.faults import swap_indices
from sewb_drake.scene.obstacles import SphereObstacle, is_absent, realize_motion, shaft_links
from sewb_drake.scene.scenario import (
    Drives,
    FciDriver,
    RosDriver,
    Scenario,
    SimDriver,
    draw_start_pose,
    draw_statics,
)
from sewb_drake.sim.faults import SensorFaults


class KinematicRobot(LeafSystem):
    """The simulated mobile manipulator: q' = N(phi) u at a fixed step.

    .. pydrake_system::

        name: KinematicRobot
        input_ports:
        - mm.velocity_commanded
        output_ports:
        - truth.state

    ``truth.state`` = (q (10), v (10)) with v the plant's generalized velocity N(phi) u.
    A non-finite command is replaced by zero and counted (``rejected_commands`` in the
    state); commands beyond the limits are counted (saturated). The ideal robot (``drives``
    None) moves at the command, clipped to the limits, within the step; the realistic one
    moves at what its drives make of it (:class:`~sewb_drake.model.drives.DriveModel`:
    latency, the drivers' limiter, lag).
    """

    def __init__(self, *, q0: np.ndarray, limits: RobotLimits, time_step: float,
                 drives: DriveModel | None = None):
        super().__init__()
        self._limits = limits
        self._dt = time_step
        self._drives = drives
        self._q, self._u = np.zeros(NQ), np.zeros(NU)  # the step's scratch
        if drives is None:
            _robot_step(np.zeros(2 * NQ), np.zeros(2), np.zeros(NU), time_step,  # compiled
                        limits.u_max, limits.q_lower, limits.q_upper, self._q, self._u)
        else:  # compiled here, not in a run; a copy's arrays (the run's start at rest)
            probe = DriveModel(v_max=drives.v_max, a_max=drives.a_max, j_max=drives.j_max,
                               lag_s=np.zeros(NU), latency_s=np.zeros(NU), dt=time_step)
            _realistic_step(np.zeros(2 * NQ), np.zeros(2), np.zeros(NU), time_step,
                            limits.u_max, limits.q_lower, limits.q_upper, self._q, self._u,
                            *probe.state())
        self._u_in = self.DeclareVectorInputPort("mm.velocity_commanded", NU)
        # state: (q (10), v (10)), output as it is (no Python in its readers' evaluation, at
        # every step), and the counters (rejected commands, saturated commands)
        self._xd = self.DeclareDiscreteState(np.concatenate([q0, np.zeros(NQ)]))
        self._counts = self.DeclareDiscreteState(2)
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        self.DeclareStateOutputPort("truth.state", self._xd)

    def counters(self, context: Context) -> tuple[int, int]:
        """(rejected commands, saturated commands) so far, in this system's context."""
        rejected, saturated = context.get_discrete_state(self._counts).get_value()
        return int(rejected), int(saturated)

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        # the update's state starts as the current one: stepped in place
        limits = self._limits
        x = discrete_state.get_mutable_value(self._xd)
        counts = discrete_state.get_mutable_value(self._counts)
        if self._drives is None:
            _robot_step(x, counts, self._u_in.Eval(context), self._dt, limits.u_max,
                        limits.q_lower, limits.q_upper, self._q, self._u)
        else:  # the drives' state is the system's own: one run per context (a fresh
            # station per run, as MakeStation builds)
            _realistic_step(x, counts, self._u_in.Eval(context), self._dt, limits.u_max,
                            limits.q_lower, limits.q_upper, self._q, self._u,
                            *self._drives.state())


class StateSensor(LeafSystem):
    """Odometry and joint encoders as they reach the controller: late, by a jittered delay.

    .. pydrake_system::

        name: StateSensor
        input_ports:
        - truth.state
        output_ports:
        - mm.state_measured

    At every step the true state is sampled; sample k (taken at t_k) arrives at
    t_k + latency + U(0, jitter), the base's (x, y, phi and their rates) and the arm's
    (joints and their rates) each with their own latency and jitter. The output is, per
    part, the newest sample that has arrived. The random numbers of sample k come from
    (seed, k): a rerun reproduces them.
    """

    def __init__(self, *, x0: np.ndarray, time_step: float, base_latency_s: float,
                 base_jitter_s: float, arm_latency_s: float, arm_jitter_s: float, seed: int):
        super().__init__()
        self._dt = time_step
        self._latency = np.array([base_latency_s, arm_latency_s])
        self._jitter = np.array([base_jitter_s, arm_jitter_s])
        self._seed = seed
        # samples kept: every one that can still be the newest to arrive
        self._k = int(math.ceil((self._latency + self._jitter).max() / time_step)) + 2
        self._x_in = self.DeclareVectorInputPort("truth.state", 2 * NQ)
        # ring of (stamp, base arrival, arm arrival, x (20)) per sample, then the output
        self._ring = self.DeclareDiscreteState(np.tile(
            np.concatenate([[-np.inf, -np.inf, -np.inf], x0]), self._k))
        self._out = self.DeclareDiscreteState(np.array(x0, dtype=float))
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        self.DeclareStateOutputPort("mm.state_measured", self._out)

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        t = context.get_time()
        k = int(round(t / self._dt))
        ring = discrete_state.get_mutable_value(self._ring).reshape(self._k, 3 + 2 * NQ)
        delay = (self._latency + np.random.default_rng([self._seed, k]).random(2) * self._jitter
                 if self._jitter.any() else self._latency)
        row = ring[k % self._k]
        row[0], row[1:3] = t, t + delay
        row[3:] = self._x_in.Eval(context)
        _newest_arrived(ring, t, discrete_state.get_mutable_value(self._out))


@numba.njit(cache=True)
def _newest_arrived(ring: np.ndarray, t: float, out: np.ndarray) -> None:
    """Per part (base: q 0-2 and v 0-2; arm: the rest), the newest sample of ``ring`` that
    has arrived by ``t`` (its stamp the largest among those with arrival <= t), into out."""
    for part in range(2):
        best, stamp = -1, -np.inf
        for r in range(ring.shape[0]):
            if ring[r, 1 + part] <= t + 1e-12 and ring[r, 0] > stamp:
                best, stamp = r, ring[r, 0]
        if best < 0:
            continue
        for i in range(NQ):
            if (i < 3) == (part == 0):
                out[i] = ring[best, 3 + i]
                out[NQ + i] = ring[best, 3 + NQ + i]


class ScriptedObstacles(LeafSystem):
    """True positions and velocities of the scripted spheres at the context time.

    .. pydrake_system::

        name: ScriptedObstacles
        input_ports:
        - truth.state
        - truth.query
        output_ports:
        - truth.obstacle_position
        - truth.obstacle_velocity

    Most motions are functions of time. A reactive one (with ``resolve``, e.g. a ball
    thrown at the robot, ``AimedThrow``) is resolved once, at the first step at or after
    its launch time, from the robot's true state (EE position and velocity) and the
    clearance of the thrower's hand from the robot (``truth.query``); the resolved motion
    is kept in an abstract state. Without reactive motions the inputs are never read.
    """

    def __init__(self, *, spheres: list[SphereObstacle], world: WorldModel | None = None,
                 time_step: float = 0.002):
        super().__init__()
        self._spheres = spheres
        n = len(spheres)
        self._reactive = [k for k, s in enumerate(spheres) if hasattr(s.motion, "resolve")]
        self._shafts = shaft_links(spheres)  # a shaft's end moves with its pole's motion
        for k, pole in self._shafts.items():
            # the motion as it will run (a station's ports may be built before the draw)
            if not hasattr(realize_motion(spheres[pole].motion, np.random.default_rng(0)),
                           "shaft_end_at"):
                raise ScenarioError(f"obstacles[{k}].motion.pole = {spheres[k].motion.pole!r}: "
                                    "the sim station moves a shaft with its pole, so the "
                                    "pole's motion must be a Stab, a Swing or a PoleAttack, "
                                    f"not {type(spheres[pole].motion).__name__}")
        self._state_in = self.DeclareVectorInputPort("truth.state", 2 * NQ)
        self._query_in = self.DeclareAbstractInputPort("truth.query",
                                                       AbstractValue.Make(QueryObject()))
        # the motions as resolved: None where a reactive motion is not resolved yet
        self._resolved = self.DeclareAbstractState(AbstractValue.Make([None] * n))
        if self._reactive:
            if world is None:
                raise ValueError("reactive obstacle motions need the truth world model")
            self._world = world
            self._kin = KinematicsEvaluator(world.plant, world.robot_instance, world.ee_frame)
            self.DeclarePeriodicUnrestrictedUpdateEvent(time_step, 0.0, self._resolve)
        deps = {self.time_ticket(), self.all_state_ticket()}
        self.DeclareVectorOutputPort("truth.obstacle_position", 3 * n, self._calc_p, deps)
        self.DeclareVectorOutputPort("truth.obstacle_velocity", 3 * n, self._calc_v, deps)

    def resolved_motions(self, context: Context) -> list:
        """The motion of each sphere as it ran (reactive ones resolved, or as scripted)."""
        resolved = context.get_abstract_state(self._resolved).get_value()
        return [r if r is not None else s.motion for s, r in zip(self._spheres, resolved,
                                                                  strict=True)]

    def _resolve(self, context: Context, state) -> None:
        t = context.get_time()
        resolved = context.get_abstract_state(self._resolved).get_value()
        due = [k for k in self._reactive
               if resolved[k] is None and t >= self._spheres[k].motion.launch_time_s]
        if not due:
            return
        x = np.asarray(self._state_in.Eval(context))
        q, v = x[:NQ], x[NQ:]
        kin = self._kin(q)
        c, s = np.cos(q[2]), np.sin(q[2])
        u = np.concatenate([[c * v[0] + s * v[1], v[2]], v[3:]])
        v_WE = kin.J_u[3:] @ u
        query = self._query_in.Eval(context)
        world = self._world

        def clearance(p: np.ndarray) -> float:
            room = 3.0
            for sd in query.ComputeSignedDistanceToPoint(p, room):
                if isinstance(world.geometry_role(sd.id_G), RobotGeometry):
                    room = min(room, float(sd.distance))
            return room

        new = list(resolved)
        for k in due:
            new[k] = self._spheres[k].motion.resolve(t, kin.p_WE, v_WE, clearance)
        state.get_mutable_abstract_state(self._resolved).set_value(new)

    def _calc_p(self, context: Context, output: BasicVector) -> None:
        t = context.get_time()
        motions = self.resolved_motions(context)
        p = output.get_mutable_value()  # written in place, sphere k at [3k, 3k + 3)
        shafts = self._shafts
        for k, m in enumerate(motions):
            p[3 * k:3 * k + 3] = (m.position_at(t) if k not in shafts
                                  else motions[shafts[k]].shaft_end_at(t))

    def _calc_v(self, context: Context, output: BasicVector) -> None:
        t = context.get_time()
        motions = self.resolved_motions(context)
        v = output.get_mutable_value()
        shafts = self._shafts
        for k, m in enumerate(motions):
            v[3 * k:3 * k + 3] = (m.velocity_at(t) if k not in shafts
                                  else motions[shafts[k]].shaft_end_velocity_at(t))


class ObstacleSensor(LeafSystem):
    """Motion capture: samples the true positions with noise at a fixed rate.

    .. pydrake_system::

        name: ObstacleSensor
        input_ports:
        - truth.obstacle_position
        output_ports:
        - obstacles.measured

    Noise: N(0, noise_m^2) per axis [m]; with probability ``dropout`` a sphere's row is NaN
    (not seen); a sphere out of the scene (``obstacles.ABSENT_POSITION``) is never seen.
    ``faults`` (sim/faults.py) add outliers and swapped markers to a sample, and skip the
    samples of a frozen stream (the output holds the last one).
    With ``latency_s`` or ``jitter_s``, the sample taken at t_k is output from
    t_k + latency + U(0, jitter) on (checked every ``time_step`` [s]), the newest sample
    that has arrived. The random numbers of sample k come from (seed, k): a rerun
    reproduces them.
    """

    def __init__(self, *, num_spheres: int, rate_hz: float, noise_m: float, dropout: float,
                 seed: int, latency_s: float = 0.0, jitter_s: float = 0.0,
                 time_step: float = 0.002, faults: SensorFaults | None = None):
        super().__init__()
        self._faults = faults if faults is not None and faults.any else None
        self._n = num_spheres
        self._noise = noise_m
        self._dropout = dropout
        self._seed = seed
        self._period = 1.0 / rate_hz
        self._latency, self._jitter = float(latency_s), float(jitter_s)
        self._p_in = self.DeclareVectorInputPort("truth.obstacle_position", 3 * num_spheres)
        self._xd = self.DeclareDiscreteState(np.full(3 * num_spheres, np.nan))
        if self._latency == 0.0 and self._jitter == 0.0:
            self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)
        else:
            self._step = time_step
            self._k = int(math.ceil((self._latency + self._jitter) / self._period)) + 2
            self._ring = self.DeclareDiscreteState(np.tile(
                np.concatenate([[-np.inf, np.inf], np.full(3 * num_spheres, np.nan)]),
                self._k))
            self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update_late)
        self.DeclareStateOutputPort("obstacles.measured", self._xd)

    def fault_counts(self) -> dict[str, int]:
        """The faults injected into the samples so far (sim/faults.py), zeros without."""
        if self._faults is None:
            return {"outliers": 0, "frozen_samples": 0, "swapped_samples": 0}
        return self._faults.counts()

    def _sample(self, context: Context, k: int) -> np.ndarray:
        rng = np.random.default_rng([self._seed, k])
        p = np.array(self._p_in.Eval(context)).reshape(self._n, 3)
        absent = is_absent(p)
        p += rng.normal(0.0, self._noise, size=p.shape) if self._noise > 0 else 0.0
        p[absent] = np.nan
        if self._dropout > 0:
            p[rng.random(self._n) < self._dropout] = np.nan
        if self._faults is not None:
            self._faults.apply(p, k, k * self._period)
        return p.reshape(-1)

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        k = int(round(context.get_time() / self._period))
        if self._faults is not None and self._faults.frozen_at(k * self._period):
            return  # the stream is frozen: the last sample stays out
        discrete_state.get_mutable_vector(self._xd).set_value(self._sample(context, k))

    def _update_late(self, context: Context, discrete_state: DiscreteValues) -> None:
        t = context.get_time()
        ring = discrete_state.get_mutable_value(self._ring).reshape(self._k, 2 + 3 * self._n)
        k = int(round(t / self._period))
        if (abs(t - k * self._period) < 0.5 * self._step and ring[k % self._k, 0] != k
                and not (self._faults is not None and self._faults.frozen_at(k * self._period))):
            row = ring[k % self._k]  # a new sample, stamped with its index
            jitter = (np.random.default_rng([self._seed, k, 1]).random() * self._jitter
                      if self._jitter > 0 else 0.0)
            row[0], row[1] = k, t + self._latency + jitter
            row[2:] = self._sample(context, k)
        arrived = ring[:, 1] <= t + 1e-12
        if arrived.any():
            newest = int(np.argmax(np.where(arrived, ring[:, 0], -np.inf)))
            discrete_state.get_mutable_vector(self._xd).set_value(ring[newest, 2:])


class TruthPositions(LeafSystem):
    """Positions of the ground-truth plant from the robot state and the true spheres."""

    def __init__(self, *, world: WorldModel):
        super().__init__()
        self._world = world
        n = world.num_spheres
        self._state_in = self.DeclareVectorInputPort("truth.state", 2 * NQ)
        self._p_in = self.DeclareVectorInputPort("truth.obstacle_position", 3 * n)
        self._q = world.default_positions()
        self.DeclareVectorOutputPort("truth.positions", world.num_positions, self._calc)

    def _calc(self, context: Context, output: BasicVector) -> None:
        n = self._world.num_spheres
        self._world.write_positions(self._q, self._state_in.Eval(context)[:NQ],
                                    self._p_in.Eval(context).reshape(n, 3))
        output.SetFromVector(self._q)


@numba.njit(cache=True)
def _sanitize(u_in: np.ndarray, u_max: np.ndarray, counts: np.ndarray, u: np.ndarray) -> None:
    """u = u_in clipped to +-u_max; a non-finite u_in is zero; counts = (rejected commands,
    saturated commands: beyond u_max by more than 1e-9 relative) counted."""
    finite = True
    for i in range(NU):
        finite = finite and math.isfinite(u_in[i])
    saturated = False
    for i in range(NU):
        u[i] = u_in[i] if finite else 0.0
        saturated = saturated or abs(u[i]) > u_max[i] * (1 + 1e-9)
        u[i] = min(max(u[i], -u_max[i]), u_max[i])
    if not finite:
        counts[0] += 1
    if saturated:
        counts[1] += 1


@numba.njit(cache=True)
def _integrate(x: np.ndarray, u: np.ndarray, dt: float, q_lower: np.ndarray,
               q_upper: np.ndarray, q: np.ndarray) -> None:
    """v = N(phi) u with phi at the step's start, q integrated (robot.integrate_into), and
    the joints' v = (q_i(t + dt) - q_i(t)) / dt (a joint held at its limit is still)."""
    q[:] = x[:NQ]
    x[NQ] = math.cos(q[2]) * u[0]
    x[NQ + 1] = math.sin(q[2]) * u[0]
    x[NQ + 2] = u[1]
    robot_model.integrate_into(q, u, dt, q_lower, q_upper, x[:NQ])
    for i in range(3, NQ):
        x[NQ + i] = (x[i] - q[i]) / dt


@numba.njit(cache=True)
def _robot_step(x: np.ndarray, counts: np.ndarray, u_in: np.ndarray, dt: float,
                u_max: np.ndarray, q_lower: np.ndarray, q_upper: np.ndarray, q: np.ndarray,
                u: np.ndarray) -> None:
    """One step of the ideal sim robot, in place on its state x = (q (10), v (10)) and
    counts (_sanitize): u is the command within the limits, then integrated. ``q`` and
    ``u`` are scratch (10, 9)."""
    _sanitize(u_in, u_max, counts, u)
    _integrate(x, u, dt, q_lower, q_upper, q)


@numba.njit(cache=True)
def _realistic_step(x, counts, u_in, dt, u_max, q_lower, q_upper, q, u, delays, line, head,
                    v_max, a_max, j_max, keep, shaped, acceleration, velocity, hits, delayed):
    """One step of the realistic sim robot: the sanitized command through the drives
    (model/drives.py: latency, limiter, lag; their arrays after ``u``), then integrated at
    the drives' velocity."""
    _sanitize(u_in, u_max, counts, u)
    drive_step(u, delays, line, head, v_max, a_max, j_max, keep, dt, shaped, acceleration,
               velocity, hits, delayed)
    _integrate(x, velocity, dt, q_lower, q_upper, q)


def drive_model(scenario: Scenario, driver: SimDriver) -> DriveModel | None:
    """The realistic sim robot's drives at the sim step; None for the ideal robot."""
    if driver.robot == "ideal":
        return None
    return DriveModel.of(driver.drives, RobotLimits.from_config(scenario.robot).u_max,
                         driver.time_step_s)


def _make_sim_station(scenario: Scenario, driver: SimDriver) -> tuple[Diagram, WorldModel]:
    builder = DiagramBuilder()
    limits = RobotLimits.from_config(scenario.robot)
    q0 = draw_start_pose(scenario)
    robot = builder.AddNamedSystem("robot", KinematicRobot(
        q0=q0, limits=limits, time_step=driver.time_step_s,
        drives=drive_model(scenario, driver)))
    spheres = list(scenario.obstacles)
    world = WorldModel(robot=scenario.robot, spheres=spheres,
                       statics=scenario.static_obstacles, with_predicted=False)
    obstacles = builder.AddNamedSystem("obstacles", ScriptedObstacles(
        spheres=spheres, world=world, time_step=driver.time_step_s))
    realistic = driver.robot != "ideal"
    d, f = driver.drives, scenario.faults  # f: unknown to the controller (scene/faults.py)
    names = [o.name for o in spheres]
    sensor_faults = SensorFaults(
        f, swap_indices(f, names) if f.swap_rate_hz > 0 else None,
        seed=scenario.random_seed + 7919, until_s=scenario.time_limit_s)
    sensor = builder.AddNamedSystem("mocap", ObstacleSensor(
        num_spheres=len(spheres), rate_hz=driver.measurement_rate_hz,
        noise_m=driver.measurement_noise_m, dropout=driver.measurement_dropout,
        seed=scenario.random_seed + 7919,
        latency_s=(d.mocap_latency_s if realistic else 0.0) + f.mocap_latency_s,
        jitter_s=(d.mocap_jitter_s if realistic else 0.0) + f.mocap_jitter_s,
        time_step=driver.time_step_s, faults=sensor_faults))
    builder.Connect(obstacles.GetOutputPort("truth.obstacle_position"),
                    sensor.GetInputPort("truth.obstacle_position"))
    sg, to_pose = world.add_to_builder(builder, "truth")
    truth_state = robot.GetOutputPort("truth.state")
    builder.Connect(truth_state, obstacles.GetInputPort("truth.state"))
    builder.Connect(sg.get_query_output_port(), obstacles.GetInputPort("truth.query"))
    positions = builder.AddNamedSystem("truth.positions", TruthPositions(world=world))
    builder.Connect(truth_state, positions.GetInputPort("truth.state"))
    builder.Connect(obstacles.GetOutputPort("truth.obstacle_position"),
                    positions.GetInputPort("truth.obstacle_position"))
    builder.Connect(positions.get_output_port(), to_pose.get_input_port())
    builder.ExportInput(robot.GetInputPort("mm.velocity_commanded"), "mm.velocity_commanded")
    if realistic or f.state_latency_s > 0:  # odometry and the joint encoders, late
        known = d if realistic else Drives(base_state_latency_s=0.0, base_state_jitter_s=0.0,
                                           arm_state_latency_s=0.0, arm_state_jitter_s=0.0)
        state_sensor = builder.AddNamedSystem("odometry", StateSensor(
            x0=np.concatenate([q0, np.zeros(NQ)]), time_step=driver.time_step_s,
            base_latency_s=known.base_state_latency_s + f.state_latency_s,
            base_jitter_s=known.base_state_jitter_s,
            arm_latency_s=known.arm_state_latency_s + f.state_latency_s,
            arm_jitter_s=known.arm_state_jitter_s, seed=scenario.random_seed + 104729))
        builder.Connect(truth_state, state_sensor.GetInputPort("truth.state"))
        builder.ExportOutput(state_sensor.GetOutputPort("mm.state_measured"),
                             "mm.state_measured")
    else:  # the paper's: the state as it is
        builder.ExportOutput(truth_state, "mm.state_measured")
    builder.ExportOutput(truth_state, "truth.state")
    builder.ExportOutput(sensor.GetOutputPort("obstacles.measured"), "obstacles.measured")
    builder.ExportOutput(sg.get_query_output_port(), "truth.query")
    builder.ExportOutput(obstacles.GetOutputPort("truth.obstacle_position"),
                         "truth.obstacle_position")
    builder.ExportOutput(obstacles.GetOutputPort("truth.obstacle_velocity"),
                         "truth.obstacle_velocity")
    builder.ExportOutput(positions.get_output_port(), "truth.positions")
    diagram = builder.Build()
    diagram.set_name("station")
    return diagram, world


def MakeStation(scenario: Scenario, *, hardware: bool = False
                ) -> tuple[Diagram, WorldModel | None]:
    """The plant side for ``scenario.driver``; returns the station and its truth world
    (None on hardware). A hardware driver needs ``hardware=True`` (the ``--hardware`` flag)
    and refuses with HardwareNotEnabled otherwise."""
    scenario = draw_statics(scenario)  # a !Clutter map as drawn (idempotent)
    driver = scenario.driver
    if isinstance(driver, SimDriver):
        return _make_sim_station(scenario, driver)
    if isinstance(driver, RosDriver):
        from sewb_drake.drivers.ros_station import make_ros_station

        return make_ros_station(scenario, driver, hardware=hardware), None
    if isinstance(driver, FciDriver):
        from sewb_drake.drivers.fci_station import make_fci_station

        return make_fci_station(scenario, driver, hardware=hardware), None
    raise TypeError(f"driver {type(driver).__name__}: no station for it")  # pragma: no cover
