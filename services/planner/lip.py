"""Linear inverted pendulum with constant height, paper eq. (21)-(24).

Each horizontal axis is independent: xdd = omega^2 (x - p), omega = sqrt(g / h).
Arrays broadcast, so x, v, p may be scalars or per-axis vectors.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def lip_omega(gravity: float, height: float) -> float:
    """omega = sqrt(g / h) of eq. (21)-(24)."""
    if gravity <= 0 or height <= 0:
        raise ValueError(f"gravity and height must be > 0, got g={gravity}, h={height}")
    return float(np.sqrt(gravity / height))


def lip_matrices(omega: float, duration: float) -> tuple[NDArray, NDArray]:
    """A (2x2) and B (2x1) of eq. (23)-(24): x(T) = A x(0) + B p for the state [x, xd]."""
    c, s = np.cosh(omega * duration), np.sinh(omega * duration)
    a = np.array([[c, s / omega], [omega * s, c]])
    b = np.array([[1.0 - c], [-omega * s]])
    return a, b


def lip_state(
    x0: ArrayLike, v0: ArrayLike, p: ArrayLike, omega: float, t: ArrayLike
) -> tuple[NDArray, NDArray]:
    """Exact solution of eq. (21) after time t from (x0, v0) about the foot p: (x(t), v(t))."""
    x0, v0, p, t = (np.asarray(a, dtype=float) for a in (x0, v0, p, t))
    c, s = np.cosh(omega * t), np.sinh(omega * t)
    x = p + (x0 - p) * c + v0 / omega * s
    v = (x0 - p) * omega * s + v0 * c
    return x, v


def lip_acceleration(x: ArrayLike, p: ArrayLike, omega: float) -> NDArray:
    """Right-hand side of eq. (21)."""
    return omega**2 * (np.asarray(x, dtype=float) - np.asarray(p, dtype=float))
