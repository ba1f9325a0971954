"""The MuJoCo plant: SEA statics, a drop onto the floor, disturbances as momentum."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from wblc_hil.firmware_sim.plant import ForceWindow, Plant, ball_impulse
from wblc_hil.services.config import RobotConfig, load_robot


def _frictionless(robot: str) -> RobotConfig:
    cfg = load_robot(robot)
    acts = {k: {"coulomb_friction": 0.0} for k in cfg.body.actuators}
    return load_robot(robot, {"body": {"actuators": acts}})


@pytest.mark.parametrize("robot", ["mercury", "draco"])
def test_static_sea_deflection_is_tau_over_ks(robot: str) -> None:
    """Base held, feet in the air, motors held by the board PD, a known torque applied to
    each link: at rest every spring deflects by motor torque / k_s (the basis of eq. 20).

    Coulomb friction is zeroed: with stiction the motor may rest anywhere within
    +/- f_c of balance, which is real but not the spring law under test.
    """
    cfg = _frictionless(robot)
    plant = Plant(cfg)
    plant.reset(clearance=0.2)
    plant.set_support(True)
    acts = [cfg.actuator_of(n) for n in plant.joint_names]
    kp = np.array([a.kp for a in acts])
    kd = np.array([a.kd for a in acts])
    ks = np.array([a.spring_stiffness for a in acts])
    q0 = plant.motor_position()
    lim = plant.torque_limits
    load = 0.1 * np.minimum(-lim[:, 0], lim[:, 1]) * np.sign(np.arange(len(q0)) % 2 - 0.5)
    plant.data.qfrc_applied[plant._vj] = load
    z = np.zeros_like(q0)
    for _ in range(int(4.0 / plant.dt)):
        plant.set_motor_command(q0, z, kp, kd, z)
        plant.step()
    assert np.max(np.abs(plant.joint_velocity())) < 1e-3, "not at rest"
    tau = plant.motor_torque()
    deflection = plant.motor_position() - plant.joint_position()
    assert np.all(np.abs(tau) > 0.4), "test needs a load on every joint"
    np.testing.assert_allclose(deflection, tau / ks, rtol=0.01)


def test_unactuated_drop_comes_to_rest(mercury: RobotConfig) -> None:
    """Dropped from 0.3 m with zero motor torque: no NaN, floor penetration under 5 mm,
    total energy never above its initial value, and at rest after 4 s."""
    plant = Plant(mercury)
    plant.reset(clearance=0.3)
    m, d = plant.model, plant.data
    m.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    plant.set_motor_torque(np.zeros(len(plant.joint_names)))
    mujoco.mj_forward(m, d)
    e0 = d.energy.sum()
    worst_pen, max_energy = 0.0, -np.inf
    for _ in range(int(4.0 / plant.dt)):
        plant.step()
        assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
        if d.ncon:
            worst_pen = min(worst_pen, min(d.contact[i].dist for i in range(d.ncon)))
        max_energy = max(max_energy, d.energy.sum())
    assert -worst_pen < 0.005, f"interpenetration {-worst_pen * 1000:.2f} mm"
    assert max_energy <= e0 + 1e-6 * abs(e0) + 1e-6, f"energy gain {max_energy - e0:.3g} J"
    assert np.abs(d.qvel).max() < 0.05, "not at rest"


def _floating(cfg: RobotConfig) -> Plant:
    """Plant in zero gravity, far above the floor: momentum is conserved but for our inputs."""
    plant = Plant(cfg)
    plant.reset(clearance=5.0)
    plant.model.opt.gravity[:] = 0.0
    plant.set_motor_torque(np.zeros(len(plant.joint_names)))
    return plant


def _linear_momentum(plant: Plant) -> np.ndarray:
    mujoco.mj_forward(plant.model, plant.data)
    mujoco.mj_subtreeVel(plant.model, plant.data)
    b = plant.base_body
    return plant.model.body_subtreemass[b] * plant.data.subtree_linvel[b]


def test_ball_impulse_sets_momentum(mercury: RobotConfig) -> None:
    """Paper Fig. 10: 0.32 kg at 9 m/s; the robot's momentum changes by exactly the impulse
    wherever on the body it lands."""
    plant = _floating(mercury)
    p = ball_impulse(0.32, 9.0, [0, 1, 0], restitution=0.5)
    assert p == pytest.approx([0, 0.32 * 9 * 1.5, 0])
    plant.apply_impulse(mercury.body.base.name, p, point=np.array([0.0, -0.1, 0.3]))
    np.testing.assert_allclose(_linear_momentum(plant), p, atol=1e-9)


def test_force_window_delivers_force_times_duration(mercury: RobotConfig) -> None:
    plant = _floating(mercury)
    f = np.array([20.0, -10.0, 0.0])
    plant.add_force(ForceWindow(mercury.body.base.name, f, start=0.01, duration=0.1))
    for _ in range(int(0.3 / plant.dt)):
        plant.step()
    np.testing.assert_allclose(_linear_momentum(plant), f * 0.1, rtol=1e-3, atol=1e-4)


def test_motor_command_refuses_bad_input(mercury: RobotConfig) -> None:
    plant = Plant(mercury)
    n = len(plant.joint_names)
    z = np.zeros(n)
    bad = z.copy()
    bad[2] = np.nan
    before = plant.data.ctrl.copy()
    with pytest.raises(ValueError, match=r"non-finite.*tau_ff"):
        plant.set_motor_command(z, z, z, z, bad)
    with pytest.raises(ValueError, match="negative gains"):
        plant.set_motor_command(z, z, -np.ones(n), z, z)
    with pytest.raises(ValueError, match="shape"):
        plant.set_motor_command(z[:3], z, z, z, z)
    np.testing.assert_array_equal(plant.data.ctrl, before)


def test_torque_limit_is_enforced(mercury: RobotConfig) -> None:
    plant = Plant(mercury)
    n = len(plant.joint_names)
    plant.set_motor_torque(np.full(n, 1e4))
    plant.step()
    np.testing.assert_allclose(plant.motor_torque(), plant.torque_limits[:, 1])


def test_blocks_terrain_is_seeded_and_bounded(mercury: RobotConfig) -> None:
    from wblc_hil.services.config.robot import Terrain

    t = Terrain(kind="blocks", height_variation=0.025, friction=0.4, seed=3)
    a, b = Plant(mercury, terrain=t), Plant(mercury, terrain=t)
    assert a.xml == b.xml
    m = a.model
    blocks = [g for g in range(m.ngeom) if (m.geom(g).name or "").startswith("block_")]
    assert len(blocks) > 10
    heights = [2 * m.geom_size[g][2] for g in blocks]
    assert max(heights) <= 0.025 and min(heights) > 0
    assert all(m.geom_friction[g][0] == pytest.approx(0.4) for g in blocks)
    other = Plant(mercury, terrain=t.model_copy(update={"seed": 4}))
    assert other.xml != a.xml


@pytest.mark.parametrize("robot", ["mercury", "talos"])
def test_ground_truth_message_is_filled_straight_from_the_plant(robot: str) -> None:
    """The plant service's reused GroundTruth message (fill_ground_truth) holds exactly what
    ground_truth_msg makes of Plant.ground_truth(), on the floor with contacts and the support;
    Talos's (surface feet) with its soles' centres of pressure, Mercury's without."""
    from wblc_hil.firmware_sim.service import fill_ground_truth, ground_truth_msg
    from wblc_hil.services import msgs

    if robot == "talos":
        from wblc_hil.services.robot.urdf import urdf_available

        if not urdf_available():
            pytest.skip("Talos needs the humanoid extra (example-robot-data)")
    plant = Plant(load_robot(robot))
    plant.set_support(True)
    m = msgs.GroundTruth()
    rng = np.random.default_rng(3)
    for k in range(600):
        plant.set_motor_torque(rng.normal(0.0, 5.0, len(plant.joint_names)))
        plant.step()
        if k % 50 == 0:
            ref = ground_truth_msg(plant.ground_truth()).SerializeToString()
            assert fill_ground_truth(m, plant).SerializeToString() == ref
    assert plant.data.ncon > 0
    assert len(m.sole_cop) == (2 if robot == "talos" else 0)


