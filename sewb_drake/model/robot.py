"""The mobile manipulator: model loading, input map N(phi), and limits.

Notation: q in R^10 = (x, y, phi, q_1..q_7): base pose in W through a planar joint, then
the Panda's joints [m, m, rad, rad...]. u in R^9 = (v, omega, qdot_1..qdot_7): forward
speed [m/s], yaw rate [rad/s], arm joint velocities [rad/s]. qdot = N(phi) u with
N = blockdiag([[cos phi, 0], [sin phi, 0], [0, 1]], I_7).
"""

from __future__ import annotations

import dataclasses as dc
import math
from pathlib import Path

import numba
import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

from sewb_drake.errors import ScenarioError
from sewb_drake.scene.scenario import RobotConfig, project_root

NQ = 10  # robot positions
NU = 9  # robot inputs
ARM_Q_LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
ARM_Q_UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
ARM_V_LIMIT = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
EE_FRAME = "panda_tcp"
# The arm's reach from its shoulder (the frame of the second joint's axis): Franka's
# datasheet gives the Panda's maximum reach as 855 mm.
SHOULDER_FRAME = "panda_link2"
ARM_REACH_M = 0.855
BASE_BODY = "base_link"


@dc.dataclass(frozen=True)
class RobotLimits:
    """Box limits on u (9) and on the arm joints (7)."""

    u_max: np.ndarray  # |u_i| <= u_max_i [m/s, rad/s]
    q_lower: np.ndarray  # arm joint lower limits [rad]
    q_upper: np.ndarray  # arm joint upper limits [rad]

    @staticmethod
    def from_config(config: RobotConfig) -> RobotLimits:
        u_max = np.concatenate([[config.base_v_max, config.base_omega_max],
                                ARM_V_LIMIT * config.arm_velocity_scale])
        return RobotLimits(u_max=u_max, q_lower=ARM_Q_LOWER.copy(), q_upper=ARM_Q_UPPER.copy())


def model_path(config: RobotConfig) -> Path:
    path = Path(config.model)
    if not path.is_absolute():
        path = project_root() / path
    if not path.exists():
        raise ScenarioError(f"robot.model = {config.model!r}: no such file ({path})")
    return path


def add_robot(plant: MultibodyPlant, config: RobotConfig) -> ModelInstanceIndex:
    """Adds the mobile manipulator to ``plant`` (not finalized); its q come first."""
    (instance,) = Parser(plant).AddModels(str(model_path(config)))
    return instance


def input_map(phi: float, out: np.ndarray | None = None) -> np.ndarray:
    """N(phi) (10 x 9): qdot = N u. Writes into ``out`` when given (no allocation)."""
    if out is None:
        out = np.zeros((NQ, NU))
        out[3:, 2:] = np.eye(7)
    out[0, 0] = np.cos(phi)
    out[1, 0] = np.sin(phi)
    out[2, 1] = 1.0
    return out


def integrate(q: np.ndarray, u: np.ndarray, dt: float, limits: RobotLimits) -> np.ndarray:
    """q after dt [s] of constant u: exact unicycle arc for the base, joints stopped at limits."""
    out = np.empty(NQ)
    integrate_into(np.asarray(q, float), np.asarray(u, float), float(dt), limits.q_lower,
                   limits.q_upper, out)
    return out


@numba.njit(cache=True)
def arc_step(x: float, y: float, phi: float, v: float, w: float,
             dt: float) -> tuple[float, float, float]:
    """The base's pose (x, y, phi) after dt [s] at constant (v [m/s], omega [rad/s]): the
    arc (x, y) += v / omega (sin(phi + omega dt) - sin phi, -(cos(phi + omega dt) -
    cos phi)), the straight line for |omega| <= 1e-9 rad/s."""
    if abs(w) > 1e-9:
        x += v / w * (math.sin(phi + w * dt) - math.sin(phi))
        y -= v / w * (math.cos(phi + w * dt) - math.cos(phi))
    else:
        x += v * dt * math.cos(phi)
        y += v * dt * math.sin(phi)
    return x, y, phi + w * dt


@numba.njit(cache=True)
def integrate_into(q: np.ndarray, u: np.ndarray, dt: float, q_lower: np.ndarray,
                   q_upper: np.ndarray, out: np.ndarray) -> None:
    """:func:`integrate` written into ``out`` (10; not ``q``). The base moves on the arc of
    constant (v, omega) (:func:`arc_step`); each joint q_i + qdot_i dt is clipped to
    [q_lower, q_upper] (a NaN stays NaN)."""
    out[0], out[1], out[2] = arc_step(q[0], q[1], q[2], u[0], u[1], dt)
    for i in range(3, NQ):
        a = q[i] + u[i - 1] * dt
        if a < q_lower[i - 3]:
            a = q_lower[i - 3]
        if a > q_upper[i - 3]:
            a = q_upper[i - 3]
        out[i] = a
