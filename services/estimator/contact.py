"""Contact detection (paper 6.1: Mercury's limit switches on the passive ankles end a swing
early; DRACO on hardware detects touchdown from the ankle joint velocity).

Mercury's switch sits at the front of its line foot, so a foot that lands heel-first on the edge
of a step carries the robot's weight with the switch open. `LegForceEstimator` gives the normal
force the leg's series-elastic torques imply, and a force above a threshold also counts as
contact (estimator.contact.force_threshold_n).

Contacts are reported per side in `cfg.sides` order.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.config.estimator import Estimator
from wblc_hil.services.robot.model import RobotModel


class ContactDetector:
    """Debounced contact switches: a switch must read closed `close_s` before contact is
    reported, and open `open_s` before lift-off is."""

    def __init__(self, n: int, close_s: float, open_s: float, initial: bool = True):
        if close_s < 0 or open_s < 0:
            raise ValueError(f"debounce times must be >= 0, got close {close_s}, open {open_s}")
        self.n, self.close_s, self.open_s = n, close_s, open_s
        self.state = np.full(n, initial, dtype=bool)
        self._since = np.full(n, np.nan)  # time the raw reading started to disagree
        self.rejected = 0

    @classmethod
    def from_config(cls, cfg: RobotConfig, params: Estimator | None = None) -> ContactDetector:
        params = params or cfg.estimator
        return cls(
            len(cfg.sides), cfg.sensors.contact_switch.debounce_s, params.contact.release_debounce_s
        )

    def update(self, t: float, closed, loaded: np.ndarray | None = None) -> np.ndarray:
        """Feed the raw switch readings at time t (and, optionally, per side whether the leg
        carries load, LegForceEstimator: closed or loaded counts as closed); returns the
        debounced contact states."""
        raw = np.asarray(closed)
        if raw.shape != (self.n,):
            raise ValueError(f"switches: expected shape ({self.n},), got {raw.shape}")
        if raw.dtype != bool:
            if not np.all(np.isin(raw, (0, 1))):
                self.rejected += 1  # not a switch reading: keep the last states
                return self.state.copy()
            raw = raw.astype(bool)
        if loaded is not None:
            raw = raw | np.asarray(loaded, dtype=bool)
        for i in range(self.n):
            if raw[i] == self.state[i]:
                self._since[i] = np.nan
                continue
            if np.isnan(self._since[i]):
                self._since[i] = t
            hold = self.close_s if raw[i] else self.open_s
            if t - self._since[i] >= hold:
                self.state[i] = raw[i]
                self._since[i] = np.nan
        return self.state.copy()


class AnkleVelocityContactDetector:
    """Touchdown from the ankle joint rate (DRACO hardware): after a swing starts (`arm`) and a
    blind time has passed, |ankle rate| >= threshold for `debounce_s` latches contact, which
    holds until the next `arm` (the planner's swing start)."""

    def __init__(
        self, n: int, threshold: float, blind_s: float, debounce_s: float, initial: bool = True
    ):
        if threshold <= 0:
            raise ValueError(f"ankle_velocity_threshold must be > 0, got {threshold}")
        self.n, self.threshold, self.blind_s, self.debounce_s = n, threshold, blind_s, debounce_s
        self.state = np.full(n, initial, dtype=bool)
        self._armed_t = np.full(n, np.nan)
        self._above = np.full(n, np.nan)
        self.rejected = 0

    @classmethod
    def from_config(
        cls, cfg: RobotConfig, params: Estimator | None = None
    ) -> AnkleVelocityContactDetector:
        c = (params or cfg.estimator).contact
        return cls(len(cfg.sides), c.ankle_velocity_threshold, c.ankle_blind_s, c.ankle_debounce_s)

    def arm(self, side: int, t: float) -> None:
        """A swing started on `side`: contact is off until the next impact."""
        self.state[side] = False
        self._armed_t[side] = t
        self._above[side] = np.nan

    def update(self, t: float, ankle_velocity) -> np.ndarray:
        qd = np.asarray(ankle_velocity, dtype=float)
        if qd.shape != (self.n,):
            raise ValueError(f"ankle_velocity: expected shape ({self.n},), got {qd.shape}")
        for i in range(self.n):
            if self.state[i] or t - self._armed_t[i] < self.blind_s:
                continue
            if not np.isfinite(qd[i]):
                self.rejected += 1
                continue
            if abs(qd[i]) < self.threshold:
                self._above[i] = np.nan
                continue
            if np.isnan(self._above[i]):
                self._above[i] = t
            if t - self._above[i] >= self.debounce_s:
                self.state[i] = True
        return self.state.copy()


class LegForceEstimator:
    """Contact force at each foot from the leg's measured joint torques, quasi-static.

    The leg's rows of M v' + h = S^T tau + J_c^T F (tau: the SEA spring torques, link side)
    without the inertial terms give J_leg^T F = g_leg - tau_leg, with g the generalized gravity
    at the estimated base orientation. Solved in the least-squares sense per leg (Mercury's
    3-joint legs: exactly). The swing leg's own dynamics leave tens of N of error (Mercury:
    p99 ~35 N in swing against hundreds of N of stance load), so this is a contact test, not a
    force sensor.
    """

    def __init__(self, robot: RobotModel):
        self.model = robot.model
        self.data = self.model.createData()  # own data: never clobbers the controller's
        self.frames = list(robot.contact_frames)
        self._q = pin.neutral(self.model)
        self._qi = robot.q_index
        names = robot.joint_names
        self.legs = [
            np.array([i for i, n in enumerate(names) if n.startswith(f"{s}_")])
            for s in robot.cfg.sides
        ]
        self._vi = [robot.v_index[leg] for leg in self.legs]

    def forces(
        self, rotation: np.ndarray, joint_position: np.ndarray, joint_torque: np.ndarray
    ) -> np.ndarray:
        """(n_sides, 3) force of the ground on each foot, world-aligned; a leg with a
        non-finite joint reading gets NaN."""
        qj = np.asarray(joint_position, dtype=float)
        tau = np.asarray(joint_torque, dtype=float)
        n = len(self._qi)
        if qj.shape != (n,) or tau.shape != (n,):
            raise ValueError(
                f"expected {n} joint positions and torques, got {qj.shape}, {tau.shape}"
            )
        out = np.full((len(self.frames), 3), np.nan)
        finite = np.isfinite(qj) & np.isfinite(tau)
        if not np.isfinite(rotation).all():
            return out
        self._q[3:7] = pin.Quaternion(np.asarray(rotation, dtype=float)).coeffs()
        self._q[self._qi] = np.where(finite, qj, 0.0)
        m, d = self.model, self.data
        g = pin.computeGeneralizedGravity(m, d, self._q)
        pin.computeJointJacobians(m, d, self._q)
        pin.updateFramePlacements(m, d)
        for s, (leg, vi) in enumerate(zip(self.legs, self._vi, strict=True)):
            if not finite[leg].all():
                continue
            Jt = pin.getFrameJacobian(m, d, self.frames[s], pin.LOCAL_WORLD_ALIGNED)[:3, vi].T
            rhs = g[vi] - tau[leg]
            # a 3-joint leg (Mercury) is square: solve; longer legs (DRACO): least squares
            out[s] = (
                np.linalg.solve(Jt, rhs)
                if Jt.shape == (3, 3)
                else np.linalg.lstsq(Jt, rhs, rcond=None)[0]
            )
        return out


class LegLoadContact:
    """estimator.contact.force_threshold_n: per side, the leg's SEA torques have implied a
    normal force above the threshold for the hold time (LegForceEstimator + LoadDetector).
    One object for the estimator pipeline and the truth-state closed loop."""

    def __init__(self, robot: RobotModel, threshold_n: float, hold_s: float):
        self.estimator = LegForceEstimator(robot)
        self.detector = LoadDetector(len(robot.cfg.sides), threshold_n, hold_s)

    @classmethod
    def from_config(
        cls, cfg: RobotConfig, robot: RobotModel, params: Estimator | None = None
    ) -> LegLoadContact | None:
        """None when the config asks for switches only."""
        c = (params or cfg.estimator).contact
        return (
            None if c.force_threshold_n is None else cls(robot, c.force_threshold_n, c.force_hold_s)
        )

    def update(
        self, t: float, rotation: np.ndarray, joint_position: np.ndarray, joint_torque: np.ndarray
    ) -> np.ndarray:
        """Loaded flags at time t (NaN torques or joints: not loaded, and the hold restarts)."""
        fz = self.estimator.forces(rotation, joint_position, joint_torque)[:, 2]
        return self.detector.update(t, fz)


class LoadDetector:
    """Per side: the leg has carried more than `threshold_n` of normal force (LegForceEstimator)
    for `hold_s` without a break. The hold is what keeps a swing leg out: its own oscillation
    through the series-elastic joints reads as up to ~130 N for up to ~9 ms (Mercury stepping
    in place), while a landed foot carries its load for the whole stance."""

    def __init__(self, n: int, threshold_n: float, hold_s: float):
        if threshold_n <= 0 or hold_s < 0:
            raise ValueError(f"need threshold > 0 and hold >= 0, got {threshold_n}, {hold_s}")
        self.threshold, self.hold = float(threshold_n), float(hold_s)
        self._since = np.full(n, np.nan)  # start of the current run above the threshold

    def update(self, t: float, normal_force: np.ndarray) -> np.ndarray:
        """Feed the per-side normal forces at time t (NaN: no reading, breaks a run)."""
        above = np.nan_to_num(np.asarray(normal_force, dtype=float), nan=-np.inf) > self.threshold
        self._since[~above] = np.nan
        start = above & np.isnan(self._since)
        self._since[start] = t
        return above & (t - np.nan_to_num(self._since, nan=np.inf) >= self.hold - 1e-12)
