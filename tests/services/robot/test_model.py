"""pinocchio (control side) against MuJoCo (same description) at random configurations.

With model error zero the two libraries read the same control MJCF, so mass matrix, bias
forces, CoM and contact Jacobians must agree to 1e-8 once the conventions are mapped:
quaternion (w, x, y, z) -> (x, y, z, w); qvel = T v with T = blkdiag(R, I, I) because MuJoCo's
free-joint linear velocity is in the world frame and pinocchio's in the base frame. Then
M_pin = T^T M_mj T and, since d(qvel)/dt = T vdot + Tdot v,
nle_pin = T^T (c_mj + M_mj Tdot v) with Tdot v = [R (omega x v_b); 0; 0].
"""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.robot.description import Names, build_mjcf
from wblc_hil.services.robot.model import RobotModel

N_CONFIGS = 20


def random_state(model: RobotModel, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    q = pin.randomConfiguration(
        model.model, -np.ones(model.nq) * 0.5, np.ones(model.nq) * 0.5
    )  # joints within limits, random base pose
    q[:3] = rng.uniform(-1, 1, 3)
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    lo, hi = model.model.lowerPositionLimit[7:], model.model.upperPositionLimit[7:]
    q[7:] = rng.uniform(lo, hi)
    v = rng.normal(0.0, 1.0, model.nv)
    return q, v


def mujoco_state(q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    R = pin.Quaternion(q[3:7]).toRotationMatrix()
    qpos = np.concatenate([q[:3], [q[6], q[3], q[4], q[5]], q[7:]])
    qvel = np.concatenate([R @ v[:3], v[3:6], v[6:]])
    return qpos, qvel, R


@pytest.mark.parametrize("robot", ["mercury", "draco"])
def test_pinocchio_matches_mujoco(robot: str, request: pytest.FixtureRequest) -> None:
    cfg: RobotConfig = request.getfixturevalue(robot)
    rm = RobotModel(cfg, model_error=False)
    mj = mujoco.MjModel.from_xml_string(build_mjcf(cfg, "control", model_error=False))
    md = mujoco.MjData(mj)
    assert mj.nv == rm.nv and mj.nq == rm.nq
    rng = np.random.default_rng(7)
    sites = [mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_SITE, Names.contact(s)) for s in cfg.sides]
    base = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, cfg.body.base.name)
    for _ in range(N_CONFIGS):
        q, v = random_state(rm, rng)
        qpos, qvel, R = mujoco_state(q, v)
        md.qpos[:], md.qvel[:] = qpos, qvel
        mujoco.mj_forward(mj, md)
        rm.update(q, v)

        T = np.eye(rm.nv)
        T[:3, :3] = R
        M_mj = np.zeros((mj.nv, mj.nv))
        mujoco.mj_fullM(mj, md, M_mj)
        np.testing.assert_allclose(rm.mass_matrix(), T.T @ M_mj @ T, atol=1e-8)

        Tdot_v = np.zeros(rm.nv)
        Tdot_v[:3] = R @ np.cross(v[3:6], v[:3])
        nle_expected = T.T @ (md.qfrc_bias + M_mj @ Tdot_v)
        np.testing.assert_allclose(rm.nonlinear_effects(), nle_expected, atol=1e-8)

        np.testing.assert_allclose(rm.com(), md.subtree_com[base], atol=1e-8)

        for frame, site in zip(rm.contact_frames, sites, strict=True):
            jacp = np.zeros((3, mj.nv))
            mujoco.mj_jacSite(mj, md, jacp, None, site)
            np.testing.assert_allclose(rm.frame_jacobian(frame)[:3], jacp @ T, atol=1e-8)
            np.testing.assert_allclose(rm.frame_position(frame), md.site_xpos[site], atol=1e-8)


def test_rotor_inertia_on_the_diagonal(mercury: RobotConfig) -> None:
    """Eq. (15): the controller's mass matrix carries the reflected rotor inertia."""
    with_err = RobotModel(mercury, model_error=False)
    q = with_err.neutral()
    with_err.update(q, np.zeros(with_err.nv))
    M = with_err.mass_matrix()
    bare = RobotModel(mercury, model_error=False)
    bare.model.armature[:] = 0.0
    bare.data = bare.model.createData()
    bare.update(q, np.zeros(bare.nv))
    expected = [mercury.actuator_of(n).rotor_inertia for n in mercury.joint_names]
    np.testing.assert_allclose(np.diag(M - bare.mass_matrix())[6:], expected, atol=1e-12)


def test_model_error_is_applied_and_zero_on_request(mercury: RobotConfig) -> None:
    exact = RobotModel(mercury, model_error=False)
    wrong = RobotModel(mercury, model_error=True)
    err = mercury.plant.model_error
    assert wrong.total_mass == pytest.approx(exact.total_mass * err.mass_scale, rel=1e-12)
    q = exact.neutral()
    exact.update(q, np.zeros(exact.nv))
    wrong.update(q, np.zeros(wrong.nv))
    assert not np.allclose(exact.com(), wrong.com(), atol=1e-4)
    # The hip calibration offset moves the foot by about thigh+shank length * offset.
    d = np.linalg.norm(
        exact.frame_position(exact.contact_frames[0])
        - wrong.frame_position(wrong.contact_frames[0])
    )
    assert (
        0.5 * 0.9 * abs(err.joint_offsets["right_hip"])
        < d
        < 2.0 * abs(err.joint_offsets["right_hip"])
    )


def test_plant_and_control_model_agree_on_link_kinematics(mercury: RobotConfig) -> None:
    """The plant (with rotors and springs) and the exact control model place the contact
    points identically for the same link-side joint angles."""
    from wblc_hil.firmware_sim.plant import Plant

    plant = Plant(mercury)
    gt = plant.ground_truth()
    rm = RobotModel(mercury, model_error=False)
    rm.update(gt.q_pin(), np.zeros(rm.nv))
    for k, f in enumerate(rm.contact_frames):
        np.testing.assert_allclose(rm.frame_position(f), gt.contact_points[k], atol=1e-9)


def test_com_state_leaves_the_updated_model_alone(mercury: RobotConfig) -> None:
    """planner.com_estimate 'model': the CoM and its world velocity at (q, v), by finite
    differences of the CoM along v, computed without touching the last update's data."""
    r = RobotModel(mercury)
    rng = np.random.default_rng(5)
    q = pin.randomConfiguration(r.model, -np.ones(r.nq), np.ones(r.nq))
    v = rng.normal(size=r.nv)
    q2 = pin.randomConfiguration(r.model, -np.ones(r.nq), np.ones(r.nq))
    r.update(q2, v)
    J_before = r.frame_motion(r.contact_frames[0])[0].copy()
    com, vcom = r.com_state(q, v)
    h = 1e-6
    d = r.model.createData()
    cp = pin.centerOfMass(r.model, d, pin.integrate(r.model, q, h * v)).copy()
    cm = pin.centerOfMass(r.model, d, pin.integrate(r.model, q, -h * v)).copy()
    np.testing.assert_allclose(com, pin.centerOfMass(r.model, d, q), atol=1e-12)
    np.testing.assert_allclose(vcom, (cp - cm) / (2 * h), atol=1e-6)
    np.testing.assert_array_equal(r.frame_motion(r.contact_frames[0])[0], J_before)
    np.testing.assert_allclose(r.com(), pin.centerOfMass(r.model, d, q2), atol=1e-12)
