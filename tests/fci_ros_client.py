"""The FCI arm with the base and the obstacles from ROS: one case, a JSON result.

Started by ``tests/test_fci_driver.py`` inside a private network namespace holding a
franka-sim server and a rosmaster (``ROS_MASTER_URI`` set); not a test module itself.
Case ``ros_base``: this process starts the fake robot node
(``python -m sewb_drake.drivers.fake_robot``: it integrates the Twist into the base pose
and publishes the base odometry and the balls' motion capture), runs the SEWB controller
through the FCI station with ``base_source: ros`` for a few seconds, freezes the fake robot
(SIGSTOP: the base and obstacle topics go silent), thaws it, and closes the station
through its hardware handle. Case ``ros_ctrl_c``: ``sewb run --hardware`` on the same
scenario, interrupted (SIGINT) once the base moves. A probe subscriber records every
Twist on the wire.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from fci_client import SIM_ARM_Q, _closed_loop

ROOT = Path(__file__).resolve().parent.parent
EXP1 = ROOT / "diagrams" / "exp1_dynamic.yaml"
# Exp 1's balls and statics, the base at the origin, one target 1.4 m away; the odom frame
# off W so that the odometry has to be placed in W. 100 Hz and a 10-tick watchdog leave
# a margin for a loaded machine (as the case sewb).
OVERRIDES = (
    "{start: {x_range: [0, 0], y_range: [0, 0], yaw_range: [0, 0], arm_q: " + str(SIM_ARM_Q)
    + "}, "
    "task: {targets: [[1.2, 0.6, 0.8]], hold_last: true}, controller: {rate_hz: 100}, "
    "driver: !FciDriver {robot_ip: 127.0.0.1, realtime: ignore, base_source: ros, "
    "watchdog_missed_ticks: 10, ros: {base_source: odometry, "
    "odom_in_world: [0.5, -0.3, 0.4]}}}")


class TwistProbe:
    """Every Twist seen on ``topic``: (time.time(), v, omega)."""

    def __init__(self, topic: str):
        import rospy
        from geometry_msgs.msg import Twist

        self._lock = threading.Lock()
        self._rows: list[tuple[float, float, float]] = []
        self._sub = rospy.Subscriber(topic, Twist, self._on_twist, queue_size=100)

    def _on_twist(self, m) -> None:
        with self._lock:
            self._rows.append((time.time(), m.linear.x, m.angular.z))

    def rows(self) -> list:
        with self._lock:
            return list(self._rows)

    def connected(self) -> bool:
        return self._sub.get_num_connections() > 0

    def close(self) -> None:
        self._sub.unregister()


def _start_fake_robot(record: Path) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-m", "sewb_drake.drivers.fake_robot", str(EXP1), "--set", OVERRIDES,
         "--record", str(record)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL, text=True, cwd=ROOT)
    line = proc.stdout.readline()  # blocks until ready (or the process dies)
    if "fake_robot: ready" not in line:
        raise RuntimeError(f"fake robot did not start: {line}{proc.stdout.read()}")
    return proc


def _finish(proc: subprocess.Popen, record: Path) -> dict:
    proc.send_signal(signal.SIGCONT)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=120)
    if proc.returncode != 0:
        raise RuntimeError(f"fake robot failed ({proc.returncode}): {out}")
    with np.load(record) as r:
        return {k: r[k].tolist() for k in ("t", "q", "twist_t", "twist")}


def case_ros_base() -> dict:
    from sewb_drake.drivers.fci_station import fci_arm, fci_base
    from sewb_drake.drivers.handles import FciHandle
    from sewb_drake.drivers.ros_link import ensure_node
    from sewb_drake.scene.scenario import load_scenario

    scenario = load_scenario(EXP1, overrides=OVERRIDES)
    record = Path(tempfile.mkdtemp(prefix="fake-robot-")) / "record.npz"
    robot = _start_fake_robot(record)
    try:
        ensure_node(scenario.driver.ros.node_name)
        probe = TwistProbe(scenario.driver.ros.base_command_topic)
        simulator, station, _ = _closed_loop(scenario)  # waits for the odometry
        handle = FciHandle(station, scenario.driver, scenario.controller.rate_hz)
        context = station.GetMyContextFromRoot(simulator.get_context())
        ports = [station.GetOutputPort(n) for n in
                 ("mm.state_measured", "obstacles.measured", "fci.status")]
        arm = fci_arm(station)
        log = []  # time.time(), t, base pose (3), arm q (7), dq (7), dq_sent (7), obstacles (6),
        #           withheld ticks

        def advance(until: float) -> None:
            t = simulator.get_context().get_time()
            while t < until - 1e-9:
                t = min(t + 0.02, until)
                simulator.AdvanceTo(t)
                state, obstacles, status = (p.Eval(context) for p in ports)
                a = arm.state()
                log.append([time.time(), t, *state[:3], *a.q, *a.dq, *a.dq_sent, *obstacles,
                            status[6]])

        try:
            end = time.monotonic() + 30.0
            while not probe.connected() and time.monotonic() < end:
                time.sleep(0.01)
            simulator.Initialize()
            advance(4.0)
            robot.send_signal(signal.SIGSTOP)  # the base and mocap topics go silent
            frozen_at = time.time()
            advance(6.0)
            stale_arm = dict(status=int(arm.status()), dq=arm.state().dq.tolist())
            robot.send_signal(signal.SIGCONT)
            thawed_at = time.time()
            simulator.ResetStatistics()  # pace from here rather than catch up
            advance(7.5)
            metrics_before_close = handle.metrics()
        finally:
            handle.close()  # arm ramped to zero, motion finished; base: zero Twists
        closed_at = time.time()
        time.sleep(0.5)  # the last Twists reach the probe
        twists = probe.rows()
        probe.close()
        base_closed = fci_base(station).metrics()
    finally:
        truth = _finish(robot, record) if robot.poll() is None else {}
    return dict(log=log, frozen_at=frozen_at, thawed_at=thawed_at, closed_at=closed_at,
                stale_arm=stale_arm, twists=twists, truth=truth,
                metrics=metrics_before_close, base_closed=base_closed,
                arm_closed=int(arm.status()),
                target=scenario.task.targets[0][:2])


def case_ros_ctrl_c() -> dict:
    """``sewb run --hardware`` with ``base_source: ros``, interrupted by SIGINT once moving."""
    from sewb_drake.drivers.ros_link import ensure_node
    from sewb_drake.scene.scenario import load_scenario

    scenario = load_scenario(EXP1, overrides=OVERRIDES)
    tmp = Path(tempfile.mkdtemp(prefix="fci-ros-run-"))
    robot = _start_fake_robot(tmp / "record.npz")
    ensure_node("sewb_probe")
    probe = TwistProbe(scenario.driver.ros.base_command_topic)
    run = subprocess.Popen(
        [sys.executable, "-X", "faulthandler", "-m", "sewb_drake.app.cli", "run", str(EXP1),
         "--set", OVERRIDES, "--hardware", "--out", str(tmp / "run")], stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True, cwd=ROOT)
    try:
        end = time.monotonic() + 180.0
        while not any(v != 0.0 for _, v, _ in probe.rows()) and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(1.0)  # moving
        interrupted_at = time.time()
        run.send_signal(signal.SIGINT)
        try:
            output, _ = run.communicate(timeout=120)
        except subprocess.TimeoutExpired:  # where it is stuck: faulthandler's stacks
            run.send_signal(signal.SIGABRT)
            output, _ = run.communicate(timeout=30)
            raise AssertionError("sewb run --hardware did not end within 120 s of its "
                                 f"SIGINT; its output, every thread's stack last:\n"
                                 f"{output[-6000:]}") from None
        time.sleep(0.5)  # the last Twists reach the probe
        twists = probe.rows()
        probe.close()
    finally:
        if run.poll() is None:
            run.kill()
            run.wait(timeout=30)
        truth = _finish(robot, tmp / "record.npz")
    metrics = tmp / "run" / "metrics.json"
    return dict(returncode=run.returncode, output=output[-3000:], interrupted_at=interrupted_at,
                twists=twists, truth=truth,
                metrics=json.loads(metrics.read_text()) if metrics.exists() else None)


if __name__ == "__main__":
    cases = {"ros_base": case_ros_base, "ros_ctrl_c": case_ros_ctrl_c}
    result = cases[sys.argv[1]]()
    print("RESULT " + json.dumps(result))