def _external_reference(plant: Plant) -> np.ndarray:
    """The support as 3-vector numpy expressions, on top of the force windows (unchanged
    code, shared): the xfrc_applied that Plant._apply_external's float arithmetic must
    reproduce bit for bit."""
    d = plant.data
    xfrc = np.zeros_like(d.xfrc_applied)
    plant._add_force_windows(xfrc)
    s, b = plant.cfg.plant.support, plant.base_body
    q = d.qpos[plant._root_q : plant._root_q + 7]
    v = d.qvel[plant._root_v : plant._root_v + 6]
    target = plant._support_target
    f = s.kp_linear * (target[:3] - q[:3]) - s.kd_linear * v[:3]
    err = np.zeros(3)
    mujoco.mju_subQuat(err, target[3:], q[3:])
    torque = d.xmat[b].reshape(3, 3) @ (s.kp_angular * err - s.kd_angular * v[3:6])
    a = d.xpos[b] - d.xipos[b]
    moment = np.array(
        [a[1] * f[2] - a[2] * f[1], a[2] * f[0] - a[0] * f[2], a[0] * f[1] - a[1] * f[0]]
    )  # np.cross's own order of operations may differ in the last bit: written out
    xfrc[b, :3] += f
    xfrc[b, 3:] += torque + moment
    return xfrc


