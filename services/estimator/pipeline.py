"""One estimator tick: encoders -> leg kinematics, switches -> contacts, IMU + MoCap ->
base filter, then the pinocchio (q, v) the controller uses (paper 6.3). No I/O."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.config import RobotConfig
from services.config.estimator import Estimator
from services.estimator.base import BaseEstimator, BaseState, MocapFrame
from services.estimator.contact import AnkleVelocityContactDetector, ContactDetector
from services.estimator.joints import (
    LegKinematics,
    build_configuration,
    joint_velocity_from_motor,
    transmission_ratios,
)
from services.robot.model import RobotModel


@dataclass(frozen=True)
class Estimate:
    base: BaseState
    joint_position: np.ndarray
    joint_velocity: np.ndarray
    q: np.ndarray
    v: np.ndarray


class StateEstimator:
    """The estimator service's math: everything per tick, in one call."""

    def __init__(
        self,
        cfg: RobotConfig,
        params: Estimator | None = None,
        *,
        robot: RobotModel | None = None,
        motor_velocity_is_joint_referred: bool = False,
    ):
        params = params or getattr(cfg, "estimator", None) or Estimator()
        self.cfg, self.params = cfg, params
        self.robot = robot or RobotModel(cfg, model_error=True)
        self.kinematics = LegKinematics(self.robot)
        self.base = BaseEstimator(cfg, params)
        # Plant/bridge may already report the motor rate divided by the ratio.
        ratios = transmission_ratios(cfg)
        self.ratios = np.ones_like(ratios) if motor_velocity_is_joint_referred else ratios
        if params.contact.method == "switch":
            self.contact: ContactDetector | AnkleVelocityContactDetector = (
                ContactDetector.from_config(cfg, params)
            )
        else:
            self.contact = AnkleVelocityContactDetector.from_config(cfg, params)

    def step(
        self,
        t: float,
        joint_position: np.ndarray,
        motor_velocity: np.ndarray,
        gyro: np.ndarray,
        accel: np.ndarray,
        contact_input: np.ndarray,
        mocap: MocapFrame | None = None,
    ) -> Estimate | None:
        """`contact_input`: switch readings (method 'switch') or ankle rates ('ankle_velocity').
        Returns None until the base filter has started (first full MoCap frame)."""
        qj = np.asarray(joint_position, dtype=float)
        vj = joint_velocity_from_motor(motor_velocity, self.ratios)
        contacts = self.contact.update(t, contact_input)
        base = self.base.update(t, gyro, accel, contacts, self.kinematics.foot_in_base(qj), mocap)
        if base is None:
            return None
        q, v = build_configuration(base, qj, vj)
        return Estimate(base=base, joint_position=qj, joint_velocity=vj, q=q, v=v)
