"""Orientation helpers: gyro integration on SO(3) and the LED-triad orientation (paper 6.3).

The STIM-300-class gyro drifts by ~0.0087 rad/h, so forward integration of the body rate
holds the orientation (paper Fig. 2a); the MoCap LED triad gives an absolute (noisy)
orientation used to initialise it and, slowly, to pull it back.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from wblc_hil.services.util.geometry import cross3


def integrate_gyro(R: np.ndarray, omega_body: np.ndarray, dt: float) -> np.ndarray:
    """R(t + dt) = R(t) exp([omega dt]x) for a body-frame rate held over dt."""
    return R @ pin.exp3(omega_body * dt)


def triad_rotation(
    body_points: np.ndarray, world_points: np.ndarray, *, body_centered: bool = False
) -> np.ndarray:
    """Least-squares rotation R with world ~ R body + p (Kabsch), from >= 3 non-collinear points.

    `body_centered`: the body points already have zero mean (precomputed, saves time).
    Raises ValueError if the points are fewer than 3 or (nearly) collinear.
    """
    if body_points.shape[0] < 3:
        raise ValueError(f"triad_rotation needs >= 3 points, got {body_points.shape[0]}")
    b = body_points if body_centered else body_points - body_points.mean(axis=0)
    # sum_i b_i (w_i - w_mean)^T = sum_i b_i w_i^T when the b_i have zero mean
    U, s, Vt = np.linalg.svd(b.T @ world_points)
    if s[1] < 1e-9 * max(s[0], 1e-300):
        raise ValueError("triad_rotation: points are collinear, orientation is undetermined")
    V = Vt.T
    M = V @ U.T
    if M[0] @ cross3(M[1], M[2]) < 0:  # reflection: flip the weakest axis
        V[:, 2] = -V[:, 2]
        M = V @ U.T
    return M


def blend_rotation(R: np.ndarray, R_target: np.ndarray, gain: float) -> np.ndarray:
    """Move R a fraction `gain` of the geodesic toward R_target (complementary filter step)."""
    return R @ pin.exp3(gain * pin.log3(R.T @ R_target))


def quat_xyzw(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), pinocchio's order, with w >= 0."""
    q = pin.Quaternion(R).coeffs().copy()
    return -q if q[3] < 0 else q


def rotation_from_quat_xyzw(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a (x, y, z, w) quaternion; ValueError if it is not near unit norm."""
    q = np.asarray(q, dtype=float)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"orientation: expected a finite (4,) quaternion xyzw, got {q!r}")
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > 1e-3:
        raise ValueError(f"orientation: quaternion norm {n:.6g} is not 1")
    x, y, z, w = q / n
    return pin.Quaternion(w, x, y, z).toRotationMatrix()
