"""The innovation gate and its recovery (services.estimator.gate), on seeded synthetic walks
(tests/.../_estimator_synth) and Mercury stepping in place on the plant (_stepping_run)."""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin
import pytest
from pydantic import ValidationError

from tests.services.estimator._estimator_synth import make_run
from tests.services.estimator._plant_run import truth_of
from tests.services.estimator._stepping_run import record_stepping
from wblc_hil.services.config import load_robot
from wblc_hil.services.config.estimator import InnovationGate
from wblc_hil.services.config.files import ConfigError
from wblc_hil.services.estimator import BaseEstimator, MocapFrame, StateEstimator
from wblc_hil.services.estimator.scalar import mat_mul, rot9

RATE = 1500.0
T_OUTLIER = 2.0  # s: the synthetic walks' disturbances start here (settled by then)


@functools.cache
def _cfg(gate: bool = True, **gate_params):
    return load_robot("mercury", {"estimator": {"gate": {"enabled": gate, **gate_params}}})


def _frames_from(run, t0: float, n: int) -> list[int]:
    return [k for k, f in enumerate(run.mocap) if f is not None and f.t >= t0][:n]


def _displace(run, ks, led: int, offset) -> None:
    """LED `led` reads `offset` away from where it is (and visible) in the frames ks."""
    for k in ks:
        f = run.mocap[k]
        pos, vis = f.positions.copy(), f.visible.copy()
        pos[led] += offset
        vis[led] = True
        run.mocap[k] = MocapFrame(f.t, pos, vis)


def _feed(est, run, hook=None):
    """Per tick: the state (after `hook(k, est)` if given)."""
    out = []
    for k in range(len(run.t)):
        if hook is not None:
            hook(k, est)
        out.append(est.update(run.t[k], run.gyro[k], run.accel[k], run.contacts[k],
                              run.foot_in_base[k], run.mocap[k]))  # fmt: skip
    return out


def _pos_err(states, run) -> np.ndarray:
    return np.linalg.norm(np.array([s.position for s in states]) - run.p, axis=1)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_one_led_off_by_0_3_m_is_refused_and_the_others_kept(seed):
    """The issue's case: one LED 0.3 m off for 20 frames. Without the gate the estimate moves
    by centimetres; with it the error stays what it was, that LED is refused in each of the 20
    frames and every other visible LED is still used."""
    errs = {}
    for gate in (False, True):
        run = make_run(_cfg(gate), duration=2.6, seed=seed)
        ks = _frames_from(run, T_OUTLIER, 20)
        _displace(run, ks, 0, np.array([0.3, 0.0, 0.0]))
        est = BaseEstimator(_cfg(gate))
        states = _feed(est, run)
        e = _pos_err(states, run)
        k0 = ks[0]
        errs[gate] = (e[k0 : k0 + 450].max(), e[k0 - 450 : k0].max())
        if gate:
            assert est.rejected == {"mocap_gate": 20}
            assert not est.recovered  # the good LEDs keep the filter anchored: no reset
            for k in ks:  # the other LEDs of those frames were used
                assert states[k].mocap_leds_used == int(run.mocap[k].visible.sum()) - 1
    assert errs[False][0] > 0.03, errs  # the case matters: centimetres without the gate
    assert errs[True][0] < 0.01, errs  # the bar: under 1 cm...
    assert errs[True][0] < errs[True][1] + 0.001, errs  # ...in fact the error it had before


def test_swapped_leds_are_refused():
    """Two LEDs swapped (each reads the other's position): both refused, the third used."""
    run = make_run(_cfg(), duration=2.4, seed=4)
    ks = _frames_from(run, T_OUTLIER, 20)
    for k in ks:
        f = run.mocap[k]
        run.mocap[k] = MocapFrame(f.t, f.positions[[1, 0, 2]], np.ones(3, dtype=bool))
    est = BaseEstimator(_cfg())
    states = _feed(est, run)
    assert est.rejected == {"mocap_gate": 40}
    assert all(states[k].mocap_leds_used == 1 for k in ks)
    assert _pos_err(states, run)[ks[0] :].max() < 0.005


def test_a_short_burst_of_rigid_outliers_is_ridden_through():
    """Every LED 10 cm off, as a rigid body (a mis-registered marker set), for 20 frames (fewer
    than mocap_recovery_frames): all refused, no reset; legs and IMU hold the estimate."""
    run = make_run(_cfg(), duration=2.4, seed=5)
    ks = _frames_from(run, T_OUTLIER, 20)
    for k in ks:
        f = run.mocap[k]
        run.mocap[k] = MocapFrame(f.t, f.positions + np.array([0.0, 0.1, 0.0]), f.visible)
    est = BaseEstimator(_cfg())
    states = _feed(est, run)
    assert est.rejected["mocap_gate"] == sum(run.mocap[k].visible.sum() for k in ks)
    assert not est.recovered
    e = _pos_err(states, run)
    assert e[ks[0] : ks[-1] + 3].max() < e[ks[0] - 300 : ks[0]].max() + 0.002


