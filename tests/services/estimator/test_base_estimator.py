"""BaseEstimator against independently generated ground truth (tests/.../_estimator_synth)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from scipy.stats import chi2

from tests.services.estimator._estimator_synth import make_run, run_estimator
from wblc_hil.services.config import load_robot
from wblc_hil.services.config.estimator import Estimator, LegKinematicsFusion, MocapFusion
from wblc_hil.services.estimator import BaseEstimator, MocapFrame

RATE = 1500.0


def _errors(states, run, start_s):
    k0 = int(start_s * RATE)
    P = np.array([s.position for s in states[k0:]])
    V = np.array([s.velocity for s in states[k0:]])
    return P - run.p[k0:], V - run.v[k0:], k0


def test_tracks_walking_base_within_noise(mercury):
    run = make_run(mercury, duration=4.0, seed=1)
    est = BaseEstimator(mercury)
    states = run_estimator(est, run)
    assert states[0] is not None  # started from the first (fully visible) MoCap frame
    ep, ev, k0 = _errors(states, run, 1.0)
    noise = mercury.sensors.mocap.position_noise
    assert np.sqrt((ep**2).mean(axis=0)).max() < 0.5 * noise
    assert np.abs(ep).max() < 2 * noise
    assert np.sqrt((ev**2).mean(axis=0)).max() < 0.01  # m/s (MoCap velocity res. 0.005)
    assert np.abs(ev).max() < 0.04
    # orientation: gyro integration pulled to the LED triad
    pairs = zip(states[k0:], run.R[k0:], strict=True)
    eo = [np.linalg.norm(pin.log3(s.rotation.T @ R)) for s, R in pairs]
    assert max(eo) < 3e-3
    # angular velocity is the gyro, in the base frame
    assert np.abs(states[-1].angular_velocity - run.omega_body[-1]).max() < 0.01
    assert not est.rejected.get("mocap_nan") and not est.rejected.get("imu_nan")


@pytest.mark.parametrize("with_legs", [True, False])
def test_rides_through_full_occlusion(mercury, with_legs):
    occ = (2.0, 2.2)
    run = make_run(mercury, duration=2.6, seed=2, full_occlusions=(occ,), contacts_on=with_legs)
    est = BaseEstimator(mercury)
    states = run_estimator(est, run)
    t = run.t
    during = (t >= occ[0]) & (t < occ[1] + 0.002)
    before = int(occ[0] * RATE) - 1
    ep = np.array([s.position for s in states]) - run.p
    drift = np.linalg.norm(ep[during], axis=1).max()
    # IMU alone (no stance foot): tilt and accel bias integrate to a few mm in 0.2 s;
    # with a stance foot the leg kinematics holds the position.
    assert drift < (0.004 if with_legs else 0.01), drift
    sd = np.array([np.sqrt(s.covariance[0, 0]) for s in states])
    assert sd[during].max() > sd[before]  # it knows it is blind
    after = int((occ[1] + 0.2) * RATE)
    assert sd[after] < 1.5 * sd[before]
    assert np.linalg.norm(ep[after]) < 2 * mercury.sensors.mocap.position_noise
    assert run.occluded_all.any() and not est.rejected.get("mocap_nan")


@pytest.mark.parametrize("policy", ["skip", "inflate"])
def test_occluded_led_values_are_never_used(mercury, policy):
    params = Estimator(mocap=MocapFusion(occlusion=policy))
    trajs = []
    for value in (0.0, 1.0e3, np.nan):
        run = make_run(mercury, duration=1.5, seed=3, occluded_value=value,
                       full_occlusions=((0.8, 1.0),))  # fmt: skip
        est = BaseEstimator(mercury, params)
        states = run_estimator(est, run)
        trajs.append(np.array([np.r_[s.position, s.velocity, s.quat_xyzw] for s in states]))
        assert not est.rejected.get("mocap_nan")  # an occluded NaN is not an error
    np.testing.assert_array_equal(trajs[0], trajs[1])
    np.testing.assert_array_equal(trajs[0], trajs[2])


def test_inflate_policy_uses_held_value_with_huge_variance(mercury):
    """The authors' 1e5 variance: a held LED barely moves the estimate, a fresh one does."""
    run = make_run(mercury, duration=1.0, seed=4, random_occlusions=False)
    a = BaseEstimator(mercury, Estimator(mocap=MocapFusion(occlusion="skip")))
    b = BaseEstimator(mercury, Estimator(mocap=MocapFusion(occlusion="inflate")))
    # occlude LED 0 in every frame after 0.5 s
    frames = [
        None if f is None or f.t < 0.5 else
        MocapFrame(f.t, f.positions, np.array([False, True, True]))
        for f in run.mocap
    ]  # fmt: skip
    frames = [f if g is None or f is None else g for f, g in zip(run.mocap, frames, strict=True)]
    run.mocap = frames
    sa, sb = run_estimator(a, run), run_estimator(b, run)
    d = np.abs(np.array([x.position - y.position for x, y in zip(sa, sb, strict=True)]))
    assert 0 < d.max() < 1e-4  # different (the held value enters) but negligibly


