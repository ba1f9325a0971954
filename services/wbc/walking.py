"""The wblc's per-tick job: sample the planner's current `Plan` and run WBLC on it.

Plain math, no I/O: the wblc service (services.wblc_service) wires it to Zenoh. Per tick:
- body task (Table 3, priority 1): base height above the stance contact points from the
  plan's height profile, roll 0, pitch cfg.wbc.body_pitch;
- swing foot task (priority 2) in swing phases, sampled from the plan's swing trajectory;
- DynWBC weights and force bounds from the plan's contact schedule (Table 4);
- KinWBC's initial null space: the contacts the plan says are supporting;
- touchdown blend (section 6.1): the swing leg's joint position command at the end of the
  swing is blended into KinWBC's over the transition;
- heading (cfg.wbc.heading_joints, DRACO's hip yaw; the plan's planned heading psi(t)): the
  body yaw target is psi(t) (with cfg.wbc.body_yaw), and the lowest-priority joint task turns
  each foot's hip yaw. A foot on the ground cannot turn (friction holds it; the controller's
  point contact does not know that), so its hip yaw is what turns the body: its target is
  q + (yaw_base - psi), which rotates the body onto psi about the planted foot. The swing
  foot turns, minimum-jerk over the swing, from its yaw at lift-off to psi at the planned
  landing: target q + (yaw_des - yaw_foot). With psi = 0 held it keeps the feet and the body
  along world x.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.planner.plan import Phase, Plan
from wblc_hil.services.planner.swing import min_jerk
from wblc_hil.services.robot.model import RobotModel
from wblc_hil.services.wbc.dynwbc import ContactModel, Formulation
from wblc_hil.services.wbc.wblc import WBLC, BodyTarget, SwingTarget, WblcInput, WblcOutput

SWING_PHASES = (Phase.SWING,)


@dataclass
class JointCommand:
    """What the wblc sends to the joints (section 4.2): link-side position and velocity
    targets and the feedforward torque. Eq. (20)'s spring compensation is applied in one
    place, downstream (see bridge.gateway)."""

    q_des: np.ndarray
    qd_des: np.ndarray
    tau_ff: np.ndarray
    ok: bool


def _yaw(R: np.ndarray) -> float:
    """Heading of a rotation matrix: the yaw of its x axis projected on the floor."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def _wrap(a: float) -> float:
    """a in (-pi, pi]."""
    return float(np.angle(np.exp(1j * a)))


def supporting(plan: Plan) -> tuple[bool, bool]:
    """Feet the plan treats as supporting (cfg.sides order): all but a swinging foot."""
    if plan.phase in SWING_PHASES:
        return (plan.swing_side != "right", plan.swing_side != "left")
    return (True, True)


