"""Walking state machine (section 6.1, Fig. 6, Table 2) and the Table 4 weight schedule."""

import itertools
import json

import numpy as np
import pytest

from wblc_hil.services.config import load_robot
from wblc_hil.services.planner.lip import lip_omega, lip_state
from wblc_hil.services.planner.state_machine import Phase, Plan, PlannerInput, WalkingStateMachine
from wblc_hil.services.planner.tvr import StepLimits

CFG = load_robot("mercury")
PC, WBC = CFG.planner, CFG.wbc
PH = PC.phases
DT = 1.0 / WBC.rate_hz
W = lip_omega(PC.gravity, PC.height)


class World:
    """A LIP CoM on the stance foot, feet that follow the plan exactly; scripted contacts."""

    def __init__(self):
        self.feet = np.array([[0.0, -0.11, 0.0], [0.0, 0.11, 0.0]])
        self.com = np.array([0.0, 0.01, 0.7])
        self.vel = np.array([0.0, 0.0, 0.0])

    def inp(self, t, contact):
        return PlannerInput.make(t, contact, self.com, self.vel, self.feet)

    def advance(self, plan, t):
        if plan.phase == Phase.SWING:
            i = ("right", "left").index(plan.swing_side)
            self.feet[i] = plan.swing.sample(t + DT)[0]
            stance = self.feet[1 - i, :2]
        elif plan.phase in (Phase.LIFT, Phase.HOLD):
            self.vel[:] = 0.0  # bring-up: the standing robot holds its CoM
            self.com[2] = self.feet[:, 2].mean() + plan.body_height.at(t + DT)[0]
            return
        else:
            stance = self.feet[:, :2].mean(axis=0)
        x, v = lip_state(self.com[:2], self.vel[:2], stance, W, DT)
        self.com[:2], self.vel[:2] = x, v
        self.com[2] = self.feet[:, 2].mean() + plan.body_height.at(t + DT)[0]


def run(duration, contact_fn, sm=None, world=None):
    """Tick at the control rate; contact_fn(plan, t, world) -> (right, left)."""
    sm = sm or WalkingStateMachine(CFG)
    world = world or World()
    log = []
    plan = None
    for n in range(round(duration / DT)):
        t = n * DT
        c = contact_fn(plan, t, world) if plan else (True, True)
        plan = sm.update(world.inp(t, c))
        log.append((t, plan, sm.changed))
        world.advance(plan, t)
    return sm, log


def ground_contact(plan, t, world):
    """The switch closes when the foot reaches the ground."""
    return tuple(bool(z <= 0.0) for z in world.feet[:, 2])


def phases_of(log):
    seq = []
    for _, p, _ in log:
        key = (p.phase, p.swing_side)
        if not seq or seq[-1] != key:
            seq.append(key)
    return seq


def test_bring_up_then_walking_sequence_right_first():
    sm, log = run(PH.lift_s + PH.initial_hold_s + 1.2, ground_contact)
    seq = phases_of(log)
    assert seq[:2] == [(Phase.LIFT, None), (Phase.HOLD, None)]
    cycle = [
        (Phase.DOUBLE_STANCE, None),
        (Phase.LIFTOFF, "right"),
        (Phase.SWING, "right"),
        (Phase.TOUCHDOWN, "right"),
        (Phase.DOUBLE_STANCE, None),
        (Phase.LIFTOFF, "left"),
        (Phase.SWING, "left"),
        (Phase.TOUCHDOWN, "left"),
    ]
    assert seq[2:10] == cycle
    # body lift: min-jerk from the start height to the standing height over lift_s
    t_end = log[0][1].end_time
    assert t_end == pytest.approx(PH.lift_s)
    # the body task holds the base; the input is the base point, base_point[2] above it
    z0 = 0.7 - CFG.body.base.base_point[2]
    assert log[0][1].body_height.at(0.0)[0] == pytest.approx(z0)
    assert log[0][1].body_height.at(t_end)[0] == pytest.approx(WBC.body_height)
    # swings ended on ground contact, slightly before the planned time (2 mm target depth)
    assert all(early for _, _, early in sm.touchdowns)
    # timed phases last their Table 2 durations (to one tick)
    for p in {id(p): p for _, p, _ in log}.values():
        if p.phase == Phase.LIFTOFF:
            assert p.end_time - p.start_time == pytest.approx(PH.transition_s)


