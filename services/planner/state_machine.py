"""Walking state machine, paper section 6.1, Table 2 and Fig. 6, plus the bring-up.

    LIFT (lift_s) -> HOLD (initial_hold_s) -> DOUBLE_STANCE -> LIFTOFF(s) -> SWING(s)
      -> TOUCHDOWN(s) -> DOUBLE_STANCE -> LIFTOFF(other side) -> ...

The first swing side is cfg.planner.first_swing (right). Timed phases end at their planned
end time. A swing ends at the first tick whose contact switch is closed once
min_fraction_before_contact of the planned swing has passed (early touchdown); after the
planned swing time the foot keeps descending at descend_speed until contact. At mid-swing the
TVR planner picks the footstep from the estimated CoM state and the swing trajectory is
re-planned to it. Every plan change gets a new `seq`; `changed` tells the caller to publish.

ContactSchedule (services.planner.schedule) is re-exported here: each phase ramps each foot's
DynWBC weights from their values at the switch to the phase's target (Table 4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from wblc_hil.services.planner.plan import (
    BodyHeightProfile,
    HeadingProfile,
    Phase,
    Plan,
    TouchdownBlend,
)
from wblc_hil.services.planner.schedule import ContactSchedule, FootWeights
from wblc_hil.services.planner.swing import SwingTrajectory
from wblc_hil.services.planner.tvr import Footstep, TVRPlanner, WalkingTarget, lateral_sign

__all__ = ["ContactSchedule", "Phase", "Plan", "PlannerInput", "WalkingStateMachine"]

SIDES = ("right", "left")


@dataclass(frozen=True)
class PlannerInput:
    """One tick of estimates. Per-foot arrays are in cfg.sides order (right, left)."""

    time: float
    contact: tuple[bool, bool]  # contact switches
    com_pos: NDArray = field(repr=False)  # (3,) CoM stand-in (base point), world
    com_vel: NDArray = field(repr=False)  # (3,)
    foot_pos: NDArray = field(repr=False)  # (2, 3) contact points, world
    heading: float = 0.0  # base yaw: step limits and the default swing target follow it

    @classmethod
    def make(
        cls,
        time: float,
        contact: tuple[bool, bool],
        com_pos: ArrayLike,
        com_vel: ArrayLike,
        foot_pos: ArrayLike,
        heading: float = 0.0,
    ) -> PlannerInput:
        """Validated constructor: shapes and finiteness, with a specific error."""
        arrays = {
            "com_pos": (np.asarray(com_pos, dtype=float), (3,)),
            "com_vel": (np.asarray(com_vel, dtype=float), (3,)),
            "foot_pos": (np.asarray(foot_pos, dtype=float), (2, 3)),
        }
        for name, (a, shape) in arrays.items():
            if a.shape != shape:
                raise ValueError(f"planner input {name} must have shape {shape}, got {a.shape}")
            # the sum is finite iff every entry is (short of 1e308 overflow); a third of
            # np.all(np.isfinite(a))'s cost on 3 to 6 numbers
            if not math.isfinite(sum(a.ravel().tolist())):
                raise ValueError(f"planner input {name} is not finite: {a}")
        if not (math.isfinite(time) and math.isfinite(heading)):
            raise ValueError(f"planner input time/heading not finite: {time}, {heading}")
        if len(contact) != 2:
            raise ValueError(f"contact needs one flag per foot (right, left), got {contact}")
        return cls(
            float(time),
            (bool(contact[0]), bool(contact[1])),
            arrays["com_pos"][0],
            arrays["com_vel"][0],
            arrays["foot_pos"][0],
            float(heading),
        )


class WalkingStateMachine:
    """Per-tick phase logic; `update` returns the current Plan."""

    def __init__(self, cfg, target: WalkingTarget | None = None, walking: bool = True) -> None:
        """cfg: a services.config.RobotConfig (uses cfg.planner and cfg.wbc)."""
        if tuple(cfg.sides) != SIDES:
            raise ValueError(f"planner expects sides {SIDES}, config has {cfg.sides}")
        self.pc = cfg.planner
        self.tvr = TVRPlanner.from_config(cfg.planner)
        self._redecide = cfg.planner.redecide
        self.standing_height = float(cfg.wbc.body_height)
        # The body task controls the base height; the input is the base point (paper 6.3),
        # a fixed torso point this far above the base origin (upright body).
        self.base_point_z = float(cfg.body.base.base_point[2])
        self.stance_w = FootWeights.from_config(cfg.wbc.stance)
        self.swing_w = FootWeights.from_config(cfg.wbc.swing)
        self.target = target
        self.walking = walking
        self.next_side = cfg.planner.first_swing
        self.plan: Plan | None = None
        self.changed = False
        self.footsteps: list[Footstep] = []
        self.touchdowns: list[tuple[str, float, bool]] = []  # (side, time, early)
        self._seq = 0
        self._heading_due = False  # set_target changed the planned heading

    def set_target(self, target: WalkingTarget) -> None:
        """A new (possibly moving, possibly turning) walking target; used from the next
        footstep on. A new planned heading is published at once (the next `update` re-issues
        the current plan with it): the wblc turns the body to it every tick."""
        self.target = target
        new = HeadingProfile.of(target)
        self._heading_due = self.plan is not None and self.plan.heading != new

    # ---- phase entry -------------------------------------------------------------------
    def _new(self, phase: Phase, t0: float, end: float | None, **kw) -> Plan:
        self._seq += 1
        prev = self.plan
        side = kw.pop("swing_side", None)
        targets = (self.stance_w, self.stance_w)
        if phase in (Phase.LIFTOFF, Phase.SWING):
            targets = tuple(self.swing_w if s == side else self.stance_w for s in SIDES)
        ramp_end = end if phase in (Phase.LIFTOFF, Phase.TOUCHDOWN) else t0
        schedule = ContactSchedule.ramp_from(
            prev.schedule if prev else None, t0, ramp_end, targets, self.pc.fz_max_blend
        )
        body = kw.pop("body_height", None)
        if body is None:
            z = prev.body_height.z1 if prev else self.standing_height
            body = BodyHeightProfile(z, z, t0, t0)
        heading = HeadingProfile.of(self.target)
        return Plan(self._seq, phase, t0, end, side, schedule, body, heading=heading, **kw)

    def _enter_next(self, t0: float, inp: PlannerInput) -> Plan:
        """The phase that follows self.plan, starting at t0."""
        ph, pc = self.pc.phases, self.pc
        cur = self.plan
        if cur.phase == Phase.LIFT:
            return self._new(Phase.HOLD, t0, t0 + ph.initial_hold_s)
        if cur.phase in (Phase.HOLD, Phase.TOUCHDOWN):
            end = t0 + ph.double_stance_s if self.walking else None
            return self._new(Phase.DOUBLE_STANCE, t0, end)
        if cur.phase == Phase.DOUBLE_STANCE:
            return self._new(Phase.LIFTOFF, t0, t0 + ph.transition_s, swing_side=self.next_side)
        if cur.phase == Phase.LIFTOFF:
            side = cur.swing_side
            i, j = SIDES.index(side), 1 - SIDES.index(side)
            swing = SwingTrajectory.default(
                inp.foot_pos[i], inp.foot_pos[j], inp.com_pos, side, t0, ph.swing_s,
                pc.swing, inp.heading,
            )  # fmt: skip
            if pc.swing.default_target == "tvr":
                swing = swing.aimed(self._liftoff_footstep(inp, side, t0).position)
            return self._new(Phase.SWING, t0, t0 + ph.swing_s, swing_side=side, swing=swing)
        if cur.phase == Phase.SWING:
            side = cur.swing_side
            self.next_side = "left" if side == "right" else "right"
            return self._new(
                Phase.TOUCHDOWN,
                t0,
                t0 + ph.transition_s,
                swing_side=side,
                touchdown_blend=TouchdownBlend(side, t0, ph.transition_s),
                footstep=cur.footstep,  # the TVR target this touchdown aimed at
            )
        raise AssertionError(f"no successor for {cur.phase}")

    def _tvr_footstep(
        self, inp: PlannerInput, t: float, swing_side: str, to_swing_end: float
    ) -> Footstep:
        """TVR footstep (eq. 26) from this tick's CoM state, predicted to the landing: the rest
        of the swing and a fraction of the touchdown transition."""
        stance = inp.foot_pos[1 - SIDES.index(swing_side)]
        horizon = to_swing_end + self.pc.prediction_transition_fraction * (
            self.pc.phases.transition_s
        )
        return self.tvr.plan(
            t, inp.com_pos, inp.com_vel, stance, swing_side, max(horizon, 0.0),
            self.target, inp.heading,
        )  # fmt: skip

    def _footstep(self, inp: PlannerInput) -> Footstep:
        """The current swing's footstep at this tick (mid-swing decision, late re-decisions)."""
        cur = self.plan
        return self._tvr_footstep(inp, inp.time, cur.swing_side, cur.end_time - inp.time)

    def _liftoff_footstep(self, inp: PlannerInput, side: str, t0: float) -> Footstep:
        """The footstep from the CoM state at lift-off, over the whole swing
        (cfg.planner.swing.default_target 'tvr'): only the first half of the swing aims at it;
        the mid-swing decision still sets the landing point."""
        return self._tvr_footstep(inp, t0, side, self.pc.phases.swing_s)

    def _redecided(self, step: Footstep, cur: Plan, inp: PlannerInput) -> Footstep | None:
        """planner.redecide: the committed footstep moved outward (away from the stance foot,
        in the heading frame) by the lateral part of this late decision, if that part exceeds
        the threshold; else None. Lateral and outward only: late in the swing the forward
        prediction swings by +/- 8 cm from tick to tick in the undisturbed gait (the LIP
        misses the swing leg's momentum), and a push toward the stance foot would ask the swing
        foot to cross it, which the step limits refuse anyway. The moved point is clipped to
        the step limits again: the committed one was clipped in the heading frame of its own
        decision, and the base may have turned since."""
        heading = inp.heading
        c, s = np.cos(heading), np.sin(heading)
        lateral = np.array([-s, c])
        committed = np.asarray(cur.footstep[:2])
        moved = float(lateral @ (step.position - committed))
        if lateral_sign(cur.swing_side) * moved <= self._redecide.lateral_m:
            return None
        pos = committed + moved * lateral
        stance = inp.foot_pos[1 - SIDES.index(cur.swing_side)]
        limited, clipped = self.tvr.limits.clip(pos, stance, cur.swing_side, heading)
        if any(clipped):  # else keep pos as computed (the round trip through clip is inexact)
            pos = limited
            clipped = (clipped[0] or step.clipped[0], clipped[1] or step.clipped[1])
            return replace(step, position=pos, clipped=clipped)
        return replace(step, position=pos)

    def _replan_swing(self, inp: PlannerInput, step: Footstep | None = None) -> Plan:
        """TVR footstep and min-jerk re-plan of the swing trajectory (mid-swing, or a late
        re-decision with its `step`)."""
        cur = self.plan
        step = self._footstep(inp) if step is None else step
        self.footsteps.append(step)
        swing = cur.swing.replanned(inp.time, step.position)
        self._seq += 1
        z = float(cur.swing.params.target[2])
        return replace(
            cur,
            seq=self._seq,
            swing=swing,
            footstep=(float(step.position[0]), float(step.position[1]), z),
        )

    # ---- per tick ----------------------------------------------------------------------
    def update(self, inp: PlannerInput) -> Plan:
        """Advance with this tick's estimates; returns the current plan (`changed` if new)."""
        seq0 = self.plan.seq if self.plan else 0
        t = inp.time
        if self.plan is None:
            if self.target is None:  # walk in place about the starting CoM
                self.target = WalkingTarget((float(inp.com_pos[0]), float(inp.com_pos[1])), t0=t)
            z0 = float(inp.com_pos[2] - self.base_point_z - np.mean(inp.foot_pos[:, 2]))
            lift = BodyHeightProfile(z0, self.standing_height, t, t + self.pc.phases.lift_s)
            self.plan = self._new(Phase.LIFT, t, t + self.pc.phases.lift_s, body_height=lift)
        elif t < self.plan.start_time:
            raise ValueError(f"planner time went backwards: {t} < {self.plan.start_time}")
        if self._heading_due:  # the same phase, the new heading (a new seq: published)
            self._seq += 1
            self.plan = replace(self.plan, seq=self._seq, heading=HeadingProfile.of(self.target))
        self._heading_due = False
        for _ in range(16):  # a long tick may cross several short phases
            cur = self.plan
            if cur.phase == Phase.SWING:
                sw = self.pc.phases.swing_s
                if cur.footstep is None and t >= cur.start_time + 0.5 * sw:
                    self.plan = cur = self._replan_swing(inp)
                elif self._redecide is not None and cur.footstep is not None:
                    if t < cur.start_time + self._redecide.until_fraction * sw:
                        step = self._redecided(self._footstep(inp), cur, inp)
                        if step is not None:
                            self.plan = cur = self._replan_swing(inp, step)
                i = SIDES.index(cur.swing_side)
                frac = self.pc.swing.min_fraction_before_contact
                if inp.contact[i] and t >= cur.start_time + frac * sw:
                    self.touchdowns.append((cur.swing_side, t, t < cur.end_time))
                    self.plan = self._enter_next(t, inp)
                    continue
                break  # swing: only contact ends it (descending after end_time)
            if cur.phase == Phase.DOUBLE_STANCE and cur.end_time is None and self.walking:
                self.plan = self._enter_next(t, inp)  # walking resumed
                continue
            if cur.end_time is not None and t >= cur.end_time:
                self.plan = self._enter_next(cur.end_time, inp)
                continue
            break
        self.changed = self.plan.seq != seq0
        return self.plan
