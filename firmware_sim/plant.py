"""The MuJoCo plant: a floating-base biped whose every actuated joint is a series-elastic
actuator (motor-side rotor + spring tendon + link), line feet on passive pin ankles.

This is the physical robot. It knows nothing of the controller: the joint boards
(firmware_sim.board) read its encoders and set its motor torques; sensors
(firmware_sim.sensors) read it; `ground_truth()` is the only view of the true state and is
marked as such wherever it travels.

MuJoCo conventions are converted here once: quaternions leave as (x, y, z, w) and the base
velocity as pinocchio's [linear (base frame), angular (base frame)].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.config.robot import Terrain
from wblc_hil.services.robot.description import FLOOR, ROOT_JOINT, Names, build_mjcf
from wblc_hil.services.util.geometry import cross3

_CMD_FIELDS = ("q_des", "qd_des", "kp", "kd", "tau_ff")


@dataclass(frozen=True)
class GroundTruth:
    """The true state of the plant. Never an estimate; never fed to the controller."""

    t: float
    base_pos: np.ndarray  # world, m
    base_quat: np.ndarray  # (x, y, z, w), world from base
    base_lin_vel: np.ndarray  # world frame, m/s
    base_ang_vel: np.ndarray  # base frame, rad/s
    com: np.ndarray  # world, m
    com_vel: np.ndarray  # world, m/s
    base_point: np.ndarray  # world position of the torso point used as CoM stand-in
    contact_points: np.ndarray  # (2, 3) world positions of the controller contact points
    contact_forces: np.ndarray  # (2, 3) world-frame ground reaction force on each foot, N
    q_joint: np.ndarray  # link-side joint positions, rad
    qd_joint: np.ndarray
    q_motor: np.ndarray  # motor-side positions (joint-referred), rad
    q_passive: np.ndarray  # passive joint positions (ankles), rad

    def q_pin(self) -> np.ndarray:
        """Configuration in the control model's convention."""
        return np.concatenate([self.base_pos, self.base_quat, self.q_joint])

    def v_pin(self) -> np.ndarray:
        """Velocity in the control model's convention (base twist in the base frame)."""
        R = quat_xyzw_to_matrix(self.base_quat)
        return np.concatenate([R.T @ self.base_lin_vel, self.base_ang_vel, self.qd_joint])


@dataclass
class ForceWindow:
    """A force (world frame, N) at a point of a body (body frame) over [start, start+duration)."""

    body: str
    force: np.ndarray
    start: float
    duration: float
    point: np.ndarray = field(default_factory=lambda: np.zeros(3))


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def ball_impulse(mass: float, speed: float, direction, restitution: float) -> np.ndarray:
    """Impulse (N s) a ball of `mass` at `speed` delivers to a much heavier body.

    The ball's velocity along `direction` changes from +speed to -restitution * speed, so
    the body receives mass * speed * (1 + restitution) along `direction` (paper Fig. 10:
    0.32 kg at 9 m/s, 2.9 to 5.8 N s).
    """
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    return mass * speed * (1.0 + restitution) * d


