"""Contact detection: the switches' debounce, and the leg-torque force test that backs them up
(services.estimator.contact), checked against MuJoCo's contact forces on the plant."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from pydantic import ValidationError

from wblc_hil.firmware_sim.plant import ForceWindow, Plant, quat_xyzw_to_matrix
from wblc_hil.services.config import load_robot
from wblc_hil.services.config.estimator import ContactDetection
from wblc_hil.services.estimator.contact import ContactDetector, LegForceEstimator, LoadDetector
from wblc_hil.services.estimator.pipeline import StateEstimator
from wblc_hil.services.estimator.scalar import quat_xyzw
from wblc_hil.services.robot.model import RobotModel


def _held_plant(cfg, clearance: float | None = None, push_n: float = 0.0) -> Plant:
    """The plant on its base support, joints held by the boards' PD, settled for 1 s."""
    p = Plant(cfg, seed=0)
    p.reset(clearance=clearance)
    p.set_support(True)
    n = len(cfg.joint_names)
    kp = np.array([cfg.actuator_of(j).kp for j in cfg.joint_names])
    kd = np.array([cfg.actuator_of(j).kd for j in cfg.joint_names])
    p.set_motor_command(p.joint_position(), np.zeros(n), kp, kd, np.zeros(n))
    if push_n:
        p.add_force(ForceWindow(cfg.body.base.name, np.array([0.0, 0.0, -push_n]), 0.0, 10.0))
    p.step(round(1.0 / p.dt))
    return p


def _estimated(est: LegForceEstimator, p: Plant) -> np.ndarray:
    g = p.ground_truth()
    return est.forces(quat_xyzw_to_matrix(g.base_quat), g.q_joint, p.spring_torque())


@pytest.mark.parametrize("push_n", [0.0, 300.0])
def test_leg_forces_match_mujoco_contact_forces(mercury, push_n):
    """Standing on the support (and pressed down by 300 N): the quasi-static force from the SEA
    spring torques equals MuJoCo's contact force with the plant's own model (pinocchio from the
    same description), and is within a few N with the controller's model error."""
    p = _held_plant(mercury, push_n=push_n)
    truth = p.foot_contact_forces()
    assert truth[:, 2].min() > 50.0  # the feet really carry load
    exact = _estimated(LegForceEstimator(RobotModel(mercury, model_error=False)), p)
    np.testing.assert_allclose(exact, truth, atol=0.5, rtol=0.01)
    model = _estimated(LegForceEstimator(RobotModel(mercury, model_error=True)), p)
    np.testing.assert_allclose(model, truth, atol=3.0, rtol=0.02)


def test_leg_forces_are_near_zero_with_the_feet_in_the_air(mercury):
    p = _held_plant(mercury, clearance=0.1)
    assert np.abs(p.foot_contact_forces()).max() == 0.0
    F = _estimated(LegForceEstimator(RobotModel(mercury)), p)
    assert np.abs(F).max() < 3.0  # the controller model's mass error on the shank and foot


def test_leg_forces_recover_a_chosen_force_at_a_tilted_base(mercury):
    """tau = g_leg - J_leg^T F (the equation inverted by hand) gives back F, at random joint
    angles and base orientations (seeded)."""
    robot = RobotModel(mercury, model_error=False)
    est = LegForceEstimator(robot)
    rng = np.random.default_rng(7)
    m, d = robot.model, robot.model.createData()
    for _ in range(20):
        R = pin.exp3(rng.normal(scale=0.3, size=3))
        qj = robot.neutral()[robot.q_index] + rng.normal(scale=0.2, size=robot.n_joints)
        q = pin.neutral(m)
        q[3:7] = pin.Quaternion(R).coeffs()
        q[robot.q_index] = qj
        F = rng.normal(scale=100.0, size=(2, 3)) + np.array([0.0, 0.0, 200.0])
        g = pin.computeGeneralizedGravity(m, d, q)
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacements(m, d)
        tau = g[6:].copy()
        for s, f in enumerate(robot.contact_frames):
            J = pin.getFrameJacobian(m, d, f, pin.LOCAL_WORLD_ALIGNED)[:3, 6:]
            tau -= J.T @ F[s]
        np.testing.assert_allclose(est.forces(R, qj, tau), F, atol=1e-6)


