"""One estimator tick: encoders -> leg kinematics, switches -> contacts, IMU + MoCap ->
base filter, then the pinocchio (q, v) the controller uses (paper 6.3). No I/O.

Bad joint input never reaches (q, v) or the filter: a NaN joint position or rate holds that
joint's last valid value (counted `joint_nan` / `joint_velocity_nan`), and a leg with a NaN or
stale joint (`joint_fresh` False: the bridge re-reports the last reply) gives no kinematic
measurement that tick (counted `joint_stale`) and q keeps its last fresh value.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.config.estimator import Estimator
from wblc_hil.services.estimator.base import BaseEstimator, BaseState, MocapFrame
from wblc_hil.services.estimator.contact import (
    AnkleVelocityContactDetector,
    ContactDetector,
    LegLoadContact,
)
from wblc_hil.services.estimator.joints import (
    LegKinematics,
    build_configuration,
    joint_velocity_from_motor,
    transmission_ratios,
)
from wblc_hil.services.robot.model import RobotModel


@dataclass(frozen=True)
class Estimate:
    base: BaseState
    joint_position: np.ndarray
    joint_velocity: np.ndarray
    q: np.ndarray  # pinocchio configuration [origin, quat xyzw, joints]
    v: np.ndarray  # pinocchio velocity [origin lin. vel. (base frame), omega (base), joint rates]
    foot_positions: np.ndarray  # (n_sides, 3) contact points, world: leg kinematics at the estimate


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
        params = params or cfg.estimator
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
        self.leg_load = LegLoadContact.from_config(cfg, self.robot, params)
        self._rotation = np.eye(3)  # for the leg forces: the last estimate's (upright at start)
        n = len(cfg.joint_names)
        # side_of[s, j]: joint j belongs to the leg of side s (joint names are "<side>_...")
        self.side_of = np.array(
            [[j.startswith(f"{s}_") for j in cfg.joint_names] for s in cfg.sides], dtype=bool
        )
        self._qj = np.full(n, np.nan)  # last valid joint positions
        self._vj = np.zeros(n)  # last valid joint rates
        self._rejected: Counter[str] = Counter()

    @property
    def rejected(self) -> Counter[str]:
        """Every input rejected so far, by reason (filter, contacts and joints)."""
        out = self._rejected + self.base.rejected
        if self.contact.rejected:
            out["contact_input"] = self.contact.rejected
        return out

    def _joints(self, joint_position, motor_velocity, joint_fresh) -> np.ndarray:
        """Update the held joint state; return the per-joint 'usable as new' mask."""
        n = len(self._qj)
        qj = np.asarray(joint_position, dtype=float)
        if qj.shape != (n,):
            raise ValueError(f"joint_position: expected shape ({n},), got {qj.shape}")
        vj = joint_velocity_from_motor(motor_velocity, self.ratios)
        ok_q, ok_v = np.isfinite(qj), np.isfinite(vj)
        if not ok_q.all():
            self._rejected["joint_nan"] += int(n - ok_q.sum())
        if not ok_v.all():
            self._rejected["joint_velocity_nan"] += int(n - ok_v.sum())
        usable = ok_q
        if joint_fresh is not None:
            fresh = np.asarray(joint_fresh, dtype=bool)
            if fresh.shape != (n,):
                raise ValueError(f"joint_fresh: expected shape ({n},), got {fresh.shape}")
            self._rejected["joint_stale"] += int(n - fresh.sum())
            usable, ok_v = usable & fresh, ok_v & fresh
        self._qj[usable] = qj[usable]
        self._vj[ok_v] = vj[ok_v]
        return usable

    def _loaded(self, t: float, joint_torque, usable: np.ndarray) -> np.ndarray:
        """Per side: the leg carries load (LegLoadContact). A leg with a stale or non-finite
        joint reading says nothing that tick (counted `joint_torque_nan`)."""
        tau = np.asarray(joint_torque, dtype=float)
        if tau.shape != self._qj.shape:
            raise ValueError(f"joint_torque: expected shape {self._qj.shape}, got {tau.shape}")
        ok = usable & np.isfinite(tau)
        if not ok.all():
            self._rejected["joint_torque_nan"] += int((~np.isfinite(tau)).sum())
        tau = np.where(ok, tau, np.nan)
        return self.leg_load.update(t, self._rotation, self._qj, tau)

    def step(
        self,
        t: float,
        joint_position: np.ndarray,
        motor_velocity: np.ndarray,
        gyro: np.ndarray,
        accel: np.ndarray,
        contact_input: np.ndarray,
        mocap: MocapFrame | None = None,
        joint_fresh: np.ndarray | None = None,
        joint_torque: np.ndarray | None = None,
    ) -> Estimate | None:
        """`contact_input`: switch readings (method 'switch') or ankle rates ('ankle_velocity');
        `joint_fresh`: per joint, read this tick (None: all fresh); `joint_torque`: the SEA
        spring torques, for the force test that backs up the switches (None: switches only).
        Returns None until the base filter has started (first MoCap frame with 3 LEDs) and
        every joint has read once."""
        usable = self._joints(joint_position, motor_velocity, joint_fresh)
        if self.leg_load is not None and joint_torque is not None:
            loaded = self._loaded(t, joint_torque, usable)
            contacts = self.contact.update(t, contact_input, loaded=loaded)
        else:
            contacts = self.contact.update(t, contact_input)
        feet = self.kinematics.foot_in_base(self._qj)  # NaN while a joint never read
        kin_feet = feet.copy()  # last usable joints: the planner's foot positions
        feet[(self.side_of & ~usable).any(axis=1)] = np.nan  # no new measurement from that leg
        base = self.base.update(t, gyro, accel, contacts, feet, mocap)
        if base is None or not np.isfinite(self._qj).all():
            return None
        self._rotation = base.rotation
        q, v = build_configuration(base, self._qj.copy(), self._vj.copy())
        feet_world = base.position + kin_feet @ base.rotation.T
        return Estimate(
            base=base,
            joint_position=q[7:],
            joint_velocity=v[6:],
            q=q,
            v=v,
            foot_positions=feet_world,
        )
