"""Joint state and the pinocchio configuration from the estimate (paper 6.3, section 3).

Joint positions come from the absolute joint encoders; joint velocities from the motor
quadrature encoders through the transmission ratio ("less noisy", paper Fig. 7). On a
series-elastic joint that is the motor-side rate, which differs from the link rate by the
spring's deflection rate; the paper accepts this. Abduction's angle-dependent ratio (a
lookup table on the real robot) is modelled as the constant gear ratio of the config.

Conventions (services.robot.model): q = [pos, quat xyzw, joints];
v = [linear velocity in the BASE frame, angular velocity in the base frame, joint rates].
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.estimator.base import BaseState
from wblc_hil.services.estimator.scalar import mat_t_vec
from wblc_hil.services.robot.model import RobotModel


def transmission_ratios(cfg: RobotConfig) -> np.ndarray:
    """Motor turns per joint turn, in cfg.joint_names order."""
    return np.array([cfg.actuator_of(j).gear_ratio for j in cfg.joint_names])


def motor_velocity_from_counts(
    delta_counts: np.ndarray, dt: float, counts_per_rev: int
) -> np.ndarray:
    """Motor shaft rate (rad/s) from quadrature count increments over dt."""
    if dt <= 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    return 2.0 * np.pi * np.asarray(delta_counts, dtype=float) / (counts_per_rev * dt)


def joint_velocity_from_motor(motor_velocity: np.ndarray, ratios: np.ndarray) -> np.ndarray:
    """Joint rate = motor shaft rate / transmission ratio (paper 6.3)."""
    w = np.asarray(motor_velocity, dtype=float)
    if w.shape != ratios.shape:
        raise ValueError(f"motor_velocity: expected shape {ratios.shape}, got {w.shape}")
    return w / ratios


def build_configuration(
    state: BaseState, joint_position: np.ndarray, joint_velocity: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """pinocchio (q, v) of the estimated base and the measured joints."""
    qj = np.asarray(joint_position, dtype=float)
    vj = np.asarray(joint_velocity, dtype=float)
    if qj.ndim != 1:
        raise ValueError(f"joint_position: expected a 1-D array, got shape {qj.shape}")
    if vj.shape != qj.shape:
        raise ValueError(f"joint_velocity: expected shape {qj.shape}, got {vj.shape}")
    return configuration_lists(state, qj.tolist(), vj.tolist())


def configuration_lists(state: BaseState, qj: list, vj: list) -> tuple[np.ndarray, np.ndarray]:
    """`build_configuration` from joint lists: one array each for q and v (the tick's cost is
    numpy calls, not arithmetic)."""
    R9 = state.rotation.ravel().tolist()
    q = np.array(state.position.tolist() + state.quat_xyzw.tolist() + qj)
    v_body = mat_t_vec(R9, state.velocity.tolist())
    v = np.array([*v_body, *state.angular_velocity.tolist(), *vj])
    return q, v


class LegKinematics:
    """Contact points of the feet in the base frame from the joint encoders (control model)."""

    def __init__(self, robot: RobotModel):
        self.robot = robot
        self.model = robot.model
        self.data = self.model.createData()  # own data: never clobbers the controller's
        self.frames = list(robot.contact_frames)
        self._q = pin.neutral(self.model)  # base at the origin, identity orientation
        self._qi = robot.q_index

    def foot_in_base(self, joint_position: np.ndarray) -> np.ndarray:
        """(n_sides, 3) contact points in the base frame, cfg.sides order."""
        qj = np.asarray(joint_position, dtype=float)
        if qj.shape != (len(self._qi),):
            raise ValueError(f"joint_position: expected shape ({len(self._qi)},), got {qj.shape}")
        if not np.all(np.isfinite(qj)):
            return np.full((len(self.frames), 3), np.nan)  # the filter rejects and counts it
        return np.array(self.foot_in_base_list(qj.tolist()))

    def foot_in_base_list(self, qj: list) -> list[list[float]]:
        """`foot_in_base` for a list of finite joint positions."""
        self._q[self._qi] = qj
        m, d = self.model, self.data
        pin.forwardKinematics(m, d, self._q)
        return [pin.updateFramePlacement(m, d, f).translation.tolist() for f in self.frames]
