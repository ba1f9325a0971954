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

import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.config.robot import Terrain
from wblc_hil.services.robot.description import (
    FLOOR,
    ROOT_JOINT,
    Names,
    build_mjcf,
    robot_bodies,
)
from wblc_hil.services.util.geometry import cross3

_CMD_FIELDS = ("q_des", "qd_des", "kp", "kd", "tau_ff")
_NUMBER = {float, int}  # list elements set_motor_torque takes as they are (0.0 + x is a float)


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
    # (2, 3) per foot its centre of pressure in its sole frame (surface feet only, else None)
    sole_cop: np.ndarray | None = None

    def q_pin(self) -> np.ndarray:
        """Configuration in the control model's convention."""
        return np.concatenate([self.base_pos, self.base_quat, self.q_joint])

    def v_pin(self) -> np.ndarray:
        """Velocity in the control model's convention (base twist in the base frame)."""
        R = quat_xyzw_to_matrix(self.base_quat)
        return np.concatenate([R.T @ self.base_lin_vel, self.base_ang_vel, self.qd_joint])


@dataclass
class ForceWindow:
    """A force (world frame, N) at a point of a body (body frame) over [start, start+duration).

    `delivered`: the linear impulse (world, N s) the plant measured it delivered so far, summed
    over the plant steps it acted in (`delivered_impulse`); NaN if the plant's integrator does
    not allow the measurement."""

    body: str
    force: np.ndarray
    start: float
    duration: float
    point: np.ndarray = field(default_factory=lambda: np.zeros(3))
    delivered: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def active(self, t: float) -> bool:
        """Does the force act in the plant step that starts at time t?"""
        return self.start <= t < self.start + self.duration

    def closed(self, t: float) -> bool:
        """With the plant at time t, has the window acted in every step it will ever act in?"""
        return t >= self.start + self.duration


def _gather(idx: list[int]):
    """seq -> (seq[i] for i in idx) as a tuple (itemgetter gives a bare item for one index)."""
    get = operator.itemgetter(*idx)
    return get if len(idx) > 1 else lambda seq: (get(seq),)


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    # float64 elements as Python floats: the same arithmetic, without numpy scalar overhead
    x, y, z, w = q.tolist() if isinstance(q, np.ndarray) and q.dtype == np.float64 else q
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


# Integrators whose step leaves in mjData the mass matrix and forces it evaluated at the step's
# start, with a velocity update M (v+ - v) = h f on the floating base's translation rows (the
# implicit terms of implicitfast act on joint dofs only): `delivered_impulse` is exact for them.
MEASURABLE_INTEGRATORS = (mujoco.mjtIntegrator.mjINT_EULER, mujoco.mjtIntegrator.mjINT_IMPLICITFAST)


def delivered_impulse(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    qvel_before: np.ndarray,
    elapsed_s: float,
    root_dof: int,
) -> np.ndarray:
    """Linear impulse (world frame, N s) delivered to the robot by applied forces between
    `qvel_before` and `data.qvel`, measured from the plant's state. Pure (no I/O, data unchanged).

    The robot's total linear momentum is P = (M v)[r:r+3], the mass-matrix rows of the floating
    base's world-frame translation (dofs `root_dof`..+3): translating the base moves every point
    of the robot alike, so its generalized momentum is the total linear momentum (no joint's
    armature enters those rows). The measure is the change of P across the application minus the
    impulse of every other generalized force on those rows over `elapsed_s`: contacts
    (qfrc_constraint), gravity with the velocity-product terms (qfrc_bias), and passive, actuator
    and generalized applied forces (zero on a free base; kept so the balance is complete). What
    remains is what Cartesian forces on the bodies (xfrc_applied: a force window, the bring-up
    support) or a velocity jump (an impulse) gave the robot:

    - an impulse is a velocity jump in no time: `elapsed_s` 0, data.qM at the configuration of
      the jump (after mj_forward), so the measure is M[r:r+3] (v - v_before);
    - a plant step: `elapsed_s` the timestep, `qvel_before` the velocity before mj_step. mj_step
      leaves in `data` the mass matrix and forces it evaluated at the step's start, and with the
      Euler or implicitfast integrator (MEASURABLE_INTEGRATORS) its update satisfies
      M (v+ - v) = h f exactly on those rows, so the measure is exact to rounding; ValueError
      for another integrator.
    """
    if elapsed_s > 0 and model.opt.integrator not in MEASURABLE_INTEGRATORS:
        name = mujoco.mjtIntegrator(model.opt.integrator).name
        raise ValueError(f"delivered_impulse over a step needs Euler or implicitfast, not {name}")
    dv = np.asarray(data.qvel, dtype=float) - np.asarray(qvel_before, dtype=float)
    mdv = np.zeros(model.nv)
    mujoco.mj_mulM(model, data, mdv, dv)
    r = slice(root_dof, root_dof + 3)
    dp = mdv[r]
    if elapsed_s > 0:
        other = (
            data.qfrc_constraint[r]
            - data.qfrc_bias[r]
            + data.qfrc_passive[r]
            + data.qfrc_actuator[r]
            + data.qfrc_applied[r]
        )
        dp = dp - elapsed_s * other
    return dp.copy()


