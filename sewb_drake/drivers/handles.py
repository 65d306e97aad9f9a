"""One handle per hardware station, so that a hardware run starts, stops and reports any
driver the same way (:mod:`sewb_drake.app.hardware_run`).

A handle names the station's driver-status port and its fields, and has ``start()`` (begin
commanding), ``latch_stop()`` (from the SIGINT handler: command zero from now on),
``close()`` (zero velocity, release the robot), ``watchdog_s`` (the stall after which the
run's pacing restarts) and ``metrics()`` (the driver's counters for metrics.json).
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.systems.framework import Diagram


class RosHandle:
    """The ROS 1 station (:mod:`sewb_drake.drivers.ros_station`)."""

    status_port = "driver.status"

    def __init__(self, station: Diagram, driver):
        from sewb_drake.drivers.ros_station import DRIVER_STATUS_FIELDS, ros_link_of

        self.link = ros_link_of(station)
        self.status_fields = DRIVER_STATUS_FIELDS
        self.watchdog_s = driver.watchdog_timeout_s
        self._driver = driver

    def start(self) -> None:
        self.link.start()

    def latch_stop(self) -> None:
        self.link.sender.latch_stop()

    def close(self) -> None:
        self.link.stop()
        self.link.close()

    def metrics(self) -> dict:
        link = self.link
        c = link.sender.counters
        ticks = np.diff(link.sender.tick_times) if len(link.sender.tick_times) > 1 else np.zeros(1)
        span = (c.last_tick_wall_s or 0.0) - (c.first_tick_wall_s or 0.0)
        counts = link.cache.counts
        out = dc.asdict(c)
        for key in ("first_tick_wall_s", "last_tick_wall_s"):
            out.pop(key)
        out.update(
            command_rate_hz=(c.commands_sent - 1) / span if span > 0 else 0.0,
            command_rate_target_hz=self._driver.command_rate_hz,
            command_interval_ms={"p50": float(np.percentile(ticks, 50) * 1e3),
                                 "p99": float(np.percentile(ticks, 99) * 1e3),
                                 "max": float(ticks.max() * 1e3)},
            messages={"joint_state": counts.arm, "base": counts.base,
                      "obstacles": dict(zip((o.name for o in link.obstacles),
                                            counts.obstacles, strict=True)),
                      "rejected": counts.rejected, "last_rejection": counts.last_rejection})
        return out


class FciHandle:
    """The FCI station (:mod:`sewb_drake.drivers.fci_station`): the arm's 1 kHz loop and the
    base source start with the diagram's initialization; close() ramps the arm to zero,
    ends the motion and brings the base to zero (``metrics()["base"]``: its counters)."""

    status_port = "fci.status"

    def __init__(self, station: Diagram, driver, rate_hz: float):
        from sewb_drake.drivers.fci_station import FCI_STATUS_FIELDS, fci_arm, fci_base

        self.arm = fci_arm(station)
        self.base = fci_base(station)
        self.status_fields = FCI_STATUS_FIELDS
        self.watchdog_s = driver.watchdog_missed_ticks / rate_hz

    def start(self) -> None:
        pass  # started by the station's initialization event

    def latch_stop(self) -> None:
        self.arm.post_command(np.zeros(7))  # the run ends at its next step; close() ramps
        self.base.latch_stop()

    def close(self) -> None:
        try:
            self.arm.close()
        finally:
            self.base.close()

    def metrics(self) -> dict:
        c = self.arm.shaper.counters
        state = self.arm.state()
        return {
            "arm_status": self.arm.status().name,
            "arm_message": state.message if state is not None else "",
            "command_success_rate": state.command_success_rate if state is not None else 0.0,
            "velocity_clamped": int(c.velocity_clamped),
            "acceleration_limited": int(c.acceleration_limited),
            "watchdog_trips": int(self.arm.schedule.watchdog_trips),
            "stale_state_cycles": int(self.arm.stale_state_cycles),
            "base": self.base.metrics(),
        }


def handle_of(station: Diagram, scenario):
    """The handle of the station built for ``scenario.driver``."""
    from sewb_drake.scene.fci_driver import FciDriver
    from sewb_drake.scene.ros_driver import RosDriver

    driver = scenario.driver
    if isinstance(driver, RosDriver):
        return RosHandle(station, driver)
    if isinstance(driver, FciDriver):
        return FciHandle(station, driver, scenario.controller.rate_hz)
    raise TypeError(f"driver {type(driver).__name__}: not a hardware driver")