class WalkingController:
    """Plan + state -> joint commands, one tick at a time."""

    def __init__(
        self,
        cfg: RobotConfig,
        robot: RobotModel | None = None,
        *,
        formulation: Formulation | None = None,
        solver: str | None = None,
        contact_model: ContactModel | None = None,
    ):
        """`contact_model`: DynWBC's "soft" contacts (the paper, section 4.1.2) or the "hard"
        xdd_c = 0 variant it is compared against; default cfg.wbc.contact_model."""
        self.cfg = cfg
        self.wblc = WBLC(
            cfg,
            robot,
            formulation=formulation,
            solver=solver,
            contact_model=contact_model,
            joint_tasks=self._joint_task_names(cfg) or None,
        )
        self._held = dict(cfg.wbc.held_joints)
        self.robot = self.wblc.robot
        # side -> (joint, its q index, its v index): the heading joints not held
        self._steer = {
            s: (
                j,
                int(self.robot.q_index[self.robot.joint_names.index(j)]),
                int(self.robot.v_index[self.robot.joint_names.index(j)]),
            )
            for s, j in cfg.wbc.heading_joints.items()
            if j not in self._held
        }
        self._joints = dict(self._held)  # the joint task's targets, steered ones per tick
        self._swing_yaw0: tuple[float, float] | None = None  # (swing t0, foot yaw at lift-off)
        n = self.robot.n_joints
        self._side_joints = {
            s: np.array([i for i, j in enumerate(self.robot.joint_names) if j.startswith(s)])
            for s in cfg.sides
        }
        self._last_q_des = np.zeros(n)
        self._frozen: tuple[int, np.ndarray] | None = None  # (plan seq, swing leg q_des)
        self.last: WblcOutput | None = None
        self._zero_rate = [0.0] * (self.wblc.body_task.dim - 1)  # the plan moves the height only
        self._pitch = self.cfg.wbc.body_pitch

    @staticmethod
    def _joint_task_names(cfg: RobotConfig) -> list[str]:
        """The joint task's joints: the held ones, then the heading joints not held."""
        held = list(cfg.wbc.held_joints)
        steer = cfg.wbc.heading_joints
        bad = [s for s in steer if s not in cfg.sides]
        if bad:
            raise ValueError(f"wbc.heading_joints: unknown sides {bad} (sides: {cfg.sides})")
        missing = [j for j in steer.values() if j not in cfg.joint_names]
        if missing:
            raise ValueError(f"wbc.heading_joints: no joints {missing} in {cfg.joint_names}")
        return held + [j for j in steer.values() if j not in held]

    def _steer_targets(self, t: float, q: np.ndarray, plan: Plan, psi: float) -> None:
        """Hip-yaw targets of the heading joints (module docstring), into self._joints."""
        r = self.robot
        data = r.data
        yaw_base = _yaw(data.oMf[r.base_frame].rotation)
        swinging = plan.swing_side if plan.phase in SWING_PHASES and plan.swing else None
        for side, (joint, iq, iv) in self._steer.items():
            foot = r.foot_frames[r.cfg.sides.index(side)]
            # d(foot yaw)/dq of this joint: +1 about +z, -1 for a mirrored (right) hip yaw
            gain = float(r.frame_motion(foot)[0][5, iv])
            if abs(gain) < 0.5:  # the joint no longer turns the foot about the vertical
                raise ValueError(f"heading joint {joint} turns its foot by {gain:.2f} rad/rad")
            if side == swinging:
                yaw_foot = _yaw(data.oMf[foot].rotation)
                sw = plan.swing
                t0 = sw.params.t0
                if self._swing_yaw0 is None or self._swing_yaw0[0] != t0:
                    self._swing_yaw0 = (t0, yaw_foot)
                land = psi if plan.heading is None else plan.heading.at(sw.end_time)[0]
                y0 = self._swing_yaw0[1]
                s0 = min_jerk((t - t0) / sw.params.duration)[0]
                yaw_des = y0 + s0 * _wrap(land - y0)
                self._joints[joint] = float(q[iq]) + _wrap(yaw_des - yaw_foot) / gain
            else:  # the planted foot stays: turning the joint turns the body the other way
                self._joints[joint] = float(q[iq]) + _wrap(yaw_base - psi) / gain

    def step(self, t: float, q: np.ndarray, v: np.ndarray, plan: Plan) -> JointCommand:
        """One tick. `q`, `v` in the control model's convention (services.robot.model).

        The model is updated once: the stance reference below reads the same update that
        WBLC.step then uses (`model_updated=True`)."""
        r, w = self.robot, self.wblc
        support = supporting(plan)
        w.update_model(q, v)
        data, model = r.data, r.model
        feet_z = [
            pin.updateFramePlacement(model, data, f).translation[2]
            for f, c in zip(r.contact_frames, support, strict=True)
            if c
        ]
        h, hd, hdd = plan.body_height.at(t)
        psi = 0.0 if plan.heading is None else plan.heading.at(t)[0]
        if self._steer:
            self._steer_targets(t, q, plan, psi)
        body = BodyTarget(
            height=sum(feet_z) / len(feet_z) + h,
            roll=0.0,
            pitch=self._pitch,
            yaw=psi,
            velocity=[hd, *self._zero_rate],
            acceleration=[hdd, *self._zero_rate],
        )
        swing = None
        if plan.phase in SWING_PHASES and plan.swing is not None:
            p, pd, pdd = plan.swing.sample(t)
            swing = SwingTarget(plan.swing_side, p, pd, pdd)
        # the planner's weights as they are: DynWBC reads w_r, w_c, fz_max of any object
        feet = plan.schedule.at(t)
        out = w.step(
            q,
            v,
            WblcInput(
                body=body, feet=feet, contact=support, swing=swing, joints=self._joints, time=t
            ),
            model_updated=True,
        )
        q_des = out.q_des.copy()
        blend = plan.touchdown_blend
        if blend is not None and plan.phase == Phase.TOUCHDOWN:
            idx = self._side_joints[blend.side]
            if self._frozen is None or self._frozen[0] != plan.seq:
                self._frozen = (plan.seq, self._last_q_des[idx].copy())
            bw = blend.weight(t)
            q_des[idx] = bw * self._frozen[1] + (1.0 - bw) * q_des[idx]
        self._last_q_des = q_des
        self.last = out
        # qd_des and tau_ff are new arrays every tick (WBLC.step): no copies needed
        return JointCommand(q_des, out.qd_des, out.tau_ff, out.ok)