class Plant:
    """MuJoCo model of the robot, stepped one plant timestep at a time."""

    def __init__(self, cfg: RobotConfig, terrain: Terrain | None = None, seed: int | None = None):
        self.cfg = cfg
        self.seed = cfg.seed if seed is None else seed
        self.xml = build_mjcf(cfg, "plant", terrain=terrain)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        self.dt = self.model.opt.timestep
        self.joint_names = list(cfg.joint_names)
        m = self.model

        def jid(name: str) -> int:
            i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            if i < 0:
                raise KeyError(f"plant has no joint '{name}'")
            return i

        link = [jid(n) for n in self.joint_names]
        motor = [jid(Names.motor_joint(n)) for n in self.joint_names]
        passive = [jid(n) for n in cfg.passive_joint_names]
        self._qj = m.jnt_qposadr[link]
        self._vj = m.jnt_dofadr[link]
        self._qm = m.jnt_qposadr[motor]
        self._vm = m.jnt_dofadr[motor]
        self._qp = m.jnt_qposadr[passive] if passive else np.zeros(0, dtype=int)
        self._act = np.array(
            [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in self.joint_names]
        )
        self._root_q = m.jnt_qposadr[jid(ROOT_JOINT)]
        self._root_v = m.jnt_dofadr[jid(ROOT_JOINT)]
        self.base_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, cfg.body.base.name)
        site = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n)  # noqa: E731
        self.contact_sites = [site(Names.contact(s)) for s in cfg.sides]
        self.base_point_site = site("base_point")
        self.imu_site = site("imu")
        self.led_sites = np.array([site(f"led{i}") for i in range(len(cfg.body.base.mocap_leds))])
        self.foot_bodies = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, Names.foot(s)) for s in cfg.sides
        ]
        self.torque_limits = np.array([m.actuator_forcerange[a] for a in self._act])
        self._forces: list[ForceWindow] = []
        self.support_enabled = False
        self._support_target = np.zeros(7)
        self.reset()

    # --- state ---------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return float(self.data.time)

    def reset(self, joints: dict[str, float] | None = None, clearance: float | None = None) -> None:
        """Standing configuration, feet level, lowest foot geometry `clearance` above z = 0."""
        mujoco.mj_resetData(self.model, self.data)
        d = self.data
        q0 = dict(self.cfg.plant.initial_joints)
        q0.update(joints or {})
        d.qpos[self._root_q : self._root_q + 7] = [0, 0, 1.0, 1, 0, 0, 0]
        for i, n in enumerate(self.joint_names):
            d.qpos[self._qj[i]] = q0.get(n, 0.0)
            d.qpos[self._qm[i]] = q0.get(n, 0.0)
        self._level_feet()
        mujoco.mj_forward(self.model, d)
        lowest = min(self._lowest_point(b) for b in self.foot_bodies)
        c = self.cfg.plant.initial_clearance if clearance is None else clearance
        d.qpos[self._root_q + 2] += c - lowest
        mujoco.mj_forward(self.model, d)
        self._support_target = d.qpos[self._root_q : self._root_q + 7].copy()
        self._forces.clear()

    def _level_feet(self) -> None:
        """Passive pitch ankles start with the sole level (pitch joints along y sum to zero)."""
        m, d = self.model, self.data
        for side, jp in zip(self.cfg.sides, self._qp, strict=False):
            pitch = 0.0
            for i, n in enumerate(self.joint_names):
                ax = m.jnt_axis[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]
                if n.startswith(side) and abs(ax[1]) > 0.99:
                    pitch += d.qpos[self._qj[i]] * ax[1]
            d.qpos[jp] = -pitch

    def _lowest_point(self, body: int) -> float:
        m, d = self.model, self.data
        low = np.inf
        for g in range(m.ngeom):
            if m.geom_bodyid[g] != body:
                continue
            R = d.geom_xmat[g].reshape(3, 3)
            half = m.geom_size[g]
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
                low = min(low, d.geom_xpos[g][2] - np.abs(R[2]) @ half)
            elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
                low = min(low, d.geom_xpos[g][2] - abs(R[2, 2]) * half[1] - half[0])
            else:
                low = min(low, d.geom_xpos[g][2] - m.geom_rbound[g])
        return float(low)

    def joint_position(self) -> np.ndarray:
        return self.data.qpos[self._qj].copy()

    def joint_velocity(self) -> np.ndarray:
        return self.data.qvel[self._vj].copy()

    def motor_position(self) -> np.ndarray:
        return self.data.qpos[self._qm].copy()

    def motor_velocity(self) -> np.ndarray:
        return self.data.qvel[self._vm].copy()

    def spring_torque(self) -> np.ndarray:
        """Torque the spring applies to the link, k_s (q_m - q_j)."""
        k = self.model.tendon_stiffness[: len(self.joint_names)]
        return k * (self.motor_position() - self.joint_position())

    def set_motor_command(
        self,
        q_des: np.ndarray,
        qd_des: np.ndarray,
        kp: np.ndarray,
        kd: np.ndarray,
        tau_ff: np.ndarray,
    ) -> None:
        """The motor driver's setpoint: tau_m = tau_ff + kp (q_des - q_m) + kd (qd_des - qd_m),
        evaluated by MuJoCo at every plant step (eq. 19) and clamped to the torque limits.

        Positions are motor-side, joint-referred. Non-finite or negative-gain input is refused:
        the board (firmware_sim.board) is the layer that decides what reaches here.
        """
        n = len(self.joint_names)
        cmd = np.array((q_des, qd_des, kp, kd, tau_ff), dtype=float)
        if cmd.shape != (5, n):
            raise ValueError(f"motor command fields must each have shape ({n},), got {cmd.shape}")
        if not np.isfinite(cmd).all():
            bad = [f for f, row in zip(_CMD_FIELDS, cmd, strict=True) if not np.isfinite(row).all()]
            raise ValueError(f"non-finite motor command refused in {bad}")
        if (cmd[2:4] < 0).any():
            raise ValueError(f"negative gains refused: kp {cmd[2]}, kd {cmd[3]}")
        bias = self.model.actuator_biasprm
        bias[self._act, 1] = -cmd[2]
        bias[self._act, 2] = -cmd[3]
        self.data.ctrl[self._act] = cmd[2] * cmd[0] + cmd[3] * cmd[1] + cmd[4]

    def set_motor_torque(self, tau: np.ndarray) -> None:
        """Pure torque command (zero gains)."""
        z = np.zeros(len(self.joint_names))
        self.set_motor_command(z, z, z, z, tau)

    def motor_torque(self) -> np.ndarray:
        """Torque the motors apply now (after the limit clamp)."""
        return self.data.actuator_force[self._act].copy()

    # --- disturbances and support ----------------------------------------------------------
    def apply_impulse(
        self, body: str, impulse: np.ndarray, point: np.ndarray | None = None
    ) -> None:
        """Instantaneous impulse (world frame, N s) at `point` (body frame) of `body`:
        dv = M^-1 J^T p, with J the point's translational Jacobian."""
        m, d = self.model, self.data
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
        if b < 0:
            raise KeyError(f"plant has no body '{body}'")
        mujoco.mj_forward(m, d)
        p_world = d.xpos[b] + d.xmat[b].reshape(3, 3) @ (np.zeros(3) if point is None else point)
        jacp = np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, jacp, None, p_world, b)
        dv = np.zeros(m.nv)
        mujoco.mj_solveM(
            m, d, dv.reshape(1, -1), (jacp.T @ np.asarray(impulse, float)).reshape(1, -1)
        )
        d.qvel[:] += dv

    def add_force(self, window: ForceWindow) -> None:
        if mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, window.body) < 0:
            raise KeyError(f"plant has no body '{window.body}'")
        self._forces.append(window)

    def set_support(self, enabled: bool) -> None:
        """Hold the base at its reset pose with a PD (bring-up), or release it."""
        self.support_enabled = enabled

    def _apply_external(self) -> None:
        """Force windows and base support, as `xfrc_applied` (which acts at the body CoM, so
        a force at another point brings its moment about the CoM)."""
        m, d = self.model, self.data
        xfrc = d.xfrc_applied
        xfrc[:] = 0.0
        for w in self._forces:
            if w.start <= d.time < w.start + w.duration:
                b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, w.body)
                r = d.xmat[b].reshape(3, 3) @ w.point + d.xpos[b] - d.xipos[b]
                xfrc[b, :3] += w.force
                xfrc[b, 3:] += cross3(r, w.force)
        if self.support_enabled:
            s = self.cfg.plant.support
            q = d.qpos[self._root_q : self._root_q + 7]
            v = d.qvel[self._root_v : self._root_v + 6]
            b = self.base_body
            f = s.kp_linear * (self._support_target[:3] - q[:3]) - s.kd_linear * v[:3]
            err = np.zeros(3)
            mujoco.mju_subQuat(err, self._support_target[3:], q[3:])  # body-frame rotation error
            R = d.xmat[b].reshape(3, 3)
            torque = R @ (s.kp_angular * err - s.kd_angular * v[3:6])
            xfrc[b, :3] += f
            xfrc[b, 3:] += torque + cross3(d.xpos[b] - d.xipos[b], f)

    def step(self, n: int = 1) -> None:
        """Advance `n` plant timesteps (external forces re-evaluated at each one)."""
        if not self._forces and not self.support_enabled:
            self.data.xfrc_applied[:] = 0.0
            mujoco.mj_step(self.model, self.data, n)
            return
        for _ in range(n):
            self._apply_external()
            mujoco.mj_step(self.model, self.data)

    # --- truth ---------------------------------------------------------------------------
    def ground_truth(self) -> GroundTruth:
        m, d = self.model, self.data
        mujoco.mj_subtreeVel(m, d)
        q = d.qpos[self._root_q : self._root_q + 7]
        v = d.qvel[self._root_v : self._root_v + 6]
        return GroundTruth(
            t=float(d.time),
            base_pos=q[:3].copy(),
            base_quat=np.array([q[4], q[5], q[6], q[3]]),
            base_lin_vel=v[:3].copy(),
            base_ang_vel=v[3:6].copy(),
            com=d.subtree_com[self.base_body].copy(),
            com_vel=d.subtree_linvel[self.base_body].copy(),
            base_point=d.site_xpos[self.base_point_site].copy(),
            contact_points=np.array([d.site_xpos[s] for s in self.contact_sites]),
            contact_forces=self.foot_contact_forces(),
            q_joint=self.joint_position(),
            qd_joint=self.joint_velocity(),
            q_motor=self.motor_position(),
            q_passive=d.qpos[self._qp].copy(),
        )

    def foot_contact_forces(self) -> np.ndarray:
        """World-frame force the environment applies to each foot, (2, 3)."""
        m, d = self.model, self.data
        out = np.zeros((2, 3))
        f6 = np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
            for k, fb in enumerate(self.foot_bodies):
                if fb not in (b1, b2):
                    continue
                mujoco.mj_contactForce(m, d, i, f6)
                # contact frame rows: normal, tangent1, tangent2; force acts on geom2's body
                fw = c.frame.reshape(3, 3).T @ f6[:3]
                out[k] += fw if fb == b2 else -fw
        return out

    def floor_geom(self) -> int:
        return mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, FLOOR)
