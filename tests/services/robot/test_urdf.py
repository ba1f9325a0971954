"""Talos from its URDF (services.robot.urdf): the MuJoCo plant and the pinocchio control model
generated from configs/robots/talos.yaml agree with pinocchio's own reading of the URDF
(mass, CoM, mass matrix, feet and task-frame placements at random configurations; both legs:
the right leg is the mirrored left one; the upper-body limbs), and with each other.

The URDF's right leg is the left one's mirror in its kinematics and masses, but not exactly in
three links' CoM (y off by 0.18, 0.42, 0.38 mm: hip yaw, hip roll, foot) and inertias (up to
2.3e-4 kg m^2): the mirrored model's CoM is off by at most 2e-5 m of the URDF's here."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from wblc_hil.services.robot.urdf import ERD, reduced_model, resolve_urdf, urdf_available

pytestmark = pytest.mark.skipif(
    not urdf_available(), reason=f"{ERD} not installed (pip install -e '.[humanoid]')"
)


# the mirror's largest inertia difference, plus the lever-arm terms of the CoM differences
MIRROR_INERTIA = 2e-3


@pytest.fixture(scope="module")
def talos():
    from wblc_hil.services.config import load_robot

    return load_robot("talos")


@pytest.fixture(scope="module")
def urdf_model(talos):
    u = talos.body.urdf
    limbs = [j for lb in u.limbs for j in lb.joints]
    red = reduced_model(
        resolve_urdf(u.package, u.path), [*u.leg_joints, *u.right_leg_joints, *limbs], u.welded
    )
    return red, red.createData()


def _urdf_q(talos, red, q_ours: np.ndarray) -> np.ndarray:
    """Our joint vector (control order) as the URDF's: the mirrored right leg's roll and yaw
    joints turn about -x / -z (services.robot.description.mirror_axis), the URDF's about +x / +z."""
    u = talos.body.urdf
    q = pin.neutral(red)
    q[:7] = q_ours[:7]
    links = talos.body.leg.links
    for side, joints in (("right", u.right_leg_joints), ("left", u.leg_joints)):
        for k, (uj, link) in enumerate(zip(joints, links, strict=True)):
            val = q_ours[7 + talos.joint_names.index(f"{side}_{link.joint.name}")]
            flip = side == "right" and abs(link.joint.axis[1]) < 0.5  # roll, yaw
            q[red.joints[red.getJointId(uj)].idx_q] = -val if flip else val
            assert k < 6
    for lb in u.limbs:  # unmirrored, the URDF's names
        for uj in lb.joints:
            q[red.joints[red.getJointId(uj)].idx_q] = q_ours[7 + talos.joint_names.index(uj)]
    return q


def _urdf_v_map(talos, red) -> np.ndarray:
    """P with v_urdf = P v_ours (same base, legs reordered, mirrored axes' signs)."""
    u = talos.body.urdf
    P = np.zeros((red.nv, red.nv))
    P[:6, :6] = np.eye(6)
    for side, joints in (("right", u.right_leg_joints), ("left", u.leg_joints)):
        for uj, link in zip(joints, talos.body.leg.links, strict=True):
            i = 6 + talos.joint_names.index(f"{side}_{link.joint.name}")
            flip = side == "right" and abs(link.joint.axis[1]) < 0.5
            P[red.joints[red.getJointId(uj)].idx_v, i] = -1.0 if flip else 1.0
    for lb in u.limbs:
        for uj in lb.joints:
            P[red.joints[red.getJointId(uj)].idx_v, 6 + talos.joint_names.index(uj)] = 1.0
    return P


def test_control_model_matches_urdf(talos, urdf_model) -> None:
    from wblc_hil.services.robot.model import RobotModel

    red, rd = urdf_model
    r = RobotModel(talos, model_error=False)
    assert r.nv == 26 and abs(r.total_mass - sum(i.mass for i in red.inertias)) < 1e-9
    rng = np.random.default_rng(0)
    lo, hi = r.model.lowerPositionLimit[7:], r.model.upperPositionLimit[7:]
    for _ in range(5):
        q = r.neutral()
        q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(*rng.uniform(-0.3, 0.3, 3))).coeffs()
        q[:3] = rng.uniform(-1, 1, 3)
        q[7:] = rng.uniform(lo, hi)
        r.update(q, np.zeros(r.nv))
        qu = _urdf_q(talos, red, q)
        pin.forwardKinematics(red, rd, qu)
        pin.updateFramePlacements(red, rd)
        np.testing.assert_allclose(r.com(), pin.centerOfMass(red, rd, qu), atol=5e-5)
        for side in talos.sides:
            ours = r.data.oMf[r.contact_frames[talos.sides.index(side)]]
            sole = rd.oMf[red.getFrameId(f"{side}_sole_link")]
            # our contact point is on the sole box's bottom, 3 mm below the URDF's sole frame
            np.testing.assert_allclose(
                ours.translation, sole.act(np.array([0.0, 0.0, -0.003])), atol=1e-9
            )
            np.testing.assert_allclose(ours.rotation, sole.rotation, atol=1e-9)
        # the limbs' task frames where the URDF puts their links (the sites' offsets there)
        for lb in talos.body.urdf.limbs:
            for site, (link, off) in lb.sites.items():
                want = rd.oMf[red.getFrameId(link)].act(np.asarray(off))
                got = r.data.oMf[r.model.getFrameId(site)].translation
                np.testing.assert_allclose(got, want, atol=1e-9)
        # the mass matrix too (inertia tensors with products, mirrored): joint-space blocks
        # of both models at the same state, rotor inertia aside
        P = _urdf_v_map(talos, red)
        M = pin.crba(red, rd, qu)  # upper triangle
        M = P.T @ (np.triu(M) + np.triu(M, 1).T) @ P
        M_ours = r.mass_matrix() - np.diag(r.model.armature)
        np.testing.assert_allclose(M, M_ours, atol=MIRROR_INERTIA)


def test_plant_matches_control_model(talos) -> None:
    """The MuJoCo plant (rotors aside) has the control model's mass and CoM."""
    from wblc_hil.firmware_sim.plant import Plant
    from wblc_hil.services.robot.model import RobotModel

    plant = Plant(talos)
    m, d = plant.model, plant.data
    rotor_mass = sum(m.body_mass[i] for i in range(m.nbody) if m.body(i).name.endswith("_rotor"))
    robot = RobotModel(talos, model_error=False)
    assert abs(float(m.body_mass.sum()) - rotor_mass - robot.total_mass) < 1e-9
    q = robot.neutral()
    q[:3] = d.qpos[:3]
    q[3:7] = d.qpos[[4, 5, 6, 3]]
    robot.update(q, np.zeros(robot.nv))
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.subtree_com[0], robot.com(), atol=1e-6)
    for k in range(len(talos.sides)):
        np.testing.assert_allclose(
            d.site_xpos[plant.contact_sites[k]], robot.frame_position(robot.contact_frames[k]),
            atol=1e-9,
        )  # fmt: skip


def test_yaml_may_not_repeat_the_urdf(tmp_path) -> None:
    from wblc_hil.services.config import ROBOTS_DIR, ConfigError, load_robot

    with pytest.raises(ConfigError, match=r"given by body\.urdf"):
        load_robot(ROBOTS_DIR / "talos.yaml", {"body": {"leg": {"hip_mount": [0, 0.1, 0]}}})
    with pytest.raises(ConfigError, match="effort limit"):
        load_robot(
            ROBOTS_DIR / "talos.yaml",
            {"body": {"actuators": {"knee": {"torque_limit": [-400.0, 400.0]}}}},
        )