class Plant:
    """MuJoCo model of the robot, stepped one plant timestep at a time."""

    def __init__(self, cfg: RobotConfig, terrain: Terrain | None = None, seed: int | None = None):
        self.cfg = cfg
        self.seed = cfg.seed if seed is None else seed
        self.xml = build_mjcf(cfg, "plant", terrain=terrain)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        # views into mjData's arena, which lives as long as `data`: the binding builds a new
        # array object at each attribute read, and these are read several times a step
        self._qpos, self._qvel = self.data.qpos, self.data.qvel
        self._xfrc, self._ctrl_view = self.data.xfrc_applied, self.data.ctrl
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
        # the boards' encoder reads, from the state as floats (a take per array costs more)
        self._enc = tuple(_gather(a.tolist()) for a in (self._qm, self._vm, self._qj))
        self._act = np.array(
            [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in self.joint_names]
        )
        n_act = len(self._act)  # the actuators' ctrl as a slice when they are 0..n-1 in order
        self._ctrl = slice(0, n_act) if self._act.tolist() == list(range(n_act)) else self._act
        self._root_q = m.jnt_qposadr[jid(ROOT_JOINT)]
        self._root_v = m.jnt_dofadr[jid(ROOT_JOINT)]
        self._quat_xyzw = self._root_q + np.array([4, 5, 6, 3])  # MuJoCo keeps w first
        self.base_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, cfg.body.base.name)
        site = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n)  # noqa: E731
        self.contact_sites = [site(Names.contact(s)) for s in cfg.sides]
        self._contact_sites = np.array(self.contact_sites)
        self.base_point_site = site("base_point")
        self.imu_site = site("imu")
        self.led_sites = np.array([site(f"led{i}") for i in range(len(cfg.body.base.mocap_leds))])
        self.foot_bodies = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, Names.foot(s)) for s in cfg.sides
        ]
        self._geom_body: list[int] = m.geom_bodyid.tolist()
        # the sole frames of surface feet (an actuated ankle), for the centre of pressure
        self.sole_sites = (
            [site(Names.sole(s)) for s in cfg.sides] if cfg.body.leg.foot.surface else None
        )
        self.torque_limits = np.array([m.actuator_forcerange[a] for a in self._act])
        # the bodies a disturbance may act on: the robot's (services.robot.description), by id
        self.bodies = {
            n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in robot_bodies(cfg)
        }
        if min(self.bodies.values()) < 0:
            lost = [n for n, i in self.bodies.items() if i < 0]
            raise RuntimeError(f"robot_bodies lists {lost}, which the plant MJCF does not have")
        self._measurable = m.opt.integrator in MEASURABLE_INTEGRATORS
        self._zero_gains = False  # the actuator biases hold set_motor_torque's zero gains
        self._support_force = [0.0, 0.0, 0.0]  # the support's force on the base, last step
        self._forces: list[ForceWindow] = []
        self.support_enabled = False
        self._support_target = np.zeros(7)
        # the support's per-step reads as views (base pose, its rotation, CoM offset) and its
        # rotation error buffer
        r, b = self._root_q, self.base_body
        self._root_pos, self._root_quat = self._qpos[r : r + 3], self._qpos[r + 3 : r + 7]
        self._root_vel = self._qvel[self._root_v : self._root_v + 6]
        self._base_xfrc = self._xfrc[b]
        self._base_R = self.data.xmat[b].reshape(3, 3)
        self._base_xpos, self._base_xipos = self.data.xpos[b], self.data.xipos[b]
        self._quat_err = np.zeros(3)
        self.reset()

    # --- state ---------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """mjData.time, kept as a float at each `reset` and `step` (the binding's attribute costs
        ~1 us a read in the loop, ~10 reads a tick): step the plant through `step` only."""
        return self._time

    def reset(self, joints: dict[str, float] | None = None, clearance: float | None = None) -> None:
        """Standing configuration, feet level, lowest foot geometry `clearance` above z = 0."""
        mujoco.mj_resetData(self.model, self.data)
        d = self.data
        self._time = float(d.time)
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
        self._target_quat = self._support_target[3:]
        self._target = self._support_target.tolist()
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

    # take() gathers into a new array (a copy, as fancy indexing, at half its cost)
    def joint_position(self) -> np.ndarray:
        return self._qpos.take(self._qj)

    def joint_velocity(self) -> np.ndarray:
        return self._qvel.take(self._vj)

    def motor_position(self) -> np.ndarray:
        return self._qpos.take(self._qm)

    def motor_velocity(self) -> np.ndarray:
        return self._qvel.take(self._vm)

    def encoders(self) -> tuple[Sequence[float], Sequence[float], Sequence[float]]:
        """(motor_position, motor_velocity, joint_position) as floats, what the boards read."""
        q, v = self._qpos.tolist(), self._qvel.tolist()
        qm, vm, qj = self._enc
        return qm(q), vm(v), qj(q)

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
        self._zero_gains = False
        self.data.ctrl[self._act] = cmd[2] * cmd[0] + cmd[3] * cmd[1] + cmd[4]

    def set_motor_torque(self, tau: np.ndarray | list[float]) -> None:
        """Pure torque command: set_motor_command(0, 0, 0, 0, tau), which the boards call at
        every plant step (a list of floats, or an array), without its (5, n) array: the gains
        (-0.0, as -cmd[2] writes them) only when set_motor_command changed them, ctrl =
        0 * 0 + 0 * 0 + tau = 0.0 + tau. Anything that set_motor_command would refuse goes to
        it, for its error."""
        if type(tau) is list:
            t = tau if set(map(type, tau)) <= _NUMBER else None
        elif isinstance(tau, np.ndarray) and tau.dtype == np.float64:
            t = tau.tolist()
        else:
            t = None
        if t is None or len(t) != len(self._act) or not math.isfinite(sum(t)):  # NaN/inf do
            z = np.zeros(len(self.joint_names))  # (so does a finite sum that overflows: fine)
            self.set_motor_command(z, z, z, z, tau)
            return
        if not self._zero_gains:
            bias = self.model.actuator_biasprm
            bias[self._act, 1] = -0.0
            bias[self._act, 2] = -0.0
            self._zero_gains = True
        self._ctrl_view[self._ctrl] = [0.0 + x for x in t]

    def motor_torque(self) -> np.ndarray:
        """Torque the motors apply now (after the limit clamp)."""
        return self.data.actuator_force[self._act].copy()

    # --- disturbances and support ----------------------------------------------------------
    def body_id(self, body: str) -> int:
        """MuJoCo id of one of the robot's bodies (KeyError naming them for any other)."""
        b = self.bodies.get(body)
        if b is None:
            raise KeyError(f"plant has no body '{body}' (bodies: {', '.join(self.bodies)})")
        return b

    def apply_impulse(
        self, body: str, impulse: np.ndarray, point: np.ndarray | None = None
    ) -> np.ndarray:
        """Instantaneous impulse (world frame, N s) at `point` (body frame) of `body`:
        dv = M^-1 J^T p, with J the point's translational Jacobian. Returns the linear impulse
        the robot received, measured from its momentum (`delivered_impulse`)."""
        m, d = self.model, self.data
        b = self.body_id(body)
        mujoco.mj_forward(m, d)
        p_world = d.xpos[b] + d.xmat[b].reshape(3, 3) @ (np.zeros(3) if point is None else point)
        jacp = np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, jacp, None, p_world, b)
        dv = np.zeros(m.nv)
        mujoco.mj_solveM(
            m, d, dv.reshape(1, -1), (jacp.T @ np.asarray(impulse, float)).reshape(1, -1)
        )
        before = d.qvel.copy()
        d.qvel[:] += dv
        return delivered_impulse(m, d, before, 0.0, self._root_v)

    def add_force(self, window: ForceWindow) -> None:
        """Apply a force window from its start on (KeyError for a body the robot lacks)."""
        self.body_id(window.body)
        window.delivered = np.zeros(3) if self._measurable else np.full(3, np.nan)
        self._forces.append(window)

    def set_support(self, enabled: bool) -> None:
        """Hold the base at its reset pose with a PD (bring-up), or release it."""
        self.support_enabled = enabled

    def _apply_external(self) -> None:
        """Force windows and base support, as `xfrc_applied` (which acts at the body CoM, so
        a force at another point brings its moment about the CoM)."""
        xfrc = self._xfrc
        xfrc.fill(0.0)
        self._support_force = [0.0, 0.0, 0.0]
        self._add_force_windows(xfrc)
        if self.support_enabled:
            self._apply_support()

    def _add_force_windows(self, xfrc: np.ndarray) -> None:
        """The active force windows' forces and moments about each body's CoM, into xfrc."""
        d = self.data
        for w in self._forces:
            if w.active(d.time):
                b = self.bodies[w.body]
                r = d.xmat[b].reshape(3, 3) @ w.point + d.xpos[b] - d.xipos[b]
                xfrc[b, :3] += w.force
                xfrc[b, 3:] += cross3(r, w.force)

    def _apply_support(self) -> None:
        """The bring-up support's PD on the base, added to its `xfrc_applied` row. On plain
        floats, each element the same IEEE operations in the same order as the 3-vector
        expression (f = kp (q* - q) - kd v, ...); only the rotation stays a numpy product
        (BLAS fuses its multiply-adds; ndarray.dot is matmul's gemv at half its call cost)."""
        s = self.cfg.plant.support
        q, vel = self._root_pos.tolist(), self._root_vel.tolist()
        tg = self._target
        kp, kd = s.kp_linear, s.kd_linear
        f = [
            kp * (tg[0] - q[0]) - kd * vel[0],
            kp * (tg[1] - q[1]) - kd * vel[1],
            kp * (tg[2] - q[2]) - kd * vel[2],
        ]
        err = self._quat_err
        mujoco.mju_subQuat(err, self._target_quat, self._root_quat)  # body-frame rotation error
        ka, kw = s.kp_angular, s.kd_angular
        e = err.tolist()
        w = np.array([ka * e[0] - kw * vel[3], ka * e[1] - kw * vel[4], ka * e[2] - kw * vel[5]])
        torque = self._base_R.dot(w).tolist()  # R @ w: the same gemv, less dispatch
        p, c = self._base_xpos.tolist(), self._base_xipos.tolist()
        a = [p[0] - c[0], p[1] - c[1], p[2] - c[2]]  # cross3(xpos - xipos, f), element by element
        m = [a[1] * f[2] - a[2] * f[1], a[2] * f[0] - a[0] * f[2], a[0] * f[1] - a[1] * f[0]]
        row = self._base_xfrc
        x = row.tolist()  # zeros unless a force window acts on the base too
        row[:] = [
            x[0] + f[0], x[1] + f[1], x[2] + f[2],
            x[3] + (torque[0] + m[0]), x[4] + (torque[1] + m[1]), x[5] + (torque[2] + m[2]),
        ]  # fmt: skip
        self._support_force = f

    def step(self, n: int = 1) -> None:
        """Advance `n` plant timesteps (external forces re-evaluated at each one). A force
        window acting in a step adds the impulse it delivered over it to `window.delivered`."""
        m, d = self.model, self.data
        if not self._forces and not self.support_enabled:
            self._xfrc.fill(0.0)
            mujoco.mj_step(m, d, n)
            self._time = float(d.time)
            return
        for _ in range(n):
            active = [w for w in self._forces if w.active(self._time)]
            self._apply_external()
            if not (active and self._measurable):
                mujoco.mj_step(m, d)
                self._time = float(d.time)
                continue
            before = d.qvel.copy()
            mujoco.mj_step(m, d)
            self._time = float(d.time)
            got = delivered_impulse(m, d, before, self.dt, self._root_v)
            got -= self.dt * np.array(self._support_force)  # the bring-up support's share
            total = sum((w.force for w in active), np.zeros(3))
            for w in active:  # windows acting together: each its measured share of the step
                w.delivered = w.delivered + got - self.dt * (total - w.force)

    # --- truth ---------------------------------------------------------------------------
    def ground_truth(self) -> GroundTruth:
        m, d = self.model, self.data
        mujoco.mj_subtreeVel(m, d)
        qpos, qvel, r, v = d.qpos, d.qvel, self._root_q, self._root_v
        return GroundTruth(
            t=float(d.time),
            base_pos=qpos[r : r + 3].copy(),
            base_quat=qpos.take(self._quat_xyzw),
            base_lin_vel=qvel[v : v + 3].copy(),
            base_ang_vel=qvel[v + 3 : v + 6].copy(),
            com=d.subtree_com[self.base_body].copy(),
            com_vel=d.subtree_linvel[self.base_body].copy(),
            base_point=d.site_xpos[self.base_point_site].copy(),
            contact_points=d.site_xpos[self._contact_sites],
            contact_forces=self.foot_contact_forces(),
            q_joint=qpos.take(self._qj),
            qd_joint=qvel.take(self._vj),
            q_motor=qpos.take(self._qm),
            q_passive=qpos.take(self._qp),
            sole_cop=None if self.sole_sites is None else self.sole_centres_of_pressure(),
        )

    def foot_contact_forces(self) -> np.ndarray:
        """World-frame force the environment applies to each foot, (2, 3)."""
        m, d = self.model, self.data
        if not d.ncon:
            return np.zeros((2, 3))
        out = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]  # summed in contact order, as on the array
        f6 = np.zeros(6)
        f3 = f6[:3]
        # the contact arrays read once (not a struct view per contact: it runs every tick)
        con = d.contact
        body = self._geom_body
        frames_t = con.frame.reshape(-1, 3, 3).transpose(0, 2, 1)  # [i] is frame[i].T
        for i, (g1, g2) in enumerate(zip(con.geom1.tolist(), con.geom2.tolist(), strict=True)):
            b1, b2 = body[g1], body[g2]
            for k, fb in enumerate(self.foot_bodies):
                if fb != b1 and fb != b2:
                    continue
                mujoco.mj_contactForce(m, d, i, f6)
                # contact frame rows: normal, tangent1, tangent2; force acts on geom2's body
                fw = frames_t[i].dot(f3).tolist()  # (@: the same gemv, more dispatch)
                acc = out[k]
                if fb == b2:
                    acc[0], acc[1], acc[2] = acc[0] + fw[0], acc[1] + fw[1], acc[2] + fw[2]
                else:  # x - y is x + (-y), bit for bit
                    acc[0], acc[1], acc[2] = acc[0] - fw[0], acc[1] - fw[1], acc[2] - fw[2]
        return np.array(out)

    def sole_centres_of_pressure(self, min_force: float = 1.0) -> np.ndarray:
        """Per foot (2, 3), the centre of pressure of its contacts in its sole frame (x along
        the sole, y across, z along its normal; the rectangle is SoleSurface's): the contact
        points weighted by their normal forces. (0, 0, 0), the sole's centre, for a foot
        under `min_force` N of normal force (contact_forces says which). Surface feet only."""
        if self.sole_sites is None:
            raise ValueError("the centre of pressure is of surface feet (body.leg.foot.surface)")
        m, d = self.model, self.data
        out = np.zeros((2, 3))
        f6 = np.zeros(6)
        body = self._geom_body
        for k, (fb, site) in enumerate(zip(self.foot_bodies, self.sole_sites, strict=True)):
            fn, moment = 0.0, np.zeros(3)
            for i in range(d.ncon):
                c = d.contact[i]
                if fb not in (body[c.geom1], body[c.geom2]):
                    continue
                mujoco.mj_contactForce(m, d, i, f6)  # f6[0]: the normal force, >= 0
                fn += f6[0]
                moment += f6[0] * c.pos
            if fn >= min_force:
                R = d.site_xmat[site].reshape(3, 3)
                out[k] = R.T @ (moment / fn - d.site_xpos[site])
        return out

    def floor_geom(self) -> int:
        return mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, FLOOR)
