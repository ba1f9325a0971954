"""WBLC: model update, KinWBC (eq. 1-10), eq. (17), DynWBC (eq. 11-18) for one control tick.

Takes task targets and per-foot weights/bounds (the planner's job to schedule them, Table 3-4)
and returns the joint commands of section 4.2: q_des, qd_des and the feedforward tau_ff.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.config.control import FrameTaskConfig
from wblc_hil.services.robot.model import RobotModel
from wblc_hil.services.wbc import kernels
from wblc_hil.services.wbc._blas import limit_blas_threads
from wblc_hil.services.wbc.contacts import SurfaceContact
from wblc_hil.services.wbc.dynwbc import (
    ContactModel,
    DynWBC,
    DynWBCResult,
    FootWeights,
    FootWeightsLike,
    Formulation,
    acceleration_command,
)
from wblc_hil.services.wbc.kinwbc import KinWBC, KinWBCResult
from wblc_hil.services.wbc.qp import QPSolver
from wblc_hil.services.wbc.tasks import (
    BodyPostureTask,
    FrameTask,
    JointTask,
    SwingFootTask,
    Task,
)


@dataclass
class BodyTarget:
    """Body posture task target (world): base height, roll, pitch (, yaw if cfg.wbc.body_yaw)."""

    height: float
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    velocity: np.ndarray | None = None  # task-space, same rows as the task
    acceleration: np.ndarray | None = None


@dataclass
class SwingTarget:
    """Swing foot contact-point target (world): position, velocity, acceleration."""

    side: str
    position: np.ndarray
    velocity: np.ndarray | None = None
    acceleration: np.ndarray | None = None


@dataclass
class WblcInput:
    """Everything one tick needs besides the state. Feet and contacts in cfg.sides order."""

    body: BodyTarget
    feet: Sequence[FootWeightsLike]  # per foot: FootWeights or the planner's weights
    contact: tuple[bool, bool]  # feet in contact: KinWBC's N_0 and the hard-contact variant
    swing: SwingTarget | None = None
    joints: Mapping[str, float] = field(default_factory=dict)  # joint-hold targets, if any
    time: float = 0.0  # robot time: the configured frame tasks' target motion (wbc.tasks)


@dataclass
class WblcOutput:
    q_des: np.ndarray  # n_joints
    qd_des: np.ndarray  # n_joints
    tau_ff: np.ndarray  # n_joints
    ok: bool  # QP solved and every output finite
    kin: KinWBCResult
    dyn: DynWBCResult
    timing_us: dict[str, float]


class WBLC:
    """One tick: `step(q, v, inp)`. Task priority (Table 3): body, then swing foot, then joints."""

    def __init__(
        self,
        cfg: RobotConfig,
        robot: RobotModel | None = None,
        *,
        solver: str | QPSolver | None = None,
        formulation: Formulation | None = None,
        contact_model: ContactModel | None = None,
        joint_tasks: list[str] | None = None,
        single_thread_blas: bool = True,
    ):
        """`single_thread_blas`: tiny matrices run 2x faster without OpenBLAS threads (see
        services.wbc._blas); this sets the process-wide BLAS thread count to 1."""
        if single_thread_blas:
            limit_blas_threads(1)
        w = cfg.wbc
        self.cfg = cfg
        self.robot = robot if robot is not None else RobotModel(cfg)
        r = self.robot
        self.kin = KinWBC(r.model, w.svd_threshold)
        self.dyn = DynWBC(
            cfg,
            solver=solver,
            formulation=formulation or w.formulation,
            contact_model=contact_model or w.contact_model,
        )
        self.body_task = BodyPostureTask(r, yaw=w.body_yaw)
        self.swing_tasks = {
            s: SwingFootTask(
                r, s, tilt_velocity=w.swing_tilt_velocity, orientation=w.swing_foot_orientation
            )
            for s in cfg.sides
        }
        self.frame_tasks = [(FrameTask(r, c.frame, c.kind, c.name), c) for c in w.tasks]
        self.joint_task = JointTask(r, joint_tasks) if joint_tasks else None
        self.kp = np.r_[np.full(6, w.kp_body), np.full(r.n_joints, w.kp_joint)]
        self.kd = np.r_[np.full(6, w.kd_body), np.full(r.n_joints, w.kd_joint)]
        # A (with rotor inertia), b + g, J_c, Jc-dot q-dot: filled in place in DynWBC's buffers
        self._A, self._h, self._Jc, self._Jc_dot_qdot = self.dyn.model_buffers()
        # views of pinocchio's M and b + g (eigenpy maps Data's storage; it never moves)
        self._M, self._nle = r.data.M, r.data.nle
        # per foot: its frame, its rows of J_c and Jc-dot q-dot, and whether they are the
        # sole frame's 6-D body rows (surface contact) or the contact point's world-aligned
        # linear rows (point contact); see services.wbc.dynwbc
        self._contact_rows = []
        for k, (c, rows) in enumerate(zip(self.dyn.contacts, self.dyn.f_rows, strict=True)):
            surface = isinstance(c, SurfaceContact)
            if surface and r.sole_frames is None:
                raise ValueError("a surface contact needs body.leg.foot.surface (its sole frame)")
            f = r.sole_frames[k] if surface else r.contact_frames[k]
            self._contact_rows.append((f, self._Jc[rows], self._Jc_dot_qdot[rows], surface))
        # KinWBC's N_0 per contact tuple: the rows of J_c of the feet in contact, as a slice
        # (a view, no copy) when they are contiguous, as they are for two feet
        self._stance_rows: dict[tuple[bool, ...], slice | np.ndarray] = {}
        self._q_joints = slice(int(r.q_index[0]), int(r.q_index[-1]) + 1)
        if not np.array_equal(r.q_index, np.arange(self._q_joints.start, self._q_joints.stop)):
            raise RuntimeError("actuated joints must be contiguous in q")
        self._joint_targets = (
            [r.joint_names[i - 6] for i in self.joint_task.v_index] if self.joint_task else []
        )
        # (robot.updates, q, v) of the last `update_model`, and its duration
        self._model_state: tuple[int, np.ndarray, np.ndarray] | None = None
        self._model_us = 0.0

    def _check_state(self, q: np.ndarray, v: np.ndarray) -> None:
        r = self.robot
        if q.shape != (r.nq,) or v.shape != (r.nv,):
            raise ValueError(f"state shapes {q.shape}, {v.shape}; expected ({r.nq},), ({r.nv},)")
        nq = kernels.quaternion_norm_if_finite(q, v)
        if nq < 0.0:
            raise ValueError("non-finite robot state")
        if abs(nq - 1.0) > 1e-3:
            raise ValueError(f"base quaternion not normalised (|q| = {nq:.6f})")

    def update_model(self, q: np.ndarray, v: np.ndarray) -> None:
        """Check the state, then kinematics and dynamics at (q, v): A (with rotor inertia),
        b + g, J_c, Jc-dot q-dot.

        One pinocchio pass (computeAllTerms: crba, nle, joint Jacobians and the
        zero-acceleration kinematics that J-dot q-dot reads) plus frame placements; the
        contact frames' Jacobians are `RobotModel.frame_motion`'s, which the tasks share."""
        t0 = time.perf_counter()
        self._check_state(q, v)
        r = self.robot
        r.update(q, v)
        kernels.mass_matrix_and_bias(self._M, self._nle, self._A, self._h)  # crba: M's upper
        for f, J_rows, a_rows, surface in self._contact_rows:
            # a sole: all 6 rows, in its own axes; a point: the 3 linear world-aligned rows
            J, a = r.frame_motion_local(f) if surface else r.frame_motion(f)
            kernels.leading_rows(J, a, J_rows, a_rows)
        self._model_state = (r.updates, q, v)
        self._model_us = (time.perf_counter() - t0) * 1e6

    def _stance_jacobian(self, contact: tuple[bool, ...]) -> np.ndarray | None:
        """Rows of J_c of the feet in contact (KinWBC's N_0), None if none or disabled."""
        rows = self._stance_rows.get(contact)
        if rows is None:
            f_rows = self.dyn.f_rows
            on = zip(f_rows, contact, strict=True)
            idx = [i for f, c in on if c for i in range(f.start, f.stop)]
            contiguous = idx == list(range(idx[0], idx[0] + len(idx))) if idx else False
            rows = slice(idx[0], idx[-1] + 1) if contiguous else np.array(idx, dtype=int)
            self._stance_rows[contact] = rows
        if not self.cfg.wbc.contact_null_space or not contact.count(True):
            return None
        return self._Jc[rows]

    def step(
        self, q: np.ndarray, v: np.ndarray, inp: WblcInput, *, model_updated: bool = False
    ) -> WblcOutput:
        """One tick at (q, v). `model_updated=True`: `update_model(q, v)` was just called
        with these very arrays (a caller that reads the updated model first, e.g. for the
        stance feet's height) and is not repeated; its time is reported as `model_us`."""
        clock = time.perf_counter
        r = self.robot
        if model_updated:
            st = self._model_state
            if st is None or st[0] != r.updates or st[1] is not q or st[2] is not v:
                raise ValueError("step(model_updated=True) needs update_model(q, v) just before")
            t_model = clock()
            t0 = t_model - self._model_us * 1e-6
        else:
            t0 = clock()
            self.update_model(q, v)
            t_model = clock()
        b = inp.body
        bt = self.body_task
        target = (b.height, b.roll, b.pitch, b.yaw) if bt.yaw else (b.height, b.roll, b.pitch)
        bt.set_target(target, b.velocity, b.acceleration)
        bt.compute(r, q)
        tasks: list[Task] = [bt]
        if inp.swing is not None:
            st = self.swing_tasks.get(inp.swing.side)
            if st is None:
                raise ValueError(f"unknown swing side '{inp.swing.side}'")
            sw = inp.swing
            if st.orientation:  # the foot flat, at the body's yaw; at rest in orientation
                st.set_target(
                    [*sw.position, 0.0, 0.0, b.yaw],
                    None if sw.velocity is None else [*sw.velocity, 0.0, 0.0, 0.0],
                    None if sw.acceleration is None else [*sw.acceleration, 0.0, 0.0, 0.0],
                )
            else:
                st.set_target(sw.position, sw.velocity, sw.acceleration)
            st.compute(r, q)
            tasks.append(st)
        for ft, c in self.frame_tasks:
            frame_target(ft, c, inp.time, b.yaw)
            ft.compute(r, q)
            tasks.append(ft)
        if self.joint_task is not None:
            jt = self.joint_task
            try:
                jt.set_target([inp.joints[n] for n in self._joint_targets])
            except KeyError as e:
                raise ValueError(f"joint task needs a target for {e}") from None
            jt.compute(r, q)
            tasks.append(jt)
        contact = tuple(inp.contact)
        kin = self.kin.solve(q, v, tasks, self._stance_jacobian(contact))
        qdd_cmd = acceleration_command(kin.qdd_des, kin.qd_des, v, kin.delta_q, self.kp, self.kd)
        t_kin = clock()
        dyn = self.dyn.solve(
            qdd_cmd, self._A, self._h, self._Jc, self._Jc_dot_qdot, inp.feet, contact
        )
        t_dyn = clock()
        q_des = kin.q_des[self._q_joints]
        qd_des = kin.qd_des[6:]
        ok = dyn.ok and kernels.all_finite(q_des, qd_des)
        return WblcOutput(
            q_des=q_des,
            qd_des=qd_des,
            tau_ff=dyn.tau,
            ok=ok,
            kin=kin,
            dyn=dyn,
            timing_us={
                "model_us": (t_model - t0) * 1e6,
                "kinwbc_us": (t_kin - t_model) * 1e6,
                "dynwbc_build_us": dyn.build_us,
                "dynwbc_solve_us": dyn.solve_us,
                "dynwbc_us": (t_dyn - t_kin) * 1e6,
                "total_us": (t_dyn - t0) * 1e6,
            },
        )

    def default_feet(self, contact: tuple[bool, bool]) -> tuple[FootWeights, FootWeights]:
        """Table 4 end values: stance weights for feet in contact, swing weights otherwise."""
        w = self.cfg.wbc
        st, sw = FootWeights.from_config(w.stance), FootWeights.from_config(w.swing)
        return tuple(st if c else sw for c in contact)  # type: ignore[return-value]

    def standing_state(self, clearance: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Neutral joints, base height such that the contact points are `contact_height` +
        clearance above the floor (z = 0); zero velocity."""
        r = self.robot
        q = r.neutral()
        r.update(q, np.zeros(r.nv))
        z = min(r.data.oMf[f].translation[2] for f in r.contact_frames)
        q[2] = self.cfg.body.leg.foot.contact_height + clearance - z
        return q, np.zeros(r.nv)


def frame_target(task: FrameTask, c: FrameTaskConfig, t: float, yaw: float) -> None:
    """A configured frame task's target at time t (wbc.tasks), in the body task's yaw."""
    if c.kind == "orientation":
        roll, pitch, dyaw = c.target
        task.set_target((roll, pitch, yaw + dyaw))
        return
    x, v, a = np.asarray(c.target, dtype=float), np.zeros(3), np.zeros(3)
    if c.motion is not None:
        w = 2.0 * math.pi / c.motion.period_s
        amp = np.asarray(c.motion.amplitude, dtype=float)
        x = x + amp * math.sin(w * t)
        v = amp * w * math.cos(w * t)
        a = -amp * w * w * math.sin(w * t)
    if c.kind == "relative_position":
        cy, sy = math.cos(yaw), math.sin(yaw)
        Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        x, v, a = Rz @ x, Rz @ v, Rz @ a
    task.set_target(x, v, a)
