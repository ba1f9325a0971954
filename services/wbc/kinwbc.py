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
from scipy.linalg.lapack import dgesdd

from services.wbc.tasks import Task


def pinv_svd(J: np.ndarray, threshold: float) -> np.ndarray:
    """Pseudo-inverse zeroing singular values below `threshold` (absolute, as the authors')."""
    U, s, Vt, info = dgesdd(J, full_matrices=0)  # LAPACK directly: half numpy.linalg's cost
    if info != 0:
        raise np.linalg.LinAlgError(f"SVD did not converge (dgesdd info {info})")
    s_inv = np.divide(1.0, s, out=np.zeros_like(s), where=s > threshold)
    return (Vt.T * s_inv) @ U.T


@dataclass
class KinWBCResult:
    """Outputs of eq. 8-10 for the full configuration (floating base + joints)."""

    q_des: np.ndarray  # nq, eq. (8): q (+) delta_q (pinocchio integrate on the free flyer)
    delta_q: np.ndarray  # nv, tangent increment (eq. 3)
    qd_des: np.ndarray  # nv, eq. (9)
    qdd_des: np.ndarray  # nv, eq. (10)


class KinWBC:
    """Prioritized IK. `solve(q, tasks, contact_jacobian)`: tasks in priority order (highest first)."""

    def __init__(self, model: pin.Model, svd_threshold: float):
        if not 0 < svd_threshold < 1:
            raise ValueError(f"svd_threshold must be in (0, 1), got {svd_threshold}")
        self.model = model
        self.nv = model.nv
        self.threshold = svd_threshold
        self._eye = np.eye(self.nv)

    def null_space(self, J: np.ndarray) -> np.ndarray:
        """N = I - J^+ J (eq. 6 form), with the thresholded pseudo-inverse."""
        return self._eye - pinv_svd(J, self.threshold) @ J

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
        N = None if contact_jacobian is None else self.null_space(contact_jacobian)
        dq = np.zeros(self.nv)
        qd = np.zeros(self.nv)
        qdd = np.zeros(self.nv)
        for task in tasks:
            J = task.jacobian
            J_pre = J if N is None else J @ N  # eq. (4)
            J_pre_inv = pinv_svd(J_pre, self.threshold)
            dq += J_pre_inv @ (task.error - J @ dq)  # eq. (1)-(3)
            qd += J_pre_inv @ (task.desired_velocity - J @ qd)  # eq. (9)
            qdd += J_pre_inv @ (task.desired_acceleration - task.jdot_qdot - J @ qdd)  # eq. (10)
            # eq. (5)-(6): N_i = N_{i-1} (I - J_pre^+ J_pre)
            P = self._eye - J_pre_inv @ J_pre
            N = P if N is None else N @ P
        return KinWBCResult(q_des=pin.integrate(self.model, q, dq), delta_q=dq, qd_des=qd, qdd_des=qdd)
