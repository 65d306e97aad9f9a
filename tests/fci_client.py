"""Runs one FCI case against a franka-sim server on 127.0.0.1 and prints a JSON result.

Started by ``tests/test_fci_driver.py`` inside a private network namespace holding the
server (``python tests/fci_client.py CASE``); not a test module itself. Cases:

- ``sewb``: the SEWB controller diagram (MakeController) closed through the FCI station
  for a few seconds of real time, then a stall (the simulator is not advanced).
- ``limits``: a command beyond the driver's velocity limit, straight to the arm.
- ``guard``: a joint pushed at its position limit, the FR3's limits configured: the
  driver's position guard stops it short of the robot's reflex.
- ``error``: the same with the Panda's (default) limits, wider than the FR3's franka-sim
  has: libfranka stops the motion; then ``recover()`` and a move back.
- ``hardware_run``: what ``sewb run SCENARIO --hardware`` does with an ``!FciDriver``
  scenario (``hardware_run.run_hardware``), for 2 s; prints its metrics and run folder.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from sewb_drake.drivers.fci_arm import ArmStatus, FciArm
from sewb_drake.scene.fci_driver import FciDriver

SIM_IP = "127.0.0.1"
SIM_ARM_Q = [0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785]  # franka-sim's start pose [rad]


def _driver(**overrides) -> FciDriver:
    return FciDriver(robot_ip=SIM_IP, realtime="ignore", **overrides)


def _wait_for(condition, timeout_s: float, poll_s: float = 0.01) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(poll_s)
    return condition()


def _reach_scenario(name: str):
    """The base stands at the origin (fixed base); the EE target is within the arm's reach."""
    from sewb_drake.scene.scenario import ControllerConfig, Scenario, StartConfig, TaskConfig

    return Scenario(
        name=name, time_limit_s=30.0,
        start=StartConfig(x_range=[0, 0], y_range=[0, 0], yaw_range=[0, 0], arm_q=SIM_ARM_Q),
        task=TaskConfig(targets=[[0.55, 0.25, 0.85]], hold_last=True),
        # 100 Hz: a loaded 2-core CI machine keeps up with it in real time.
        controller=ControllerConfig(rate_hz=100.0),
        # A watchdog of 10 ticks (100 ms) leaves a margin for a loaded machine, where the
        # Drake side can run slower than real time.
        driver=_driver(base_pose=[0.0, 0.0, 0.0], watchdog_missed_ticks=10.0))


