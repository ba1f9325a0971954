"""Operational-space tasks of KinWBC (paper eq. 1-10, section 6.2, Table 3).

Each task, after `compute(robot, q)` on an updated `RobotModel`, holds

- `error`       x_des - x             (eq. 1-3)
- `jacobian`    J   (dim x nv)        (eq. 1-4, 9, 10)
- `jdot_qdot`   J-dot q-dot           (eq. 10), the time derivative of *this* J times v
- `desired_velocity`, `desired_acceleration`  (x-dot des, x-ddot des of eq. 9, 10)

Style after stephane-caron/pink: a task is a small object with a target and a `compute`.
Rows are world-aligned (pinocchio LOCAL_WORLD_ALIGNED). J-dot q-dot uses the zero-acceleration
kinematics that `RobotModel.update` (computeAllTerms) leaves in `data.a`, so no extra pass; the
frame Jacobians and accelerations come from `RobotModel.frame_motion`, shared with the WBLC's
contact rows (the swing foot is a contact point). Small 3-vector arithmetic is done on Python
floats: a numpy call on three numbers costs more than the arithmetic.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from wblc_hil.services.robot.model import WORLD_ALIGNED, RobotModel
from wblc_hil.services.wbc import kernels


class Task:
    """Base class: preallocated outputs and a target (position, velocity, acceleration).

    `rhs` (dim x 3) holds the right-hand sides of eq. (3), (9), (10) as columns: error,
    desired velocity and desired acceleration - J-dot q-dot. `error` and `desired_velocity`
    are views of its first two columns; `compute` fills all of it (`_fill`) in one write.
    The targets and J-dot q-dot are kept as Python floats; `target`,
    `desired_acceleration` and `jdot_qdot` read them back as arrays.
    """

    dim: int
    name: str = "task"

    def __init__(self, nv: int, dim: int):
        self.nv = nv
        self.dim = dim
        self.rhs = np.zeros((dim, 3))
        self._rhs_flat = self.rhs.reshape(-1)  # row-major: (e, vd, ad - jd) per row
        self.error = self.rhs[:, 0]
        self.desired_velocity = self.rhs[:, 1]
        self.jacobian = np.zeros((dim, nv))
        self._zeros = [0.0] * dim
        self._target = list(self._zeros)
        self._velocity = self._zeros
        self._acceleration = self._zeros
        self._jdot = self._zeros
        self._rot = np.zeros((3, 3))  # scratch: an orientation task's R_des R'

    @property
    def target(self) -> np.ndarray:
        return np.array(self._target)

    @property
    def jdot_qdot(self) -> np.ndarray:
        """J-dot q-dot of the last `compute` (eq. 10)."""
        return np.array(self._jdot)

    @property
    def desired_acceleration(self) -> np.ndarray:
        return np.array(self._acceleration)

    def _floats(self, val, what: str) -> list[float]:
        """`val` as a list of `dim` finite floats, else ValueError."""
        out = None
        if type(val) is np.ndarray:
            if val.ndim == 1 and val.dtype.kind in "fiu":
                out = val.tolist()
        else:
            try:
                out = [float(x) for x in val]
            except (TypeError, ValueError):
                pass
        # the sum is finite iff every entry is (short of 1e308 overflow)
        if out is None or len(out) != self.dim or not math.isfinite(sum(out)):
            raise ValueError(f"{self.name}: {what} must be {self.dim} finite values, got {val}")
        return out

    def set_target(self, position, velocity=None, acceleration=None) -> None:
        """Desired position (task coordinates), velocity and acceleration (zero if None)."""
        self._target = self._floats(position, "target")
        self._velocity = self._zeros if velocity is None else self._floats(velocity, "velocity")
        self._acceleration = (
            self._zeros if acceleration is None else self._floats(acceleration, "acceleration")
        )

    def _fill(self, error: list[float], jdot: list[float], velocity: list[float]) -> None:
        """rhs rows (error, desired velocity, desired acceleration - J-dot q-dot) of eq. (3),
        (9), (10) from Python floats (`dim` each, by construction), in one numpy write."""
        self._jdot = jdot
        rows: list[float] = []
        for e, v, a, j in zip(error, velocity, self._acceleration, jdot, strict=True):
            rows += (e, v, a - j)  # a loop: a third cheaper than a nested comprehension
        self._rhs_flat[:] = rows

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

    def position(self, robot: RobotModel, q: np.ndarray) -> np.ndarray:
        oMf = robot.data.oMf[self.frame]
        rpy = pin.rpy.matrixToRpy(oMf.rotation)
        return np.concatenate([[oMf.translation[2]], rpy[: self.dim - 1]])

    def compute(self, robot: RobotModel, q: np.ndarray) -> None:
        # the frame's placement (as data.oMf holds it after `update`, at a third of the cost
        # of indexing that vector from Python)
        oMf = pin.updateFramePlacement(robot.model, robot.data, self.frame)
        R = oMf.rotation
        t, n = self._target, self.dim
        yaw = t[3] if self.yaw else pin.rpy.matrixToRpy(R)[2]
        kernels.rpy_times_transpose(t[1], t[2], yaw, R, self._rot)
        rot_err = pin.log3(self._rot).tolist()  # world frame
        J, acc = robot.frame_motion(self.frame)
        self.jacobian[:] = J[2 : 2 + n]  # z, then angular rows x, y (, z)
        jdot = acc.tolist()[2 : 2 + n]
        self._fill([t[0] - oMf.translation[2], *rot_err[: n - 1]], jdot, self._velocity)


class SwingFootTask(Task):
    """3-D position of a foot's contact point, floating-base Jacobian columns zeroed (section 6.2);
    with `orientation=True` also the foot's orientation (Atlas/Valkyrie, section 7: 6 rows).

    Zeroing the base columns dedicates the swing leg's actuators to the foot while the stance
    leg holds the body. J-dot q-dot is the derivative of that modified Jacobian: with the base
    velocity held in the base frame (zero acceleration), d/dt(J_full[:, :6] v_b) = w x p_dot, so

        J_mod-dot v = a_classical - w x p_dot,

    w the world angular velocity of the base and p_dot the world velocity of the point.

    The orientation rows are the foot's world angular Jacobian rows, base columns zeroed; their
    J_mod-dot v is the foot's angular acceleration at qdd = 0 unchanged (the base's angular
    columns map v_b to the base's world angular velocity w, whose derivative at constant v_b
    is w x w = 0). Error: log3(R_des R^T), R_des = Rz(yaw) Ry(pitch) Rx(roll) of the target
    (position, roll, pitch, yaw).
    """

    name = "swing_foot"

    def __init__(
        self,
        robot: RobotModel,
        side: str,
        *,
        tilt_velocity: float = 0.0,
        orientation: bool = False,
    ):
        """`tilt_velocity` (cfg.wbc.swing_tilt_velocity): subtract this fraction of the foot
        velocity that the base's roll and pitch rates produce, w_xy x (p_foot - p_base), from
        the desired velocity, so that eq. (9)'s joint velocity (and eq. (17)'s damping toward
        it) is the one that keeps the foot on its world trajectory while the body tilts; at 0
        the joints are damped toward a velocity computed as if the body did not move (the
        paper)."""
        super().__init__(robot.nv, 6 if orientation else 3)
        self.orientation = orientation
        if side not in robot.cfg.sides:
            raise ValueError(f"unknown side '{side}', expected one of {robot.cfg.sides}")
        self.side = side
        self.frame = robot.contact_frames[robot.cfg.sides.index(side)]
        self._base_frame = robot.base_frame
        self.tilt_velocity = float(tilt_velocity)

    def position(self, robot: RobotModel, q: np.ndarray) -> np.ndarray:
        oMf = robot.data.oMf[self.frame]
        if not self.orientation:
            return oMf.translation.copy()
        return np.concatenate([oMf.translation, pin.rpy.matrixToRpy(oMf.rotation)])

    def compute(self, robot: RobotModel, q: np.ndarray) -> None:
        model, data = robot.model, robot.data
        oMf = pin.updateFramePlacement(model, data, self.frame)
        px, py, pz = oMf.translation.tolist()
        tx, ty, tz = self._target[:3]
        J, acc = robot.frame_motion(self.frame)
        self.jacobian[:, 6:] = J[: self.dim, 6:]  # base columns stay zero (set once)
        vx, vy, vz = pin.getFrameVelocity(model, data, self.frame, WORLD_ALIGNED).linear.tolist()
        w = pin.getFrameVelocity(model, data, self._base_frame, WORLD_ALIGNED).angular
        wx, wy, wz = w.tolist()
        ax, ay, az = acc.tolist()[:3]
        # J_mod-dot v = a_classical - w x p_dot
        jdot = [ax - (wy * vz - wz * vy), ay - (wz * vx - wx * vz), az - (wx * vy - wy * vx)]
        vel = self._velocity
        if self.tilt_velocity:
            # desired velocity less f (w_x, w_y, 0) x (p_foot - p_base)
            bx, by, bz = pin.updateFramePlacement(
                model, data, self._base_frame
            ).translation.tolist()
            rx, ry, rz = px - bx, py - by, pz - bz
            f = self.tilt_velocity
            dx, dy, dz = vel[:3]
            vel = [dx - f * (wy * rz), dy - f * (-wx * rz), dz - f * (wx * ry - wy * rx), *vel[3:]]
        err = [tx - px, ty - py, tz - pz]
        if self.orientation:
            roll, pitch, yaw = self._target[3:]
            kernels.rpy_times_transpose(roll, pitch, yaw, oMf.rotation, self._rot)
            err += pin.log3(self._rot).tolist()  # world frame
            jdot += acc.tolist()[3:]
        self._fill(err, jdot, vel)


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
        cur = q[self.q_index].tolist()
        self._fill(
            [t - c for t, c in zip(self._target, cur, strict=True)], self._zeros, self._velocity
        )


class FrameTask(Task):
    """A configured task on a named frame (wbc.tasks; paper section 7's Valkyrie set: torso
    and head orientation, hand position), full floating-base Jacobian, world-aligned rows.

    - "orientation": the frame's world angular rows; error log3(R_des R^T), R_des =
      Rz(yaw) Ry(pitch) Rx(roll) of the target (roll, pitch, yaw); J-dot q-dot its angular
      acceleration at qdd = 0.
    - "position": the frame's world position; J-dot q-dot its classical acceleration.
    - "relative_position": the frame's position less the base frame's, world axes (a hand
      held in front of the chest while the robot walks): J = J_frame - J_base (linear rows),
      J-dot q-dot the difference of their classical accelerations.
    """

    name = "frame"

    def __init__(self, robot: RobotModel, frame_name: str, kind: str, name: str | None = None):
        super().__init__(robot.nv, 3)
        if kind not in ("orientation", "position", "relative_position"):
            raise ValueError(f"unknown frame task kind '{kind}'")
        if not robot.model.existFrame(frame_name):
            raise ValueError(f"the control model has no frame '{frame_name}'")
        self.frame = robot.model.getFrameId(frame_name)
        self.kind = kind
        self.name = name or frame_name
        self._base = robot.base_frame

    def position(self, robot: RobotModel, q: np.ndarray) -> np.ndarray:
        oMf = robot.data.oMf[self.frame]
        if self.kind == "orientation":
            return pin.rpy.matrixToRpy(oMf.rotation)
        if self.kind == "position":
            return oMf.translation.copy()
        return oMf.translation - robot.data.oMf[self._base].translation

    def compute(self, robot: RobotModel, q: np.ndarray) -> None:
        model, data = robot.model, robot.data
        oMf = pin.updateFramePlacement(model, data, self.frame)
        J, acc = robot.frame_motion(self.frame)
        t = self._target
        if self.kind == "orientation":
            self.jacobian[:] = J[3:]
            kernels.rpy_times_transpose(t[0], t[1], t[2], oMf.rotation, self._rot)
            err = pin.log3(self._rot).tolist()  # world frame
            self._fill(err, acc.tolist()[3:], self._velocity)
            return
        p = oMf.translation.tolist()
        jdot = acc.tolist()[:3]
        if self.kind == "relative_position":
            Jb, accb = robot.frame_motion(self._base)
            np.subtract(J[:3], Jb[:3], out=self.jacobian)
            pb = pin.updateFramePlacement(model, data, self._base).translation.tolist()
            p = [a - b for a, b in zip(p, pb, strict=True)]
            jdot = [a - b for a, b in zip(jdot, accb.tolist()[:3], strict=True)]
        else:
            self.jacobian[:] = J[:3]
        self._fill([a - b for a, b in zip(t, p, strict=True)], jdot, self._velocity)
