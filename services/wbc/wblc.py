"""WBLC: model update, KinWBC (eq. 1-10), eq. (17), DynWBC (eq. 11-18) for one control tick.

Takes task targets and per-foot weights/bounds (the planner's job to schedule them, Table 3-4)
and returns the joint commands of section 4.2: q_des, qd_des and the feedforward tau_ff.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.robot.model import WORLD_ALIGNED, RobotModel
from wblc_hil.services.wbc._blas import limit_blas_threads
from wblc_hil.services.wbc.dynwbc import (
    ContactModel,
    DynWBC,
    DynWBCResult,
    FootWeights,
    Formulation,
    acceleration_command,
)
from wblc_hil.services.wbc.kinwbc import KinWBC, KinWBCResult
from wblc_hil.services.wbc.qp import QPSolver
from wblc_hil.services.wbc.tasks import BodyPostureTask, JointTask, SwingFootTask, Task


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
    feet: tuple[FootWeights, FootWeights]
    contact: tuple[bool, bool]  # feet in contact: KinWBC's N_0 and the hard-contact variant
    swing: SwingTarget | None = None
    joints: Mapping[str, float] = field(default_factory=dict)  # joint-hold targets, if any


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
            s: SwingFootTask(r, s, tilt_velocity=w.swing_tilt_velocity) for s in cfg.sides
        }
        self.joint_task = JointTask(r, joint_tasks) if joint_tasks else None
        self.kp = np.r_[np.full(6, w.kp_body), np.full(r.n_joints, w.kp_joint)]
        self.kd = np.r_[np.full(6, w.kd_body), np.full(r.n_joints, w.kd_joint)]
        self._A = np.zeros((r.nv, r.nv))
        nv = r.nv
        lower = np.tril_indices(nv, -1)
        self._lower = lower[0] * nv + lower[1]  # flat indices of A's strict lower triangle
        self._upper = lower[1] * nv + lower[0]  # and of their mirror images
        self._Jc = np.zeros((3 * len(cfg.sides), r.nv))
        self._Jc_dot_qdot = np.zeros(3 * len(cfg.sides))
        self._stance_rows: dict[tuple[bool, ...], np.ndarray] = {}
        self._q_joints = slice(int(r.q_index[0]), int(r.q_index[-1]) + 1)
        if not np.array_equal(r.q_index, np.arange(self._q_joints.start, self._q_joints.stop)):
            raise RuntimeError("actuated joints must be contiguous in q")

    def _check_state(self, q: np.ndarray, v: np.ndarray) -> None:
        r = self.robot
        if q.shape != (r.nq,) or v.shape != (r.nv,):
            raise ValueError(f"state shapes {q.shape}, {v.shape}; expected ({r.nq},), ({r.nv},)")
        if not math.isfinite(q.sum() + v.sum()):  # finite iff every entry is
            raise ValueError("non-finite robot state")
        nq = math.sqrt(q[3] * q[3] + q[4] * q[4] + q[5] * q[5] + q[6] * q[6])
        if abs(nq - 1.0) > 1e-3:
            raise ValueError(f"base quaternion not normalised (|q| = {nq:.6f})")

    def update_model(self, q: np.ndarray, v: np.ndarray) -> None:
        """Kinematics and dynamics at (q, v): A (with rotor inertia), b + g, J_c, Jc-dot q-dot.

        One pinocchio pass (computeAllTerms: crba, nle, joint Jacobians and the
        zero-acceleration kinematics that J-dot q-dot reads) plus frame placements; the
        tasks read the same data afterwards."""
        r = self.robot
        model, data = r.model, r.data
        r.update(q, v)
        A = self._A
        np.copyto(A, data.M)
        flat = A.reshape(-1)  # crba fills the upper triangle; mirror it in place
        flat[self._lower] = flat[self._upper]
        Jc, jd = self._Jc, self._Jc_dot_qdot
        for k, f in enumerate(r.contact_frames):
            Jc[3 * k : 3 * k + 3] = pin.getFrameJacobian(model, data, f, WORLD_ALIGNED)[:3]
            jd[3 * k : 3 * k + 3] = pin.getFrameClassicalAcceleration(
                model, data, f, WORLD_ALIGNED
            ).linear

    def _stance_jacobian(self, contact: tuple[bool, ...]) -> np.ndarray | None:
        """Rows of J_c of the feet in contact (KinWBC's N_0), None if none or disabled."""
        rows = self._stance_rows.get(contact)
        if rows is None:
            rows = np.array(
                [3 * k + i for k, c in enumerate(contact) if c for i in range(3)], dtype=int
            )
            self._stance_rows[contact] = rows
        if not self.cfg.wbc.contact_null_space or rows.size == 0:
            return None
        return self._Jc[rows]

    def step(self, q: np.ndarray, v: np.ndarray, inp: WblcInput) -> WblcOutput:
        clock = time.perf_counter
        t0 = clock()
        self._check_state(q, v)
        r = self.robot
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
            st.set_target(inp.swing.position, inp.swing.velocity, inp.swing.acceleration)
            st.compute(r, q)
            tasks.append(st)
        if self.joint_task is not None:
            jt = self.joint_task
            names = [r.joint_names[i - 6] for i in jt.v_index]
            try:
                jt.set_target([inp.joints[n] for n in names])
            except KeyError as e:
                raise ValueError(f"joint task needs a target for {e}") from None
            jt.compute(r, q)
            tasks.append(jt)
        kin = self.kin.solve(q, v, tasks, self._stance_jacobian(tuple(inp.contact)))
        qdd_cmd = acceleration_command(kin.qdd_des, kin.qd_des, v, kin.delta_q, self.kp, self.kd)
        t_kin = clock()
        dyn = self.dyn.solve(
            qdd_cmd, self._A, r.data.nle, self._Jc, self._Jc_dot_qdot, inp.feet, inp.contact
        )
        t_dyn = clock()
        q_des = kin.q_des[self._q_joints]
        qd_des = kin.qd_des[6:]
        ok = dyn.ok and math.isfinite(q_des.sum() + qd_des.sum())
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
