"""Mercury stepping in place on the real plant, for the estimator tests: the truth-state closed
loop (services.analysis.closed_loop, the paper's TVR planner and WBLC on ground truth) drives
the plant; a seeded SensorSuite on the same plant records what the robot's sensors read each
tick (the estimator runs beside the loop, not in it, so its errors cannot change the walk)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wblc_hil.firmware_sim.plant import GroundTruth
from wblc_hil.firmware_sim.sensors import SensorFrame, SensorSuite
from wblc_hil.services.analysis.closed_loop import ClosedLoop
from wblc_hil.services.config import RobotConfig


@dataclass
class SteppingTick:
    sensors: SensorFrame
    torque: np.ndarray  # SEA spring torques (the bridge's JointState.tau)
    truth: GroundTruth


def record_stepping(cfg: RobotConfig, duration: float, seed: int = 0) -> list[SteppingTick]:
    """Per control tick: the sensor readings, the spring torques and the truth at t_k (before
    the tick's command is applied, as the robot's sensors see it). Deterministic in `seed`
    (the sensors' noise; the plant and the controller are deterministic)."""
    loop = ClosedLoop(cfg)
    sensors = SensorSuite(loop.plant, cfg.sensors, seed=seed, period=loop.period)
    out = []
    for _ in range(round(duration / loop.period)):
        frame, gt = sensors.sample(), loop.plant.ground_truth()
        out.append(SteppingTick(frame, loop.plant.spring_torque().copy(), gt))
        loop.step()
        if loop.fell:
            raise RuntimeError(f"the truth-state loop fell at {loop.fall_time} s: {loop.fell}")
    return out
