"""Plan <-> protobuf: the wblc must sample exactly the planner's curves."""

from __future__ import annotations

import numpy as np
import pytest

from wblc_hil.services import msgs
from wblc_hil.services.planner.messages import PlanDecodeError, plan_from_msg, plan_to_msg
from wblc_hil.services.planner.plan import Phase
from wblc_hil.services.planner.state_machine import PlannerInput, WalkingStateMachine


def _plans(cfg, duration: float = 3.0):
    """Every distinct plan of a few seconds of walking in place on an ideal LIP-free input."""
    sm = WalkingStateMachine(cfg)
    dt = 1.0 / cfg.wbc.rate_hz
    feet = np.array([[0.0, -0.1, 0.0], [0.0, 0.1, 0.0]])
    out = []
    for k in range(int(duration / dt)):
        t = k * dt
        plan = sm.update(
            PlannerInput.make(t, (True, True), [0.01, 0.002, 0.8], [0.02, -0.01, 0.0], feet)
        )
        if sm.changed:
            out.append(plan)
    return out


def test_round_trip_is_exact(mercury) -> None:
    plans = _plans(mercury)
    phases = {p.phase for p in plans}
    assert {Phase.LIFT, Phase.SWING, Phase.TOUCHDOWN} <= phases
    assert any(p.footstep is not None for p in plans)
    for p in plans:
        wire = msgs.Plan.FromString(plan_to_msg(p).SerializeToString())
        back = plan_from_msg(wire)
        assert back.to_dict() == p.to_dict()
        t0 = p.start_time
        for t in np.linspace(t0, t0 + 0.5, 11):
            if p.swing is not None:
                for a, b in zip(p.swing.sample(t), back.swing.sample(t), strict=True):
                    np.testing.assert_array_equal(a, b)
            assert back.schedule.at(t) == p.schedule.at(t)
            assert back.body_height.at(t) == p.body_height.at(t)


def test_display_axes_follow_the_swing(mercury) -> None:
    from wblc_hil.services.recorder.service import eval_piecewise

    plan = next(p for p in _plans(mercury) if p.swing is not None)
    m = plan_to_msg(plan)
    sp = plan.swing.params
    for t in np.linspace(sp.t0, sp.t0 + sp.duration, 7):
        want = plan.swing.sample(float(t))[0]
        got = [eval_piecewise(ax, float(t - sp.t0)) for ax in m.swing.axes]
        np.testing.assert_allclose(got, want, atol=5e-3)  # piecewise-linear display samples


@pytest.mark.parametrize(
    "corrupt, match",
    [
        (lambda m: m.ClearField("schedules"), "contact schedules"),
        (lambda m: setattr(m, "phase", msgs.Phase.PHASE_STOPPED), "walking phase"),
        (lambda m: m.schedules[0].w_r_start.pop(), "3 values"),
        (lambda m: setattr(m.schedules[0], "fz_blend", "cubic"), "fz_blend"),
        (lambda m: setattr(m.schedules[1], "side", msgs.Side.SIDE_RIGHT), "order"),
    ],
)
def test_bad_plan_messages_are_refused(mercury, corrupt, match) -> None:
    m = plan_to_msg(_plans(mercury, 0.1)[0])
    corrupt(m)
    with pytest.raises(PlanDecodeError, match=match):
        plan_from_msg(m)


def test_reference_round_trip_is_exact(mercury) -> None:
    """The walking reference x_des(t) (eq. 26) travels with the plan: exact float64, and
    com_target_velocity carries its velocity (the log's reviewer rebuilds Fig. 9b from it)."""
    from dataclasses import replace

    from wblc_hil.services.planner.tvr import WalkingTarget

    ref = WalkingTarget((0.0123456789, -0.987654321), (0.1, -1.0 / 3.0), t0=2.7000000000000006)
    for p in _plans(mercury):
        p = replace(p, reference=ref)
        m = msgs.Plan.FromString(plan_to_msg(p).SerializeToString())
        assert m.has_reference
        assert (m.com_target_velocity.x, m.com_target_velocity.y) == ref.velocity
        back = plan_from_msg(m)
        assert back.reference == ref
        assert back.to_dict() == p.to_dict()
        for t in (2.7, 3.1, 10.0):
            np.testing.assert_array_equal(back.reference.at(t), ref.at(t))
    # no reference: none comes back, and the flag says so
    m = plan_to_msg(_plans(mercury, 0.1)[0])
    assert not m.has_reference and plan_from_msg(m).reference is None


def test_every_swing_replan_round_trips(mercury) -> None:
    """A swing re-planned twice (TVR re-decision) samples the same curve after the trip."""
    from dataclasses import replace

    plan = next(p for p in _plans(mercury) if p.swing is not None)
    sp = plan.swing.params
    t1 = sp.t0 + 0.5 * sp.duration
    swing = plan.swing.replanned(t1, (0.02, -0.2)).replanned(t1 + 0.05, (0.031, -0.187))
    twice = replace(plan, swing=swing, footstep=(0.031, -0.187, 0.0))
    assert len(twice.swing.params.replans) == 2
    back = plan_from_msg(msgs.Plan.FromString(plan_to_msg(twice).SerializeToString()))
    assert back.to_dict() == twice.to_dict()
    for t in np.linspace(sp.t0, sp.t0 + sp.duration, 9):
        for a, b in zip(twice.swing.sample(t), back.swing.sample(t), strict=True):
            np.testing.assert_array_equal(a, b)


def test_plan_from_an_older_log_keeps_its_single_replan(mercury) -> None:
    """Before field 14 the one mid-swing re-plan was replan_time_s + replan_offset only."""
    from dataclasses import replace

    plan = next(p for p in _plans(mercury) if p.swing is not None)
    t1 = plan.swing.params.t0 + 0.5 * plan.swing.params.duration
    plan = replace(plan, swing=plan.swing.replanned(t1, (0.02, -0.2)))
    m = plan_to_msg(plan)
    m.swing.ClearField("replans")
    assert plan_from_msg(m).swing.params.replans == plan.swing.params.replans


def test_heading_round_trips_and_is_absent_without_one(mercury) -> None:
    """The planned heading (the wblc turns DRACO to it) and a turning reference travel
    exactly; a plan without them serializes as before (no bytes for the new fields)."""
    from dataclasses import replace

    from wblc_hil.services.planner.plan import HeadingProfile
    from wblc_hil.services.planner.tvr import WalkingTarget

    ref = WalkingTarget((0.1, -0.2), (0.1, 0.0), t0=29.0, heading=np.pi / 3, yaw_rate=0.157)
    heading = HeadingProfile(np.pi / 3, 0.157, 29.0)
    for p in _plans(mercury, 1.0):
        assert p.heading is None  # walking in place, no turn: the world frame
        m = msgs.Plan.FromString(plan_to_msg(p).SerializeToString())
        assert not m.has_heading and plan_from_msg(m).heading is None
        turned = replace(p, heading=heading, reference=ref)
        back = plan_from_msg(msgs.Plan.FromString(plan_to_msg(turned).SerializeToString()))
        assert back.heading == heading and back.reference == ref
        assert back.to_dict() == turned.to_dict()
    bad = plan_to_msg(replace(_plans(mercury, 0.1)[0], heading=heading))
    bad.heading_yaw_rate = float("nan")
    with pytest.raises(PlanDecodeError, match="heading"):
        plan_from_msg(bad)
