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


def _task_sets(body, foot, joint):
    return ([body], [body, foot], [body, foot, joint])


@pytest.mark.parametrize("seed", range(6))
def test_cholesky_path_equals_svd_recursion(robot: RobotModel, seed: int) -> None:
    """`solve`'s one-solve path (minimum-norm solution of the stacked system) gives the
    thresholded-SVD recursion's result whenever it applies, with or without a contact."""
    q, v, body, foot, joint, Jc = _setup(robot, seed)
    kin = KinWBC(robot.model, THR)
    paths = []
    for tasks in _task_sets(body, foot, joint):
        for contact in (None, Jc):
            fast = kin.solve(q, v, tasks, contact)
            paths.append(kin.last_path)
            # trace(G^-1) < 0.5 / THR^2 is guaranteed above sqrt(2 m) THR, impossible under
            # sqrt(2) THR (sigma: the stacked Jacobian's singular values)
            stack = np.vstack([t.jacobian for t in tasks] + ([] if contact is None else [Jc]))
            m = stack.shape[0]
            s_min = np.linalg.svd(stack, compute_uv=False)[-1] if m <= robot.nv else 0.0
            if s_min > np.sqrt(2 * m) * THR:
                assert kin.last_path == "cholesky"
            elif s_min < np.sqrt(2) * THR:
                assert kin.last_path == "svd"
            ref = kin.solve_svd(q, v, tasks, contact)
            for a, b in ((fast.delta_q, ref.delta_q), (fast.qd_des, ref.qd_des)):
                np.testing.assert_allclose(a, b, atol=1e-10)
            np.testing.assert_allclose(fast.qdd_des, ref.qdd_des, atol=1e-8)
            np.testing.assert_allclose(fast.q_des, ref.q_des, atol=1e-10)
    assert "cholesky" in paths  # the fast path was exercised


def test_thresholded_tasks_take_the_svd_path(robot: RobotModel) -> None:
    """A task whose projected Jacobian has a singular value under the threshold (a copy of a
    higher task: J N = 0; a direction scaled under the threshold) is not the minimum-norm
    case: `solve` must hand it to the SVD recursion, which drops that direction."""
    q, v, body, foot, _, Jc = _setup(robot, 3)
    kin = KinWBC(robot.model, THR)
    twin = BodyPostureTask(robot)
    twin.set_target(body.position(robot, q) + 0.05, np.ones(3), np.ones(3))
    twin.compute(robot, q)
    out = kin.solve(q, v, [body, twin], Jc)
    assert kin.last_path == "svd"
    ref = kin.solve_svd(q, v, [body, twin], Jc)
    np.testing.assert_array_equal(out.qd_des, ref.qd_des)
    # the twin asks for other values in the same directions: the higher task wins
    np.testing.assert_allclose(body.jacobian @ out.qd_des, body.desired_velocity, atol=1e-9)
    # a foot task squeezed under the threshold in one direction (its singular value 1e-5
    # times the original's): that direction is dropped, the others are still met exactly
    weak = SwingFootTask(robot, "left")
    weak.set_target(foot.position(robot, q) + 0.01, np.ones(3), np.zeros(3))
    weak.compute(robot, q)
    weak.jacobian[2] *= 1e-5
    out = kin.solve(q, v, [body, weak], Jc)
    assert kin.last_path == "svd"
    np.testing.assert_allclose(out.qd_des, kin.solve_svd(q, v, [body, weak], Jc).qd_des, atol=1e-12)


def test_stacks_survive_layout_switches(robot: RobotModel) -> None:
    """KinWBC keeps one preallocated stacked system per task layout and solves in place;
    switching layouts tick by tick (double support, single support either side, with and
    without a joint task) gives what a fresh KinWBC gives for each call."""
    kin = KinWBC(robot.model, THR)
    rng = np.random.default_rng(21)
    for i in range(24):
        q, v, body, foot, joint, _ = _setup(robot, 100 + i, swing="left" if i % 2 else "right")
        Jc_all = np.vstack([robot.frame_jacobian(f)[:3] for f in robot.contact_frames])
        layouts = [([body], Jc_all), ([body, foot], Jc_all[:3] if i % 2 else Jc_all[3:])]
        layouts += [([body, foot, joint], None), ([body], None)]
        tasks, contact = layouts[int(rng.integers(len(layouts)))]
        out = kin.solve(q, v, tasks, contact)
        fresh = KinWBC(robot.model, THR).solve(q, v, tasks, contact)
        np.testing.assert_array_equal(out.qd_des, fresh.qd_des)
        np.testing.assert_array_equal(out.qdd_des, fresh.qdd_des)
        np.testing.assert_array_equal(out.delta_q, fresh.delta_q)
