"""Compiled kernels of the WBLC tick: KinWBC's stacked solve (eq. 3, 9, 10) and DynWBC's
reduced QP (eq. 11-18 after eliminating 14-15).

The WBLC's matrices are small (Mercury: 12 x 12 to 30 x 13); a numpy call on them costs 1-3 us
of dispatch and a few ns of arithmetic, and a tick made of a hundred such calls spends most
of its time in the dispatch. These kernels do the same arithmetic in one compiled call each
(numba, cached on disk: compiled once per install). They are plain loops, in the order of
the numpy code they replace; services.wbc.kinwbc and services.wbc.dynwbc own the math and
its documentation, and their tests check these results against independent references
(the SVD recursion, KKT conditions, finite differences).
"""

from __future__ import annotations

import numpy as np
from numba import boolean, float64, int64, njit, void

# Signatures given: compiled (or loaded from the cache) at import, never in the middle of a
# control loop; any layout (`[:, :]`) so views and either memory order are taken as they are.
_M, _V = float64[:, :], float64[:]


@njit(boolean(_M, _M), cache=True, nogil=True)
def cholesky_solve(G: np.ndarray, B: np.ndarray) -> bool:
    """B := G^-1 B for a symmetric positive definite G (lower Cholesky factor written over
    G's lower triangle). False, with G and B partly overwritten, if G is not positive
    definite."""
    m = G.shape[0]
    for j in range(m):
        d = G[j, j]
        for k in range(j):
            d -= G[j, k] * G[j, k]
        if not d > 0.0:
            return False
        d = np.sqrt(d)
        G[j, j] = d
        for i in range(j + 1, m):
            s = G[i, j]
            for k in range(j):
                s -= G[i, k] * G[j, k]
            G[i, j] = s / d
    nb = B.shape[1]
    for c in range(nb):
        for i in range(m):  # L y = b
            s = B[i, c]
            for k in range(i):
                s -= G[i, k] * B[k, c]
            B[i, c] = s / G[i, i]
        for i in range(m - 1, -1, -1):  # L' x = y
            s = B[i, c]
            for k in range(i + 1, m):
                s -= G[k, i] * B[k, c]
            B[i, c] = s / G[i, i]
    return True


@njit(float64(_M, _M, _M, _M), cache=True, nogil=True)
def stacked_min_norm(J: np.ndarray, r: np.ndarray, G: np.ndarray, X: np.ndarray) -> float:
    """KinWBC's fast path: X' = J' (J J')^-1 r, the minimum-norm solution of J X' = r
    (r: m x 3, the columns of eq. 3, 9, 10; X: 3 x nv, one row per column of r). Returns
    trace((J J')^-1), the certificate that no singular value is thresholded, or inf if J J'
    is not positive definite (X unset)."""
    m, nv = J.shape
    for i in range(m):
        for j in range(i + 1):
            s = 0.0
            for k in range(nv):
                s += J[i, k] * J[j, k]
            G[i, j] = s
    # [r | I]: the identity columns give (J J')^-1's diagonal
    W = np.zeros((m, 3 + m))
    for i in range(m):
        for c in range(3):
            W[i, c] = r[i, c]
        W[i, 3 + i] = 1.0
    if not cholesky_solve(G, W):
        return np.inf
    trace = 0.0
    for i in range(m):
        trace += W[i, 3 + i]
    for k in range(nv):
        for c in range(3):
            s = 0.0
            for i in range(m):
                s += J[i, k] * W[i, c]
            X[c, k] = s
    return trace


@njit(boolean(_M, _V, _V, _M, _V, int64, _M, _V, _M, _V, _V, _V, _V), cache=True, nogil=True)
def reduced_qp(
    AJ: np.ndarray,
    hj: np.ndarray,
    qdd_cmd: np.ndarray,
    E: np.ndarray,
    sqrt_w: np.ndarray,
    nj: int,
    P: np.ndarray,
    c: np.ndarray,
    G_tau: np.ndarray,
    l_tau: np.ndarray,
    u_tau: np.ndarray,
    tau_min: np.ndarray,
    tau_max: np.ndarray,
) -> bool:
    """DynWBC's reduced QP (see `DynWBC._fill_reduced`): E's per-tick rows, then the cost
    P = S_z'S_z, c = S_z's_1 (S = diag(sqrt w) E) and the torque rows (18).

    AJ = [A; J_c] ((nv + nf) x nv), hj = [b + g; Jc-dot q-dot], so that AJ qdd_cmd + hj are
    eq. (15)'s and (14)'s terms at delta_qdd = 0. E: [delta_qdd; F_r; tau; xdd_c] = E [z; 1],
    z = [delta_qdd_joints; F_r], its constant selection rows set by the caller. False if A's
    base block is not positive definite."""
    nv = AJ.shape[1]
    nf = AJ.shape[0] - nv
    nz = nj + nf
    AJq = np.empty(nv + nf)
    for i in range(nv + nf):
        s = hj[i]
        for k in range(nv):
            s += AJ[i, k] * qdd_cmd[k]
        AJq[i] = s
    # (15) base rows: A_bb E_base = [-A_bj, Jc_b', -(A qdd_cmd + h)_b]
    Abb = np.empty((6, 6))
    rhs = np.empty((6, nz + 1))
    for i in range(6):
        for j in range(6):
            Abb[i, j] = AJ[i, j]
        for j in range(nj):
            rhs[i, j] = -AJ[i, 6 + j]
        for j in range(nf):
            rhs[i, nj + j] = AJ[nv + j, i]
        rhs[i, nz] = -AJq[i]
    if not cholesky_solve(Abb, rhs):
        return False
    for i in range(6):
        for j in range(nz + 1):
            E[i, j] = rhs[i, j]
    # (18) and (14): rows [A[6:]; J_c] (qdd_cmd + E_dq [z; 1]) + [h; Jc-dot q-dot]
    t0 = nv + nf  # first torque row of E
    for i in range(nj + nf):
        for j in range(nz + 1):
            s = 0.0
            for k in range(nv):
                s += AJ[6 + i, k] * E[k, j]
            E[t0 + i, j] = s
        E[t0 + i, nz] += AJq[6 + i]
    for i in range(nj):  # (18): - J_c,joints' F_r
        for j in range(nf):
            E[t0 + i, nj + j] -= AJ[nv + j, 6 + i]
    # (11): P_z = S_z'S_z, c_z = S_z's_1, S = diag(sqrt w) E
    rows = E.shape[0]
    S = np.empty((rows, nz + 1))
    for k in range(rows):
        w = sqrt_w[k]
        for j in range(nz + 1):
            S[k, j] = w * E[k, j]
    for a in range(nz):
        for b in range(a, nz + 1):
            s = 0.0
            for k in range(rows):
                s += S[k, a] * S[k, b]
            if b < nz:
                P[a, b] = s
                P[b, a] = s
            else:
                c[a] = s
    # (18) torque rows: tau_min <= T [z; 1] <= tau_max
    for i in range(nj):
        for j in range(nz):
            G_tau[i, j] = E[t0 + i, j]
        l_tau[i] = tau_min[i] - E[t0 + i, nz]
        u_tau[i] = tau_max[i] - E[t0 + i, nz]
    return True


