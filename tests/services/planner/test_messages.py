"""Plan <-> protobuf: the wblc must sample exactly the planner's curves."""

from __future__ import annotations

import numpy as np
import pytest

from services import msgs
from services.planner.messages import PlanDecodeError, plan_from_msg, plan_to_msg
from services.planner.plan import Phase
from services.planner.state_machine import PlannerInput, WalkingStateMachine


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
    from services.recorder import eval_piecewise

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
