"""Task Jacobians and J-dot q-dot against central finite differences on the pinocchio model.

Velocity: for position rows d/dt x(q (+) t v); for angular rows the world angular velocity
log3(R(+h) R(-h)^T) / 2h. J-dot q-dot: d/dt (J(q (+) t v) v) at zero acceleration. The swing
task's Jacobian has its floating-base columns zeroed (section 6.2), so its velocity is that of
the foot when only the joints move, and its J-dot is the derivative of that modified J.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from wblc_hil.services.robot.model import RobotModel
from wblc_hil.services.wbc.tasks import BodyPostureTask, JointTask, SwingFootTask, Task

from .conftest import random_state

H = 1e-6
SEEDS = range(8)


def _at(robot: RobotModel, task: Task, q: np.ndarray, v: np.ndarray) -> Task:
    robot.update(q, v)
    task.compute(robot, q)
    return task


def _fd_velocity(robot, task, q, v, ang_rows):
    """Finite-difference task velocity along v (angular rows by the log map)."""
    qp, qm = pin.integrate(robot.model, q, H * v), pin.integrate(robot.model, q, -H * v)
    _at(robot, task, qp, v)
    xp = task.position(robot, qp)
    _at(robot, task, qm, v)
    xm = task.position(robot, qm)
    vel = (xp - xm) / (2 * H)
    if ang_rows:
        robot.update(qp, v)
        Rp = robot.data.oMf[task.frame].rotation.copy()
        robot.update(qm, v)
        Rm = robot.data.oMf[task.frame].rotation.copy()
        w = pin.log3(Rp @ Rm.T) / (2 * H)
        vel[1:] = w[: len(ang_rows)]
    return vel


def _fd_jdot(robot, task, q, v):
    qp, qm = pin.integrate(robot.model, q, H * v), pin.integrate(robot.model, q, -H * v)
    Jp = _at(robot, task, qp, v).jacobian.copy()
    Jm = _at(robot, task, qm, v).jacobian.copy()
    return (Jp - Jm) @ v / (2 * H)


def _tasks(robot):
    return [
        (BodyPostureTask(robot), [3, 4]),
        (BodyPostureTask(robot, yaw=True), [3, 4, 5]),
        (SwingFootTask(robot, "right"), []),
        (SwingFootTask(robot, "left"), []),
        (JointTask(robot, ["right_hip", "left_knee"]), []),
    ]


@pytest.mark.parametrize("seed", SEEDS)
def test_jacobian_and_jdot_qdot_against_finite_differences(robot: RobotModel, seed: int) -> None:
    rng = np.random.default_rng(seed)
    q, v = random_state(robot, rng)
    for task, ang in _tasks(robot):
        task.set_target(np.zeros(task.dim))
        J = _at(robot, task, q, v).jacobian.copy()
        jd = task.jdot_qdot.copy()
        v_eff = v.copy()
        if isinstance(task, SwingFootTask):
            assert np.all(J[:, :6] == 0)
            v_eff[:6] = 0.0  # zeroed base columns: the foot velocity when only joints move
        np.testing.assert_allclose(J @ v, _fd_velocity(robot, task, q, v_eff, ang), atol=1e-6)
        np.testing.assert_allclose(jd, _fd_jdot(robot, task, q, v), atol=1e-5, err_msg=task.name)


def test_swing_jdot_qdot_differs_from_classical_acceleration(robot: RobotModel) -> None:
    """The modified J-dot is not the foot's classical acceleration when the base rotates."""
    q, v = random_state(robot, np.random.default_rng(42))
    t = _at(robot, SwingFootTask(robot, "left"), q, v)
    acc = robot.frame_jdot_qdot(t.frame, q, v)
    assert np.linalg.norm(t.jdot_qdot - acc) > 1e-3


