"""The wblc's per-tick job: sample the planner's current `Plan` and run WBLC on it.

Plain math, no I/O: the wblc service (services.wblc_service) wires it to Zenoh. Per tick:
- body task (Table 3, priority 1): base height above the stance contact points from the
  plan's height profile, roll 0, pitch cfg.wbc.body_pitch;
- swing foot task (priority 2) in swing phases, sampled from the plan's swing trajectory;
- DynWBC weights and force bounds from the plan's contact schedule (Table 4);
- KinWBC's initial null space: the contacts the plan says are supporting;
- touchdown blend (section 6.1): the swing leg's joint position command at the end of the
  swing is blended into KinWBC's over the transition.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.planner.plan import Phase, Plan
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
            joint_tasks=list(cfg.wbc.held_joints) or None,
        )
        self._held = dict(cfg.wbc.held_joints)
        self.robot = self.wblc.robot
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
        body = BodyTarget(
            height=sum(feet_z) / len(feet_z) + h,
            roll=0.0,
            pitch=self._pitch,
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
                body=body, feet=feet, contact=support, swing=swing, joints=self._held, time=t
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