def test_support_force_is_the_vector_expression_bit_for_bit(mercury: RobotConfig) -> None:
    """The bring-up support on plain floats is the numpy expression it replaced, to the bit,
    alone and with a force window on the base, over a perturbed stand."""
    plant = Plant(mercury)
    plant.set_support(True)
    f = np.array([30.0, -20.0, 10.0])
    plant.add_force(ForceWindow(mercury.body.base.name, f, 0.02, 0.05, np.array([0.1, 0, 0])))
    rng = np.random.default_rng(3)
    n = len(plant.joint_names)
    for _ in range(150):
        plant.set_motor_torque(rng.uniform(-30.0, 30.0, n).tolist())
        plant._apply_external()
        assert plant.data.xfrc_applied.tobytes() == _external_reference(plant).tobytes()
        plant.step()
    assert plant.time > 0.08  # the window opened and closed on the way


def test_motor_torque_list_is_the_array(mercury: RobotConfig) -> None:
    """A list of floats (what the boards give) sets the same ctrl as the array."""
    a, b = Plant(mercury), Plant(mercury)
    tau = np.random.default_rng(4).uniform(-50.0, 50.0, len(a.joint_names))
    a.set_motor_torque(tau)
    b.set_motor_torque(tau.tolist())
    assert a.data.ctrl.tobytes() == b.data.ctrl.tobytes()
    with pytest.raises(ValueError, match="non-finite"):
        b.set_motor_torque([math.nan] * len(a.joint_names))


@pytest.mark.parametrize("robot", ["mercury", "draco"])
def test_encoders_are_the_position_and_velocity_reads(robot: str) -> None:
    """Plant.encoders (what the boards read each step) is motor_position, motor_velocity and
    joint_position, value for value, on a moving plant."""
    plant = Plant(load_robot(robot))
    n = len(plant.joint_names)
    plant.set_motor_torque(np.linspace(-20.0, 20.0, n))
    for _ in range(20):
        plant.step()
    got = [list(x) for x in plant.encoders()]
    want = [plant.motor_position(), plant.motor_velocity(), plant.joint_position()]
    assert got == [w.tolist() for w in want] and len(set(got[1])) == n  # all moving


def test_foot_contact_forces_are_the_matmul_sums(mercury: RobotConfig) -> None:
    """Plant.foot_contact_forces (frame.T @ force per contact through ndarray.dot) is the
    per-contact matmul summed in contact order, to the bit, over a stand with contacts."""
    plant = Plant(mercury)
    plant.set_support(True)
    rng = np.random.default_rng(6)
    f6, seen = np.zeros(6), 0
    for k in range(300):
        plant.set_motor_torque(rng.normal(0.0, 5.0, len(plant.joint_names)))
        plant.step()
        if k % 10:
            continue
        d, want = plant.data, np.zeros((2, 3))
        for i in range(d.ncon):
            b1, b2 = (plant._geom_body[g] for g in (d.contact[i].geom1, d.contact[i].geom2))
            for j, fb in enumerate(plant.foot_bodies):
                if fb in (b1, b2):
                    mujoco.mj_contactForce(plant.model, d, i, f6)
                    fw = d.contact[i].frame.reshape(3, 3).T @ f6[:3]
                    want[j] = want[j] + fw if fb == b2 else want[j] - fw
        seen += d.ncon
        assert plant.foot_contact_forces().tobytes() == want.tobytes()
    assert seen > 0
