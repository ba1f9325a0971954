"""Base state estimation (paper section 6.3): Kalman filter on MoCap, leg kinematics and IMU,
contact detection, joint state and the pinocchio configuration. Math only, no I/O."""

from wblc_hil.services.estimator.base import BaseEstimator, BaseState, MocapFrame
from wblc_hil.services.estimator.contact import AnkleVelocityContactDetector, ContactDetector
from wblc_hil.services.estimator.joints import (
    LegKinematics,
    build_configuration,
    joint_velocity_from_motor,
    motor_velocity_from_counts,
    transmission_ratios,
)
from wblc_hil.services.estimator.pipeline import Estimate, StateEstimator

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
