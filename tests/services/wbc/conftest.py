"""Fixtures of the WBLC tests: one control model per session, seeded random states."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.robot.model import RobotModel


@pytest.fixture(scope="session")
def robot(mercury: RobotConfig) -> RobotModel:
    return RobotModel(mercury)


def random_state(robot: RobotModel, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random base pose, joints inside their limits, random velocity."""
    m = robot.model
    q = pin.neutral(m)
    q[:3] = rng.uniform(-1, 1, 3)
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    lo, hi = m.lowerPositionLimit[7:], m.upperPositionLimit[7:]
    q[7:] = rng.uniform(lo, hi)
    v = rng.normal(size=robot.nv)
    return q, v
