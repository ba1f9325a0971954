"""KinWBC: null-space prioritized joint increments, velocities and accelerations (eq. 1-10).

As in the authors' code, the recursion may start in the null space of the contact Jacobian of
the feet in contact (N_0 = I - J_c^+ J_c instead of eq. 7's N_0 = I), so no task asks the
stance feet to move. All pseudo-inverses are SVD-based with singular values below
`svd_threshold` set to zero (section 4.1.1).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dgesdd, dgesvd

from wblc_hil.services.wbc import kernels
from wblc_hil.services.wbc.tasks import Task


def pinv_svd(J: np.ndarray, threshold: float) -> np.ndarray:
    """Pseudo-inverse zeroing singular values below `threshold` (absolute, as the authors')."""
    U, s, Vt, info = dgesdd(J, full_matrices=0)  # LAPACK directly: half numpy.linalg's cost
    if info != 0:
        raise np.linalg.LinAlgError(f"SVD did not converge (dgesdd info {info})")
    s_inv = np.divide(1.0, s, out=np.zeros_like(s), where=s > threshold)
    return (Vt.T * s_inv) @ U.T


class _Stack:
    """The stacked system of one task layout (contact rows, then the tasks' rows), allocated
    once: J (m x nv), r (m x 3; the contact rows 0: the N_0 start) and G (m x m, J J' and its
    Cholesky factor, overwritten by each solve)."""

    def __init__(self, nv: int, n_contact: int, dims: tuple[int, ...]):
        m = n_contact + sum(dims)
        self.J = np.zeros((m, nv))
        self.G = np.zeros((m, m))
        self.r = np.zeros((m, 3))
        self.r_tasks = self.r[n_contact:]


@dataclass
class KinWBCResult:
    """Outputs of eq. 8-10 for the full configuration (floating base + joints)."""

    q_des: np.ndarray  # nq, eq. (8): q (+) delta_q (pinocchio integrate on the free flyer)
    delta_q: np.ndarray  # nv, tangent increment (eq. 3)
    qd_des: np.ndarray  # nv, eq. (9)
    qdd_des: np.ndarray  # nv, eq. (10)


class KinWBC:
    """Prioritized IK. `solve(q, tasks, contact_jacobian)`: tasks in priority order (highest first).

    Reference implementation (`solve_svd`): the null spaces are carried as orthonormal bases Z
    (N_{i-1} = Z Z'), taken from the same thresholded SVDs that give the pseudo-inverses:
    J N = (J Z) Z' has the singular values of J Z, so (J N)^+ = Z (J Z)^+ and the next null
    space is spanned by Z V_0, V_0 the right singular vectors of J Z with zeroed (or no)
    singular value. Same result as forming eq. (4)-(6)'s nv x nv projectors, with one small
    SVD per task and no projector products. The three recursions of eq. (3), (9), (10) run as
    one 3-column solve.

    Fast path (`solve`, the usual case): when no singular value of any J_i N_{i-1} is
    thresholded, every task is met exactly and each step of eq. (3), (9), (10) lies in the row
    space of the tasks so far, so the recursion's result is the minimum-norm solution of the
    stacked system J x = r (contact rows first, with r = 0: the N_0 start). With the Cholesky
    factor L of G = J J' (= the L of J = L Q), x = J' G^-1 r: one factorisation and one solve
    for all tasks and all three columns. L is block lower triangular in the task blocks and
    its diagonal blocks L_ii have the singular values of J_i N_{i-1}; every one of them is at
    least sigma_min(J) >= 1 / sqrt(trace(G^-1)), so trace(G^-1) < 1 / threshold^2 proves that
    no singular value is thresholded. G^-1 comes from the same solve (identity right-hand
    sides; one compiled call, services.wbc.kernels). Otherwise (a task near a singularity, or
    more rows than DoF) `solve` runs
    `solve_svd`, whose thresholding then matters.
    """

    def __init__(self, model: pin.Model, svd_threshold: float):
        if not 0 < svd_threshold < 1:
            raise ValueError(f"svd_threshold must be in (0, 1), got {svd_threshold}")
        self.model = model
        self.nv = model.nv
        self.threshold = svd_threshold
        self._eye = np.eye(self.nv)
        self._X = np.zeros((self.nv, 3))  # columns: delta_q, qd, qdd
        # trace(G^-1) below this: every singular value above the threshold with a margin of
        # sqrt(2) for the rounding of the test itself
        self._trace_bound = 0.5 / svd_threshold**2
        self._stacks: dict[tuple[int, ...], _Stack] = {}
        self.last_path = ""  # "cholesky" or "svd": which path the last `solve` took (tests)

    def null_space(self, J: np.ndarray) -> np.ndarray:
        """N = I - J^+ J (eq. 6 form), with the thresholded pseudo-inverse."""
        return self._eye - pinv_svd(J, self.threshold) @ J

    def _svd(self, M: np.ndarray, full: bool):
        """U, s, Vt of M and its rank: the number of singular values above the threshold."""
        U, s, Vt, info = dgesvd(M, full_matrices=int(full))  # 3 x k: faster than dgesdd
        if info != 0:
            raise np.linalg.LinAlgError(f"SVD did not converge (dgesvd info {info})")
        r = len(s)  # s is sorted, descending; a Python scan beats a numpy reduction here
        while r and s[r - 1] <= self.threshold:
            r -= 1
        return U, s, Vt, r

    def _stack(self, n_contact: int, dims: tuple[int, ...]) -> _Stack:
        key = (n_contact, *dims)
        st = self._stacks.get(key)
        if st is None:
            st = self._stacks[key] = _Stack(self.nv, n_contact, dims)
        return st

    def solve(
        self,
        q: np.ndarray,
        v: np.ndarray,
        tasks: Sequence[Task],
        contact_jacobian: np.ndarray | None = None,
    ) -> KinWBCResult:
        """Eq. (1)-(10). Tasks must have been `compute`d at (q, v).

        `contact_jacobian`: rows of the feet in contact; None starts with N_0 = I (eq. 7).
        """
        if not tasks:
            raise ValueError("KinWBC needs at least one task")
        n_c = 0 if contact_jacobian is None else contact_jacobian.shape[0]
        dims = tuple([t.dim for t in tasks])
        if n_c + sum(dims) <= self.nv:
            st = self._stack(n_c, dims)
            np.concatenate([t.rhs for t in tasks], out=st.r_tasks)
            Js = [t.jacobian for t in tasks]
            np.concatenate([contact_jacobian, *Js] if n_c else Js, out=st.J)
            X = np.empty((3, self.nv))  # rows: delta_q, qd, qdd of eq. (3), (9), (10)
            trace = kernels.stacked_min_norm(st.J, st.r, st.G, X)  # trace(G^-1), inf: not PD
            if trace < self._trace_bound:
                self.last_path = "cholesky"
                dq, qd, qdd = X[0], X[1], X[2]  # indexing: a third of unpacking's cost
                return KinWBCResult(
                    q_des=pin.integrate(self.model, q, dq), delta_q=dq, qd_des=qd, qdd_des=qdd
                )
        return self.solve_svd(q, v, tasks, contact_jacobian)

    def solve_svd(
        self,
        q: np.ndarray,
        v: np.ndarray,
        tasks: Sequence[Task],
        contact_jacobian: np.ndarray | None = None,
    ) -> KinWBCResult:
        """Eq. (1)-(10) by the thresholded-SVD recursion (see the class docstring)."""
        if not tasks:
            raise ValueError("KinWBC needs at least one task")
        self.last_path = "svd"
        Z = None  # orthonormal basis of the current null space; None: the whole space
        if contact_jacobian is not None:
            _, _, Vt, r = self._svd(contact_jacobian, True)
            Z = Vt[r:].T
        X = self._X
        X.fill(0.0)
        last = len(tasks) - 1
        for i, task in enumerate(tasks):
            J = task.jacobian
            if Z is not None and Z.shape[1] == 0:
                break  # no freedom left: lower tasks get nothing (their J_pre is zero)
            U, s, Vt, r = self._svd(J if Z is None else J @ Z, i < last)
            # eq. (3), (9), (10): targets minus what the higher tasks already produce
            R = task.rhs - J @ X
            if r == len(s):  # full row rank, the usual case: no slicing
                step = Vt[:r].T @ ((U.T @ R) / s[:, None])
            else:
                step = Vt[:r].T @ ((U[:, :r].T @ R) / s[:r, None])
            X += step if Z is None else Z @ step
            if i < last:
                Z = Vt[r:].T if Z is None else Z @ Vt[r:].T
        dq, qd, qdd = X[:, 0].copy(), X[:, 1].copy(), X[:, 2].copy()
        return KinWBCResult(
            q_des=pin.integrate(self.model, q, dq), delta_q=dq, qd_des=qd, qdd_des=qdd
        )