def test_footstep_planned_at_mid_swing_within_limits():
    sm, log = run(PH.lift_s + PH.initial_hold_s + 1.2, ground_contact)
    swings = [(t, p) for t, p, _ in log if p.phase == Phase.SWING]
    assert swings
    for t, p in swings:
        mid = p.start_time + 0.5 * PH.swing_s
        if t < mid - 1e-12:
            assert p.footstep is None and p.swing.params.replan_time is None
        elif t >= mid + DT:
            assert p.footstep is not None and p.swing.params.replan_time <= mid + DT
    assert len(sm.footsteps) >= 2


def test_footsteps_respect_limits_relative_to_stance():
    sm = WalkingStateMachine(CFG)
    world = World()
    lim = StepLimits(PC.step_limits.x, PC.step_limits.y)
    n_checked = 0
    for n in range(int((PH.lift_s + PH.initial_hold_s + 1.6) / DT)):
        t = n * DT
        before = len(sm.footsteps)
        plan = sm.update(world.inp(t, ground_contact(None, t, world)))
        if len(sm.footsteps) > before:
            i = ("right", "left").index(plan.stance_side)
            assert lim.contains(sm.footsteps[-1].position, world.feet[i], plan.swing_side)
            n_checked += 1
        world.advance(plan, t)
    assert n_checked >= 3


def first_swing_start(log):
    return next(p for _, p, _ in log if p.phase == Phase.SWING).start_time


def test_early_touchdown_only_after_min_fraction():
    t_walk = PH.lift_s + PH.initial_hold_s + PH.double_stance_s + PH.transition_s
    t_early = t_walk + 0.3 * PH.swing_s  # before min fraction: ignored
    t_contact = t_walk + 0.6 * PH.swing_s

    def contact(plan, t, world):
        right = not (t_walk < t < t_contact) or (t_early <= t < t_early + 5 * DT)
        return (right, True)

    sm, log = run(t_walk + PH.swing_s, contact)
    sw = first_swing_start(log)
    assert sw == pytest.approx(t_walk)
    side, t_td, early = sm.touchdowns[0]
    assert side == "right" and early
    assert t_td == pytest.approx(t_contact, abs=DT * 1.01)
    td = next(p for _, p, _ in log if p.phase == Phase.TOUCHDOWN)
    assert td.start_time == pytest.approx(t_td)
    assert td.touchdown_blend.weight(t_td) == 1.0
    assert td.touchdown_blend.weight(t_td + PH.transition_s) == pytest.approx(0.0, abs=1e-12)
    # a switch closed through the whole swing ends it exactly at the min fraction
    sm2, log2 = run(t_walk + PH.swing_s, lambda plan, t, w: (True, True))
    frac = PC.swing.min_fraction_before_contact
    assert sm2.touchdowns[0][1] == pytest.approx(t_walk + frac * PH.swing_s, abs=DT * 1.01)
    assert next(p for _, p, _ in log2 if p.phase == Phase.TOUCHDOWN).footstep is not None


def test_late_contact_keeps_descending():
    t_walk = PH.lift_s + PH.initial_hold_s + PH.double_stance_s + PH.transition_s
    t_contact = t_walk + PH.swing_s + 0.05

    def contact(plan, t, world):
        return (not (t_walk < t < t_contact), True)

    sm, log = run(t_contact + 0.01, contact)
    late = [(t, p) for t, p, _ in log if t_walk + PH.swing_s < t < t_contact]
    assert late and all(p.phase == Phase.SWING for _, p in late)
    t, p = late[-1]
    z_end = p.swing.landing_point[2]
    pos, vel, _ = p.swing.sample(t)
    assert pos[2] == pytest.approx(z_end - PC.swing.descend_speed * (t - p.end_time))
    assert vel[2] == -PC.swing.descend_speed
    _side, t_td, early = sm.touchdowns[0]
    assert not early and t_td == pytest.approx(t_contact, abs=DT * 1.01)


