"""KinWBC (eq. 1-10): thresholded SVD pseudo-inverse, strict prioritization, exact redundancy."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from wblc_hil.services.robot.model import RobotModel
from wblc_hil.services.wbc.kinwbc import KinWBC, pinv_svd
from wblc_hil.services.wbc.tasks import BodyPostureTask, JointTask, SwingFootTask

from .conftest import random_state

THR = 1e-3


def test_pinv_zeroes_small_singular_values() -> None:
    rng = np.random.default_rng(0)
    U, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    V, _ = np.linalg.qr(rng.normal(size=(12, 12)))
    s = np.array([2.0, 0.5, 1e-4])
    J = U @ np.diag(s) @ V[:, :3].T
    expected = V[:, :2] @ np.diag(1 / s[:2]) @ U[:, :2].T  # 1e-4 dropped, not inverted
    np.testing.assert_allclose(pinv_svd(J, THR), expected, atol=1e-12)
    # above the threshold it is the Moore-Penrose inverse
    J2 = U @ np.diag([2.0, 0.5, 0.01]) @ V[:, :3].T
    np.testing.assert_allclose(pinv_svd(J2, THR), np.linalg.pinv(J2), atol=1e-10)


def _setup(robot: RobotModel, seed: int, swing="left"):
    rng = np.random.default_rng(seed)
    q, v = random_state(robot, rng)
    robot.update(q, v)
    body = BodyPostureTask(robot)
    foot = SwingFootTask(robot, swing)
    joint = JointTask(robot, ["right_abduct", "left_hip", "left_knee"])
    for t in (body, foot, joint):
        t.set_target(
            t.position(robot, q) + rng.normal(0, 0.02, t.dim),
            rng.normal(size=t.dim),
            rng.normal(size=t.dim),
        )
        t.compute(robot, q)
    stance = robot.cfg.sides.index("right" if swing == "left" else "left")
    Jc = robot.frame_jacobian(robot.contact_frames[stance])[:3]
    return q, v, body, foot, joint, Jc


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("with_contact", [False, True])
def test_lower_priority_never_changes_higher(robot: RobotModel, seed: int, with_contact) -> None:
    """J_1 dq, J_1 qd, J_1 qdd (and J_c's) are the same with or without lower tasks, even when
    the lower task set is over-determined (3 + 3 + 3 + 3 rows on 12 DoF with a contact)."""
    q, v, body, foot, joint, Jc = _setup(robot, seed)
    kin = KinWBC(robot.model, THR)
    Jc_arg = Jc if with_contact else None
    one = kin.solve(q, v, [body], Jc_arg)
    two = kin.solve(q, v, [body, foot], Jc_arg)
    three = kin.solve(q, v, [body, foot, joint], Jc_arg)
    for hi, lows in (([body], (two, three)), ([body, foot], (three,))):
        ref = kin.solve(q, v, hi, Jc_arg)
        for low in lows:
            for t in hi:
                J = t.jacobian
                np.testing.assert_allclose(J @ low.delta_q, J @ ref.delta_q, atol=1e-9)
                np.testing.assert_allclose(J @ low.qd_des, J @ ref.qd_des, atol=1e-9)
                np.testing.assert_allclose(J @ low.qdd_des, J @ ref.qdd_des, atol=1e-9)
    assert np.linalg.norm(three.qd_des - one.qd_des) > 1e-3  # lower tasks did act
    if with_contact:
        for r in (one, two, three):
            np.testing.assert_allclose(Jc @ r.qd_des, 0, atol=1e-9)
            np.testing.assert_allclose(Jc @ r.delta_q, 0, atol=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_redundant_tasks_solved_exactly(robot: RobotModel, seed: int) -> None:
    """Stance contact (3) + body (3) + swing foot (3) on 12 DoF: every task is met exactly."""
    q, v, body, foot, _, Jc = _setup(robot, seed)
    r = KinWBC(robot.model, THR).solve(q, v, [body, foot], Jc)
    for t in (body, foot):
        J = t.jacobian
        np.testing.assert_allclose(J @ r.delta_q, t.error, atol=1e-9)
        np.testing.assert_allclose(J @ r.qd_des, t.desired_velocity, atol=1e-9)
        np.testing.assert_allclose(J @ r.qdd_des + t.jdot_qdot, t.desired_acceleration, atol=1e-8)
    np.testing.assert_allclose(Jc @ r.qd_des, 0, atol=1e-9)
    np.testing.assert_allclose(r.q_des, pin.integrate(robot.model, q, r.delta_q))


def test_no_tasks_rejected(robot: RobotModel) -> None:
    with pytest.raises(ValueError, match="at least one task"):
        KinWBC(robot.model, THR).solve(robot.neutral(), np.zeros(robot.nv), [])
    with pytest.raises(ValueError, match="svd_threshold"):
        KinWBC(robot.model, 0.0)