def _closed_loop(scenario):
    """(simulator, station, controller parts): MakeStation(hardware) -> MakeController ->
    station, paced at real time (not yet initialized)."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from sewb_drake.diagram.controller import MakeController
    from sewb_drake.sim.station import MakeStation

    station, _ = MakeStation(scenario, hardware=True)
    parts = MakeController(scenario)
    builder = DiagramBuilder()
    builder.AddNamedSystem("station", station)
    builder.AddNamedSystem("controller", parts.diagram)
    builder.Connect(station.GetOutputPort("mm.state_measured"),
                    parts.diagram.GetInputPort("mm.state_measured"))
    builder.Connect(station.GetOutputPort("obstacles.measured"),
                    parts.diagram.GetInputPort("obstacles.measured"))
    builder.Connect(parts.diagram.GetOutputPort("mm.velocity_commanded"),
                    station.GetInputPort("mm.velocity_commanded"))
    simulator = Simulator(builder.Build())
    simulator.set_target_realtime_rate(1.0)
    return simulator, station, parts


def case_sewb() -> dict:
    from sewb_drake.drivers.fci_station import fci_arm

    scenario = _reach_scenario("fci_sewb")
    simulator, station, parts = _closed_loop(scenario)
    arm = fci_arm(station)
    context = simulator.get_context()
    station_context = station.GetMyContextFromRoot(context)
    log = []  # (t, q (7), q_commanded (7), dq (7), dq_sent (7)) of the arm
    try:
        simulator.Initialize()
        q_start = np.array(arm.state().q)
        t, dt_log = 0.0, 0.02
        while t < 3.0:
            t += dt_log
            simulator.AdvanceTo(t)
            state = arm.state()
            log.append([t, *state.q, *state.q_commanded, *state.dq, *state.dq_sent])
        status_running = list(station.GetOutputPort("fci.status").Eval(station_context))
        u_last = list(parts.diagram.GetOutputPort("mm.velocity_commanded").Eval(
            parts.diagram.GetMyContextFromRoot(context)))
        # Stall: the Drake side stops ticking; the watchdog must bring the arm to rest.
        stall_start = time.monotonic()
        at_rest = _wait_for(lambda: np.max(np.abs(arm.state().dq)) < 1e-3
                            and arm.status() == ArmStatus.WATCHDOG, timeout_s=5.0)
        stall_s = time.monotonic() - stall_start
        stalled = arm.state()
        watchdog_trips = arm.schedule.watchdog_trips
        counters = arm.shaper.counters
        realtime_rate = simulator.get_actual_realtime_rate()
    finally:
        arm.close()
    return dict(log=log, q_start=q_start.tolist(), status_running=status_running,
                u_last=u_last, at_rest=at_rest, stall_s=stall_s,
                dq_after_stall=stalled.dq.tolist(), status_after_stall=int(stalled.status),
                watchdog_trips=watchdog_trips, status_closed=int(arm.status()),
                velocity_clamped=counters.velocity_clamped,
                acceleration_limited=counters.acceleration_limited,
                stale_state_cycles=arm.stale_state_cycles, realtime_rate=realtime_rate,
                success_rate=stalled.command_success_rate)


def _hold(arm: FciArm, dq: list[float], duration_s: float, period_s: float = 0.002) -> list:
    """Posts ``dq`` every ``period_s`` for ``duration_s`` (a controller standing in)."""
    samples = []
    end = time.monotonic() + duration_s
    while time.monotonic() < end and arm.status() != ArmStatus.ERROR:
        arm.post_command(np.array(dq))
        state = arm.state()
        samples.append([*state.q, *state.dq])
        time.sleep(period_s)
    return samples


def case_limits() -> dict:
    driver = _driver(joint_velocity_limits=[0.3] * 7, joint_acceleration_limits=[1.0] * 7,
                     joint_jerk_limits=[200.0] * 7)
    arm = FciArm(driver=driver, controller_period_s=0.002)
    try:
        arm.start()
        samples = _hold(arm, [1.0, 0, 0, 0, 0, 0, 0], 1.0)
        arm.stop()
        stopped = arm.state()
        counters = arm.shaper.counters
    finally:
        arm.close()
    dq = np.array(samples)[:, 7:]
    return dict(peak_dq=np.max(np.abs(dq), axis=0).tolist(), final_dq=stopped.dq.tolist(),
                status_stopped=int(stopped.status), message=stopped.message,
                velocity_clamped=counters.velocity_clamped,
                acceleration_limited=counters.acceleration_limited)


def case_guard() -> dict:
    """Joint 4 driven at its limit with the FR3's position limits configured."""
    fr3_lower = [-2.7501, -1.7918, -2.9065, -3.0481, -2.8101, 0.54092, -3.0196]
    fr3_upper = [2.7501, 1.7918, 2.9065, -0.1458, 2.8101, 4.5205, 3.0196]
    arm = FciArm(driver=_driver(joint_position_lower=fr3_lower, joint_position_upper=fr3_upper),
                 controller_period_s=0.002)
    try:
        arm.start()
        samples = np.array(_hold(arm, [0, 0, 0, 1.0, 0, 0, 0], 4.0))
        status_pushing = arm.status()
        message = arm.state().message
        arm.stop()
        status_stopped = arm.status()
        counters = arm.shaper.counters
    finally:
        arm.close()
    return dict(status_pushing=int(status_pushing), message=message,
                q4_max=float(samples[:, 3].max()), dq4_last=float(samples[-1, 10]),
                position_limited=counters.position_limited,
                status_stopped=int(status_stopped))


def case_error() -> dict:
    arm = FciArm(driver=_driver(), controller_period_s=0.002)
    try:
        arm.start()
        # Joint 4 up into its limit until libfranka ends the motion: the driver's guard
        # has the Panda's limit (-0.0698 rad), franka-sim the FR3's (-0.1458).
        _hold(arm, [0, 0, 0, 1.0, 0, 0, 0], 5.0)
        errored = arm.state()
        recovered = arm.recover()
        after_recover = arm.status()
        q_before = arm.state().q.copy()
        _hold(arm, [0, 0, 0, -0.3, 0, 0, 0], 1.0)
        q_after = arm.state().q.copy()
        status_moving = arm.status()
        message_moving = arm.state().message
    finally:
        arm.close()
    return dict(status_error=int(errored.status), message=errored.message,
                q_error=errored.q.tolist(), recovered=recovered,
                status_after_recover=int(after_recover), q4_before=float(q_before[3]),
                q4_after=float(q_after[3]), status_moving=int(status_moving),
                message_moving=message_moving,
                status_closed=int(arm.status()))


def case_hardware_run() -> dict:
    import tempfile
    from pathlib import Path

    from sewb_drake.app.hardware_run import run_hardware

    scenario = _reach_scenario("fci_hardware_run")
    out = Path(tempfile.mkdtemp(prefix="fci-run-"))
    metrics = run_hardware(scenario, out_dir=out, duration_s=2.0, hardware=True)
    import csv

    with open(out / "log.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    arm = np.array([[float(r[f"q{i}"]) for i in range(3, 10)] for r in rows])
    return dict(metrics=metrics, files=sorted(p.name for p in out.iterdir()),
                log_lines=len(rows), arm_moved=float(np.abs(arm[-1] - arm[0]).max()))


if __name__ == "__main__":
    cases = {"sewb": case_sewb, "limits": case_limits, "guard": case_guard,
             "error": case_error, "hardware_run": case_hardware_run}
    result = cases[sys.argv[1]]()
    print("RESULT " + json.dumps(result))
