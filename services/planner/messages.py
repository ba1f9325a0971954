"""`Plan` <-> `wblc_hil.Plan` (services/msgs/wblc.proto): the planner's curves travel by their
defining parameters, as float64 seconds, so the wblc samples exactly the planner's swing
trajectory, weight schedule and body-height profile (a lossless round trip, tested).

The integer-ns phase times and the sampled swing axes are for display (Foxglove) only.
"""

from __future__ import annotations

import numpy as np

from wblc_hil.services import msgs
from wblc_hil.services.planner.plan import (
    BodyHeightProfile,
    HeadingProfile,
    Phase,
    Plan,
    TouchdownBlend,
)
from wblc_hil.services.planner.schedule import ContactSchedule, FootRamp, FootWeights
from wblc_hil.services.planner.swing import SwingParams, SwingTrajectory
from wblc_hil.services.planner.tvr import WalkingTarget

SIDES = ("right", "left")
_SIDE_TO_MSG = {
    None: msgs.Side.SIDE_NONE,
    "right": msgs.Side.SIDE_RIGHT,
    "left": msgs.Side.SIDE_LEFT,
}
_SIDE_FROM_MSG = {v: k for k, v in _SIDE_TO_MSG.items()}
_PHASE_TO_MSG = {
    Phase.LIFT: msgs.Phase.PHASE_LIFT,
    Phase.HOLD: msgs.Phase.PHASE_INITIAL_HOLD,
    Phase.DOUBLE_STANCE: msgs.Phase.PHASE_DOUBLE_STANCE,
    Phase.LIFTOFF: msgs.Phase.PHASE_LIFT_TRANSITION,
    Phase.SWING: msgs.Phase.PHASE_SWING,
    Phase.TOUCHDOWN: msgs.Phase.PHASE_LAND_TRANSITION,
}
_PHASE_FROM_MSG = {v: k for k, v in _PHASE_TO_MSG.items()}
SWING_DISPLAY_SAMPLES = 16


class PlanDecodeError(ValueError):
    """A Plan message that does not describe a valid plan (never acted on)."""


def _swing_display(sw: SwingTrajectory, out: msgs.SwingTrajectory) -> None:
    """Piecewise-linear samples of x, y, z over the planned swing (phase-relative breaks)."""
    p = sw.params
    ts = np.linspace(p.t0, p.t0 + p.duration, SWING_DISPLAY_SAMPLES + 1)
    pts = np.array([sw.sample(float(t))[0] for t in ts])
    breaks = ts - p.t0
    for axis in range(3):
        pp = out.axes.add(order=1)
        pp.breaks.extend(breaks.tolist())
        y = pts[:, axis]
        slopes = np.diff(y) / np.diff(breaks)
        pp.coeffs.extend(np.column_stack([y[:-1], slopes]).ravel().tolist())


def plan_to_msg(plan: Plan, out: msgs.Plan | None = None) -> msgs.Plan:
    """Fill a Plan message (header left to the publisher)."""
    m = out if out is not None else msgs.Plan()
    m.plan_id = plan.seq
    m.phase = _PHASE_TO_MSG[plan.phase]
    m.start_time_s = plan.start_time
    m.phase_start_ns = msgs.to_ns(plan.start_time)
    m.has_end_time = plan.end_time is not None
    if plan.end_time is not None:
        m.end_time_s = plan.end_time
        m.phase_end_ns = msgs.to_ns(plan.end_time)
    m.swing_side = _SIDE_TO_MSG[plan.swing_side]
    m.stance_side = _SIDE_TO_MSG[plan.stance_side] if plan.swing_side else msgs.Side.SIDE_BOTH
    for side, ramp in zip(SIDES, plan.schedule.ramps, strict=True):
        cs = m.schedules.add(side=_SIDE_TO_MSG[side])
        cs.w_r_start.extend(ramp.start.w_r)
        cs.w_r_end.extend(ramp.end.w_r)
        cs.w_c_start, cs.w_c_end = ramp.start.w_c, ramp.end.w_c
        cs.fz_max_start, cs.fz_max_end = ramp.start.fz_max, ramp.end.fz_max
        cs.t0_s, cs.t1_s, cs.fz_blend = ramp.t0, ramp.t1, ramp.fz_blend
    bh = plan.body_height
    m.body_height = bh.z1
    m.body_height_profile.z0, m.body_height_profile.z1 = bh.z0, bh.z1
    m.body_height_profile.t0_s, m.body_height_profile.t1_s = bh.t0, bh.t1
    if plan.swing is not None:
        p, s = plan.swing.params, m.swing
        msgs.set_vec3(s.start, p.start)
        msgs.set_vec3(s.target, p.target)
        s.apex_z, s.t0_s, s.duration_s = p.apex_z, p.t0, p.duration
        s.end_velocity_z, s.end_acceleration_z = p.end_velocity_z, p.end_acceleration_z
        s.descend_speed = p.descend_speed
        s.replanned = p.replan_time is not None
        if p.replan_time is not None:
            s.replan_time_s = p.replan_time
        s.replan_offset.extend(p.replan_offset)
        s.replans.extend(v for r in p.replans for v in r)
        _swing_display(plan.swing, s)
        m.replanned = s.replanned
    m.has_footstep = plan.footstep is not None
    if plan.footstep is not None:
        msgs.set_vec3(m.footstep_target, plan.footstep)
    if plan.touchdown_blend is not None:
        tb = plan.touchdown_blend
        m.touchdown_blend.side = _SIDE_TO_MSG[tb.side]
        m.touchdown_blend.t0_s, m.touchdown_blend.duration_s = tb.t0, tb.duration
    m.has_reference = plan.reference is not None
    if plan.reference is not None:
        r = plan.reference
        msgs.set_vec3(m.reference_position, (*r.position, 0.0))
        msgs.set_vec3(m.com_target_velocity, (*r.velocity, 0.0))
        m.reference_t0_s = r.t0
        m.reference_heading, m.reference_yaw_rate = r.heading, r.yaw_rate
    m.has_heading = plan.heading is not None
    if plan.heading is not None:
        h = plan.heading
        m.heading_yaw, m.heading_yaw_rate, m.heading_t0_s = h.yaw, h.yaw_rate, h.t0
    return m


