"""The plant side: ``MakeStation(scenario)`` with the same ports for every driver.

.. pydrake_system::

    name: Station
    input_ports:
    - mm.velocity_commanded
    output_ports:
    - mm.state_measured
    - obstacles.measured
    - truth.query
    - truth.obstacle_position
    - truth.obstacle_velocity
    - truth.positions

``truth.*`` exist only in simulation and are read by the metrics monitor and the viewer,
never by the controller. The driver is chosen by the scenario's tagged ``driver`` config,
dispatched in :func:`MakeStation` alone: ``!SimDriver`` here, ``!RosDriver`` in
:mod:`sewb_drake.drivers.ros_station` (ports ``mm.velocity_commanded`` in,
``mm.state_measured``, ``obstacles.measured`` and ``driver.status`` out; no truth).

The sim driver integrates the commanded u through q' = N(phi) u (exact unicycle arcs for
the base; the robot's velocity limits enforced as the hardware would, joints stopped at
their position limits), moves the scripted obstacles, and measures them like a motion
capture system (Gaussian noise, optional drop-outs, at ``measurement_rate_hz``).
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
from sewb_drake.model.kinematics import KinematicsEvaluator
from sewb_drake.model.robot import NQ, NU, RobotLimits
from sewb_drake.model.world_model import RobotGeometry, WorldModel
from sewb_drake.scene.obstacles import SphereObstacle, is_absent, realize_motion, shaft_links
from sewb_drake.scene.scenario import FciDriver, RosDriver, Scenario, SimDriver, draw_start_pose


class KinematicRobot(LeafSystem):
    """The simulated mobile manipulator: q' = N(phi) u at a fixed step.

    .. pydrake_system::

        name: KinematicRobot
        input_ports:
        - mm.velocity_commanded
        output_ports:
        - mm.state_measured

    ``mm.state_measured`` = (q (10), v (10)) with v the plant's generalized velocity
    N(phi) u. A non-finite command is replaced by zero and counted (``rejected_commands``
    in the state); commands beyond the limits are saturated, as the robot's own drives do.
    """

    def __init__(self, *, q0: np.ndarray, limits: RobotLimits, time_step: float):
        super().__init__()
        self._limits = limits
        self._dt = time_step
        self._q, self._u = np.zeros(NQ), np.zeros(NU)  # the step's scratch
        _robot_step(np.zeros(2 * NQ), np.zeros(2), np.zeros(NU), time_step,  # compiled here,
                    limits.u_max, limits.q_lower, limits.q_upper, self._q, self._u)  # not in a run
        self._u_in = self.DeclareVectorInputPort("mm.velocity_commanded", NU)
        # state: (q (10), v (10)), output as it is (no Python in its readers' evaluation, at
        # every step), and the counters (rejected commands, saturated commands)
        self._xd = self.DeclareDiscreteState(np.concatenate([q0, np.zeros(NQ)]))
        self._counts = self.DeclareDiscreteState(2)
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        self.DeclareStateOutputPort("mm.state_measured", self._xd)

    def counters(self, context: Context) -> tuple[int, int]:
        """(rejected commands, saturated commands) so far, in this system's context."""
        rejected, saturated = context.get_discrete_state(self._counts).get_value()
        return int(rejected), int(saturated)

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        # the update's state starts as the current one: stepped in place
        limits = self._limits
        _robot_step(discrete_state.get_mutable_value(self._xd),
                    discrete_state.get_mutable_value(self._counts), self._u_in.Eval(context),
                    self._dt, limits.u_max, limits.q_lower, limits.q_upper, self._q, self._u)


class ScriptedObstacles(LeafSystem):
    """True positions and velocities of the scripted spheres at the context time.

    .. pydrake_system::

        name: ScriptedObstacles
        input_ports:
        - mm.state_measured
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
        self._state_in = self.DeclareVectorInputPort("mm.state_measured", 2 * NQ)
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
    The random numbers of sample k come from (seed, k): a rerun reproduces them.
    """

    def __init__(self, *, num_spheres: int, rate_hz: float, noise_m: float, dropout: float,
                 seed: int):
        super().__init__()
        self._n = num_spheres
        self._noise = noise_m
        self._dropout = dropout
        self._seed = seed
        self._period = 1.0 / rate_hz
        self._p_in = self.DeclareVectorInputPort("truth.obstacle_position", 3 * num_spheres)
        self._xd = self.DeclareDiscreteState(np.full(3 * num_spheres, np.nan))
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)
        self.DeclareStateOutputPort("obstacles.measured", self._xd)

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        k = int(round(context.get_time() / self._period))
        rng = np.random.default_rng([self._seed, k])
        p = np.array(self._p_in.Eval(context)).reshape(self._n, 3)
        absent = is_absent(p)
        p += rng.normal(0.0, self._noise, size=p.shape) if self._noise > 0 else 0.0
        p[absent] = np.nan
        if self._dropout > 0:
            p[rng.random(self._n) < self._dropout] = np.nan
        discrete_state.get_mutable_vector(self._xd).set_value(p.reshape(-1))