def test_the_unrolled_normal_forces_equal_the_general_pass(mercury):
    """LegForceEstimator.normal_forces (the usual tick) gives forces_lists' z forces and feet,
    to the bit, at seeded random joints, torques and base orientations."""
    robot = RobotModel(mercury)
    est, ref = LegForceEstimator(robot), LegForceEstimator(robot)
    assert est.unrolled
    rng = np.random.default_rng(11)
    for _ in range(50):
        R9 = tuple(pin.exp3(rng.normal(scale=0.5, size=3)).ravel().tolist())
        qj = (robot.neutral()[7:] + rng.normal(scale=0.3, size=robot.n_joints)).tolist()
        tau = rng.normal(scale=30.0, size=robot.n_joints).tolist()
        quat = quat_xyzw(R9)
        want = [f[2] for f in ref.forces_lists(R9, qj, tau, feet=True)]
        assert est.normal_forces(R9, quat, qj, tau) == want
        assert est.foot_in_base() == ref.foot_in_base()


def test_a_leg_with_a_bad_reading_says_nothing(mercury):
    est = LegForceEstimator(RobotModel(mercury))
    qj = RobotModel(mercury).neutral()[7:]
    tau = np.zeros_like(qj)
    tau[0] = np.nan  # right leg
    F = est.forces(np.eye(3), qj, tau)
    assert np.isnan(F[0]).all() and np.isfinite(F[1]).all()
    with pytest.raises(ValueError, match="joint positions and torques"):
        est.forces(np.eye(3), qj, tau[:3])


def test_load_closes_a_contact_whose_switch_is_open():
    det = ContactDetector(2, close_s=0.0, open_s=0.0, initial=False)
    assert det.update(0.0, [False, False], loaded=[False, True]).tolist() == [False, True]
    assert det.update(0.001, [True, False], loaded=[False, False]).tolist() == [True, False]
    # a malformed switch reading is still refused, load or not
    assert det.update(0.002, [2, 0], loaded=[True, True]).tolist() == [True, False]
    assert det.rejected == 1


def _estimator_inputs(cfg, p: Plant):
    g = p.ground_truth()
    return dict(
        joint_position=g.q_joint,
        motor_velocity=np.zeros(len(cfg.joint_names)),
        gyro=np.zeros(3),
        accel=np.array([0.0, 0.0, 9.81]),
    )


def test_estimator_reports_a_loaded_foot_with_its_switch_open(mercury):
    """The pipeline: switches open on both feet, the legs' torques say they carry ~100 N each."""
    cfg = load_robot(
        "mercury", {"estimator": {"contact": {"force_threshold_n": 60.0, "force_hold_s": 0.0}}}
    )
    p = _held_plant(cfg)
    est = StateEstimator(cfg)
    inp = _estimator_inputs(cfg, p)
    est.step(0.0, **inp, contact_input=np.array([False, False]), joint_torque=p.spring_torque())
    assert est.contact.state.tolist() == [True, True]
    # without torques, or with a NaN one, that leg falls back to its switch (counted)
    est = StateEstimator(cfg)
    tau = p.spring_torque()
    tau[-1] = np.nan  # left leg
    est.step(0.0, **inp, contact_input=np.array([False, False]), joint_torque=tau)
    assert est.contact.state.tolist() == [True, False]
    assert est.rejected["joint_torque_nan"] == 1
    # a threshold above the load: switches only
    high = load_robot(
        "mercury", {"estimator": {"contact": {"force_threshold_n": 500.0, "force_hold_s": 0.0}}}
    )
    est = StateEstimator(high)
    est.step(0.0, **inp, contact_input=np.array([False, False]), joint_torque=p.spring_torque())
    assert est.contact.state.tolist() == [False, False]


def test_load_must_hold_without_a_break():
    """A swing leg's oscillation reads as load for a few ms: only a run of hold_s counts."""
    det = LoadDetector(2, threshold_n=80.0, hold_s=0.02)
    dt = 1.0 / 1500
    ticks = np.arange(0, 0.05, dt)
    # right: 9 ms above, a break, 9 ms above again (swing); left: loaded throughout (stance)
    right = np.where((ticks % 0.012) < 0.009, 120.0, 10.0)
    got = np.array([det.update(t, [fr, 300.0]) for t, fr in zip(ticks, right, strict=True)])
    assert not got[:, 0].any()
    first = int(np.argmax(got[:, 1]))
    assert ticks[first] == pytest.approx(0.02, abs=dt)
    assert got[first:, 1].all()
    # a NaN reading breaks the run
    assert det.update(0.05, [np.nan, np.nan]).tolist() == [False, False]
    assert det.update(0.05 + dt, [300.0, 300.0]).tolist() == [False, False]
    with pytest.raises(ValueError):
        LoadDetector(2, threshold_n=0.0, hold_s=0.02)


def test_force_threshold_needs_the_switch_method():
    with pytest.raises(ValidationError, match="force_threshold_n backs up the contact switches"):
        ContactDetection(method="ankle_velocity", force_threshold_n=80.0)
    with pytest.raises(ValidationError):
        ContactDetection(force_threshold_n=-1.0)
