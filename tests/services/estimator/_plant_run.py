"""The real plant (firmware_sim Plant + SensorSuite, seeded) held by its base support, joints
held by the boards' PD law, swayed by seeded sinusoidal pushes: sensor frames and ground truth
per control tick, for the estimator tests."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from wblc_hil.firmware_sim.plant import ForceWindow, GroundTruth, Plant
from wblc_hil.firmware_sim.sensors import SensorFrame, SensorSuite
from wblc_hil.services.config import RobotConfig


@dataclass
class Truth:
    """Ground truth in the estimator's output terms."""

    base_point: np.ndarray  # world
    base_point_velocity: np.ndarray  # world
    origin: np.ndarray
    origin_velocity: np.ndarray  # world
    rotation: np.ndarray  # base -> world
    angular_velocity: np.ndarray  # world


def truth_of(cfg: RobotConfig, gt: GroundTruth) -> Truth:
    x, y, z, w = gt.base_quat
    R = pin.Quaternion(w, x, y, z).toRotationMatrix()
    w_world = R @ gt.base_ang_vel
    r = R @ np.array(cfg.body.base.base_point)
    return Truth(gt.base_point, gt.base_lin_vel + np.cross(w_world, r), gt.base_pos,
                 gt.base_lin_vel, R, w_world)  # fmt: skip


class HeldPlant:
    """Step the plant one control tick at a time; `sway` N of push amplitude at the torso."""

    def __init__(self, cfg: RobotConfig, *, seed: int, duration: float, sway: float = 150.0):
        self.cfg = cfg
        self.period = 1.0 / cfg.wbc.rate_hz
        self.plant = Plant(cfg, seed=seed)
        self.sensors = SensorSuite(self.plant, cfg.sensors, seed=seed, period=self.period)
        self.plant.set_support(True)
        n = len(cfg.joint_names)
        gains = [cfg.actuator_of(j) for j in cfg.joint_names]
        kp, kd = np.array([a.kp for a in gains]), np.array([a.kd for a in gains])
        self.plant.set_motor_command(self.plant.joint_position(), np.zeros(n), kp, kd, np.zeros(n))
        rng = np.random.default_rng(seed)
        freq, phase = rng.uniform(0.7, 1.8, 3), rng.uniform(0, 2 * np.pi, 3)
        amp = sway * np.array([1.0, 0.7, 0.5])
        w = 0.01
        for t in np.arange(0.0, duration, w):
            f = amp * np.sin(2 * np.pi * freq * t + phase)
            self.plant.add_force(
                ForceWindow(cfg.body.base.name, f, float(t), w, point=np.array([0.0, 0, 0.3]))
            )

    def tick(self) -> tuple[SensorFrame, GroundTruth]:
        """This tick's sensor readings and the truth at the same instant; then step."""
        frame, gt = self.sensors.sample(), self.plant.ground_truth()
        self.plant.step(self.cfg.substeps)
        return frame, gt
