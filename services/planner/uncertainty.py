"""Uncertainty analysis of the TVR planner, paper section 5.2 (eq. 29-41) and Appendix C.

Per axis, with the target at the origin:
    x_{k+1} = A x_k + B (p_k + eta),   p_k = K (x_k + delta)                   (eq. 29)
    A_c = A + B K (see services.planner.tvr for why not eq. 34's A - B K),  A_cc = A_c^2
    x'' = A_cc x + zeta,  zeta = A_c B K delta + B K delta' + A_c B eta + B eta'  (eq. 31, 36)
    dV = x''^T P x'' - x^T P x <= -a |x|^2 + 2 b |x| + c                         (eq. 32-33)
with P from A_cc^T P A_cc - P = -Q, a, b, c of eq. (37)-(39), (47)-(50) (spectral norms),
and the ball of eq. (40). Eq. (50) is missing from the paper's text; by the same expansion of
zeta^T P zeta as eq. (48): F = |(A_c B)^T P A_c B| + 2 |(A_c B)^T P B| + |B^T P B|.

The feasible strip of the phase plane (eq. 41): |K x| <= step_limit, i.e. the CoM states whose
TVR footstep is inside the kinematic limit. The ball (centred at the origin) lies inside the
strip iff radius <= step_limit / |K|.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from wblc_hil.services.planner.lip import lip_matrices
from wblc_hil.services.planner.tvr import tvr_gain


def _n(m: NDArray) -> float:
    return float(np.linalg.norm(np.atleast_2d(m), 2))


def two_step_lyapunov(a_cc: NDArray, q: ArrayLike = (1.0, 1.0)) -> NDArray:
    """P > 0 with A_cc^T P A_cc - P = -diag(q), the V = x^T P x of eq. (32)."""
    if np.max(np.abs(np.linalg.eigvals(a_cc))) >= 1.0:
        raise ValueError("A_cc is not Schur stable: no Lyapunov P exists (retune t', kappa)")
    return scipy.linalg.solve_discrete_lyapunov(a_cc.T, np.diag(np.asarray(q, dtype=float)))


@dataclass(frozen=True)
class BallBound:
    """Coefficients of eq. (33) and the radius of eq. (40)."""

    a: float
    b: float
    c: float
    radius: float


def bound_coefficients(
    a_c: NDArray, b: NDArray, k: NDArray, p: NDArray, eta_m: float, delta_m: float
) -> BallBound:
    """a, b, c of eq. (37)-(39) with g() of eq. (47)-(50); radius of eq. (40)."""
    if eta_m < 0 or delta_m < 0:
        raise ValueError(f"error bounds must be >= 0, got eta_M={eta_m}, delta_M={delta_m}")
    a_cc = a_c @ a_c
    a = -float(np.max(np.linalg.eigvalsh(a_cc.T @ p @ a_cc - p)))
    if a <= 0:
        raise ValueError("a of eq. (37) is not positive: P does not certify A_cc")
    u1, u2, w1, w2 = a_c @ b @ k, b @ k, a_c @ b, b  # zeta's four error maps, eq. (36)
    bb = delta_m * (_n(a_cc.T @ p @ u1) + _n(a_cc.T @ p @ u2)) + eta_m * (
        _n(a_cc.T @ p @ w1) + _n(a_cc.T @ p @ w2)
    )
    d = _n(u1.T @ p @ u1) + 2 * _n(u1.T @ p @ u2) + _n(u2.T @ p @ u2)  # eq. (48)
    e = _n(u1.T @ p @ w1) + _n(u1.T @ p @ w2) + _n(w1.T @ p @ u2) + _n(w2.T @ p @ u2)  # (49)
    f = _n(w1.T @ p @ w1) + 2 * _n(w1.T @ p @ w2) + _n(w2.T @ p @ w2)  # (50)
    c = delta_m**2 * d + 2 * delta_m * eta_m * e + eta_m**2 * f  # eq. (47)
    radius = (bb + np.sqrt(bb**2 + a * c)) / a  # eq. (40)
    return BallBound(a, float(bb), float(c), float(radius))


def two_step_state(
    a: NDArray,
    b: NDArray,
    k: NDArray,
    x: ArrayLike,
    delta: ArrayLike,
    delta2: ArrayLike,
    eta: float,
    eta2: float,
) -> NDArray:
    """x'' of eq. (31) by applying eq. (29) twice (independent of the zeta form)."""
    x = np.asarray(x, dtype=float)
    k = np.asarray(k, dtype=float).reshape(-1)
    p1 = float(k @ (x + np.asarray(delta, dtype=float)))
    x1 = a @ x + b[:, 0] * (p1 + eta)
    p2 = float(k @ (x1 + np.asarray(delta2, dtype=float)))
    return a @ x1 + b[:, 0] * (p2 + eta2)


@dataclass(frozen=True)
class UncertaintyAnalysis:
    """Everything the CLI reports for one axis and one error set."""

    omega: float
    duration: float
    t_prime: float
    kappa: float
    step_limit: float
    eta_m: float
    delta_m: float
    a_matrix: NDArray
    b_matrix: NDArray
    k: NDArray  # (1, 2) eq. (28)
    closed_loop: NDArray  # A_c = A + B K, x_{k+1} = A_c x_k
    eigenvalues: NDArray  # |eig(A_c)|, descending
    p: NDArray  # Lyapunov matrix of the two-step map
    bound: BallBound

    @property
    def radius(self) -> float:
        return self.bound.radius

    @property
    def strip_half_width(self) -> float:
        """Distance from the origin to the strip's edges |K x| = step_limit."""
        return self.step_limit / float(np.linalg.norm(self.k))

    @property
    def contained(self) -> bool:
        """True if the ball of eq. (40) lies inside the feasible strip."""
        return self.radius <= self.strip_half_width

    def feasible(self, x: ArrayLike) -> NDArray:
        """Whether phase-plane states x (..., 2) are in the strip |K x| <= step_limit."""
        return np.abs(np.asarray(x, dtype=float) @ self.k[0]) <= self.step_limit

    def lyapunov(self, x: ArrayLike) -> NDArray:
        x = np.asarray(x, dtype=float)
        return np.einsum("...i,ij,...j->...", x, self.p, x)


def analyze(
    omega: float,
    duration: float,
    t_prime: float,
    kappa: float,
    step_limit: float,
    eta_m: float,
    delta_m: float,
    q: ArrayLike = (1.0, 1.0),
) -> UncertaintyAnalysis:
    """Section 5.2 for one axis: closed loop, P, ball radius and containment."""
    if step_limit <= 0:
        raise ValueError(f"step limit must be > 0, got {step_limit}")
    a, b = lip_matrices(omega, duration)
    k = tvr_gain(omega, t_prime, kappa)
    a_c = a + b @ k
    p = two_step_lyapunov(a_c @ a_c, q)
    bound = bound_coefficients(a_c, b, k, p, eta_m, delta_m)
    eig = np.sort(np.abs(np.linalg.eigvals(a_c)))[::-1]
    return UncertaintyAnalysis(
        omega, duration, t_prime, kappa, step_limit, eta_m, delta_m, a, b, k, a_c, eig, p, bound
    )
