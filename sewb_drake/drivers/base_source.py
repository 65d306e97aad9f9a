"""The base and the obstacles where they do not come through the FCI: a base source.

:class:`BaseSource` is what the FCI station reads the base's pose and the obstacles
from and sends the base's (v, omega) to. ``fixed`` (:class:`FixedBase`: the base stands
at ``base_pose``, no obstacle is seen) is here; ``ros``
(:class:`~sewb_drake.drivers.ros_base.RosBaseSource`) reads them over ROS 1.
:func:`sewb_drake.drivers.fci_station.make_base_source` picks one from the config.

Units: SI (m, rad, s).
"""

import dataclasses as dc
import time
import typing

import numpy as np


@dc.dataclass(frozen=True)
class BaseReading:
    """What the base source knows at one instant."""

    pose: np.ndarray  # (x, y, phi) of the base in W [m, m, rad]
    velocity: np.ndarray  # (xdot, ydot, phidot) in W [m/s, m/s, rad/s]
    obstacles: np.ndarray  # (n, 3) sphere positions in W [m]; a NaN row is unseen
    stamp_s: float  # time.monotonic() when this was measured [s]


class BaseSource(typing.Protocol):
    """The base and the obstacles, from something other than the FCI (e.g. ROS).

    ``read`` must not block (it runs in the control tick); ``command`` sends the base's
    (v [m/s], omega [rad/s]) and must not block either. ``start`` is called with the
    first control tick, ``latch_stop`` from a SIGINT handler (zero from now on, no lock),
    ``close`` at the end (the base brought to zero, connections released); ``metrics``
    is the source's counters for metrics.json.
    """

    def read(self) -> BaseReading: ...

    def command(self, v: float, omega: float) -> None: ...

    def start(self) -> None: ...

    def latch_stop(self) -> None: ...

    def close(self) -> None: ...

    def metrics(self) -> dict: ...


class FixedBase:
    """A base that stands still at ``pose``; no obstacle is ever seen.

    ``command`` drops the base command and counts the ones that asked for motion
    (``dropped_commands``): with this source only the arm moves.
    """

    def __init__(self, *, pose: typing.Sequence[float], num_obstacles: int):
        self._pose = np.asarray(pose, dtype=float).copy()
        self._obstacles = np.full((num_obstacles, 3), np.nan)
        self.dropped_commands = 0

    def read(self) -> BaseReading:
        return BaseReading(pose=self._pose.copy(), velocity=np.zeros(3),
                           obstacles=self._obstacles.copy(), stamp_s=time.monotonic())

    def command(self, v: float, omega: float) -> None:
        if v != 0.0 or omega != 0.0:
            self.dropped_commands += 1

    def start(self) -> None:
        pass

    def latch_stop(self) -> None:
        pass

    def close(self) -> None:
        pass

    def metrics(self) -> dict:
        return {"source": "fixed", "dropped_commands": self.dropped_commands}
