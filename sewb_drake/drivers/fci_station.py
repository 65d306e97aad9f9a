"""The FCI station: the Franka arm (libfranka) and a base source behind the station ports.

.. pydrake_system::

    name: FciStation
    input_ports:
    - mm.velocity_commanded
    output_ports:
    - mm.state_measured
    - obstacles.measured
    - fci.status

Each controller period the station latches the latest arm state (from the 1 kHz loop of
:class:`~sewb_drake.drivers.fci_arm.FciArm`) and the latest base reading into its
discrete state, and hands the command over: the arm part (7) to the arm, (v, omega) to
the base source. While either reading is stale, or the command is not finite, it hands
nothing to the arm (the arm's watchdog ramps it to zero) and zero to the base.

``fci.status`` = (arm status code (``ArmStatus``), age of the arm state [s], libfranka's
command success rate, velocity-clamped cycles, acceleration-limited cycles, watchdog
trips, ticks this station withheld the command).

The arm connects, and the base source starts, when the simulator initializes the context
(an initialization event); a ``ros`` base source connects when the station is made.
Whoever runs the diagram must call :func:`fci_arm(station).close() <fci_arm>` and
:func:`fci_base(station).close() <fci_base>` at the end (also on Ctrl-C): they ramp the
arm to zero and finish the motion, and send the base zero.
"""

from __future__ import annotations

import time
import typing

import numpy as np
from pydrake.systems.framework import (
    Context,
    Diagram,
    DiagramBuilder,
    DiscreteValues,
    EventStatus,
    LeafSystem,
)

from sewb_drake.drivers.base_source import BaseReading, BaseSource, FixedBase
from sewb_drake.drivers.fci_arm import ArmState, FciArm
from sewb_drake.errors import HardwareNotEnabled, ScenarioError
from sewb_drake.model.robot import NQ, NU
from sewb_drake.scene.fci_driver import BASE_SOURCES, FciDriver
from sewb_drake.scene.scenario import Scenario

FCI_STATUS_FIELDS = ("arm_status", "arm_age_s", "command_success_rate", "velocity_clamped",
                     "acceleration_limited", "watchdog_trips", "withheld_ticks")
STATUS_SIZE = len(FCI_STATUS_FIELDS)


class FciStation(LeafSystem):
    """The arm and the base source as the station's ports (see the module docstring).

    Args:
        arm: the arm's 1 kHz loop (started by this system's initialization event).
        base: where the base pose and the obstacles come from.
        num_obstacles: n, the spheres of ``obstacles.measured`` (3 n).
        period_s: the controller's tick period [s].
        q0: positions (10) reported before the first reading [m, rad].
        state_timeout_s, base_timeout_s: ages beyond which a reading is stale [s].
    """

    def __init__(self, *, arm: FciArm, base: BaseSource, num_obstacles: int, period_s: float,
                 q0: np.ndarray, state_timeout_s: float, base_timeout_s: float):
        super().__init__()
        self._arm = arm
        self._base = base
        self._n = num_obstacles
        self._state_timeout = state_timeout_s
        self._base_timeout = base_timeout_s
        self.withheld_ticks = 0  # ticks that handed no command over
        self._u_in = self.DeclareVectorInputPort("mm.velocity_commanded", NU)
        # state: the robot's (q, v), the obstacles (3 n) and the status, each a group of its
        # own and output as it is (no Python in the controller's read of it, every tick)
        self._state = self.DeclareDiscreteState(np.concatenate([q0, np.zeros(NQ)]))
        self._obstacles = self.DeclareDiscreteState(np.full(3 * num_obstacles, np.nan))
        self._status = self.DeclareDiscreteState(STATUS_SIZE)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareStateOutputPort("mm.state_measured", self._state)
        self.DeclareStateOutputPort("obstacles.measured", self._obstacles)
        self.DeclareStateOutputPort("fci.status", self._status)

    @property
    def arm(self) -> FciArm:
        return self._arm

    @property
    def base(self) -> BaseSource:
        return self._base

    def _initialize(self, context: Context, discrete_state: DiscreteValues) -> EventStatus:
        self._arm.start()
        self._base.start()
        self._latch(context, discrete_state, self._arm.state(), self._base.read())
        return EventStatus.Succeeded()

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        arm, base = self._arm.state(), self._base.read()
        now = time.monotonic()
        u = np.array(self._u_in.Eval(context))
        if (_is_fresh(arm, base, now, self._state_timeout, self._base_timeout)
                and np.all(np.isfinite(u))):
            self._arm.post_command(u[2:], now)
            self._base.command(float(u[0]), float(u[1]))
        else:  # nothing handed over: the arm's watchdog ramps it to zero
            self.withheld_ticks += 1
            self._base.command(0.0, 0.0)
        self._latch(context, discrete_state, arm, base)

    def _latch(self, context: Context, discrete_state: DiscreteValues,
               arm: ArmState | None, base: BaseReading) -> None:
        """Copies the readings and the counters into the discrete state."""
        x = context.get_discrete_state(self._state).get_value().copy()  # no arm: as it was
        x[:3], x[NQ:NQ + 3] = base.pose, base.velocity
        if arm is not None:
            x[3:NQ], x[NQ + 3:2 * NQ] = arm.q, arm.dq
        discrete_state.get_mutable_vector(self._state).set_value(x)
        discrete_state.get_mutable_vector(self._obstacles).set_value(base.obstacles.reshape(-1))
        c = self._arm.shaper.counters
        age = time.monotonic() - arm.stamp_s if arm is not None else np.inf
        discrete_state.get_mutable_vector(self._status).set_value(np.array([
            int(self._arm.status()), age, arm.command_success_rate if arm is not None else 0.0,
            c.velocity_clamped, c.acceleration_limited, self._arm.schedule.watchdog_trips,
            self.withheld_ticks], float))


