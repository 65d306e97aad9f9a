"""The ROS station: the robot and motion capture behind the station's ports, over ROS 1.

.. pydrake_system::

    name: RosStation
    input_ports:
    - mm.velocity_commanded
    output_ports:
    - mm.state_measured
    - obstacles.measured
    - driver.status

There is no ``truth.*``: on hardware nothing knows the truth. ``driver.status`` is
:data:`DRIVER_STATUS_FIELDS`. The systems are thin: the measurements are a snapshot of the
:class:`~sewb_drake.drivers.measurements.MeasurementCache` taken once per context time;
the commands go out through the :class:`~sewb_drake.drivers.safety.CommandSender` from a
periodic publish event at ``command_rate_hz``, just after the controller's tick of the same
time (``COMMAND_PHASE_S``). Run the diagram in real time (target realtime rate 1).
"""

from __future__ import annotations

import typing

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    BasicVector,
    Context,
    Diagram,
    DiagramBuilder,
    EventStatus,
    LeafSystem,
    ValueProducer,
)

from sewb_drake.drivers.measurements import MeasurementCache, Snapshot
from sewb_drake.drivers.ros_link import RosLink
from sewb_drake.drivers.safety import NU
from sewb_drake.errors import HardwareNotEnabled
from sewb_drake.scene.ros_driver import RosDriver

if typing.TYPE_CHECKING:
    from sewb_drake.scene.scenario import Scenario

STATE_SIZE = 20
MEASUREMENT_STATUS_SIZE = 4  # fresh, arm age, base age, obstacles seen
COMMAND_PHASE_S = 1e-4  # the publish event's offset after the controller's tick [s]
DRIVER_STATUS_FIELDS = (
    "state_fresh",  # 1 when joint state and base pose are younger than state_timeout_s
    "arm_age_s",  # age of the last joint state [s]
    "base_age_s",  # age of the last base pose [s]
    "obstacles_seen",  # obstacles with a pose younger than obstacle_timeout_s
    "commands_sent",
    "velocity_limited",
    "acceleration_limited",
    "stale_zero_commands",
    "watchdog_trips",
    "rejected_messages",
)


class RosMeasurements(LeafSystem):
    """The latest measurements as the station's outputs.

    .. pydrake_system::

        name: RosMeasurements
        output_ports:
        - mm.state_measured
        - obstacles.measured
        - driver.measurements

    ``driver.measurements`` = (state fresh 0/1, arm age [s], base age [s], obstacles seen).
    One snapshot per context time (a cache entry depending on time): every system that
    reads the ports at time t sees the same values. Stale obstacles are NaN (not seen).
    """

    def __init__(self, *, cache: MeasurementCache, num_obstacles: int, state_timeout_s: float,
                 obstacle_timeout_s: float):
        super().__init__()
        self._cache = cache
        self._n = num_obstacles
        self._timeouts = dict(state_timeout_s=state_timeout_s,
                              obstacle_timeout_s=obstacle_timeout_s)
        self._snapshot = self.DeclareCacheEntry(
            "snapshot", ValueProducer(allocate=lambda: AbstractValue.Make(None),
                                      calc=self._take),
            prerequisites_of_calc={self.time_ticket()})
        ticket = {self._snapshot.ticket()}
        self.DeclareVectorOutputPort("mm.state_measured", STATE_SIZE, self._out_state, ticket)
        self.DeclareVectorOutputPort("obstacles.measured", 3 * num_obstacles, self._out_obstacles,
                                     ticket)
        self.DeclareVectorOutputPort("driver.measurements", MEASUREMENT_STATUS_SIZE,
                                     self._out_status, ticket)

    def _take(self, context: Context, value: AbstractValue) -> None:
        value.set_value(self._cache.snapshot(**self._timeouts))

    def snapshot(self, context: Context) -> Snapshot:
        return self._snapshot.Eval(context)

    def _out_state(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self.snapshot(context).state)

    def _out_obstacles(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self.snapshot(context).obstacles)

    def _out_status(self, context: Context, output: BasicVector) -> None:
        s = self.snapshot(context)
        seen = np.sum(np.all(np.isfinite(s.obstacles.reshape(self._n, 3)), axis=1))
        output.SetFromVector([float(s.fresh), s.arm_age_s, s.base_age_s, float(seen)])


