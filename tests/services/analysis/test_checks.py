"""The scenario bars' measures (services.analysis.checks) on signals with known answers."""

import numpy as np
import pytest

from wblc_hil.services.analysis.checks import (
    ENVELOPE_MARGIN,
    ENVELOPE_SLACK_M_S,
    gait_envelope,
    recovery,
    step_peaks,
    stride_velocity,
)
from wblc_hil.services.config.scenario import Scenario

STEP = 0.4


def _gait(peaks: list[float]) -> list[tuple[float, float, float]]:
    return [(k * STEP, (k + 1) * STEP, p) for k, p in enumerate(peaks)]


def test_step_peaks_are_per_touchdown_interval():
    t = np.linspace(0.0, 1.2, 1201)
    speed = np.abs(np.sin(np.pi * t / STEP)) * (1 + t)  # one hump per step, growing
    tds = np.array([0.0, 0.4, 0.8, 1.2])
    steps = step_peaks(t, speed, tds)
    assert [(a, b) for a, b, _ in steps] == [(0.0, 0.4), (0.4, 0.8), (0.8, 1.2)]
    for a, b, p in steps:
        m = (t >= a) & (t < b)
        assert p == pytest.approx(speed[m].max())
        assert 1 + a + 0.5 * STEP - 1e-9 <= p <= 1 + b  # the hump tops after mid-step
    assert steps[0][2] < steps[1][2] < steps[2][2]


def test_recovery_counts_steps_until_two_are_back_in_the_envelope():
    calm = [0.2] * 6  # steps end at 0.4 ... 2.4 s
    hit = [0.9, 0.6, 0.25, 0.22, 0.21]  # steps ending 2.8 ... 4.4 s
    bound = ENVELOPE_MARGIN * 0.2 + ENVELOPE_SLACK_M_S
    assert 0.25 <= bound < 0.6  # the third step after the hit is the first one back
    steps = _gait(calm + hit)
    env = gait_envelope(steps, t_first=2.45)
    assert env == pytest.approx(0.2)
    r = recovery(steps, t_end=2.45, envelope=env)
    assert r.steps == 3
    assert r.at == pytest.approx(3.2) and r.seconds == pytest.approx(3.2 - 2.45)
    # a push that lasts: counting starts at its end
    assert recovery(steps, t_end=3.1, envelope=env).steps == 2  # the 0.9 step is over
    # back at once: the step during which it ended is already in the envelope
    at_once = recovery(_gait(calm + [0.2] * 3), t_end=2.45, envelope=env)
    assert at_once.steps == 1 and at_once.seconds == 0.0
    # a later disturbance is judged against the undisturbed gait, not the first one's wake
    assert gait_envelope(steps, t_first=3.25) > env


def test_recovery_none_without_a_baseline_when_never_back_or_not_before_the_next():
    assert gait_envelope(_gait([0.9, 0.8]), t_first=0.0) is None
    assert recovery(_gait([0.9, 0.8]), 0.0, None) is None
    assert recovery(_gait([0.2] * 6 + [0.9, 0.8, 0.7]), 2.45, 0.2) is None
    # one good step is not enough: two in a row
    assert recovery(_gait([0.2] * 6 + [0.9, 0.2, 0.9]), 2.45, 0.2) is None
    # back only after the next disturbance (at 3.5 s): not a recovery from this one
    steps = _gait([0.2] * 6 + [0.9, 0.6, 0.25, 0.22, 0.21])
    assert recovery(steps, 2.45, 0.2, until=4.0) is not None
    assert recovery(steps, 2.45, 0.2, until=3.5) is None


def test_expect_block_is_validated():
    base = {"name": "s", "duration_s": 5.0, "fall": {"min_base_height_m": 0.5, "max_tilt_rad": 1}}
    sc = Scenario.model_validate(base | {"expect": {"recovery_steps": 4, "tail_s": 1.5}})
    assert sc.expect.recovery_steps == 4 and sc.expect.tail_s == 1.5
    for bad in ({"recovery_steps": 0}, {"landing_error_p50_m": -0.01}, {"typo_bar": 1.0}):
        with pytest.raises(ValueError):
            Scenario.model_validate(base | {"expect": bad})


def test_stride_velocity_cancels_the_sway():
    """Walking at (0.1, 0.05) m/s with a +/-7 cm lateral sway at the stride frequency: over whole
    strides the mean is exact; the end points of an arbitrary window are off by ~0.07 m/s."""
    t = np.arange(0.0, 6.0, 1e-3)
    v = np.array([0.1, 0.05])
    xy = t[:, None] * v + np.c_[np.zeros_like(t), 0.07 * np.sin(2 * np.pi * t / (2 * STEP))]
    tds = [(0.13 + k * STEP, k % 2) for k in range(14)]  # alternating feet
    got = stride_velocity(t, xy, tds, 2.0, 4.0)
    np.testing.assert_allclose(got, v, atol=1e-3)
    a, b = np.searchsorted(t, [2.2, 4.2])  # a 2 s tail from sway trough to crest
    naive = (xy[b] - xy[a]) / (t[b] - t[a])
    assert np.hypot(*(naive - v)) > 0.05  # what the stride mean is for
    assert stride_velocity(t, xy, tds, 2.0, 2.5) is None  # no foot lands twice in 0.5 s


def _turn_log(lag_rad: float, turn: bool = True):
    """Ground truth of a base turning at 0.3 rad/s from 2 s to 7 s, `lag_rad` behind the plan,
    and the two reference segments (the turn, then the held heading) that planned it."""
    from wblc_hil.services.analysis.runlog import PlanEvent, RunData
    from wblc_hil.services.planner.tvr import WalkingTarget

    d = RunData()
    for t in np.arange(0.0, 10.0, 0.01):
        psi = 0.3 * min(max(t - 2.0, 0.0), 5.0) - (lag_rad if t > 2.5 else 0.0)
        psi = psi if turn else 0.0
        d.truth.add(float(t), quat=[0.0, 0.0, np.sin(psi / 2), np.cos(psi / 2)])
    segs = [
        WalkingTarget((0.0, 0.0), t0=2.0, yaw_rate=0.3),
        WalkingTarget((0.0, 0.0), t0=7.0, heading=1.5),
    ]
    d.plans = [PlanEvent(s.t0 + 0.1, k, 0, s.t0, 0, s) for k, s in enumerate(segs)]
    return d


def test_heading_bar_scores_each_segments_tail_against_the_planned_heading():
    from wblc_hil.services.analysis.checks import _heading_check
    from wblc_hil.services.analysis.metrics import base_yaw
    from wblc_hil.services.config.scenario import Expect

    ex = Expect(heading_error_rad=0.1, tail_s=1.0)
    d = _turn_log(0.05)
    t = d.truth.times()
    np.testing.assert_allclose(base_yaw(d.truth.col("quat"))[-1], 1.5 - 0.05, atol=1e-12)
    c = _heading_check(ex, d, t, release_time=1.0, t_fall=None)
    assert c.ok and c.value == pytest.approx(0.05, abs=1e-9)
    assert [r["heading_rad"] for r in c.detail] == pytest.approx([1.5, 1.5])
    # a robot that never turned is 1.5 rad off after the turn
    bad = _heading_check(ex, _turn_log(0.0, turn=False), t, release_time=1.0, t_fall=None)
    assert not bad.ok and bad.value == pytest.approx(1.5, abs=1e-9)
    # one that fell before the end of the turn has nothing to show
    fell = _heading_check(ex, d, t, release_time=1.0, t_fall=5.0)
    assert not fell.ok and "fell at 5.000 s" in fell.reason
