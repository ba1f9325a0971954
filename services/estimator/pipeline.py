"""One estimator tick: encoders -> leg kinematics, switches -> contacts, IMU + MoCap ->
base filter, then the pinocchio (q, v) the controller uses (paper 6.3). No I/O.

Bad joint input never reaches (q, v) or the filter: a NaN joint position or rate holds that
joint's last valid value (counted `joint_nan` / `joint_velocity_nan`), and a leg with a NaN or
stale joint (`joint_fresh` False: the bridge re-reports the last reply) gives no kinematic
measurement that tick (counted `joint_stale`) and q keeps its last fresh value.
"""

from __future__ import annotations

import math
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
from wblc_hil.services.estimator.joints import LegKinematics, transmission_ratios
from wblc_hil.services.estimator.scalar import all_finite, mat_t_vec, mat_vec, quat_xyzw
from wblc_hil.services.estimator.state import StateValues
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
        self._ratios = self.ratios.tolist()
        self._unit_ratios = all(r == 1.0 for r in self._ratios)
        if params.contact.method == "switch":
            self.contact: ContactDetector | AnkleVelocityContactDetector = (
                ContactDetector.from_config(cfg, params)
            )
        else:
            self.contact = AnkleVelocityContactDetector.from_config(cfg, params)
        self.leg_load = LegLoadContact.from_config(cfg, self.robot, params)
        # for the leg forces: the last estimate's orientation (upright at start), its quaternion
        self._rotation = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        self._quat = (0.0, 0.0, 0.0, 1.0)
        n = len(cfg.joint_names)
        self.n_joints = n
        # side_of[s, j]: joint j belongs to the leg of side s (joint names are "<side>_...")
        self.side_of = np.array(
            [[j.startswith(f"{s}_") for j in cfg.joint_names] for s in cfg.sides], dtype=bool
        )
        self._side_joints = [tuple(np.flatnonzero(row).tolist()) for row in self.side_of]
        self._qj = [math.nan] * n  # last valid joint positions
        self._vj = [0.0] * n  # last valid joint rates
        self._usable_all = [True] * n  # (read only: the mask of a tick with every joint usable)
        self._all_usable = True
        self._rejected: Counter[str] = Counter()

    @property
    def rejected(self) -> Counter[str]:
        """Every input rejected so far, by reason (filter, contacts and joints)."""
        out = self._rejected + self.base.rejected
        if self.contact.rejected:
            out["contact_input"] = self.contact.rejected
        return out

    @property
    def recovered(self) -> Counter[str]:
        """Resets by the innovation gate's recovery so far, by kind ('mocap', 'leg';
        services.estimator.gate)."""
        return Counter(self.base.recovered)

    def _joints(self, q: list, w: list, fresh: list | None) -> list[bool]:
        """Update the held joint state from the joint positions and motor rates (lists);
        return the per-joint 'usable as new' mask (and set `_all_usable`)."""
        n = self.n_joints
        if self._unit_ratios:  # already joint-referred: a / 1.0 is a
            vj = w
        else:
            vj = [a / r for a, r in zip(w, self._ratios, strict=True)]  # paper 6.3
        if (fresh is None or all(fresh)) and all_finite(q) and all_finite(vj):
            self._qj[:] = q  # the usual tick: everything read and finite
            self._vj[:] = vj
            self._all_usable = True
            return self._usable_all
        ok_q = [math.isfinite(a) for a in q]
        ok_v = [math.isfinite(a) for a in vj]
        if not all(ok_q):
            self._rejected["joint_nan"] += ok_q.count(False)
        if not all(ok_v):
            self._rejected["joint_velocity_nan"] += ok_v.count(False)
        usable = ok_q
        if fresh is not None and not all(fresh):
            self._rejected["joint_stale"] += fresh.count(False)
            usable = [a and b for a, b in zip(usable, fresh, strict=True)]
            ok_v = [a and b for a, b in zip(ok_v, fresh, strict=True)]
        held_q, held_v = self._qj, self._vj
        for i in range(n):
            if usable[i]:
                held_q[i] = q[i]
            if ok_v[i]:
                held_v[i] = vj[i]
        self._all_usable = all(usable)
        return usable

    def _loaded(self, t: float, tau: list, usable: list[bool]):
        """Per side: the leg carries load (LegLoadContact). A leg with a stale or non-finite
        joint reading says nothing that tick (counted `joint_torque_nan`). Also returns the
        feet in the base frame from the same pinocchio pass (None if it could not give them)."""
        tau_ok = all_finite(tau)
        if not tau_ok:
            self._rejected["joint_torque_nan"] += sum(not math.isfinite(a) for a in tau)
        if not self._all_usable:
            tau = [a if u else math.nan for a, u in zip(tau, usable, strict=True)]
        if not all_finite(self._rotation):
            return self.leg_load.detector.update_list(t, [math.nan] * len(self._side_joints)), None
        # every joint usable: the held joints are this tick's, all finite
        finite = tau_ok and self._all_usable
        loaded = self.leg_load.update_lists(t, self._rotation, self._qj, tau, self._quat, finite)
        return loaded, self.leg_load.estimator.foot_in_base()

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
        every joint has read once. Every input is checked before anything changes."""
        n = self.n_joints
        if gyro is not None and accel is not None:
            gyro = tuple(_vec("gyro", gyro, 3))
            accel = tuple(_vec("accel", accel, 3))
        else:
            gyro = accel = None
        q = _vec("joint_position", joint_position, n)
        w = _vec("motor_velocity", motor_velocity, n)
        fresh = None
        if joint_fresh is not None:
            f = np.asarray(joint_fresh, dtype=bool)
            if f.shape != (n,):
                raise ValueError(f"joint_fresh: expected shape ({n},), got {f.shape}")
            fresh = f.tolist()
        # (torques without the force test are not used, nor checked)
        use_tau = joint_torque is not None and self.leg_load is not None
        tau = _vec("joint_torque", joint_torque, n) if use_tau else None
        frame = None if mocap is None else self.base._mocap_lists(mocap)
        if isinstance(self.contact, ContactDetector):
            contact_input = self.contact.reading(contact_input)
        if not self._advance(t, q, w, gyro, accel, contact_input, frame, fresh, tau):
            return None
        return self._estimate(self.base.state(self._estimate_floats), len(self._kin_feet))

    def step_values(
        self,
        t: float,
        q: list[float],
        w: list[float],
        gyro: tuple | None,
        accel: tuple | None,
        contact_input,
        frame: tuple[float, list, list] | None = None,
        fresh: list[bool] | None = None,
        tau: list[float] | None = None,
    ) -> tuple[StateValues, list[tuple[float, float, float]]] | None:
        """`step` on plain lists, as the service decodes its messages (no numpy round trip:
        the shapes are trusted, the service checks them and counts what does not fit): q and
        w the joint positions and motor rates, gyro and accel 3-tuples of floats (None: no
        sample), `contact_input` the switch readings as a list of bools (None: no valid
        reading, the debounced states held; ContactDetector.reading) or the ankle rates,
        `frame` a MoCap frame as (t, positions, visible) lists, fresh and tau per joint.

        The estimate as floats, without numpy: the base's (BaseEstimator.state_values) and
        the feet in the world from the leg kinematics, per side (the service's message).
        (q, v) as arrays: `configuration()`."""
        if not self._advance(t, q, w, gyro, accel, contact_input, frame, fresh, tau):
            return None
        b = self.base
        R9 = b._R
        px, py, pz = b._x[0]
        feet = []
        for f in self._kin_feet:
            rx, ry, rz = mat_vec(R9, f)
            feet.append((px + rx, py + ry, pz + rz))
        return b.state_values(), feet

    def configuration(self) -> tuple[np.ndarray, np.ndarray]:
        """The latest estimate's pinocchio (q, v), as `Estimate.q` and `.v`."""
        b = self.base
        R9, (p, v) = b._R, b._x[:2]
        q = np.array([*p, *quat_xyzw(R9), *self._qj])
        return q, np.array([*mat_t_vec(R9, v), *b._omega, *self._vj])

    def _advance(self, t, q, w, gyro, accel, contact_input, frame, fresh, tau) -> bool:
        """One tick on `step_values`'s inputs, without making the output; False: no estimate."""
        usable = self._joints(q, w, fresh)
        feet = None  # contact points in the base frame, from the joints
        if self.leg_load is not None and tau is not None:
            loaded, feet = self._loaded(t, tau, usable)
            contacts = self._switches(t, contact_input, loaded)
        else:
            contacts = self._switches(t, contact_input, None)
        qj = self._qj
        joints_known = self._all_usable or all_finite(qj)  # (all usable: all finite)
        if not joints_known:
            feet = [[math.nan] * 3 for _ in self._side_joints]  # a joint never read
        elif feet is None:
            feet = self.kinematics.foot_in_base_list(qj)
        kin_feet = feet  # last usable joints: the planner's foot positions
        meas = feet
        if not self._all_usable:
            meas = [
                [math.nan] * 3 if not all(usable[j] for j in js) else f  # no new measurement
                for f, js in zip(feet, self._side_joints, strict=True)
            ]
        if not joints_known:
            self.base._advance(t, gyro, accel, contacts, meas, frame)
            return False
        self._kin_feet = kin_feet
        if not self.base._advance(t, gyro, accel, contacts, meas, frame):
            return False
        self._rotation, self._quat = self.base.orientation()
        return True

    def _estimate_floats(self, p, vel, quat, R9, w) -> list[float]:
        """The Estimate's floats after [p, quat] (so that q is one view): joints, v (base-frame
        linear, angular, joint rates), the feet in the world from the leg kinematics."""
        qj, vj = self._qj, self._vj
        vals = [*qj, *mat_t_vec(R9, vel), *w, *vj]
        px, py, pz = p
        for f in self._kin_feet:
            rx, ry, rz = mat_vec(R9, f)
            vals += (px + rx, py + ry, pz + rz)
        return vals

    def _estimate(self, base: BaseState, n_feet: int) -> Estimate:
        """(q, v) and the feet in the world: views of the base state's array (one numpy call
        for the whole tick's output; BaseEstimator.state)."""
        a = self.base.buffer
        nq = 7 + len(self._qj)
        nv = 6 + len(self._vj)
        q, v = a[:nq], a[nq : nq + nv]
        return Estimate(
            base=base,
            joint_position=q[7:],
            joint_velocity=v[6:],
            q=q,
            v=v,
            foot_positions=a[nq + nv : nq + nv + 3 * n_feet].reshape(n_feet, 3),
        )

    def _switches(self, t: float, contact_input, loaded) -> list[bool]:
        c = self.contact
        if isinstance(c, ContactDetector):
            return c.update_reading(t, contact_input, loaded=loaded)
        states = c.update(t, contact_input)
        if len(states) != self.base.n_feet:
            raise ValueError(f"contacts: expected shape ({self.base.n_feet},)")
        return [bool(x) for x in states.tolist()]


def _vec(name: str, x, n: int) -> list[float]:
    a = np.asarray(x, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {a.shape}")
    return a.tolist()