def test_errors(robot: RobotModel) -> None:
    rng = np.random.default_rng(3)
    q, v = random_state(robot, rng)
    body = BodyPostureTask(robot)
    robot.update(q, v)
    x = body.position(robot, q)
    body.set_target(x)  # target = current: zero error (current yaw kept)
    body.compute(robot, q)
    np.testing.assert_allclose(body.error, 0, atol=1e-9)
    # small roll/pitch offsets: log-map error ~ the world-frame rotation between them
    d = np.array([0.02, 0.01, -0.015])
    body.set_target(x + d)
    body.compute(robot, q)
    R = robot.data.oMf[body.frame].rotation
    R_des = pin.rpy.rpyToMatrix(x[1] + d[1], x[2] + d[2], pin.rpy.matrixToRpy(R)[2])
    np.testing.assert_allclose(body.error[0], d[0])
    np.testing.assert_allclose(body.error[1:], pin.log3(R_des @ R.T)[:2])
    assert np.linalg.norm(body.error[1:]) > 0.005
    foot = SwingFootTask(robot, "right")
    foot.set_target([0.1, -0.2, 0.05])
    foot.compute(robot, q)
    np.testing.assert_allclose(foot.error, [0.1, -0.2, 0.05] - foot.position(robot, q))
    joint = JointTask(robot, ["left_abduct"])
    joint.set_target([0.1])
    joint.compute(robot, q)
    np.testing.assert_allclose(joint.error, 0.1 - q[robot.q_index[3]])


def test_bad_targets_rejected(robot: RobotModel) -> None:
    body = BodyPostureTask(robot)
    with pytest.raises(ValueError, match="3 finite"):
        body.set_target([0.9, 0.0])
    with pytest.raises(ValueError, match="finite"):
        body.set_target([0.9, np.nan, 0.0])
    with pytest.raises(ValueError, match="velocity"):
        body.set_target([0.9, 0.0, 0.0], velocity=[np.inf, 0, 0])
    with pytest.raises(ValueError, match="unknown side"):
        SwingFootTask(robot, "middle")
    with pytest.raises(ValueError, match="unknown"):
        JointTask(robot, ["tail"])


def test_swing_tilt_velocity(robot: RobotModel) -> None:
    """cfg.wbc.swing_tilt_velocity: the desired foot velocity less f w_xy x (foot - base)."""
    q, v = random_state(robot, np.random.default_rng(7))
    vel = np.array([0.1, -0.2, 0.3])
    plain = SwingFootTask(robot, "left")
    plain.set_target(np.zeros(3), vel)
    _at(robot, plain, q, v)
    np.testing.assert_array_equal(plain.desired_velocity, vel)  # 0: the paper
    tilt = SwingFootTask(robot, "left", tilt_velocity=0.5)
    tilt.set_target(np.zeros(3), vel)
    _at(robot, tilt, q, v)
    d = robot.data
    w = pin.getFrameVelocity(robot.model, d, robot.base_frame, pin.LOCAL_WORLD_ALIGNED).angular
    r = d.oMf[tilt.frame].translation - d.oMf[robot.base_frame].translation
    expected = vel - 0.5 * np.cross([w[0], w[1], 0.0], r)
    np.testing.assert_allclose(tilt.desired_velocity, expected, atol=1e-12)
    _at(robot, tilt, q, v)  # computing again does not subtract twice
    np.testing.assert_allclose(tilt.desired_velocity, expected, atol=1e-12)
    np.testing.assert_array_equal(tilt.jacobian, plain.jacobian)
    np.testing.assert_array_equal(tilt.jdot_qdot, plain.jdot_qdot)


def test_frame_motion_cache_follows_the_state(robot: RobotModel) -> None:
    """RobotModel.frame_motion computes a frame's J and J-dot q-dot once per `update` and
    shares them (the WBLC's contact rows and the swing task read the same frame); a new
    state, or frame_jdot_qdot's own kinematics pass, must drop them."""
    rng = np.random.default_rng(5)
    W = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    m = robot.model
    f = robot.contact_frames[1]
    for _ in range(4):
        q, v = random_state(robot, rng)
        robot.update(q, v)
        J, a = robot.frame_motion(f)
        assert robot.frame_motion(f)[0] is J  # shared until the next update
        d = m.createData()
        pin.forwardKinematics(m, d, q, v, np.zeros(m.nv))
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacements(m, d)
        np.testing.assert_allclose(J, pin.getFrameJacobian(m, d, f, W), atol=1e-12)
        np.testing.assert_allclose(
            a, pin.getFrameClassicalAcceleration(m, d, f, W).vector, atol=1e-12
        )
    q2, v2 = random_state(robot, rng)
    robot.frame_jdot_qdot(f, q2, v2)
    assert robot.frame_motion(f)[0] is not J