class TruthPositions(LeafSystem):
    """Positions of the ground-truth plant from the robot state and the true spheres."""

    def __init__(self, *, world: WorldModel):
        super().__init__()
        self._world = world
        n = world.num_spheres
        self._state_in = self.DeclareVectorInputPort("mm.state_measured", 2 * NQ)
        self._p_in = self.DeclareVectorInputPort("truth.obstacle_position", 3 * n)
        self._q = world.default_positions()
        self.DeclareVectorOutputPort("truth.positions", world.num_positions, self._calc)

    def _calc(self, context: Context, output: BasicVector) -> None:
        n = self._world.num_spheres
        self._world.write_positions(self._q, self._state_in.Eval(context)[:NQ],
                                    self._p_in.Eval(context).reshape(n, 3))
        output.SetFromVector(self._q)


@numba.njit(cache=True)
def _robot_step(x: np.ndarray, counts: np.ndarray, u_in: np.ndarray, dt: float,
                u_max: np.ndarray, q_lower: np.ndarray, q_upper: np.ndarray, q: np.ndarray,
                u: np.ndarray) -> None:
    """One step of the sim robot, in place on its state x = (q (10), v (10)) and counts =
    (rejected commands, saturated commands): a non-finite u_in is replaced by zero and
    counted, a u_in beyond u_max (by more than 1e-9 relative) is counted, u is clipped to
    +-u_max, v = N(phi) u with phi at the step's start, q integrated
    (robot.integrate_into), and the joints' v = (q_i(t + dt) - q_i(t)) / dt (a joint held
    at its limit is still). ``q`` and ``u`` are scratch (10, 9)."""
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
    q[:] = x[:NQ]
    x[NQ] = math.cos(q[2]) * u[0]
    x[NQ + 1] = math.sin(q[2]) * u[0]
    x[NQ + 2] = u[1]
    robot_model.integrate_into(q, u, dt, q_lower, q_upper, x[:NQ])
    for i in range(3, NQ):
        x[NQ + i] = (x[i] - q[i]) / dt


def _make_sim_station(scenario: Scenario, driver: SimDriver) -> tuple[Diagram, WorldModel]:
    builder = DiagramBuilder()
    limits = RobotLimits.from_config(scenario.robot)
    robot = builder.AddNamedSystem("robot", KinematicRobot(
        q0=draw_start_pose(scenario), limits=limits, time_step=driver.time_step_s))
    spheres = list(scenario.obstacles)
    world = WorldModel(robot=scenario.robot, spheres=spheres,
                       statics=scenario.static_obstacles, with_predicted=False)
    obstacles = builder.AddNamedSystem("obstacles", ScriptedObstacles(
        spheres=spheres, world=world, time_step=driver.time_step_s))
    sensor = builder.AddNamedSystem("mocap", ObstacleSensor(
        num_spheres=len(spheres), rate_hz=driver.measurement_rate_hz,
        noise_m=driver.measurement_noise_m, dropout=driver.measurement_dropout,
        seed=scenario.random_seed + 7919))
    builder.Connect(obstacles.GetOutputPort("truth.obstacle_position"),
                    sensor.GetInputPort("truth.obstacle_position"))
    sg, to_pose = world.add_to_builder(builder, "truth")
    builder.Connect(robot.GetOutputPort("mm.state_measured"),
                    obstacles.GetInputPort("mm.state_measured"))
    builder.Connect(sg.get_query_output_port(), obstacles.GetInputPort("truth.query"))
    positions = builder.AddNamedSystem("truth.positions", TruthPositions(world=world))
    builder.Connect(robot.GetOutputPort("mm.state_measured"),
                    positions.GetInputPort("mm.state_measured"))
    builder.Connect(obstacles.GetOutputPort("truth.obstacle_position"),
                    positions.GetInputPort("truth.obstacle_position"))
    builder.Connect(positions.get_output_port(), to_pose.get_input_port())
    builder.ExportInput(robot.GetInputPort("mm.velocity_commanded"), "mm.velocity_commanded")
    builder.ExportOutput(robot.GetOutputPort("mm.state_measured"), "mm.state_measured")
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