def test_nan_visible_led_is_rejected_counted_and_not_fed(mercury):
    run = make_run(mercury, duration=1.2, seed=5)
    clean = [f for f in run.mocap]
    bad_frames = [k for k, f in enumerate(run.mocap) if f is not None and f.visible[1]][50:90]
    nan_frames, occl_frames = list(run.mocap), list(run.mocap)
    for k in bad_frames:
        f = clean[k]
        pos = f.positions.copy()
        pos[1, 2] = np.nan
        nan_frames[k] = MocapFrame(f.t, pos, f.visible.copy())  # claims visible
        vis = f.visible.copy()
        vis[1] = False
        occl_frames[k] = MocapFrame(f.t, f.positions, vis)
    run.mocap = nan_frames
    e1 = BaseEstimator(mercury)
    s1 = run_estimator(e1, run)
    run.mocap = occl_frames
    e2 = BaseEstimator(mercury)
    s2 = run_estimator(e2, run)
    assert e1.rejected["mocap_nan"] == len(bad_frames)
    np.testing.assert_array_equal(
        np.array([s.position for s in s1]), np.array([s.position for s in s2])
    )


def test_nan_imu_and_kinematics_are_rejected_and_counted(mercury):
    run = make_run(mercury, duration=1.5, seed=6)
    run.gyro[600:605, 0] = np.nan
    run.accel[900, 2] = np.inf
    run.foot_in_base[700:710, 1, 1] = np.nan  # the left foot is in stance at 0.47 s
    est = BaseEstimator(mercury)
    states = run_estimator(est, run)
    assert est.rejected["imu_nan"] == 6
    assert est.rejected["kinematics_nan"] == 10
    X = np.array([np.r_[s.position, s.velocity, s.quat_xyzw, s.covariance.ravel()]
                  for s in states])  # fmt: skip
    assert np.all(np.isfinite(X))
    ep, _, _ = _errors(states, run, 0.5)
    assert np.abs(ep).max() < 0.01


def test_stale_and_out_of_order_input_rejected(mercury):
    run = make_run(mercury, duration=0.2, seed=7)
    est = BaseEstimator(mercury)
    run_estimator(est, run)
    p = est.state().position.copy()
    k = len(run.t) - 1
    # the same MoCap frame again is stale; a tick back in time is refused
    frame = next(f for f in reversed(run.mocap) if f is not None)
    est.update(run.t[k] + 1 / RATE, run.gyro[k], run.accel[k], run.contacts[k],
               run.foot_in_base[k], frame)  # fmt: skip
    assert est.rejected["mocap_stale"] == 1
    s = est.update(run.t[k] - 0.1, run.gyro[k], run.accel[k], run.contacts[k],
                   run.foot_in_base[k])  # fmt: skip
    assert est.rejected["time"] == 1 and s.t == pytest.approx(run.t[k] + 1 / RATE)
    assert np.linalg.norm(est.state().position - p) < 1e-3


@pytest.mark.parametrize(
    ("kw", "name"),
    [
        ({"gyro": np.zeros(2)}, "gyro"),
        ({"accel": np.zeros((3, 1))}, "accel"),
        ({"contacts": [True, False, True]}, "contacts"),
        ({"foot_in_base": np.zeros((3, 3))}, "foot_in_base"),
        ({"mocap": MocapFrame(0.0, np.zeros((2, 3)), np.ones(2, bool))}, "mocap.positions"),
        ({"mocap": MocapFrame(0.0, np.zeros((3, 3)), np.ones(2, bool))}, "mocap.visible"),
    ],
)
def test_wrong_shapes_raise_naming_the_input(mercury, kw, name):
    est = BaseEstimator(mercury)
    args = {
        "t": 0.0, "gyro": np.zeros(3), "accel": np.array([0, 0, 9.81]),
        "contacts": [True, True], "foot_in_base": np.zeros((2, 3)), "mocap": None,
    }  # fmt: skip
    args.update(kw)
    with pytest.raises(ValueError, match=name):
        est.update(**args)