@njit(void(_M, _V, _V, _V, _V), cache=True, nogil=True)
def reduced_solution(
    E: np.ndarray, z: np.ndarray, qdd_cmd: np.ndarray, y: np.ndarray, qdd: np.ndarray
) -> None:
    """y = E [z; 1]: [delta_qdd; F_r; tau; xdd_c] from the reduced QP's z; qdd = qdd_cmd +
    delta_qdd (eq. 16)."""
    nz = z.shape[0]
    for i in range(E.shape[0]):
        s = E[i, nz]
        for j in range(nz):
            s += E[i, j] * z[j]
        y[i] = s
    for i in range(qdd.shape[0]):
        qdd[i] = qdd_cmd[i] + y[i]


@njit(void(float64, float64, float64, _M, _M), cache=True, nogil=True)
def rpy_times_transpose(roll: float, pitch: float, yaw: float, R: np.ndarray, out: np.ndarray):
    """out = R_des R' with R_des = Rz(yaw) Ry(pitch) Rx(roll) (pinocchio's rpyToMatrix): the
    rotation whose log3 is a task's world-frame orientation error."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    D = np.empty((3, 3))
    D[0, 0], D[0, 1], D[0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    D[1, 0], D[1, 1], D[1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    D[2, 0], D[2, 1], D[2, 2] = -sp, cp * sr, cp * cr
    for i in range(3):
        for j in range(3):
            out[i, j] = D[i, 0] * R[j, 0] + D[i, 1] * R[j, 1] + D[i, 2] * R[j, 2]


@njit(void(_V, _V, _V, _V, _V, _V, _V), cache=True, nogil=True)
def acceleration_command(
    qdd_des: np.ndarray,
    qd_des: np.ndarray,
    v: np.ndarray,
    delta_q: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    out: np.ndarray,
) -> None:
    """Eq. (17) into out, see `services.wbc.dynwbc.acceleration_command`."""
    for i in range(v.shape[0]):
        out[i] = qdd_des[i] + kd[i] * (qd_des[i] - v[i]) + kp[i] * delta_q[i]


@njit(float64(_V, _V), cache=True, nogil=True)
def quaternion_norm_if_finite(q: np.ndarray, v: np.ndarray) -> float:
    """|q[3:7]| (the free flyer's quaternion) if every entry of q and v is finite, else -1."""
    for x in q:
        if not np.isfinite(x):
            return -1.0
    for x in v:
        if not np.isfinite(x):
            return -1.0
    x, y, z, w = q[3], q[4], q[5], q[6]
    return np.sqrt(x * x + y * y + z * z + w * w)


@njit(boolean(_V, _V), cache=True, nogil=True)
def all_finite(a: np.ndarray, b: np.ndarray) -> bool:
    """Every entry of a and of b is finite."""
    for x in a:
        if not np.isfinite(x):
            return False
    for x in b:
        if not np.isfinite(x):
            return False
    return True


@njit(void(_M, _V, _M, _V), cache=True, nogil=True)
def leading_rows(J: np.ndarray, a: np.ndarray, J_rows: np.ndarray, a_rows: np.ndarray) -> None:
    """The first len(a_rows) rows of a frame's J and J-dot q-dot into J_rows, a_rows (a
    contact's rows of J_c: 3 for a point, 6 for a sole)."""
    for i in range(a_rows.shape[0]):
        for j in range(J.shape[1]):
            J_rows[i, j] = J[i, j]
        a_rows[i] = a[i]


@njit(void(_M, _V, _M, _V), cache=True, nogil=True)
def mass_matrix_and_bias(M: np.ndarray, nle: np.ndarray, A: np.ndarray, h: np.ndarray) -> None:
    """A = the symmetric completion of M's upper triangle (what crba fills), h = nle."""
    n = M.shape[0]
    for i in range(n):
        for j in range(i, n):
            A[i, j] = A[j, i] = M[i, j]
        h[i] = nle[i]
