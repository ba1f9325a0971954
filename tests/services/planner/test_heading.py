"""TVR in the heading frame (eq. 26 per sagittal/lateral axis of the planned heading), turning
walking targets, and the planned heading the state machine publishes (issue 14, DRACO)."""

import json

import numpy as np
import pytest

from wblc_hil.services.config import load_robot
from wblc_hil.services.planner.lip import lip_state
from wblc_hil.services.planner.plan import HeadingProfile, Plan
from wblc_hil.services.planner.state_machine import PlannerInput, WalkingStateMachine
from wblc_hil.services.planner.tvr import TVRPlanner, WalkingTarget, lateral_sign, rotation

# DRACO: t' and kappa differ per axis, so planning in the wrong frame changes the footstep
DRACO = load_robot("draco")
TVR = TVRPlanner.from_config(DRACO.planner)


def _rot_target(tg: WalkingTarget, psi: float) -> WalkingTarget:
    """The same target seen from a world turned by psi: position rotated, heading + psi."""
    return WalkingTarget(tuple(rotation(psi) @ tg.position), tg.velocity, tg.t0, tg.heading + psi)


def test_rotating_a_straight_plan_by_the_heading_gives_the_same_plan_rotated():
    rng = np.random.default_rng(14)
    for _ in range(50):
        psi = rng.uniform(-np.pi, np.pi)
        rot = rotation(psi)
        stance = rng.uniform(-0.2, 0.2, 2)
        com = stance + rng.uniform(-0.08, 0.08, 2)
        vel = rng.uniform(-0.4, 0.4, 2)
        side = ("right", "left")[rng.integers(2)]
        target = WalkingTarget(tuple(rng.uniform(-0.3, 0.3, 2)), tuple(rng.uniform(-0.1, 0.1, 2)))
        horizon = rng.uniform(0.0, 0.2)
        straight = TVR.plan(1.0, com, vel, stance, side, horizon, target)
        turned = TVR.plan(
            1.0, rot @ com, rot @ vel, rot @ stance, side, horizon, _rot_target(target, psi), psi
        )
        np.testing.assert_allclose(turned.position, rot @ straight.position, atol=1e-12)
        np.testing.assert_allclose(turned.unclipped, rot @ straight.unclipped, atol=1e-12)
        np.testing.assert_allclose(turned.target, rot @ straight.target, atol=1e-12)
        assert turned.clipped == straight.clipped


def test_heading_frame_footstep_matches_eq26_by_hand():
    """Heading 90 degrees (walking along world +y): eq. (26) with the sagittal gains on world y
    and the lateral gains on world -x, from the exact LIP prediction (eq. 21)."""
    psi = np.pi / 2
    stance, com, vel = np.array([0.1, 0.2]), np.array([0.13, 0.21]), np.array([-0.05, 0.3])
    target = WalkingTarget((0.05, 0.15), (0.1, 0.0), t0=0.0, heading=psi)
    horizon = 0.12
    step = TVR.plan(0.3, com, vel, stance, "left", horizon, target, heading=psi)
    xc, vc = lip_state(com, vel, stance, TVR.omega, horizon)
    x_des = np.array([0.05, 0.15 + 0.1 * (0.3 + horizon)])  # forward is +y
    # heading-frame coordinates: forward = world y, left = world -x
    fwd = lambda a: a[1]  # noqa: E731
    left = lambda a: -a[0]  # noqa: E731
    kd, kap = TVR.k_d, TVR.kappa
    p_fwd = fwd(xc) + kd[0] * fwd(vc) + kap[0] * (fwd(xc) - fwd(x_des))
    p_left = left(xc) + kd[1] * left(vc) + kap[1] * (left(xc) - left(x_des))
    p_left += lateral_sign("left") * TVR.lateral_offset
    np.testing.assert_allclose(step.unclipped, [-p_left, p_fwd], atol=1e-12)
    # planning in the world frame instead (the gains swapped) lands elsewhere
    world = TVR.plan(0.3, com, vel, stance, "left", horizon, WalkingTarget((0.05, 0.15)), psi)
    assert np.linalg.norm(world.unclipped - step.unclipped) > 1e-3


