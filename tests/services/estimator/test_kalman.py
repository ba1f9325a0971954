"""The hand-written predict / update (services.estimator.kalman) against filterpy's
KalmanFilter on the full 12-state model (three axes stacked, [p; v; f_R; f_L] per axis), on
seeded random covariances, inputs and measurement sets; and the filter's scalar helpers."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from filterpy.kalman import KalmanFilter

from wblc_hil.services.config import load_robot
from wblc_hil.services.estimator import kalman
from wblc_hil.services.estimator.contact import _solve3_transposed
from wblc_hil.services.estimator.orientation import triad_rotation
from wblc_hil.services.estimator.scalar import exp3, kabsch, log3, mat_mul, quat_xyzw

N = 4  # p, v, two feet


def _random_state(rng):
    A = rng.normal(size=(N, N))
    P = A @ A.T * 1e-4 + np.eye(N) * 1e-6  # SPD, mm-scale
    x = rng.normal(size=(N, 3))
    return x, P


def _filterpy(x, P, dim_z=1):
    """The same filter as a 12-state filterpy KalmanFilter: state index 3 * row + axis."""
    kf = KalmanFilter(dim_x=3 * N, dim_z=dim_z, dim_u=3)
    kf.x = x.reshape(-1, 1).copy()
    kf.P = np.kron(P, np.eye(3))
    return kf


def _lists(x, P):
    return [list(r) for r in x.tolist()], [list(r) for r in P.tolist()]


@pytest.mark.parametrize("seed", range(5))
def test_predict_equals_filterpy(seed):
    rng = np.random.default_rng(seed)
    x, P = _random_state(rng)
    dt, qa, qs = rng.uniform(1e-4, 0.02), rng.uniform(1e-4, 1.0), rng.uniform(0, 1e-3)
    u = rng.normal(size=3)
    kf = _filterpy(x, P)
    F = np.eye(N)
    F[0, 1] = dt
    B = np.zeros((N, 1))
    B[0, 0], B[1, 0] = 0.5 * dt * dt, dt
    Q = np.zeros((N, N))
    Q[0, 0], Q[0, 1], Q[1, 1] = qa * dt**3 / 3, qa * dt**2 / 2, qa * dt
    Q[1, 0] = Q[0, 1]
    Q[2, 2] = Q[3, 3] = qs * dt
    kf.F, kf.B, kf.Q = np.kron(F, np.eye(3)), np.kron(B, np.eye(3)), np.kron(Q, np.eye(3))
    kf.predict(u=u.reshape(3, 1))
    xl, Pl = _lists(x, P)
    kalman.predict(xl, Pl, kalman.model(dt, qa, qs), u.tolist())
    np.testing.assert_allclose(np.array(xl).reshape(-1), kf.x.ravel(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.kron(np.array(Pl), np.eye(3)), kf.P, rtol=0, atol=1e-15)
    assert np.array_equal(np.array(Pl), np.array(Pl).T)


def _rows(rng):
    """A random measurement set: each stance foot (f_i - p), then 0-3 LED rows (p)."""
    rows = []
    for i in (0, 1):
        if rng.random() < 0.7:
            rows.append((2 + i, 0, rng.normal(size=3).tolist(), rng.uniform(1e-6, 1e-4)))
    for _ in range(rng.integers(0, 4)):
        rows.append((0, -1, rng.normal(size=3).tolist(), rng.uniform(1e-6, 1e-2)))
    return rows


@pytest.mark.parametrize("seed", range(20))
@pytest.mark.parametrize("unrolled", [True, False])
def test_sequential_update_equals_filterpys_batch_update(seed, unrolled):
    rng = np.random.default_rng(100 + seed)
    x, P = _random_state(rng)
    rows = _rows(rng)
    if not rows:
        rows = [(0, -1, [0.1, 0.2, 0.3], 1e-4)]
    m = len(rows)
    H = np.zeros((m, N))
    for j, (a, b, _, _) in enumerate(rows):
        H[j, a] = 1.0
        if b >= 0:
            H[j, b] = -1.0
    z = np.array([r[2] for r in rows])
    kf = _filterpy(x, P, dim_z=3 * m)
    kf.update(
        z.reshape(-1, 1),
        R=np.kron(np.diag([r[3] for r in rows]), np.eye(3)),
        H=np.kron(H, np.eye(3)),
    )
    xl, Pl = _lists(x, P)
    if unrolled:
        kalman.update_rows(xl, Pl, rows)
    else:
        for a, b, zz, r in rows:
            kalman.update(xl, Pl, a, b, zz, r)
    np.testing.assert_allclose(np.array(xl).reshape(-1), kf.x.ravel(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.kron(np.array(Pl), np.eye(3)), kf.P, rtol=0, atol=1e-15)
    assert np.array_equal(np.array(Pl), np.array(Pl).T)


def test_leds_as_one_weighted_mean_equal_stacked_leds():
    """base.py fuses a frame's LEDs as one measurement: their inverse-variance weighted mean
    with variance 1 / sum(1 / r). The same posterior as the LEDs stacked."""
    rng = np.random.default_rng(7)
    x, P = _random_state(rng)
    zs, rs = rng.normal(size=(3, 3)), np.array([2.5e-5, 2.5e-5, 2.5])  # one held LED
    xs, Ps = _lists(x, P)
    kalman.update_rows(xs, Ps, [(0, -1, z.tolist(), r) for z, r in zip(zs, rs, strict=True)])
    w = 1.0 / rs
    xm, Pm = _lists(x, P)
    kalman.update_rows(xm, Pm, [(0, -1, (w @ zs / w.sum()).tolist(), 1.0 / w.sum())])
    np.testing.assert_allclose(xm, xs, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Pm, Ps, rtol=0, atol=1e-16)


def test_clone_copies_the_source_state_with_exact_cross_covariance():
    rng = np.random.default_rng(3)
    x, P = _random_state(rng)
    xl, Pl = _lists(x, P)
    off = [0.1, -0.2, 0.3]
    kalman.clone(xl, Pl, 3, 0, off, 4e-6)
    # the clone is x_3 = x_0 + off + noise: T x with T's row 3 = e_0
    T = np.eye(N)
    T[3] = 0.0
    T[3, 0] = 1.0
    want = T @ P @ T.T
    want[3, 3] += 4e-6
    np.testing.assert_allclose(np.array(Pl), want, rtol=0, atol=1e-18)
    np.testing.assert_allclose(xl[3], x[0] + off, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(np.array(xl)[:3], x[:3])


def test_scalar_rotation_helpers_equal_pinocchio():
    rng = np.random.default_rng(11)
    for scale in (1e-7, 1e-3, 0.5, 3.0):
        w = rng.normal(size=3) * scale
        np.testing.assert_allclose(np.reshape(exp3(*w), (3, 3)), pin.exp3(w), atol=1e-15)
    for _ in range(50):
        A, B = pin.exp3(rng.normal(size=3) * 2), pin.exp3(rng.normal(size=3) * 2)
        a9, b9 = tuple(A.ravel()), tuple(B.ravel())
        np.testing.assert_allclose(np.reshape(mat_mul(a9, b9), (3, 3)), A @ B, atol=1e-15)
        q = pin.Quaternion(A).coeffs()
        q = -q if q[3] < 0 else q
        np.testing.assert_allclose(quat_xyzw(a9), q, atol=1e-15)
    for R in (np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])):
        q = pin.Quaternion(R).coeffs()
        q = -q if q[3] < 0 else q
        np.testing.assert_allclose(quat_xyzw(tuple(R.ravel())), q, atol=1e-15)


def test_leg_force_solve_equals_numpy():
    rng = np.random.default_rng(5)
    for _ in range(50):
        J, b = rng.normal(size=(3, 3)), rng.normal(size=3) * 100
        got = _solve3_transposed(J.tolist(), b.tolist())
        np.testing.assert_allclose(got, np.linalg.solve(J.T, b), rtol=1e-9, atol=1e-9)
    with pytest.raises(np.linalg.LinAlgError):
        _solve3_transposed([[1.0, 2, 3], [2, 4, 6], [0, 0, 1]], [1.0, 2, 3])


@pytest.mark.parametrize("robot", ["mercury", "draco"])
def test_kabsch_on_floats_equals_the_svd_triad_fit(robot):
    """scalar.kabsch (Newton polar factor, the 3-LED plane completed by its normal) against
    orientation.triad_rotation (numpy's SVD) on seeded noisy LED sets at small and large
    angles (a mirrored triangle too: three points are matched by a proper rotation); a
    collinear set is left to the SVD path (None), which raises."""
    leds = np.array(load_robot(robot).body.base.mocap_leds)
    c = leds - leds.mean(axis=0)
    rng = np.random.default_rng(21)
    for _ in range(300):
        M = pin.exp3(rng.normal(size=3) * rng.choice([1e-4, 1e-2, 0.3, 3.0]))
        w = c @ M.T + rng.normal(0, 0.005 / np.sqrt(rng.integers(1, 50)), c.shape)
        w -= w.mean(axis=0)
        got = kabsch(c.tolist(), w.tolist())
        ref = triad_rotation(c, w, body_centered=True)
        np.testing.assert_allclose(np.reshape(got, (3, 3)), ref, rtol=0, atol=1e-14)
        np.testing.assert_allclose(log3(tuple(ref.ravel())), pin.log3(ref), rtol=0, atol=1e-10)
    mirror = c * [1.0, 1.0, -1.0]
    got = kabsch(c.tolist(), mirror.tolist())
    want = triad_rotation(c, mirror, body_centered=True)
    np.testing.assert_allclose(np.reshape(got, (3, 3)), want, rtol=0, atol=1e-14)
    line = np.outer(np.arange(3.0) - 1.0, [0.1, 0.0, 0.0])
    assert kabsch(c.tolist(), line.tolist()) is None  # collinear: the SVD path raises
    for a in (1e-9, 1e-5, 1e-2):  # small angles: log through the quaternion is exact
        w = rng.normal(size=3) * a
        np.testing.assert_allclose(log3(exp3(*w)), w, rtol=1e-12, atol=0)
