"""Swing trajectory (section 6.1): boundary values, mid-swing re-plan continuity, descent."""

import json

import numpy as np
import pytest

from wblc_hil.services.config import load_robot
from wblc_hil.services.planner.swing import SwingTrajectory, touchdown_blend_weight

SW = load_robot("mercury").planner.swing
DUR = 0.33


def make(side="right"):
    stance = np.array([0.02, 0.11, 0.0])
    start = np.array([-0.05, -0.12, 0.001])
    base = np.array([0.03, 0.0, 0.9])
    return SwingTrajectory.default(start, stance, base, side, 1.0, DUR, SW), start, base


def test_boundary_values_and_via_point():
    tr, start, base = make()
    p, v, a = tr.sample(1.0 + 1e-12)
    np.testing.assert_allclose(p, start, atol=1e-9)
    np.testing.assert_allclose(v, 0, atol=1e-8)
    np.testing.assert_allclose(a, 0, atol=1e-5)
    p, v, a = tr.sample(1.0 + DUR - 1e-12)
    np.testing.assert_allclose(p, [base[0], base[1] - SW.default_lateral, -SW.landing_depth])
    np.testing.assert_allclose(v, [0, 0, SW.end_velocity_z], atol=1e-8)
    np.testing.assert_allclose(a, [0, 0, SW.end_acceleration_z], atol=1e-5)
    assert tr.sample(1.0 + DUR / 2)[0][2] == pytest.approx(SW.height)
    left, _, _ = make("left")
    assert left.landing_point[1] == pytest.approx(base[1] + SW.default_lateral)


def _fd_check(tr, ts, h=1e-6):
    for t in ts:
        _p, v, a = tr.sample(t)
        pp, vp, _ = tr.sample(t + h)
        pm, vm, _ = tr.sample(t - h)
        np.testing.assert_allclose((pp - pm) / (2 * h), v, atol=1e-6)
        np.testing.assert_allclose((vp - vm) / (2 * h), a, atol=1e-4)


def _assert_replan_c2(before, after, t_r: float) -> None:
    """`after` equals `before` at the re-plan instant t_r and is C2 there (the left/right
    jumps of position, velocity and acceleration shrink with eps; only jerk jumps)."""
    for x, y in zip(before.sample(t_r), after.sample(t_r), strict=True):
        np.testing.assert_allclose(x, y, atol=1e-12)
    for k in range(3):
        jumps = [
            np.abs(after.sample(t_r + e)[k] - after.sample(t_r - e)[k]).max() for e in (1e-5, 1e-7)
        ]
        assert jumps[1] < 0.02 * jumps[0] + 1e-12


def _assert_lands_at(traj, landing) -> None:
    p, v, _ = traj.sample(1.0 + DUR - 1e-12)
    np.testing.assert_allclose(p[:2], landing, atol=1e-9)
    np.testing.assert_allclose(v, [0, 0, SW.end_velocity_z], atol=1e-6)
    np.testing.assert_allclose(traj.landing_point[:2], landing)


def test_replan_continuous_and_lands_on_target():
    tr, _, _ = make()
    t_r = 1.0 + 0.5 * DUR + 0.002  # the tick just after mid-swing
    landing = np.array([0.15, -0.25])
    rp = tr.replanned(t_r, landing)
    _assert_replan_c2(tr, rp, t_r)
    _assert_lands_at(rp, landing)
    _fd_check(rp, np.linspace(1.0 + 0.01, 1.0 + DUR - 0.01, 23))
    with pytest.raises(ValueError, match="re-plan time"):
        rp.replanned(t_r - 0.01, landing)  # before the previous re-plan


def test_late_replans_add_up_continuously():
    """A second re-plan (planner.redecide) moves the landing point again, still C2."""
    tr, _, _ = make()
    first, second = np.array([0.15, -0.25]), np.array([0.05, -0.40])
    t1, t2 = 1.0 + 0.5 * DUR, 1.0 + 0.75 * DUR
    once = tr.replanned(t1, first)
    rp = once.replanned(t2, second)
    assert rp.params.replan_time == t1 and len(rp.params.replans) == 2
    _assert_replan_c2(once, rp, t2)
    _assert_lands_at(rp, second)
    _fd_check(rp, np.linspace(t2 - 0.05, 1.0 + DUR - 0.01, 17))
    back = SwingTrajectory.from_dict(json.loads(json.dumps(rp.to_dict())))
    for t in np.linspace(0.9, 1.5, 37):
        for x, y in zip(rp.sample(t), back.sample(t), strict=True):
            np.testing.assert_array_equal(x, y)


def test_descends_after_planned_time_and_roundtrip():
    tr, _, _ = make()
    rp = tr.replanned(1.0 + 0.5 * DUR, [0.1, -0.2])
    end = rp.landing_point
    for dt in (0.0, 0.01, 0.2):
        p, v, a = rp.sample(1.0 + DUR + dt)
        np.testing.assert_allclose(p, end - [0, 0, SW.descend_speed * dt], atol=1e-12)
        np.testing.assert_allclose(v, [0, 0, -SW.descend_speed])
        np.testing.assert_allclose(a, 0)
    back = SwingTrajectory.from_dict(json.loads(json.dumps(rp.to_dict())))
    for t in np.linspace(0.9, 1.5, 37):
        for x, y in zip(rp.sample(t), back.sample(t), strict=True):
            np.testing.assert_array_equal(x, y)
    bad = rp.to_dict() | {"start": [0.0, 1.0]}
    with pytest.raises(ValueError, match="start"):
        SwingTrajectory.from_dict(bad)
    with pytest.raises(ValueError, match="re-plan time"):
        tr.replanned(1.0 + DUR + 0.1, [0, 0])


def test_touchdown_blend_weight():
    assert touchdown_blend_weight(2.0, 2.0, 0.03) == 1.0
    assert touchdown_blend_weight(2.015, 2.0, 0.03) == pytest.approx(0.5)
    assert touchdown_blend_weight(2.05, 2.0, 0.03) == 0.0
    assert touchdown_blend_weight(1.9, 2.0, 0.03) == 1.0


def test_aimed_moves_the_default_target_only():
    tr, start, _ = make()
    aimed = tr.aimed([0.12, -0.2, 99.0])
    p, v, _ = aimed.sample(1.0 + DUR - 1e-12)
    np.testing.assert_allclose(p, [0.12, -0.2, -SW.landing_depth])
    np.testing.assert_allclose(v, [0, 0, SW.end_velocity_z], atol=1e-8)
    np.testing.assert_allclose(aimed.sample(1.0 + 1e-12)[0], start, atol=1e-9)
    assert aimed.sample(1.0 + DUR / 2)[0][2] == pytest.approx(SW.height)
    rp = aimed.replanned(1.0 + 0.5 * DUR, [0.1, -0.25])
    _assert_lands_at(rp, np.array([0.1, -0.25]))
    with pytest.raises(ValueError, match="before its re-plans"):
        rp.aimed([0.0, 0.0])
