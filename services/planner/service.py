"""The planner process: the walking state machine and TVR (section 6.1) on the estimator's
base-point state, publishing event-driven plans.

Per BaseEstimate (tick k, in order): update the state machine; publish the Plan when it
changed; then publish `clock/planner` (tick k, the plan id in force), which the wblc waits
for in lockstep, so every run with the same inputs plans the same footsteps. Walking targets
come from the scenario (robot-time schedule) and from UserCommand messages.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from wblc_hil.services import msgs
from wblc_hil.services.config.scenario import Scenario, Target
from wblc_hil.services.planner.messages import plan_to_msg
from wblc_hil.services.planner.state_machine import PlannerInput, WalkingStateMachine
from wblc_hil.services.planner.tvr import WalkingTarget
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.service import Service, ServiceContext


def yaw_of(q: msgs.Quat) -> float:
    """Heading of a (x, y, z, w) quaternion: the yaw of its ZYX Euler angles."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def walking_target(
    target: Target, t: float, com_xy: np.ndarray, heading: float = 0.0
) -> WalkingTarget | None:
    """A scenario target in force from time t, as the TVR's moving x_des (eq. 26);
    None for "stop". A velocity target starts from where the CoM is now; `heading` is the
    planned heading at t (the previous target's), which the new one continues from at its
    yaw rate (its velocity is in that heading frame)."""
    if target.mode == "velocity":
        return WalkingTarget(
            (float(com_xy[0]), float(com_xy[1])),
            tuple(target.velocity),
            t0=t,
            heading=float(heading),
            yaw_rate=float(target.yaw_rate or 0.0),
        )
    if target.mode == "position":
        return WalkingTarget(tuple(target.position), t0=t, heading=float(heading))
    return None


def planned_heading(target: WalkingTarget | None, t: float) -> float:
    """The heading a new target continues from: the current one's at t (0: none yet)."""
    return 0.0 if target is None else target.heading_at(t)


class PlannerService(Service):
    name = "planner"

    def __init__(self, ctx: ServiceContext):
        super().__init__(ctx)
        cfg = ctx.robot
        self.period_ns = msgs.period_ns(cfg.wbc.rate_hz)
        self.sm = WalkingStateMachine(cfg)
        self.scenario: Scenario | None = ctx.scenario
        self._target_index = -1  # scenario targets applied so far
        self.plans_published = 0
        self.lockstep = ctx.mode == "lockstep"
        self._tick_msg = msgs.TickClock(period_ns=self.period_ns)

    def setup(self) -> None:
        # real time: the estimator's slower stream for the planner, and only the newest
        # estimate of it is decoded and planned on (the ones it replaced are superseded, not
        # decoded: a backlog must not cost the planner its rate)
        if self.lockstep:
            self.estimates = self.queue(K.BASE_ESTIMATE)
        else:
            self.estimates = self.latest(K.PLANNER_ESTIMATE)
        self.user = self.latest(K.USER_COMMAND)
        self.pub_plan = self.publisher(K.PLAN)
        if self.lockstep:
            self.pub_tick = self.publisher(K.PLANNER_TICK)

    def _apply_targets(self, t: float, com_xy: np.ndarray) -> None:
        if self.scenario is not None:
            targets = self.scenario.targets
            while self._target_index + 1 < len(targets) and targets[self._target_index + 1].t <= t:
                self._target_index += 1
                psi = planned_heading(self.sm.target, t)
                self._set(walking_target(targets[self._target_index], t, com_xy, psi))
        cmd = self.user.take()
        if cmd is not None:
            psi = planned_heading(self.sm.target, t)  # a user velocity: in the heading frame
            if cmd.mode == msgs.UserCommandMode.USER_VELOCITY:
                v = (cmd.target_velocity.x, cmd.target_velocity.y)
                self._set(WalkingTarget((float(com_xy[0]), float(com_xy[1])), v, t0=t, heading=psi))
            elif cmd.mode == msgs.UserCommandMode.USER_POSITION:
                p = (cmd.target_position.x, cmd.target_position.y)
                self._set(WalkingTarget(p, t0=t, heading=psi))
            else:
                self._set(None)

    def _set(self, target: WalkingTarget | None) -> None:
        if target is None:
            self.sm.walking = False  # finish the current step, then stand in double stance
        else:
            self.sm.walking = True
            self.sm.set_target(target)

    def step(self) -> bool:
        if not self.lockstep:  # real time: the newest estimate only (the others are stale)
            est = self.estimates.take()  # the ones it replaced: `superseded`
            if est is None:
                return False
            self.plan_one(est)
            return True
        worked = False
        for est in self.estimates.drain():
            self.plan_one(est)
            worked = True
        return worked

    def plan_one(self, est: msgs.BaseEstimate) -> None:
        if len(est.contacts) != 2 or len(est.foot_positions) != 2:
            raise ValueError(
                f"estimate needs 2 contacts and 2 foot positions, got "
                f"{len(est.contacts)} and {len(est.foot_positions)}"
            )
        stamp = est.header.stamp_ns
        t = msgs.seconds(stamp)
        com = np.array([est.position.x, est.position.y, est.position.z])
        self._apply_targets(t, com[:2])
        feet = np.array([[f.x, f.y, f.z] for f in est.foot_positions])
        vel = (est.velocity.x, est.velocity.y, est.velocity.z)
        inp = PlannerInput.make(
            t, tuple(est.contacts), com, vel, feet, heading=yaw_of(est.orientation)
        )
        plan = self.sm.update(inp)
        if self.sm.changed:
            # the x_des(t) in force travels with the plan: the log then holds the reference
            # the path is judged against (Fig. 9b, `wblc-hil review`); the wblc ignores it
            self.pub_plan.publish(plan_to_msg(replace(plan, reference=self.sm.target)), stamp)
            self.plans_published += 1
        if self.lockstep:  # the wblc waits for it; real time sends no lockstep-only traffic
            m = self._tick_msg
            m.tick, m.plan_id = stamp // self.period_ns, plan.seq
            self.pub_tick.publish(m, stamp)