def _knock(mode: str, K: int):
    def hook(k, est):
        if k != K:
            return
        rows = [est._x[0]] + (est._x[2:] if mode == "base and feet" else [])
        for r in rows:  # the test's intrusion: the filter's state moved 10 cm in x
            r[0] += 0.1

    return hook


@pytest.mark.parametrize("mode", ["base", "base and feet"])
@pytest.mark.parametrize("seed", [1, 2])
def test_a_filter_knocked_off_by_10_cm_recovers_in_bounded_time(mode, seed):
    """The base estimate jumps 10 cm (alone: the feet still right; or with the feet: a drift
    of the whole leg odometry). Every LED is refused from then on, so the gate alone would
    lock the filter out; the recovery resets it from the 26th frame, within 25 MoCap periods
    plus one, and the feet follow."""
    cfg = _cfg()
    run = make_run(cfg, duration=2.6, seed=seed)
    K = int(T_OUTLIER * RATE)
    est = BaseEstimator(cfg)
    e = _pos_err(_feed(est, run, _knock(mode, K)), run)
    bound = (cfg.estimator.gate.mocap_recovery_frames + 1) / cfg.sensors.mocap.rate_hz
    late = np.flatnonzero(e[K:] > 0.01)
    assert len(late) and late[-1] / RATE < bound, (late[-1] / RATE, bound)
    assert e[K + int(0.2 * RATE) :].max() < 0.004  # and it is back to its nominal error
    assert est.recovered["mocap"] == 1
    # without the recovery the gate keeps it out: still 10 cm off 0.5 s later
    locked = BaseEstimator(_cfg(mocap_recovery_frames=10**6))
    e = _pos_err(_feed(locked, run, _knock(mode, K)), run)
    assert e[K + int(0.5 * RATE)] > 0.09


def test_recovery_after_a_real_jump_of_the_mocap_frame():
    """The world moves under the filter (MoCap recalibrated: every LED 10 cm further in y
    from 2 s on, consistently, the legs and IMU feeling nothing). The filter follows MoCap,
    its global reference, within the bound; after that the gate refuses nothing."""
    cfg = _cfg()
    run = make_run(cfg, duration=3.0, seed=6)
    jump = np.array([0.0, 0.1, 0.0])
    ks = _frames_from(run, T_OUTLIER, 10**6)
    for k in ks:
        f = run.mocap[k]
        run.mocap[k] = MocapFrame(f.t, f.positions + jump, f.visible)
    K = ks[0]
    refused = {}
    est = BaseEstimator(cfg)
    states = _feed(est, run, lambda k, est: refused.setdefault(k, sum(est.rejected.values())))
    e = np.linalg.norm(np.array([s.position for s in states[K:]]) - (run.p[K:] + jump), axis=1)
    late = np.flatnonzero(e > 0.01)
    assert late[-1] / RATE < (cfg.estimator.gate.mocap_recovery_frames + 1) / 500.0
    assert e[int(0.2 * RATE) :].max() < 0.004
    assert est.recovered == {"mocap": 1}
    assert sum(est.rejected.values()) == refused[K + int(0.1 * RATE)]  # none after


def test_an_inconsistent_frame_never_resets_nor_starts_the_filter():
    """With the filter knocked off (every LED refused) and one LED 0.3 m off in every frame,
    no frame is a consistent triad: counted 'mocap_rigid', no reset, however long. A first
    frame with that LED starts nothing; the first good frame does."""
    cfg = _cfg()
    run = make_run(cfg, duration=2.6, seed=7, random_occlusions=False)
    ks = _frames_from(run, 0.0, 10**6)
    bad = [k for k in ks if run.t[k] < 0.01 or run.t[k] >= T_OUTLIER]
    _displace(run, bad, 1, np.array([0.0, 0.0, 0.3]))
    est = BaseEstimator(cfg)
    states = _feed(est, run, _knock("base", int(T_OUTLIER * RATE)))
    n_start = sum(run.t[k] < 0.01 for k in ks)
    assert all(s is None for s in states[: ks[n_start]])  # not started on the bad frames
    assert states[ks[n_start]] is not None
    assert "mocap" not in est.recovered  # (the feet, knocked with the base, are re-anchored)
    frames_after = sum(run.t[k] >= T_OUTLIER for k in ks)
    want = frames_after - cfg.estimator.gate.mocap_recovery_frames + 1
    assert est.rejected["mocap_rigid"] == n_start + want