def reference_from_msg(m: msgs.Plan) -> WalkingTarget | None:
    """x_des(t) of eq. (26) carried by a Plan message (None if it carries none, also in a log
    decoded by a schema from before the field)."""
    if not getattr(m, "has_reference", False):
        return None
    p, v = m.reference_position, m.com_target_velocity
    # a log from before the heading fields reads 0: the world frame, as it was
    psi = getattr(m, "reference_heading", 0.0)
    rate = getattr(m, "reference_yaw_rate", 0.0)
    if not np.all(np.isfinite([p.x, p.y, v.x, v.y, m.reference_t0_s, psi, rate])):
        raise PlanDecodeError("plan reference is not finite")
    return WalkingTarget((p.x, p.y), (v.x, v.y), t0=m.reference_t0_s, heading=psi, yaw_rate=rate)


def heading_from_msg(m: msgs.Plan) -> HeadingProfile | None:
    """The planned heading a Plan message carries (None: the world frame)."""
    if not getattr(m, "has_heading", False):
        return None
    vals = (m.heading_yaw, m.heading_yaw_rate, m.heading_t0_s)
    if not np.all(np.isfinite(vals)):
        raise PlanDecodeError("plan heading is not finite")
    return HeadingProfile(*vals)


def _side(v: int, what: str, allow_none: bool = False) -> str | None:
    side = _SIDE_FROM_MSG.get(v)
    if side is None and not (allow_none and v == msgs.Side.SIDE_NONE):
        raise PlanDecodeError(f"plan {what}: side {v} is not right or left")
    return side


def plan_from_msg(m: msgs.Plan) -> Plan:
    """Rebuild the planner's Plan; PlanDecodeError on anything inconsistent."""
    if m.phase not in _PHASE_FROM_MSG:
        raise PlanDecodeError(f"plan phase {m.phase} is not a walking phase")
    if len(m.schedules) != len(SIDES):
        raise PlanDecodeError(f"plan needs {len(SIDES)} contact schedules, got {len(m.schedules)}")
    try:
        ramps = []
        for want, cs in zip(SIDES, m.schedules, strict=True):
            if _side(cs.side, "schedule") != want:
                raise PlanDecodeError(f"plan schedules must be in order {SIDES}")
            start = FootWeights(tuple(cs.w_r_start), cs.w_c_start, cs.fz_max_start)
            end = FootWeights(tuple(cs.w_r_end), cs.w_c_end, cs.fz_max_end)
            if len(start.w_r) != 3 or len(end.w_r) != 3:
                raise PlanDecodeError("plan schedule w_r needs 3 values per foot")
            ramps.append(FootRamp(start, end, cs.t0_s, cs.t1_s, cs.fz_blend))
        bh = m.body_height_profile
        swing = None
        if m.HasField("swing"):
            s = m.swing
            if len(s.replan_offset) != 2:
                raise PlanDecodeError("plan swing replan_offset needs 2 values")
            if len(s.replans) % 3:
                raise PlanDecodeError("plan swing replans needs (time, dx, dy) triples")
            flat = list(s.replans)
            replans = tuple(tuple(flat[i : i + 3]) for i in range(0, len(flat), 3))
            if not replans and s.replanned:  # a log from before field 14: one re-plan
                replans = ((s.replan_time_s, *s.replan_offset),)
            swing = SwingTrajectory(
                SwingParams(
                    start=msgs.xyz(s.start),
                    target=msgs.xyz(s.target),
                    apex_z=s.apex_z,
                    t0=s.t0_s,
                    duration=s.duration_s,
                    end_velocity_z=s.end_velocity_z,
                    end_acceleration_z=s.end_acceleration_z,
                    descend_speed=s.descend_speed,
                    replans=replans,
                )
            )
        blend = None
        if m.HasField("touchdown_blend"):
            tb = m.touchdown_blend
            blend = TouchdownBlend(_side(tb.side, "touchdown blend"), tb.t0_s, tb.duration_s)
        return Plan(
            seq=m.plan_id,
            phase=_PHASE_FROM_MSG[m.phase],
            start_time=m.start_time_s,
            end_time=m.end_time_s if m.has_end_time else None,
            swing_side=_side(m.swing_side, "swing side", allow_none=True),
            schedule=ContactSchedule(tuple(ramps)),
            body_height=BodyHeightProfile(bh.z0, bh.z1, bh.t0_s, bh.t1_s),
            swing=swing,
            footstep=msgs.xyz(m.footstep_target) if m.has_footstep else None,
            touchdown_blend=blend,
            reference=reference_from_msg(m),
            heading=heading_from_msg(m),
        )
    except PlanDecodeError:
        raise
    except (ValueError, TypeError) as e:  # the dataclasses' own validation
        raise PlanDecodeError(f"plan message invalid: {e}") from None
