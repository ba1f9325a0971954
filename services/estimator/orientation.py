"""Orientation helpers: gyro integration on SO(3) and the LED-triad orientation (paper 6.3).

The STIM-300-class gyro drifts by ~0.0087 rad/h, so forward integration of the body rate
holds the orientation (paper Fig. 2a); the MoCap LED triad gives an absolute (noisy)
orientation used to initialise it and, slowly, to pull it back.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from wblc_hil.services.estimator.scalar import exp3, kabsch, log3, mat_mul, rot9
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


class TriadCorrection:
    """Complementary correction of the gyro-integrated orientation toward the LED triad's
    (paper 6.3: the gyro holds the orientation, the MoCap triad pulls it back slowly).

    Every full frame adds its LEDs, seen in the estimated base frame and centred, to a window;
    at `rate_hz` the window mean is fitted to the body LED positions (Kabsch: the orientation
    error M = R_est^T R_true) and R moves toward R M with the gain of a running mean over the
    first frames, then of the time constant `tau`. Averaging every frame but fitting at 50 Hz
    keeps the 500 Hz frames cheap without throwing their information away. Rotations are
    row-major 9-tuples (services.estimator.scalar).

    `variance()`: the orientation error's variance per axis (rad^2), for the innovation gate
    (the position filter takes R as exact). One frame's triad has variance sigma_1^2 =
    sigma_LED^2 / lambda_min(sum_i |c_i|^2 I - c_i c_i^T) on its worst axis (c_i the centred
    body LEDs; the small-angle least-squares information); the running mean of n frames
    sigma_1^2 / n; the time constant's exponential mean at most as good as 2 tau / frame
    period frames. Gyro drift between fits (STIM-300 class, ~1e-5 rad/s) is neglected.
    """

    def __init__(
        self,
        leds: np.ndarray,
        tau: float,
        rate_hz: float,
        frame_period: float,
        led_variance: float = 0.0,
    ):
        c = self._leds_centered = leds - leds.mean(axis=0)
        self._leds_c = c.tolist()
        self.tau, self.period, self.frame_period = tau, 1.0 / rate_hz, frame_period
        info = np.sum(c * c) * np.eye(3) - c.T @ c
        self._var1 = led_variance / float(np.linalg.eigvalsh(info)[0])
        self._n_eff = 2.0 * tau / frame_period if tau > 0 else math.inf
        self.start(0)

    def variance(self) -> float:
        """Orientation error variance per axis, rad^2 (class docstring)."""
        return self._var

    def _worth(self, n_frames: int) -> None:
        """The orientation is now worth `n_frames` frames; its variance follows (computed
        here, at the fits, not at each of the ticks that read it)."""
        self.n = n_frames
        self._var = self._var1 / max(1.0, min(n_frames, self._n_eff))

    def start(self, n_frames: int) -> None:
        """Restart with the orientation worth `n_frames` frames (1: one triad; a trusted
        pose: many, so the gain is the time constant's from the start)."""
        self._worth(n_frames)
        self._win = [[0.0, 0.0, 0.0] for _ in self._leds_centered]
        self._n_win = 0
        self._t = -math.inf

    def add(self, tf: float, R9, world: list):
        """A full frame at time tf (world LED positions, body order): the corrected R9 (R9
        itself between fits). Raises ValueError if the window's LEDs read collinear (the
        window is kept)."""
        tau = self.tau
        if tau == 0 and self.n >= 1:
            return R9  # tau 0: gyro only after the first frame
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = R9
        y = []  # the LEDs in the estimated base frame (world @ R), and their sums
        sx = sy = sz = 0.0
        for a, b, c in world:
            u, v, w = r0 * a + r3 * b + r6 * c, r1 * a + r4 * b + r7 * c, r2 * a + r5 * b + r8 * c
            y.append((u, v, w))
            sx += u
            sy += v
            sz += w
        n = len(y)
        mx, my, mz = sx / n, sy / n, sz / n
        for acc, (a, b, c) in zip(self._win, y, strict=True):
            acc[0] += a - mx
            acc[1] += b - my
            acc[2] += c - mz
        self._n_win += 1
        total = self.n + self._n_win
        mean_phase = tau > 0 and total < tau / self.frame_period
        if not mean_phase and tf - self._t < self.period:
            return R9
        nw = self._n_win
        win = [[a / nw, b / nw, c / nw] for a, b, c in self._win]
        M = kabsch(self._leds_c, win)  # on floats; the SVD where it cannot (degenerate sets)
        if M is None:
            M = rot9(triad_rotation(self._leds_centered, np.array(win), body_centered=True))
        gain = nw / total
        if tau > 0:
            gain = max(gain, min(1.0, nw * self.frame_period / tau))
        wx, wy, wz = log3(M)
        R = mat_mul(R9, exp3(gain * wx, gain * wy, gain * wz))
        self._worth(total)
        for acc in self._win:
            acc[0] = acc[1] = acc[2] = 0.0
        self._n_win = 0
        self._t = tf
        return R
