"""Operational-space tasks of KinWBC (paper eq. 1-10, section 6.2, Table 3).

Each task, after `compute(robot, q)` on an updated `RobotModel`, holds

- `error`       x_des - x             (eq. 1-3)
- `jacobian`    J   (dim x nv)        (eq. 1-4, 9, 10)
- `jdot_qdot`   J-dot q-dot           (eq. 10), the time derivative of *this* J times v
- `desired_velocity`, `desired_acceleration`  (x-dot des, x-ddot des of eq. 9, 10)

Style after stephane-caron/pink: a task is a small object with a target and a `compute`.
Rows are world-aligned (pinocchio LOCAL_WORLD_ALIGNED). J-dot q-dot uses the zero-acceleration
kinematics that `RobotModel.update` (computeAllTerms) leaves in `data.a`, so no extra pass.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from wblc_hil.services.robot.model import WORLD_ALIGNED, RobotModel
from wblc_hil.services.util.geometry import cross3


class Task:
    """Base class: preallocated outputs and a target (position, velocity, acceleration).

    `rhs` (dim x 3) holds the right-hand sides of eq. (3), (9), (10) as columns: error,
    desired velocity and desired acceleration - J-dot q-dot. `error` and `desired_velocity`
    are views of its first two columns; `compute` fills the third (`_finish`).
    """

    dim: int
    name: str = "task"

    def __init__(self, nv: int, dim: int):
        self.nv = nv
        self.dim = dim
        self.rhs = np.zeros((dim, 3))
        self.error = self.rhs[:, 0]
        self.desired_velocity = self.rhs[:, 1]
        self.jacobian = np.zeros((dim, nv))
        self.jdot_qdot = np.zeros(dim)
        self.target = np.zeros(dim)
        self.desired_acceleration = np.zeros(dim)

    def _checked(self, val, what: str) -> np.ndarray:
        arr = val if type(val) is np.ndarray else np.asarray(val, dtype=float)
        # the sum is finite iff every entry is (short of 1e308 overflow)
        if arr.shape != (self.dim,) or not math.isfinite(arr.sum()):
            raise ValueError(f"{self.name}: {what} must be {self.dim} finite values, got {arr}")
        return arr

    def set_target(self, position, velocity=None, acceleration=None) -> None:
        """Desired position (task coordinates), velocity and acceleration (zero if None)."""
        self.target[:] = self._checked(position, "target")
        for dst, val, what in (
            (self.desired_velocity, velocity, "velocity"),
            (self.desired_acceleration, acceleration, "acceleration"),
        ):
            if val is None:
                dst.fill(0.0)
            else:
                dst[:] = self._checked(val, what)

    def _finish(self) -> None:
        np.subtract(self.desired_acceleration, self.jdot_qdot, out=self.rhs[:, 2])

    def compute(self, robot: RobotModel, q: np.ndarray) -> None:
        """Fill error, jacobian and jdot_qdot from `robot` (after `robot.update(q, v)`, same q)."""
        raise NotImplementedError

    def position(self, robot: RobotModel, q: np.ndarray) -> np.ndarray:
        """Current task coordinates (for diagnostics and finite-difference tests)."""
        raise NotImplementedError


class BodyPostureTask(Task):
    """Body height and roll/pitch (section 6.2): (R_x, R_y, z); with `yaw=True` also R_z (DRACO).

    Rows: world z of the base frame, then world angular x, y (, z) rows of the base Jacobian,
    as in the authors' code. The orientation error is the world-frame log map
    log3(R_des R^T), R_des = Rz(yaw) Ry(pitch) Rx(roll); without the yaw row the current yaw
    is kept in R_des so that the uncontrolled yaw never shows up in the roll/pitch error.
    Target: (height, roll, pitch[, yaw]).
    """

    name = "body_posture"

    def __init__(self, robot: RobotModel, *, yaw: bool = False, frame: int | None = None):
        super().__init__(robot.nv, 4 if yaw else 3)
        self.yaw = yaw
        self.frame = robot.base_frame if frame is None else frame
        self._ang = slice(3, 2 + self.dim)  # world angular rows x, y (, z)

    def position(self, robot: RobotModel, q: np.ndarray) -> np.ndarray:
        oMf = robot.data.oMf[self.frame]
        rpy = pin.rpy.matrixToRpy(oMf.rotation)
        return np.concatenate([[oMf.translation[2]], rpy[: self.dim - 1]])

    def compute(self, robot: RobotModel, q: np.ndarray) -> None:
        model, data, f, t = robot.model, robot.data, self.frame, self.target
        oMf = data.oMf[f]
        R = oMf.rotation
        yaw = t[3] if self.yaw else pin.rpy.matrixToRpy(R)[2]
        rot_err = pin.log3(pin.rpy.rpyToMatrix(t[1], t[2], yaw) @ R.T)  # world frame
        e = self.error
        e[0] = t[0] - oMf.translation[2]
        e[1:] = rot_err[: self.dim - 1]
        J = pin.getFrameJacobian(model, data, f, WORLD_ALIGNED)
        self.jacobian[0] = J[2]
        self.jacobian[1:] = J[self._ang]
        acc = pin.getFrameClassicalAcceleration(model, data, f, WORLD_ALIGNED)
        self.jdot_qdot[0] = acc.linear[2]
        self.jdot_qdot[1:] = acc.angular[: self.dim - 1]
        self._finish()


class SwingFootTask(Task):
    """3-D position of a foot's contact point, floating-base Jacobian columns zeroed (section 6.2).

    Zeroing the base columns dedicates the swing leg's actuators to the foot while the stance
    leg holds the body. J-dot q-dot is the derivative of that modified Jacobian: with the base
    velocity held in the base frame (zero acceleration), d/dt(J_full[:, :6] v_b) = w x p_dot, so

        J_mod-dot v = a_classical - w x p_dot,

    w the world angular velocity of the base and p_dot the world velocity of the point.
    """

    name = "swing_foot"

    def __init__(self, robot: RobotModel, side: str, *, tilt_velocity: float = 0.0):
        """`tilt_velocity` (cfg.wbc.swing_tilt_velocity): subtract this fraction of the foot
        velocity that the base's roll and pitch rates produce, w_xy x (p_foot - p_base), from
        the desired velocity, so that eq. (9)'s joint velocity (and eq. (17)'s damping toward
        it) is the one that keeps the foot on its world trajectory while the body tilts; at 0
        the joints are damped toward a velocity computed as if the body did not move (the
        paper)."""
        super().__init__(robot.nv, 3)
        if side not in robot.cfg.sides:
            raise ValueError(f"unknown side '{side}', expected one of {robot.cfg.sides}")
        self.side = side
        self.frame = robot.contact_frames[robot.cfg.sides.index(side)]
        self._base_frame = robot.base_frame
        self.tilt_velocity = float(tilt_velocity)
        self._velocity_target = np.zeros(3)  # the set velocity, before the tilt term

    def set_target(self, position, velocity=None, acceleration=None) -> None:
        super().set_target(position, velocity, acceleration)
        if self.tilt_velocity:
            self._velocity_target[:] = self.desired_velocity

    def position(self, robot: RobotModel, q: np.ndarray) -> np.ndarray:
        return robot.data.oMf[self.frame].translation.copy()

    def compute(self, robot: RobotModel, q: np.ndarray) -> None:
        model, data = robot.model, robot.data
        self.error[:] = self.target - data.oMf[self.frame].translation
        J = pin.getFrameJacobian(model, data, self.frame, WORLD_ALIGNED)
        self.jacobian[:, 6:] = J[:3, 6:]  # base columns stay zero (set once)
        acc = pin.getFrameClassicalAcceleration(model, data, self.frame, WORLD_ALIGNED).linear
        p_dot = pin.getFrameVelocity(model, data, self.frame, WORLD_ALIGNED).linear
        w = pin.getFrameVelocity(model, data, self._base_frame, WORLD_ALIGNED).angular
        np.subtract(acc, cross3(w, p_dot), out=self.jdot_qdot)
        if self.tilt_velocity:
            r = data.oMf[self.frame].translation - data.oMf[self._base_frame].translation
            tilt = cross3(np.array([w[0], w[1], 0.0]), r)
            tilt *= self.tilt_velocity
            np.subtract(self._velocity_target, tilt, out=self.desired_velocity)
        self._finish()


class JointTask(Task):
    """Hold chosen actuated joints at targets (e.g. DRACO's hip yaw). J selects, J-dot = 0."""

    name = "joint"

    def __init__(self, robot: RobotModel, joints: list[str]):
        super().__init__(robot.nv, len(joints))
        unknown = [j for j in joints if j not in robot.joint_names]
        if unknown or not joints:
            raise ValueError(f"unknown or no joints {unknown or joints}; have {robot.joint_names}")
        idx = [robot.joint_names.index(j) for j in joints]
        self.q_index = robot.q_index[idx]
        self.v_index = robot.v_index[idx]
        self.jacobian[np.arange(self.dim), self.v_index] = 1.0

    def position(self, robot: RobotModel, q: np.ndarray) -> np.ndarray:
        return q[self.q_index].copy()

    def compute(self, robot: RobotModel, q: np.ndarray) -> None:
        np.subtract(self.target, q[self.q_index], out=self.error)
        self._finish()