def _is_fresh(arm: ArmState | None, base: BaseReading, now: float, state_timeout_s: float,
              base_timeout_s: float) -> bool:
    return (arm is not None and now - arm.stamp_s <= state_timeout_s
            and now - base.stamp_s <= base_timeout_s and bool(np.all(np.isfinite(arm.q))))


def make_fci_station(scenario: Scenario, driver: FciDriver, *, hardware: bool) -> Diagram:
    """The station for ``driver``: commands reach the arm only with ``hardware=True``."""
    if not hardware:
        raise HardwareNotEnabled(
            f"refusing to command the Franka arm at {driver.robot_ip}: the FCI driver moves "
            "a real robot; pass --hardware to allow it")
    period = 1.0 / scenario.controller.rate_hz
    arm = FciArm(driver=driver, controller_period_s=period)
    n = len(scenario.obstacles)
    base = make_base_source(driver, spheres=scenario.obstacles, controller_period_s=period)
    q0 = np.concatenate([driver.base_pose, scenario.start.arm_q])
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("fci", FciStation(
        arm=arm, base=base, num_obstacles=n, period_s=period, q0=q0,
        state_timeout_s=driver.state_timeout_s, base_timeout_s=driver.base_timeout_s))
    for name in ("mm.velocity_commanded",):
        builder.ExportInput(station.GetInputPort(name), name)
    for name in ("mm.state_measured", "obstacles.measured", "fci.status"):
        builder.ExportOutput(station.GetOutputPort(name), name)
    diagram = builder.Build()
    diagram.set_name("station")
    return diagram


def fci_arm(station: Diagram) -> FciArm:
    """The arm inside a station made by :func:`make_fci_station`."""
    return station.GetSubsystemByName("fci").arm


def fci_base(station: Diagram) -> BaseSource:
    """The base source inside a station made by :func:`make_fci_station`."""
    return station.GetSubsystemByName("fci").base


def make_base_source(driver: FciDriver, *, spheres: typing.Sequence,
                     controller_period_s: float) -> BaseSource:
    """The base source named by ``driver.base_source`` for the scenario's ``spheres``.

    ``ros`` connects to the ROS master and waits (``ros.connect_timeout_s``) for the
    first base pose and a subscriber on the Twist topic; ``controller_period_s`` [s] is
    the tick period its watchdog counts ``watchdog_missed_ticks`` in.
    """
    if driver.base_source == "fixed":
        return FixedBase(pose=driver.base_pose, num_obstacles=len(spheres))
    if driver.base_source == "ros":
        from sewb_drake.drivers.ros_base import RosBaseSource

        ros = driver.ros
        source = RosBaseSource(driver=ros, obstacles=ros.tracked_obstacles(spheres),
                               watchdog_timeout_s=driver.watchdog_missed_ticks
                               * controller_period_s, period_s=controller_period_s)
        try:
            source.wait_until_ready(ros.connect_timeout_s)
        except BaseException:
            source.close()
            raise
        return source
    raise ScenarioError(f"driver.base_source = {driver.base_source!r}: "
                        f"expected one of {BASE_SOURCES}")