class RosCommands(LeafSystem):
    """Sends ``mm.velocity_commanded`` to the robot at a fixed rate, through the sender.

    .. pydrake_system::

        name: RosCommands
        input_ports:
        - mm.velocity_commanded
        - driver.measurements

    Not fresh (stale measurements) sends zero; the sender limits and counts the rest.
    """

    def __init__(self, *, link: RosLink, period_s: float):
        super().__init__()
        self.link = link
        self._u_in = self.DeclareVectorInputPort("mm.velocity_commanded", NU)
        self._measured_in = self.DeclareVectorInputPort("driver.measurements",
                                                        MEASUREMENT_STATUS_SIZE)
        self.DeclarePeriodicPublishEvent(period_s, COMMAND_PHASE_S, self._send)

    def _send(self, context: Context) -> EventStatus:
        fresh = self._measured_in.Eval(context)[0] > 0.5
        self.link.sender.tick(np.asarray(self._u_in.Eval(context)), fresh)
        return EventStatus.Succeeded()


class RosStatus(LeafSystem):
    """``driver.status`` (DRIVER_STATUS_FIELDS): the measurement ages and the sender's and
    the cache's counters, for the log."""

    def __init__(self, *, link: RosLink):
        super().__init__()
        self._link = link
        self._measured_in = self.DeclareVectorInputPort("driver.measurements",
                                                        MEASUREMENT_STATUS_SIZE)
        self.DeclareVectorOutputPort("driver.status", len(DRIVER_STATUS_FIELDS), self._calc,
                                     {self.time_ticket(), self.all_input_ports_ticket()})

    def _calc(self, context: Context, output: BasicVector) -> None:
        c = self._link.sender.counters
        output.SetFromVector([*self._measured_in.Eval(context), c.commands_sent,
                              c.velocity_limited, c.acceleration_limited,
                              c.stale_zero_commands, c.watchdog_trips,
                              self._link.cache.counts.rejected])


def ros_link_of(station: Diagram) -> RosLink:
    """The RosLink behind a station made by :func:`make_ros_station`."""
    return station.GetSubsystemByName("ros.commands").link


def make_ros_station(scenario: Scenario, driver: RosDriver, *, hardware: bool) -> Diagram:
    """The ROS station for ``scenario``; connects to ROS and waits for the robot's topics.

    Raises:
        HardwareNotEnabled: ``hardware`` is False (the station would command a robot).
        RosConnectionError: no master, or no joint state / base pose / command subscriber
            within ``driver.connect_timeout_s``.
    """
    if not hardware:
        raise HardwareNotEnabled(
            f"refusing to command a robot: the RosDriver publishes velocities on "
            f"{driver.base_command_topic} and {driver.arm_command_topic}; run with --hardware "
            "(make_ros_station(..., hardware=True)) to allow it")
    tracked = driver.tracked_obstacles(scenario.obstacles)
    link = RosLink(driver=driver, obstacles=tracked, armed=True)
    try:
        link.wait_until_ready(driver.connect_timeout_s)
    except Exception:
        link.close()
        raise
    builder = DiagramBuilder()
    n = len(tracked)
    measurements = builder.AddNamedSystem("ros.measurements", RosMeasurements(
        cache=link.cache, num_obstacles=n, state_timeout_s=driver.state_timeout_s,
        obstacle_timeout_s=driver.obstacle_timeout_s))
    commands = builder.AddNamedSystem("ros.commands", RosCommands(
        link=link, period_s=driver.command_period_s))
    status = builder.AddNamedSystem("ros.status", RosStatus(link=link))
    for system in (commands, status):
        builder.Connect(measurements.GetOutputPort("driver.measurements"),
                        system.GetInputPort("driver.measurements"))
    builder.ExportInput(commands.GetInputPort("mm.velocity_commanded"), "mm.velocity_commanded")
    builder.ExportOutput(measurements.GetOutputPort("mm.state_measured"), "mm.state_measured")
    builder.ExportOutput(measurements.GetOutputPort("obstacles.measured"), "obstacles.measured")
    builder.ExportOutput(status.GetOutputPort("driver.status"), "driver.status")
    diagram = builder.Build()
    diagram.set_name("station")
    return diagram