def test_zero_heading_plan_is_eq26_in_world_axes_bit_for_bit():
    """Without a heading (every Mercury scenario) the planner computes exactly what it did
    before the heading frame: no rotation enters."""
    tvr = TVRPlanner.from_config(load_robot("mercury").planner)
    rng = np.random.default_rng(3)
    for _ in range(20):
        stance = rng.uniform(-0.2, 0.2, 2)
        com, vel = stance + rng.uniform(-0.05, 0.05, 2), rng.uniform(-0.3, 0.3, 2)
        tg = WalkingTarget(tuple(rng.uniform(-0.2, 0.2, 2)), (0.1, -0.05), t0=0.4)
        heading = rng.uniform(-0.05, 0.05)  # the measured yaw: step width and limits only
        step = tvr.plan(2.0, com, vel, stance, "right", 0.1, tg, heading)
        xc, vc = tvr.predict(com, vel, stance, 0.1)
        x_des = np.asarray(tg.position) + np.asarray(tg.velocity) * ((2.0 + 0.1) - 0.4)
        raw = xc + tvr.k_d * vc + tvr.kappa * (xc - x_des)
        raw = raw - tvr.lateral_offset * np.array([-np.sin(heading), np.cos(heading)])
        np.testing.assert_array_equal(step.unclipped, raw)
        clipped = tvr.limits.clip(raw, stance, "right", heading)[0]
        np.testing.assert_array_equal(step.position, clipped)


def test_turning_target_follows_the_arc():
    """x_des(t) = p + int R(psi(s)) v ds in closed form, against a fine trapezoid sum."""
    tg = WalkingTarget((0.3, -0.2), (0.1, 0.02), t0=1.0, heading=0.4, yaw_rate=0.25)
    s = np.linspace(1.0, 7.0, 200001)
    psi = 0.4 + 0.25 * (s - 1.0)
    v = np.stack([np.cos(psi) * 0.1 - np.sin(psi) * 0.02, np.sin(psi) * 0.1 + np.cos(psi) * 0.02])
    ds = s[1] - s[0]
    integral = (v[:, 1:] + v[:, :-1]).sum(axis=1) * ds / 2
    np.testing.assert_allclose(tg.at(7.0), np.array([0.3, -0.2]) + integral, atol=1e-9)
    assert tg.heading_at(7.0) == pytest.approx(0.4 + 0.25 * 6.0)
    np.testing.assert_allclose(tg.velocity_at(7.0), v[:, -1], atol=1e-12)
    # a full circle at zero velocity stays put; a straight target is p + v (t - t0) exactly
    assert np.array_equal(WalkingTarget((0.1, 0.2), yaw_rate=0.5).at(3.0), [0.1, 0.2])
    st = WalkingTarget((0.1, 0.2), (0.1, -0.3), t0=0.5)
    assert np.array_equal(st.at(2.25), np.array([0.1, 0.2]) + np.array([0.1, -0.3]) * 1.75)
    assert WalkingTarget.from_dict(json.loads(json.dumps(tg.to_dict()))) == tg
    assert "heading" not in st.to_dict()  # the pre-heading plain data, unchanged


def _inp(t: float) -> PlannerInput:
    feet = [[0.0, -0.1, 0.0], [0.0, 0.1, 0.0]]
    return PlannerInput.make(t, (True, True), [0.0, 0.0, 0.77], [0.0, 0.0, 0.0], feet)


def test_a_new_heading_is_published_at_once_and_only_a_new_one():
    sm = WalkingStateMachine(DRACO)
    sm.update(_inp(0.0))
    seq = sm.plan.seq
    # a straight target (heading 0): no extra plan, the wblc keeps heading 0
    sm.set_target(WalkingTarget((0.0, 0.0), (0.1, 0.0), t0=0.1))
    sm.update(_inp(0.1))
    assert not sm.changed and sm.plan.seq == seq and sm.plan.heading is None
    # a turn: the same phase re-issued with the heading, so the wblc turns from this tick
    sm.set_target(WalkingTarget((0.0, 0.0), t0=0.2, heading=0.0, yaw_rate=0.3))
    plan = sm.update(_inp(0.2))
    assert sm.changed and plan.seq == seq + 1 and plan.phase == sm.plan.phase
    assert plan.heading == HeadingProfile(0.0, 0.3, 0.2)
    assert plan.heading.at(1.2) == pytest.approx((0.3, 0.3))
    assert Plan.from_dict(json.loads(json.dumps(plan.to_dict()))) == plan
    sm.update(_inp(0.3))
    assert not sm.changed  # published once
    # the turn ends where it got to: a constant heading is still a heading frame
    sm.set_target(WalkingTarget((0.0, 0.0), t0=0.4, heading=0.06))
    assert sm.update(_inp(0.4)).heading == HeadingProfile(0.06, 0.0, 0.4)
    assert sm.changed
