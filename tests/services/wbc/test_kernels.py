"""services.wbc.kernels against numpy / pinocchio references (DynWBC's reduced QP is checked
through DynWBC: KKT conditions and the full problem, tests/services/wbc/test_dynwbc.py)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from wblc_hil.services.wbc import kernels


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    B = rng.normal(size=(n, n))
    return B @ B.T + n * np.eye(n)


@pytest.mark.parametrize("n", [1, 6, 12])
def test_cholesky_solve_matches_numpy(n: int) -> None:
    rng = np.random.default_rng(n)
    G, B = _spd(rng, n), rng.normal(size=(n, 4))
    X = B.copy()
    assert kernels.cholesky_solve(G.copy(), X)
    np.testing.assert_allclose(X, np.linalg.solve(G, B), rtol=1e-10, atol=1e-12)
    # a view (not contiguous) is solved in place too
    W = np.asfortranarray(B.copy())
    assert kernels.cholesky_solve(G.copy(), W)
    np.testing.assert_allclose(W, np.linalg.solve(G, B), rtol=1e-10, atol=1e-12)


def test_cholesky_solve_refuses_indefinite() -> None:
    G = np.diag([1.0, -1.0, 2.0])
    assert not kernels.cholesky_solve(G, np.ones((3, 1)))
    assert not kernels.cholesky_solve(np.zeros((2, 2)), np.ones((2, 1)))
    assert not kernels.cholesky_solve(np.full((2, 2), np.nan), np.ones((2, 1)))


def test_stacked_min_norm_is_the_pseudo_inverse_solution() -> None:
    rng = np.random.default_rng(0)
    J, r = rng.normal(size=(9, 12)), rng.normal(size=(9, 3))
    X, G = np.empty((3, 12)), np.empty((9, 9))
    trace = kernels.stacked_min_norm(J, r, G, X)
    np.testing.assert_allclose(X.T, np.linalg.pinv(J) @ r, rtol=1e-9, atol=1e-12)
    assert trace == pytest.approx(np.trace(np.linalg.inv(J @ J.T)), rel=1e-10)
    J[3] = J[2]  # rank-deficient: J J' singular, so no certificate (inf, or a trace far
    # beyond KinWBC's bound 0.5 / threshold^2 when rounding leaves a tiny pivot)
    assert kernels.stacked_min_norm(J, r, G, X) > 1e12


def test_rpy_times_transpose_matches_pinocchio() -> None:
    rng = np.random.default_rng(1)
    out = np.empty((3, 3))
    for _ in range(50):
        roll, pitch, yaw = rng.uniform(-3.0, 3.0, 3)
        R = pin.exp3(rng.normal(size=3))
        kernels.rpy_times_transpose(roll, pitch, yaw, R, out)
        ref = pin.rpy.rpyToMatrix(roll, pitch, yaw) @ R.T
        np.testing.assert_allclose(out, ref, atol=1e-14)


def test_mass_matrix_and_bias_completes_the_upper_triangle() -> None:
    rng = np.random.default_rng(2)
    S = _spd(rng, 8)
    M = np.asfortranarray(np.triu(S) + np.tril(rng.normal(size=(8, 8)), -1))  # junk below
    nle, A, h = rng.normal(size=8), np.zeros((8, 8)), np.zeros(8)
    kernels.mass_matrix_and_bias(M, nle, A, h)
    np.testing.assert_array_equal(A, S)
    np.testing.assert_array_equal(h, nle)


def test_acceleration_command_is_eq_17() -> None:
    rng = np.random.default_rng(3)
    qdd, qd, v, dq, kp, kd = rng.normal(size=(6, 12))
    out = np.empty(12)
    kernels.acceleration_command(qdd, qd, v, dq, kp, kd, out)
    np.testing.assert_allclose(out, qdd + kd * (qd - v) + kp * dq, rtol=1e-15)


def test_quaternion_norm_if_finite() -> None:
    rng = np.random.default_rng(4)
    q, v = rng.normal(size=13), rng.normal(size=12)
    assert kernels.quaternion_norm_if_finite(q, v) == pytest.approx(np.linalg.norm(q[3:7]))
    for bad in (np.nan, np.inf, -np.inf):
        for arr, i in ((q, 0), (q, 12), (v, 5)):
            x = arr.copy()
            x[i] = bad
            args = (x, v) if arr is q else (q, x)
            assert kernels.quaternion_norm_if_finite(*args) == -1.0


def test_all_finite() -> None:
    a, b = np.ones(4), np.zeros(3)
    assert kernels.all_finite(a, b)
    assert kernels.all_finite(np.zeros(0), np.zeros(0))
    for bad in (np.nan, np.inf):
        b[1] = bad
        assert not kernels.all_finite(a, b) and not kernels.all_finite(b, a)


@pytest.mark.parametrize("rows", [3, 6])
def test_leading_rows_copies_a_frames_first_rows(rows: int) -> None:
    rng = np.random.default_rng(rows)
    J, a = np.asfortranarray(rng.normal(size=(6, 12))), rng.normal(size=6)
    Jc, ac = np.zeros((8, 12)), np.zeros(8)
    kernels.leading_rows(J, a, Jc[1 : 1 + rows], ac[1 : 1 + rows])  # views of J_c, as WBLC's
    np.testing.assert_array_equal(Jc[1 : 1 + rows], J[:rows])
    np.testing.assert_array_equal(ac[1 : 1 + rows], a[:rows])
    assert not Jc[0].any() and not Jc[1 + rows :].any() and not ac[0] and not ac[1 + rows :].any()


def test_kernels_refuse_wrong_types() -> None:
    """Compiled for float64 arrays only: anything else is a TypeError, never a silent
    compilation in the middle of a control loop."""
    with pytest.raises(TypeError):
        kernels.acceleration_command(*([np.zeros(3, dtype=np.float32)] * 7))
