"""Base state estimation (paper section 6.3): Kalman filter on MoCap, leg kinematics and IMU,
contact detection, joint state and the pinocchio configuration. Math only, no I/O."""

from services.estimator.base import BaseEstimator, BaseState, MocapFrame
from services.estimator.contact import AnkleVelocityContactDetector, ContactDetector
from services.estimator.joints import (
    LegKinematics,
    build_configuration,
    joint_velocity_from_motor,
    motor_velocity_from_counts,
    transmission_ratios,
)
from services.estimator.pipeline import Estimate, StateEstimator

__all__ = [
    "AnkleVelocityContactDetector",
    "BaseEstimator",
    "BaseState",
    "ContactDetector",
    "Estimate",
    "LegKinematics",
    "MocapFrame",
    "StateEstimator",
    "build_configuration",
    "joint_velocity_from_motor",
    "motor_velocity_from_counts",
    "transmission_ratios",
]
