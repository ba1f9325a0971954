"""The pinocchio control model, built from the control variant of the robot description.

Conventions (pinocchio's, used by the whole control side):
- q = [base position (world), base quaternion (x, y, z, w), actuated joints]
- v = [base linear velocity (base frame), base angular velocity (base frame), joint rates]
- actuated joints in `RobotConfig.joint_names` order (right leg, then left; root to tip; then
  the upper body's limbs, body.limbs)
- contact quantities per side in `RobotConfig.sides` order, 3-D points, world-aligned; a
  surface contact (`body.leg.foot.surface`) in its sole frame's own axes (`frame_motion_local`).

`RobotModel.frame_motion` caches each frame's world-aligned Jacobian and J-dot q-dot for the
state of the last `update`: the WBLC's contact rows and its tasks read the same frames (the
swing foot is a contact point), and one pinocchio call per frame and tick is enough.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np
import pinocchio as pin

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.robot.description import ROOT_JOINT, Names, build_mjcf

WORLD_ALIGNED = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
LOCAL = pin.ReferenceFrame.LOCAL


def build_pinocchio_model(cfg: RobotConfig, *, model_error: bool = True) -> pin.Model:
    """pinocchio Model of the control MJCF (rotor inertia in `model.armature`)."""
    xml = build_mjcf(cfg, "control", model_error=model_error)
    fd, path = tempfile.mkstemp(suffix=".xml", prefix=f"{cfg.name}-control-")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(xml)
        model = pin.buildModelFromMJCF(path)
    finally:
        os.unlink(path)
    if model.names[1] != ROOT_JOINT or model.joints[1].shortname() != "JointModelFreeFlyer":
        raise RuntimeError(f"{cfg.name}: control model must have a free-flyer root joint")
    return model


class RobotModel:
    """Floating-base control model with the quantities WBLC needs, updated once per tick."""

    def __init__(self, cfg: RobotConfig, *, model_error: bool = True):
        self.cfg = cfg
        self.model = build_pinocchio_model(cfg, model_error=model_error)
        self.data = self.model.createData()
        self.nq, self.nv = self.model.nq, self.model.nv
        self.joint_names = list(cfg.joint_names)
        self.n_joints = len(self.joint_names)
        if self.nv != 6 + self.n_joints:
            raise RuntimeError(
                f"{cfg.name}: control model has nv={self.nv}, expected 6 + {self.n_joints}"
            )
        ids = [self.model.getJointId(n) for n in self.joint_names]
        self.q_index = np.array([self.model.joints[i].idx_q for i in ids])
        self.v_index = np.array([self.model.joints[i].idx_v for i in ids])
        if not np.array_equal(self.v_index, np.arange(6, self.nv)):
            raise RuntimeError("actuated joints must follow the base in config order")
        self.base_frame = self.model.getFrameId(cfg.body.base.name)
        self.base_point_frame = self.model.getFrameId("base_point")
        self.contact_frames = [self.model.getFrameId(Names.contact(s)) for s in cfg.sides]
        self.foot_frames = [self.model.getFrameId(Names.foot(s)) for s in cfg.sides]
        # the surface contacts' frames (sole centre, foot axes), if the feet are surfaces
        self.sole_frames: list[int] | None = (
            [self.model.getFrameId(Names.sole(s)) for s in cfg.sides]
            if cfg.body.leg.foot.surface is not None
            else None
        )
        self.total_mass = float(sum(inert.mass for inert in self.model.inertias))
        # frame -> (J, J-dot q-dot) at the state of the last `update`; cleared by every call
        # that changes `data`'s kinematics
        self._motion: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._motion_local: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._keep: dict[int, pin.Motion] = {}
        self.updates = 0  # counts `update` calls: lets a caller tell whether data moved on
        self._com_data: pin.Data | None = None  # com_state's own Data, made on first use

    def com_state(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """CoM position and velocity (world) at (q, v), on a Data of its own: `data` and the
        frame caches of the last `update` are left as they are."""
        d = self._com_data
        if d is None:
            d = self._com_data = self.model.createData()
        c = pin.centerOfMass(self.model, d, q, v)
        return c.copy(), d.vcom[0].copy()

    def neutral(self) -> np.ndarray:
        q = pin.neutral(self.model)
        for name, val in self.cfg.plant.initial_joints.items():
            q[self.q_index[self.joint_names.index(name)]] = val
        return q

    def update(self, q: np.ndarray, v: np.ndarray) -> None:
        """Kinematics, Jacobians, mass matrix (with rotor inertia), nonlinear effects, CoM."""
        pin.computeAllTerms(self.model, self.data, q, v)
        pin.updateFramePlacements(self.model, self.data)
        self._motion.clear()
        self._motion_local.clear()
        self.updates += 1

    # Quantities below are valid after `update`.
    def mass_matrix(self) -> np.ndarray:
        """A of eq. (15), rotor inertia on the diagonal (crba adds `model.armature`)."""
        M = self.data.M
        return np.triu(M) + np.triu(M, 1).T

    def nonlinear_effects(self) -> np.ndarray:
        """b + g of eq. (15)."""
        return self.data.nle.copy()

    def com(self) -> np.ndarray:
        return self.data.com[0].copy()

    def frame_position(self, frame: int) -> np.ndarray:
        return self.data.oMf[frame].translation.copy()

    def frame_rotation(self, frame: int) -> np.ndarray:
        return self.data.oMf[frame].rotation.copy()

    def frame_jacobian(self, frame: int) -> np.ndarray:
        """6 x nv world-aligned Jacobian [linear; angular] of a frame."""
        return pin.getFrameJacobian(self.model, self.data, frame, WORLD_ALIGNED)

    def frame_motion(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """(J, J-dot q-dot) of a frame, world-aligned: the 6 x nv Jacobian [linear; angular]
        and its classical acceleration at zero joint acceleration, 6 = [linear; angular].

        Computed on first use after each `update` and shared until the next one: every reader
        sees the same arrays, and none may write to them."""
        m = self._motion.get(frame)
        if m is None:
            J = pin.getFrameJacobian(self.model, self.data, frame, WORLD_ALIGNED)
            acc = pin.getFrameClassicalAcceleration(self.model, self.data, frame, WORLD_ALIGNED)
            self._keep[frame] = acc  # eigenpy's `vector` may not own its memory: keep its owner
            m = self._motion[frame] = (J, acc.vector)
        return m

    def frame_motion_local(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """(J, J-dot q-dot) of a frame in its own axes (pinocchio's LOCAL): the 6 x nv body
        Jacobian [linear; angular] and the spatial acceleration at zero joint acceleration.

        The spatial (not the classical) acceleration: in body axes it is the exact time
        derivative of the body twist J v, so J qdd + it is d/dt (J v) (eq. 14 for a surface
        contact, whose wrench is in these axes). The classical one adds w x v to the linear
        part. Cached as `frame_motion`'s; none may write to the arrays."""
        m = self._motion_local.get(frame)
        if m is None:
            J = pin.getFrameJacobian(self.model, self.data, frame, LOCAL)
            acc = pin.getFrameAcceleration(self.model, self.data, frame, LOCAL)
            self._keep[-1 - frame] = acc  # the owner of acc.vector (as in frame_motion)
            m = self._motion_local[frame] = (J, acc.vector)
        return m

    def contact_jacobian(self) -> np.ndarray:
        """J_c of eq. (14): 3 rows per foot, both feet always (section 4.1.2)."""
        return np.vstack([self.frame_jacobian(f)[:3] for f in self.contact_frames])

    def frame_jdot_qdot(self, frame: int, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """J-dot q-dot of a frame's linear point acceleration (world-aligned), 3-vector.

        Runs its own second-order kinematics with zero acceleration, so call it after the
        quantities from `update` have been read or call `update` again.
        """
        pin.forwardKinematics(self.model, self.data, q, v, np.zeros(self.nv))
        self._motion.clear()  # data now holds (q, v): the cached frames may be of another state
        self._motion_local.clear()
        self.updates += 1
        return pin.getFrameClassicalAcceleration(self.model, self.data, frame, WORLD_ALIGNED).linear