def test_schedule_table4_values_and_continuity():
    _sm, log = run(PH.lift_s + PH.initial_hold_s + 1.0, ground_contact)
    st, sw = WBC.stance, WBC.swing
    rates = (
        np.array([(sw.w_r[0] - st.w_r[0]), (sw.w_r[2] - st.w_r[2]), (st.w_c - sw.w_c)])
        / PH.transition_s
    )
    fz_rate = np.pi / 2 * (st.fz_max - sw.fz_max) / PH.transition_s
    prev = None
    n_switch = 0
    for t, p, changed in log:
        w_r, w_c, fz = p.schedule.arrays(t)
        if p.phase == Phase.DOUBLE_STANCE:
            np.testing.assert_allclose(w_r, [*st.w_r, *st.w_r])
            np.testing.assert_allclose(fz, [st.fz_max, st.fz_max])
        if p.phase == Phase.SWING:
            i = ("right", "left").index(p.swing_side)
            np.testing.assert_allclose(w_r[3 * i : 3 * i + 3], sw.w_r)
            np.testing.assert_allclose(w_r[3 * (1 - i) : 3 * (1 - i) + 3], st.w_r)
            assert w_c[i] == sw.w_c and fz[i] == sw.fz_max and fz[1 - i] == st.fz_max
        if prev is not None:
            pt, pp = prev
            if changed:  # at the switch the old and new plans agree
                n_switch += 1
                t_sw = p.start_time
                for a, b in zip(pp.schedule.arrays(t_sw), p.schedule.arrays(t_sw), strict=True):
                    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
            pw_r, pw_c, pfz = pp.schedule.arrays(pt)
            assert np.all(np.abs(w_r - pw_r) <= rates[0] * DT * 1.001 + 1e-12)
            assert np.all(np.abs(w_c - pw_c) <= rates[2] * DT * 1.001 + 1e-9)
            assert np.all(np.abs(fz - pfz) <= fz_rate * DT * 1.001 + 1e-9)
        prev = (t, p)
    assert n_switch >= 10
    # mid-transition values: linear W, (1 - cos) Fz_max
    lo = next(p for _, p, _ in log if p.phase == Phase.LIFTOFF)
    w_r, w_c, fz = lo.schedule.arrays(0.5 * (lo.start_time + lo.end_time))
    np.testing.assert_allclose(w_r[:3], 0.5 * (np.array(st.w_r) + sw.w_r))
    assert w_c[0] == pytest.approx(0.5 * (st.w_c + sw.w_c))
    assert fz[0] == pytest.approx(0.5 * (st.fz_max + sw.fz_max))
    w_r, w_c, fz = lo.schedule.arrays(lo.start_time + 0.25 * PH.transition_s)
    assert fz[0] == pytest.approx(st.fz_max + (sw.fz_max - st.fz_max) * (1 - np.cos(np.pi / 4)) / 2)


def test_plan_roundtrip_plain_data():
    _sm, log = run(PH.lift_s + PH.initial_hold_s + 0.6, ground_contact)
    for _, p, changed in log:
        if not changed:
            continue
        back = Plan.from_dict(json.loads(json.dumps(p.to_dict())))
        assert back.to_dict() == p.to_dict()
        for t in np.linspace(p.start_time, p.start_time + 0.4, 9):
            for a, b in zip(p.schedule.arrays(t), back.schedule.arrays(t), strict=True):
                np.testing.assert_array_equal(a, b)
            if p.swing is not None:
                np.testing.assert_array_equal(p.swing.sample(t)[0], back.swing.sample(t)[0])