def test_large_orientation_error_is_reset_from_the_triad():
    """R knocked 0.2 rad: every LED contradicts it; the reset takes the fit's orientation and
    restarts its running mean (a small error is left to the complementary filter)."""
    cfg = _cfg()
    run = make_run(cfg, duration=2.8, seed=1)
    K = int(T_OUTLIER * RATE)

    def hook(k, est):
        if k == K:
            est._R = mat_mul(est._R, rot9(pin.exp3(np.array([0.2, 0.0, 0.0]))))

    states = _feed(est := BaseEstimator(cfg), run, hook)
    eo = np.array([np.linalg.norm(pin.log3(s.rotation.T @ R)) for s, R in
                   zip(states, run.R, strict=True)])  # fmt: skip
    assert est.recovered["mocap"] == 1
    assert np.degrees(eo[K + int(0.1 * RATE) :].max()) < 1.0
    assert _pos_err(states, run)[K + int(0.25 * RATE) :].max() < 0.005


def test_leg_gate_refuses_a_kinematics_glitch_and_reanchors_a_slipped_foot():
    """A stance foot's kinematics 5 cm off for 10 ticks (a glitch): refused, the base does not
    move (the ungated filter is dragged). The foot displaced by 5 cm until its lift-off (it
    slipped): refused leg_recovery_ticks times, then re-anchored once and used again."""
    cfg = _cfg()
    n_out = cfg.estimator.gate.leg_recovery_ticks
    clean_run = make_run(cfg, duration=3.2, seed=8)
    c = clean_run.contacts[:, 0]
    # mid-stance (not the touchdown tick, whose kinematics anchors the foot)
    K = next(k for k in range(int(T_OUTLIER * RATE), len(c)) if c[k - 150 : k + 300].all())
    lift = K + int(np.argmin(c[K:]))  # the foot's lift-off
    assert not c[lift] and lift < len(c) - 300
    clean = _pos_err(_feed(BaseEstimator(cfg), clean_run), clean_run)
    off = np.array([0.05, 0.0, 0.0])
    for end, want_refused, want_clones in ((K + 10, 10, 0), (lift, n_out, 1)):
        for gate in (True, False):
            run = make_run(cfg, duration=3.2, seed=8)
            run.foot_in_base[K:end, 0] += off
            est = BaseEstimator(_cfg(gate))
            e = _pos_err(_feed(est, run), run)
            worse = e[K : end + 300].max() - clean[K : end + 300].max()
            if gate:
                assert est.rejected == {"leg_gate": want_refused}
                assert est.recovered == ({"leg": want_clones} if want_clones else {})
                assert worse < 0.001, worse
            else:
                assert worse > 0.003, worse  # the case matters


def test_gate_parameters_are_validated():
    with pytest.raises(ValidationError, match="mocap_chi2"):
        InnovationGate(mocap_chi2=5.0)  # below the 99% quantile: refuses good LEDs
    with pytest.raises(ValidationError, match="leg_recovery_ticks"):
        InnovationGate(leg_recovery_ticks=0)
    with pytest.raises(ConfigError, match="rigid_chi2"):
        load_robot("mercury", {"estimator": {"gate": {"rigid_chi2": -1.0}}})
    for name in ("mercury", "draco"):
        assert load_robot(name).estimator.gate.enabled


STEP_S = 6.0  # s of stepping in place (the first steps start at ~2.5 s)


@functools.cache
def _stepping():
    return record_stepping(_cfg(), STEP_S, seed=0)


def test_stepping_in_place_on_the_plant_refuses_nothing_and_tracks():
    """Nominal: Mercury stepping in place (truth-state closed loop on the plant), the
    estimator beside it. The gate refuses no LED and no foot, nothing is reset, and the
    estimate tracks the truth."""
    cfg = _cfg()
    est = StateEstimator(cfg, motor_velocity_is_joint_referred=True)
    errs = []
    for r in _stepping():
        s, m = r.sensors, r.sensors.mocap
        frame = MocapFrame(m.t, m.positions, ~m.occluded) if m.new else None
        e = s.encoders
        out = est.step(s.imu.t, e.q_joint, e.qd_motor, s.imu.gyro, s.imu.accel, s.contacts,
                       frame, joint_torque=r.torque)  # fmt: skip
        if out is not None and r.truth.t > 0.3:
            tr = truth_of(cfg, r.truth)
            errs.append(np.linalg.norm(out.base.base_point_position - tr.base_point))
    assert not est.rejected and not est.base.recovered, (est.rejected, est.base.recovered)
    assert max(errs) < 0.006, max(errs)
    assert sum(np.diff(np.array([r.sensors.contacts for r in _stepping()]), axis=0).any(1)) > 8
