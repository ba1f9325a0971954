"""The estimator on the real plant (MuJoCo + seeded sensor models), against ground truth."""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin
import pytest

from tests.services.estimator._plant_run import HeldPlant, truth_of
from wblc_hil.services.config import load_robot
from wblc_hil.services.estimator import MocapFrame, StateEstimator

DURATION, SETTLE = 2.6, 0.3  # s; errors are scored after SETTLE
OCCLUSION = (1.8, 2.0)  # a full MoCap occlusion of 0.2 s


@functools.cache
def _run(seed: int, sway: float, occlude: bool):
    """Per scored tick: [t, base point err (3), its velocity err (3), orientation err (rad),
    angular velocity err (3), NEES of [origin; its velocity], position sigma]."""
    cfg = load_robot("mercury")
    robot = HeldPlant(cfg, seed=seed, duration=DURATION, sway=sway)
    est = StateEstimator(cfg, motor_velocity_is_joint_referred=True)
    rows = []
    for _ in range(round(DURATION / robot.period)):
        s, gt = robot.tick()
        m = s.mocap
        visible = ~m.occluded
        if occlude and OCCLUSION[0] <= m.t < OCCLUSION[1]:
            visible[:] = False
        frame = MocapFrame(m.t, m.positions, visible) if m.new else None
        e = est.step(s.imu.t, s.encoders.q_joint, s.encoders.qd_motor, s.imu.gyro, s.imu.accel,
                     s.contacts, frame)  # fmt: skip
        if e is None or gt.t < SETTLE:
            continue
        b, tr = e.base, truth_of(cfg, gt)
        err = np.r_[b.position - tr.origin, b.velocity - tr.origin_velocity]
        bp_err = b.base_point_position - tr.base_point
        rows.append(np.r_[
            gt.t, bp_err, b.base_point_velocity - tr.base_point_velocity,
            np.linalg.norm(pin.log3(b.rotation.T @ tr.rotation)),
            b.angular_velocity_world - tr.angular_velocity,
            err @ np.linalg.solve(b.covariance, err), np.sqrt(b.covariance[0, 0]),
        ])  # fmt: skip
    assert not est.rejected, est.rejected
    return np.array(rows)


@pytest.mark.parametrize("sway", [0.0, 150.0], ids=["held", "swayed"])
def test_tracks_plant_ground_truth(sway):
    E = _run(1, sway, False)
    assert len(E) > 0.8 * (DURATION - SETTLE) * 1500
    pos, vel = np.linalg.norm(E[:, 1:4], axis=1), np.linalg.norm(E[:, 4:7], axis=1)
    assert pos.max() < 0.005, pos.max()  # base point, m (bar: 1 cm)
    assert np.sqrt((vel**2).mean()) < 0.01 and vel.max() < 0.03, (vel.max(), vel.mean())
    assert np.degrees(E[:, 7].max()) < 0.5  # orientation (bar: 1 deg)
    assert np.abs(E[:, 8:11]).max() < 0.03  # angular velocity, rad/s (gyro noise + bias)


def test_rides_through_full_mocap_occlusion_on_plant():
    E = _run(1, 150.0, True)
    t = E[:, 0]
    during = (t >= OCCLUSION[0]) & (t < OCCLUSION[1])
    before = t < OCCLUSION[0]
    pos = np.linalg.norm(E[:, 1:4], axis=1)
    assert pos[during].max() < 0.005, pos[during].max()  # leg kinematics holds it
    assert np.linalg.norm(E[during, 4:7], axis=1).max() < 0.03
    sd = E[:, 12]
    assert sd[during].max() > sd[before][-1]  # the covariance grows while blind...
    assert sd[during].max() < 3 * sd[before].max()  # ...boundedly
    assert pos[t > OCCLUSION[1] + 0.2].max() < 0.005  # and recovers


def test_covariance_is_not_overconfident_on_plant():
    """NEES of [origin; velocity] over seeded plant runs. The plant is not the filter's model
    (model error, IMU biases, SEA and contact dynamics), so the check is one-sided with a
    margin: the errors are no larger than the covariance says, and not absurdly smaller."""
    nees = np.concatenate([_run(seed, 150.0, False)[::40, 11] for seed in (1, 2)])
    dof = 6
    assert 0.2 * dof < nees.mean() < 1.5 * dof, nees.mean()
    assert np.percentile(nees, 95) < 3 * dof


def test_the_services_list_path_gives_the_same_estimate():
    """`step_values` (the service's: plain lists in, floats out) against `step` (arrays) on
    the plant with torques, stale and NaN joints: the same filter, the same numbers (the
    world angular velocity to rounding: floats here, numpy's product in BaseState)."""
    cfg = load_robot("mercury")
    robot = HeldPlant(cfg, seed=2, duration=0.5, sway=150.0)
    ref = StateEstimator(cfg, motor_velocity_is_joint_referred=True)
    lean = StateEstimator(cfg, motor_velocity_is_joint_referred=True)
    n, got = len(cfg.joint_names), 0
    for k in range(round(0.5 / robot.period)):
        s, _ = robot.tick()
        m, e = s.mocap, s.encoders
        q, fresh = e.q_joint.copy(), np.ones(n, dtype=bool)
        if k % 50 == 7:
            q[k % n] = np.nan
        if k % 50 == 21:
            fresh[k % n] = False
        tau = robot.plant.spring_torque()
        frame = MocapFrame(m.t, m.positions, ~m.occluded) if m.new else None
        a = ref.step(s.imu.t, q, e.qd_motor, s.imu.gyro, s.imu.accel, s.contacts, frame, fresh,
                     joint_torque=tau)  # fmt: skip
        lists = None if frame is None else (m.t, m.positions.tolist(), (~m.occluded).tolist())
        b = lean.step_values(s.imu.t, q.tolist(), e.qd_motor.tolist(), tuple(s.imu.gyro.tolist()),
                             tuple(s.imu.accel.tolist()), s.contacts.tolist(), lists,
                             fresh.tolist(), tau.tolist())  # fmt: skip
        assert (a is None) == (b is None), k
        if a is None:
            continue
        got += 1
        v, feet = b
        x = a.base
        for name in ("position", "velocity", "quat_xyzw", "base_point_position",
                     "base_point_velocity"):  # fmt: skip
            assert getattr(x, name).tolist() == list(getattr(v, name)), (k, name)
        assert x.covariance_axis.ravel().tolist() == list(v.covariance_axis)
        assert (x.contacts, x.stance_foot, x.mocap_leds_used, x.mocap_t) == v[7:]
        np.testing.assert_allclose(v.angular_velocity_world, x.angular_velocity_world, atol=1e-15)
        assert a.foot_positions.tolist() == [list(f) for f in feet]
        q_l, v_l = lean.configuration()
        assert q_l.tolist() == a.q.tolist() and v_l.tolist() == a.v.tolist()
    assert got > 500 and ref.rejected == lean.rejected, (got, ref.rejected, lean.rejected)