def test_bad_input_rejected():
    w = World()
    with pytest.raises(ValueError, match="com_vel"):
        PlannerInput.make(0.0, (True, True), w.com, [np.inf, 0, 0], w.feet)
    with pytest.raises(ValueError, match="foot_pos"):
        PlannerInput.make(0.0, (True, True), w.com, w.vel, w.feet[:1])
    sm = WalkingStateMachine(CFG)
    sm.update(w.inp(1.0, (True, True)))
    with pytest.raises(ValueError, match="backwards"):
        sm.update(w.inp(0.5, (True, True)))


def test_walking_in_place_on_the_lip_stays_bounded():
    """Closed loop with the LIP world: TVR keeps the CoM near the target for 10 s of steps."""
    sm, log = run(PH.lift_s + PH.initial_hold_s + 10.0, ground_contact)
    assert len(sm.footsteps) >= 24
    sides = [p.swing_side for t, p, ch in log if ch and p.phase == Phase.SWING and p.footstep]
    assert all(a != b for a, b in itertools.pairwise(sides))  # alternating
    late = sm.footsteps[len(sm.footsteps) // 2 :]
    target = np.asarray(sm.target.position)
    # With t' = 0.25 s this LIP world (double stance on the feet midpoint) settles into a
    # period-2 sway of ~0.56 m/s at landing; bounded means it stops growing.
    speeds = [np.linalg.norm(f.predicted_vel) for f in late]
    for f in late:
        assert np.linalg.norm(f.predicted_com - target) < 0.15
    assert max(speeds) < 0.7 and max(speeds[-4:]) <= max(speeds[:4]) + 0.02


def _kicked_run(redecide, kick_fraction=0.7, kick=(0.0, 0.25)):
    """Step in place; a lateral CoM velocity kick at kick_fraction of the second swing."""
    cfg = load_robot("mercury", {"planner": {"redecide": redecide}})
    sm = WalkingStateMachine(cfg)
    world = World()
    swings = 0
    kicked = None
    t0_swing = None
    for n in range(round((PH.lift_s + PH.initial_hold_s + 1.6) / DT)):
        t = n * DT
        plan = sm.plan
        c = ground_contact(plan, t, world) if plan else (True, True)
        plan = sm.update(world.inp(t, c))
        if plan.phase == Phase.SWING and t0_swing != plan.start_time:
            t0_swing, swings = plan.start_time, swings + 1
        if swings == 2 and kicked is None and t >= plan.start_time + kick_fraction * PH.swing_s:
            world.vel[:2] += kick
            kicked = (t, plan.swing_side, len(sm.footsteps))
        world.advance(plan, t)
    return sm, kicked


def test_redecide_replans_after_a_late_disturbance_only():
    """planner.redecide: eq. (26) again after mid-swing; a kick re-plans, the gait does not."""
    rd = {"until_fraction": 0.85, "lateral_m": 0.05}
    calm, _ = _kicked_run(rd, kick=(0.0, 0.0))
    plain, _ = _kicked_run(None, kick=(0.0, 0.0))
    assert [f.landing_time for f in calm.footsteps] == [f.landing_time for f in plain.footsteps]
    sm, (_, _, n_before) = _kicked_run(rd)
    late = [
        f
        for f in sm.footsteps[n_before:]
        if f.landing_time == sm.footsteps[n_before - 1].landing_time
    ]
    assert late, "the kick after mid-swing re-planned the swing"
    first = sm.footsteps[n_before - 1]
    # the kick is toward +y: a left swing re-plans wider (outward), keeping its x
    assert late[0].position[1] - first.position[1] > rd["lateral_m"]
    assert late[0].position[0] == first.position[0]
    one, (_, _, n1) = _kicked_run(None)
    assert all(f.landing_time != one.footsteps[n1 - 1].landing_time for f in one.footsteps[n1:])
    # too late in the swing: no re-decision
    sm, (_, _, n_before) = _kicked_run(rd, kick_fraction=0.9)
    t_land = sm.footsteps[n_before - 1].landing_time
    assert [f.landing_time for f in sm.footsteps].count(t_land) == 1


def test_default_target_tvr_aims_the_first_half_at_the_liftoff_footstep():
    """planner.swing.default_target 'tvr' (DRACO): each swing starts toward the TVR footstep
    of its lift-off state; the mid-swing decision still sets the landing point."""
    swing = CFG.planner.swing.model_copy(update={"default_target": "tvr"})
    cfg = CFG.model_copy(update={"planner": CFG.planner.model_copy(update={"swing": swing})})
    sm = WalkingStateMachine(cfg)
    world = World()
    world.vel[:] = (0.05, 0.02, 0.0)  # a CoM state whose TVR step is not the default location
    aimed, checked = {}, 0
    for n in range(round((PH.lift_s + PH.initial_hold_s + 1.2) / DT)):
        t = n * DT
        prev = sm.plan
        plan = sm.update(world.inp(t, ground_contact(prev, t, world) if prev else (True, True)))
        if plan.phase == Phase.SWING and plan.seq not in aimed and plan.footstep is None:
            side = plan.swing_side
            stance = world.feet[1 - ("right", "left").index(side)]
            horizon = PH.swing_s + PC.prediction_transition_fraction * PH.transition_s
            step = sm.tvr.plan(
                plan.start_time, world.com, world.vel, stance, side, horizon, sm.target
            )
            np.testing.assert_allclose(plan.swing.params.target[:2], step.position, atol=1e-12)
            aimed[plan.seq] = True
            checked += 1
        if plan.footstep is not None and plan.phase == Phase.SWING:
            np.testing.assert_allclose(plan.swing.landing_point[:2], plan.footstep[:2])
        world.advance(plan, t)
    assert checked >= 2
    # the paper's default (Mercury): below the base, +/- default_lateral
    assert CFG.planner.swing.default_target == "base"


def test_late_redecisions_keep_the_step_limits_while_the_base_turns():
    """Seeded fuzz: the base turns at up to 1 rad/s and lateral pushes come late in swings, so
    late re-decisions (planner.redecide) move committed footsteps; every footstep a plan ever
    carries satisfies the step limits in the heading frame it is planned in (the moved point
    was not clipped again: up to 3.6 cm past the forward limit)."""
    cfg = load_robot("mercury")
    pc = cfg.planner
    assert pc.redecide is not None
    rng = np.random.default_rng(0)
    dt, sides = 1 / 1500, ("right", "left")
    for _ in range(12):
        sm = WalkingStateMachine(cfg)
        heading, yaw_rate = 0.0, rng.uniform(-1.0, 1.0)
        feet = np.array([[0.0, -0.15, 0.0], [0.0, 0.15, 0.0]])
        com, vel = np.array([0.0, 0.0, 1.0]), np.zeros(3)
        seen: set[int] = set()
        for k in range(int(4.0 / dt)):
            t, p, contact = k * dt, sm.plan, (True, True)
            if p is not None and p.phase == Phase.SWING:
                c = [True, True]
                c[sides.index(p.swing_side)] = t > p.end_time  # lands at the planned end
                contact = tuple(c)
                if t > p.start_time + 0.5 * pc.phases.swing_s:
                    vel = vel + np.array([0.0, rng.normal(0.0, 3.0), 0.0]) * dt * 50
            heading += yaw_rate * dt
            plan = sm.update(PlannerInput.make(t, contact, com, vel, feet, heading=heading))
            if plan.phase == Phase.SWING and plan.footstep is not None and plan.seq not in seen:
                seen.add(plan.seq)
                stance = feet[1 - sides.index(plan.swing_side)]
                assert sm.tvr.limits.contains(
                    plan.footstep[:2], stance, plan.swing_side, heading, tol=1e-9
                ), (t, plan.footstep, stance, heading)
            if plan.phase == Phase.TOUCHDOWN and sm.changed and plan.footstep is not None:
                feet[sides.index(plan.swing_side), :2] = plan.footstep[:2]