def test_bad_initial_orientation_raises(mercury):
    est = BaseEstimator(mercury)
    with pytest.raises(ValueError, match="orientation"):
        est.initialize(0.0, np.zeros(3), np.array([0.0, 0.0, 0.0, 2.0]))


def test_base_point_position_and_velocity(mercury):
    cfg = load_robot("mercury", {"body": {"base": {"base_point": [0.03, 0.01, -0.015]}}})
    run = make_run(cfg, duration=2.0, seed=8)
    states = run_estimator(BaseEstimator(cfg), run)
    r = np.array(cfg.body.base.base_point)
    truth = run.p + np.einsum("nij,j->ni", run.R, r)
    vtruth = np.gradient(truth, run.t, axis=0)  # finite difference of the truth's point
    k0 = int(1.0 * RATE)
    bp = np.array([s.base_point_position for s in states[k0:-1]])
    bv = np.array([s.base_point_velocity for s in states[k0:-1]])
    assert np.abs(bp - truth[k0:-1]).max() < 0.01
    assert np.sqrt(((bv - vtruth[k0:-1]) ** 2).mean()) < 0.01
    # the offset matters: the base origin's velocity differs from the point's by w x Rr
    v0 = np.array([s.velocity for s in states[k0:-1]])
    assert np.abs(v0 - vtruth[k0:-1]).max() > 0.005


def test_covariance_is_consistent_nees(mercury):
    """Averaged NEES of [p; v] over seeded runs inside the two-sided 99% chi-square band,
    with the truth drawn from the filter's own noise model."""
    params = Estimator(
        accel_noise_density=0.05,
        leg=LegKinematicsFusion(position_noise=0.002, foot_slip_noise=0.002),
        mocap=MocapFusion(orientation_time_constant_s=0.0),
    )
    runs, dof = 12, 6
    nees_runs = []
    for seed in range(runs):
        rng = np.random.default_rng(100 + seed)
        run = make_run(mercury, duration=1.6, seed=100 + seed, leg_noise=0.002,
                       slip_noise=0.002, accel_noise_density=0.05, imu_bias=False)  # fmt: skip
        est = BaseEstimator(mercury, params)
        q0 = pin.Quaternion(run.R[0]).coeffs()
        est.initialize(
            run.t[0],
            run.p[0] + rng.normal(0, params.initial_position_std, 3),
            q0,
            run.v[0] + rng.normal(0, params.initial_velocity_std, 3),
        )
        states = run_estimator(est, run)
        vals = []
        for k in range(300, len(run.t), 40):
            e = np.r_[states[k].position - run.p[k], states[k].velocity - run.v[k]]
            vals.append(e @ np.linalg.solve(states[k].covariance, e))
        nees_runs.append(np.mean(vals))
    mean = float(np.mean(nees_runs))
    lo, hi = chi2.ppf(0.005, dof * runs) / runs, chi2.ppf(0.995, dof * runs) / runs
    assert lo < mean < hi, (mean, lo, hi)


def test_triad_variance_follows_the_frames_the_orientation_is_worth(mercury):
    """TriadCorrection.variance (kept from the last start or fit) is sigma_1^2 / n with n the
    frames the orientation is worth, capped by the time constant's 2 tau / frame period, through
    a start, the running mean's fits and the 50 Hz fits after it."""
    from wblc_hil.services.estimator.orientation import TriadCorrection

    m = mercury.estimator.mocap
    leds = np.array(mercury.body.base.mocap_leds)
    period = 1.0 / mercury.sensors.mocap.rate_hz
    tc = TriadCorrection(leds, 0.05, m.orientation_rate_hz, period, 1e-6)  # n_eff: 50 frames
    rng = np.random.default_rng(3)
    R9 = tuple(np.eye(3).ravel().tolist())
    seen = set()
    for start in (1, 10**9):
        tc.start(start)
        for k in range(120):
            world = (leds + rng.normal(scale=1e-3, size=leds.shape)).tolist()
            R9 = tc.add(k * period, R9, world)
            want = tc._var1 / max(1.0, min(tc.n, 2 * 0.05 / period))
            assert tc.variance() == want
            seen.add(tc.n)
    # the running mean (n < 25, every frame), the fits after it (capped at 50) and a trusted start
    assert min(seen) == 2 and any(50 < n < 10**9 for n in seen) and max(seen) > 10**9
