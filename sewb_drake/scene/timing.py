"""A station's timing: the lags of its drives and the latencies of its commands and
measurements, as the controller plans with them (control/drive_plan.py).

The realistic sim robot has them (``!SimDriver``'s ``drives``, which adds the limits), and
so do the hardware drivers (``timing:`` of ``!RosDriver`` and ``!FciDriver``): set them to
what your station measures. The defaults are a typical set-up; docs/scenarios.md ("The sim
robot") gives each one's source.
"""

import dataclasses as dc
import math

from sewb_drake.errors import ScenarioError

# the fields, and the (latency, jitter) pairs whose sum is the longest delay of each
LAGS = ("base_lag_s", "arm_lag_s")
DELAYS = (("base_command_latency_s", None), ("arm_command_latency_s", None),
          ("base_state_latency_s", "base_state_jitter_s"),
          ("arm_state_latency_s", "arm_state_jitter_s"), ("mocap_latency_s", "mocap_jitter_s"))


@dc.dataclass
class StationTiming:
    """Lags and latencies [s]: a command waits ``*_command_latency_s``, then the drive
    follows it through a first-order lag of time constant ``*_lag_s``; the robot's state
    reaches the controller ``*_state_latency_s`` plus up to ``*_state_jitter_s`` (uniform)
    late, the obstacles ``mocap_latency_s`` plus up to ``mocap_jitter_s``."""

    base_lag_s: float = 0.05  # the wheels' velocity loop, first order [s]
    arm_lag_s: float = 0.005  # the joints' velocity loop under Franka's controller [s]
    base_command_latency_s: float = 0.01  # cmd_vel to the wheels (ROS 1 over a network) [s]
    arm_command_latency_s: float = 0.002  # the FCI: a command is sent at the next 1 kHz cycle [s]
    base_state_latency_s: float = 0.01  # odometry's age when it reaches the controller [s]
    base_state_jitter_s: float = 0.01  # ... plus up to this (a 100 Hz odometry's sampling) [s]
    arm_state_latency_s: float = 0.001  # the FCI's joint state: one cycle [s]
    arm_state_jitter_s: float = 0.0  # [s]
    mocap_latency_s: float = 0.006  # camera exposure to the controller (Qualisys: 6-7 ms) [s]
    mocap_jitter_s: float = 0.002  # [s]

    def timing(self) -> "StationTiming":
        """These fields alone (of a Drives too)."""
        return StationTiming(**{f.name: getattr(self, f.name)
                                for f in dc.fields(StationTiming)})


def validate_timing(t: StationTiming, where: str, predictor_horizon_s: float) -> None:
    """Every lag and latency finite and >= 0; no latency, with its jitter, longer than the
    predictor's horizon (the controller predicts over both)."""
    for f in dc.fields(StationTiming):
        value = getattr(t, f.name)
        real = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not (real and math.isfinite(value) and value >= 0):
            raise ScenarioError(f"{where}.{f.name} = {value!r}: expected a finite number "
                                ">= 0 [s]")
    for latency, jitter in DELAYS:
        total = getattr(t, latency) + (getattr(t, jitter) if jitter else 0.0)
        if total > predictor_horizon_s:
            named = f"{where}.{latency}" + (f" + {jitter}" if jitter else "")
            raise ScenarioError(f"{named} = {total!r} s: expected at most the predictor's "
                                f"horizon, predictor.horizon_s = {predictor_horizon_s!r} s")
