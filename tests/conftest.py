"""Shared fixtures: the robot's world model (no obstacles) and its kinematics evaluator."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from sewb_drake.model.kinematics import KinematicsEvaluator
from sewb_drake.model.robot import ARM_Q_LOWER, ARM_Q_UPPER, NQ
from sewb_drake.model.world_model import WorldModel
from sewb_drake.scene.scenario import RobotConfig


@pytest.fixture(scope="session")
def robot_world() -> WorldModel:
    """The mobile Panda alone (no obstacles), finalized."""
    return WorldModel(robot=RobotConfig(), spheres=[], statics=[], with_predicted=False)


@pytest.fixture(scope="session")
def kin_eval(robot_world) -> KinematicsEvaluator:
    return KinematicsEvaluator(robot_world.plant, robot_world.robot_instance,
                               robot_world.ee_frame)


def _random_q(rng: np.random.Generator, margin: float = 0.1) -> np.ndarray:
    q = np.empty(NQ)
    q[:2] = rng.uniform(-2.0, 2.0, 2)
    q[2] = rng.uniform(-np.pi, np.pi)
    q[3:] = rng.uniform(ARM_Q_LOWER + margin, ARM_Q_UPPER - margin)
    return q


@pytest.fixture(scope="session")
def random_q():
    """``random_q(rng, margin=0.1)``: robot positions (10), base near the origin, joints
    strictly inside their limits (by ``margin`` [rad])."""
    return _random_q


@pytest.fixture(autouse=True)
def _restore_root_logger():
    """main() replaces the root logger's handlers (and opens run.log): undo it afterwards."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    for h in root.handlers:
        if h not in handlers:
            h.close()
    root.handlers[:] = handlers
    root.setLevel(level)