@pytest.mark.parametrize("seed", range(4))
def test_swing_foot_orientation_rows(robot: RobotModel, seed: int) -> None:
    """The 6-row swing foot task (Atlas/Valkyrie: foot position and orientation): the position
    rows are the 3-row task's, the angular rows the foot's world angular velocity when only the
    joints move (base columns zeroed), J-dot q-dot the derivative of that J, the error the
    world-frame log map to the target orientation."""
    q, v = random_state(robot, np.random.default_rng(seed))
    plain, full = SwingFootTask(robot, "left"), SwingFootTask(robot, "left", orientation=True)
    assert full.dim == 6
    target = [0.1, 0.2, -0.3, 0.05, -0.1, 0.4]
    plain.set_target(target[:3])
    full.set_target(target)
    _at(robot, plain, q, v)
    J = _at(robot, full, q, v).jacobian.copy()
    jd = full.jdot_qdot.copy()
    np.testing.assert_array_equal(J[:3], plain.jacobian)
    np.testing.assert_array_equal(full.error[:3], plain.error)
    np.testing.assert_array_equal(jd[:3], plain.jdot_qdot)
    assert np.all(J[:, :6] == 0)
    R = robot.data.oMf[full.frame].rotation
    np.testing.assert_allclose(
        full.error[3:], pin.log3(pin.rpy.rpyToMatrix(*target[3:]) @ R.T), atol=1e-12
    )
    v_j = v.copy()
    v_j[:6] = 0.0
    qp, qm = pin.integrate(robot.model, q, H * v_j), pin.integrate(robot.model, q, -H * v_j)
    robot.update(qp, v)
    Rp = robot.data.oMf[full.frame].rotation.copy()
    robot.update(qm, v)
    Rm = robot.data.oMf[full.frame].rotation.copy()
    np.testing.assert_allclose(J[3:] @ v, pin.log3(Rp @ Rm.T) / (2 * H), atol=1e-6)
    np.testing.assert_allclose(jd, _fd_jdot(robot, full, q, v), atol=1e-5)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("kind", ["orientation", "position", "relative_position"])
def test_frame_task_against_finite_differences(robot: RobotModel, seed: int, kind: str) -> None:
    """A configured frame task (wbc.tasks: torso, hand, head) on a foot site: full
    floating-base Jacobian, J-dot q-dot the derivative of J times v, error to the target."""
    from wblc_hil.services.wbc.tasks import FrameTask

    q, v = random_state(robot, np.random.default_rng(seed))
    task = FrameTask(robot, "left_contact", kind)
    target = np.array([0.1, -0.2, 0.3])
    task.set_target(target)
    J = _at(robot, task, q, v).jacobian.copy()
    jd = task.jdot_qdot.copy()
    x = task.position(robot, q)
    qp, qm = pin.integrate(robot.model, q, H * v), pin.integrate(robot.model, q, -H * v)
    if kind == "orientation":
        robot.update(qp, v)
        Rp = robot.data.oMf[task.frame].rotation.copy()
        robot.update(qm, v)
        Rm = robot.data.oMf[task.frame].rotation.copy()
        fd = pin.log3(Rp @ Rm.T) / (2 * H)
        robot.update(q, v)
        R = robot.data.oMf[task.frame].rotation
        err = pin.log3(pin.rpy.rpyToMatrix(*target) @ R.T)
    else:
        _at(robot, task, qp, v)
        xp = task.position(robot, qp)
        _at(robot, task, qm, v)
        fd = (xp - task.position(robot, qm)) / (2 * H)
        err = target - x
    np.testing.assert_allclose(J @ v, fd, atol=1e-6)
    assert np.any(J[:, :6] != 0)  # the base columns are kept
    np.testing.assert_allclose(jd, _fd_jdot(robot, task, q, v), atol=1e-5)
    _at(robot, task, q, v)
    np.testing.assert_allclose(task.error, err, atol=1e-12)
