"""Base state estimator (paper section 6.3): a Kalman filter fusing MoCap body LEDs, stance
leg kinematics and the IMU.

Model, per world axis (x, y, z), state s = [p, v, f_R, f_L]:
- p, v: base (free-flyer origin) position and velocity in the world;
- f_R, f_L: the feet's contact points in the world; a stance foot stays put (a small slip
  random walk), and at touchdown its state is re-initialised from the base state and the
  kinematics (a clone with exact cross-covariance). This is the filter form of "base =
  stance foot position held since touchdown - R p_foot^base".
- process input: the accelerometer's specific force at the IMU, lever arm removed, rotated to
  the world and gravity added back (a = R (f - alpha x r - w x (w x r)) + g);
- measurements: each visible LED, p = p_led - R b_led; each stance foot, f - p = R p_foot^base.

Why one filterpy `KalmanFilter` for three axes: the axes share F, B, Q, H and R (isotropic
sensor noise, world-frame input, LED occlusion and contacts are per LED/foot, not per axis),
so the three per-axis filters have identical covariances and gains. One filter whose state is
a (4, 3) matrix (one column per axis) runs all three for the price of one, which is what
keeps a 1.5 kHz update in Python cheap. The test suite checks it against a 12-state filter.

The orientation comes from integrating the gyro (tactical grade, paper Fig. 2a), initialised
from the LED triad (or given) and pulled slowly toward the triad (complementary filter).
Bad input never reaches the filter: NaN samples and stale frames are rejected and counted
in `rejected`; wrong shapes raise ValueError naming the input.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from filterpy.kalman import KalmanFilter

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.config.estimator import Estimator
from wblc_hil.services.estimator.orientation import (
    integrate_gyro,
    quat_xyzw,
    rotation_from_quat_xyzw,
    triad_rotation,
)
from wblc_hil.services.util.geometry import cross3

_FUTURE_TOLERANCE_S = 1e-6  # a capture stamp this far after the tick is refused

P, V = 0, 1  # state rows; feet follow at 2 + side index
_I3 = np.eye(3)


def _finite(a: np.ndarray) -> bool:
    """All entries finite (a NaN or inf anywhere makes the sum non-finite); ~0.2 us."""
    return math.isfinite(sum(a.ravel().tolist()))


def _within(a: np.ndarray, bound: float) -> bool:
    """Every entry in [-bound, bound] (a plain loop: cheaper than numpy for 3 values)."""
    return all(-bound <= x <= bound for x in a.ravel().tolist())


@dataclass(frozen=True)
class MocapFrame:
    """One MoCap frame: world LED positions (n_leds, 3) and which LEDs were seen.

    An occluded LED's position is meaningless (zero, stale or NaN) and is never used.
    """

    t: float
    positions: np.ndarray
    visible: np.ndarray


@dataclass(slots=True)
class BaseState:
    """Estimated base state at time t (world frame unless stated)."""

    t: float
    position: np.ndarray  # (3,) base origin
    velocity: np.ndarray  # (3,) world
    quat_xyzw: np.ndarray  # (4,) base orientation
    rotation: np.ndarray  # (3, 3) base -> world
    angular_velocity: np.ndarray  # (3,) in the BASE frame (gyro)
    covariance_axis: np.ndarray  # (2, 2) of [p, v] along each world axis (all three equal)
    contacts: tuple[bool, ...]  # per side, cfg.sides order
    stance_foot: str | None  # side in contact longest; None if no contact
    foot_positions: np.ndarray  # (n_sides, 3) estimated contact points (valid in stance)
    base_point_position: np.ndarray  # (3,) paper 6.3's CoM stand-in
    base_point_velocity: np.ndarray  # (3,)
    mocap_leds_used: int = 0  # LEDs of the latest MoCap frame used (0: none within max_age_s)
    mocap_t: float = -math.inf  # time of the latest frame with at least one LED used

    @property
    def covariance(self) -> np.ndarray:
        """(6, 6) covariance of [position; velocity] (axes independent, equal per axis)."""
        return (self.covariance_axis[:, None, :, None] * _I3[None, :, None, :]).reshape(6, 6)

    @property
    def angular_velocity_world(self) -> np.ndarray:
        return self.rotation @ self.angular_velocity


def _small_inv(S: np.ndarray) -> np.ndarray:
    """Inverse of the innovation covariance: closed form for 1x1 and 2x2 (the stance-only
    ticks; np.linalg.inv costs ~7 us there, this ~1 us), numpy beyond."""
    n = S.shape[0]
    if n == 1:
        return 1.0 / S
    if n == 2:
        (a, b), (c, d) = S.tolist()
        det = a * d - b * c
        return np.array(((d / det, -b / det), (-c / det, a / det)))
    return np.linalg.inv(S)


def _vec(name: str, x, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    return a


def _lever_arm_free(f, w, w_prev, dt: float, r: tuple[float, float, float]) -> np.ndarray:
    """Specific force at the base origin from the IMU's at r (base frame):
    f - alpha x r - w x (w x r), with alpha = (w - w_prev) / dt. Scalar code: ~10x faster
    than numpy on 3-vectors."""
    fx, fy, fz = f.tolist()
    wx, wy, wz = w.tolist()
    px, py, pz = w_prev.tolist()
    rx, ry, rz = r
    ax, ay, az = (wx - px) / dt, (wy - py) / dt, (wz - pz) / dt
    wr = wx * rx + wy * ry + wz * rz
    ww = wx * wx + wy * wy + wz * wz
    return np.array(
        (
            fx - (ay * rz - az * ry) - (wx * wr - rx * ww),
            fy - (az * rx - ax * rz) - (wy * wr - ry * ww),
            fz - (ax * ry - ay * rx) - (wz * wr - rz * ww),
        )
    )


class BaseEstimator:
    """Kalman filter on base position/velocity with stance-foot states (module docstring)."""

    def __init__(
        self,
        cfg: RobotConfig,
        params: Estimator | None = None,
        *,
        gravity: np.ndarray | None = None,
    ):
        if params is None:
            params = cfg.estimator
        self.cfg, self.params = cfg, params
        self.sides = tuple(cfg.sides)
        self.n_feet = len(self.sides)
        base = cfg.body.base
        self.leds = np.array(base.mocap_leds, dtype=float)
        self.imu_pos = np.array(base.imu_pos, dtype=float)
        self._imu_pos_t = tuple(float(c) for c in base.imu_pos)
        self.base_point = np.array(base.base_point, dtype=float)
        # pinocchio's standard gravity, the same the control model uses; no number here.
        self.gravity = pin.Model().gravity.linear.copy() if gravity is None else gravity
        sm = cfg.sensors.mocap
        self.mocap_var = (params.mocap.position_noise or sm.position_noise) ** 2
        self.mocap_period = 1.0 / sm.rate_hz
        self.max_frame_age = params.mocap.max_age_s
        self.leg_var = params.leg.position_noise**2
        self.q_accel = params.accel_noise_density**2
        self.q_slip = params.leg.foot_slip_noise**2
        self.rejected: Counter[str] = Counter()
        self.n = 2 + self.n_feet
        self.kf = KalmanFilter(dim_x=self.n, dim_z=1, dim_u=1)
        self.kf.inv = _small_inv  # filterpy's documented hook for the inverse
        self._dt_cached = -1.0
        # Constant measurement rows (per axis; see the module docstring).
        self._H_foot = []
        for i in range(self.n_feet):
            h = np.zeros((1, self.n))
            h[0, P], h[0, 2 + i] = -1.0, 1.0
            self._H_foot.append(h)
        self._H_led = np.zeros((len(self.leds), self.n))
        self._H_led[:, P] = 1.0
        self._rows_cache: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        self._leds_centered = self.leds - self.leds.mean(axis=0)
        self._orient_period = 1.0 / params.mocap.orientation_rate_hz
        self.initialized = False

    # ---- initialisation -------------------------------------------------------------
    def initialize(
        self,
        t: float,
        position: np.ndarray,
        orientation_xyzw: np.ndarray,
        velocity: np.ndarray | None = None,
    ) -> None:
        """Start the filter at a known pose (else the first full MoCap frame starts it)."""
        R = rotation_from_quat_xyzw(orientation_xyzw)
        p = _vec("position", position, (3,))
        v = np.zeros(3) if velocity is None else _vec("velocity", velocity, (3,))
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            raise ValueError("initialize: position and velocity must be finite")
        self._start(t, p, R, v, n_orientation_frames=10**9)  # trusted: constant gain only

    def _start(self, t: float, p: np.ndarray, R: np.ndarray, v: np.ndarray, n_orientation_frames):
        x = np.zeros((self.n, 3))
        x[P], x[V] = p, v
        self.kf.x = x
        Pm = np.zeros((self.n, self.n))
        Pm[P, P] = self.params.initial_position_std**2
        Pm[V, V] = self.params.initial_velocity_std**2
        for i in range(self.n_feet):  # unknown until touchdown clones them
            Pm[2 + i, 2 + i] = 1.0
        self.kf.P = Pm
        self.R = R
        self.t = t
        self._ticked = False
        self._omega_prev: np.ndarray | None = None
        self._acc_prev: np.ndarray | None = None
        self._omega = np.zeros(3)
        self._accel_body = -R.T @ self.gravity  # at rest until the first valid sample
        self._n_orient = n_orientation_frames
        self._frame_t = -np.inf
        self._leds_used = 0
        self._mocap_t = t  # the start counts as a fix (MoCap or a trusted pose)
        self._held_leds = np.full((len(self.leds), 3), np.nan)
        self._in_contact = [False] * self.n_feet
        self._needs_clone = [False] * self.n_feet
        self._cloned = [False] * self.n_feet
        self._touchdown_t = [math.inf] * self.n_feet
        self._orient_t = -math.inf
        self._win = np.zeros((len(self.leds), 3))
        self._n_win = 0
        self.initialized = True

    def _try_start_from_mocap(self, t: float, frame: MocapFrame) -> bool:
        ok = frame.visible & np.all(np.isfinite(frame.positions), axis=1)
        if np.count_nonzero(ok) < 3:
            return False
        try:
            R = triad_rotation(self.leds[ok], frame.positions[ok])
        except ValueError:  # the visible LEDs read collinear (a bad frame): wait for another
            self.rejected["mocap_triad"] += 1
            return False
        p = np.mean(frame.positions[ok] - self.leds[ok] @ R.T, axis=0)
        self._start(t, p, R, np.zeros(3), n_orientation_frames=1)
        self._frame_t = frame.t
        self._held_leds[ok] = frame.positions[ok]
        self._leds_used = int(np.count_nonzero(ok))
        return True

    # ---- one control tick -------------------------------------------------------------
    def update(
        self,
        t: float,
        gyro: np.ndarray | None,
        accel: np.ndarray | None,
        contacts,
        foot_in_base: np.ndarray,
        mocap: MocapFrame | None = None,
    ) -> BaseState | None:
        """Advance to time t with this tick's IMU sample (gyro rad/s and specific force m/s^2,
        both in the base frame, the IMU at cfg.body.base.imu_pos), contact states and foot
        contact points in the base frame (cfg.sides order, from the leg kinematics), plus a
        MoCap frame if one arrived. `gyro`/`accel` None: no IMU sample this tick (the last valid
        one is held, not counted). A NaN row of `foot_in_base` is no kinematic measurement.
        Returns None until the filter has started."""
        imu_missing = gyro is None or accel is None
        if not imu_missing:
            gyro = _vec("gyro", gyro, (3,))
            accel = _vec("accel", accel, (3,))
        c = np.asarray(contacts)
        if c.shape != (self.n_feet,):
            raise ValueError(f"contacts: expected shape ({self.n_feet},), got {c.shape}")
        contacts = [bool(x) for x in c.tolist()]
        foot_in_base = _vec("foot_in_base", foot_in_base, (self.n_feet, 3))
        if mocap is not None:
            pos = _vec("mocap.positions", mocap.positions, self.leds.shape)
            vis = np.asarray(mocap.visible, dtype=bool)
            if vis.shape != (len(self.leds),):
                raise ValueError(
                    f"mocap.visible: expected shape ({len(self.leds)},), got {vis.shape}"
                )
            if pos is not mocap.positions or vis is not mocap.visible:
                mocap = MocapFrame(t=float(mocap.t), positions=pos, visible=vis)
        t = float(t)
        if not math.isfinite(t):
            self.rejected["time"] += 1
            return None
        if not self.initialized:
            if mocap is None or not self._try_start_from_mocap(t, mocap):
                self.rejected["not_started"] += 1
                return None
            mocap = None  # this frame started the filter

        dt = t - self.t
        if dt < 0 or (dt == 0 and self._ticked):
            self.rejected["time"] += 1  # out of order: never integrate backwards
            return self.state()
        if dt > self.params.max_gap_s:
            self.rejected["time_gap"] += 1  # still propagated; the covariance grows

        if imu_missing:
            pass  # no sample: hold the last valid one
        elif not (_finite(gyro) and _finite(accel)):
            self.rejected["imu_nan"] += 1  # hold the last valid sample
        elif not (
            _within(gyro, self.params.gyro_range_rad_s)
            and _within(accel, self.params.accel_range_m_s2)
        ):
            self.rejected["imu_range"] += 1  # finite but impossible: a corrupt sample, held
        else:
            self._omega, self._accel_body = gyro, accel

        if dt > 0:
            self._propagate(dt)
        self.t = t
        self._ticked = True
        self._contacts(t, contacts, foot_in_base)
        self._correct(t, contacts, foot_in_base, mocap)
        return self.state()

    def _propagate(self, dt: float) -> None:
        omega = self._omega
        w_prev = omega if self._omega_prev is None else self._omega_prev
        self.R = integrate_gyro(self.R, 0.5 * (w_prev + omega), dt)  # midpoint rate
        f_base = _lever_arm_free(self._accel_body, omega, w_prev, dt, self._imu_pos_t)
        acc = self.R @ f_base + self.gravity
        a_prev = acc if self._acc_prev is None else self._acc_prev
        self._omega_prev, self._acc_prev = omega, acc
        if abs(dt - self._dt_cached) > 1e-9 * dt:  # tick jitter below 1 ns: same model
            self._set_model(dt)
        self.kf.predict(u=(0.5 * (a_prev + acc))[None, :])  # trapezoid on the input

    def _set_model(self, dt: float) -> None:
        """Discrete constant-acceleration model with white acceleration noise."""
        n = self.n
        F = np.eye(n)
        F[P, V] = dt
        B = np.zeros((n, 1))
        B[P, 0], B[V, 0] = 0.5 * dt * dt, dt
        Q = np.zeros((n, n))
        qa = self.q_accel
        Q[P, P], Q[P, V], Q[V, V] = qa * dt**3 / 3, qa * dt**2 / 2, qa * dt
        Q[V, P] = Q[P, V]
        for i in range(self.n_feet):
            Q[2 + i, 2 + i] = self.q_slip * dt
        self.kf.F, self.kf.B, self.kf.Q = F, B, Q
        self._dt_cached = dt

    def _contacts(self, t: float, contacts: list[bool], foot_in_base: np.ndarray) -> None:
        """Touchdown: clone the foot state from the base state and the kinematics."""
        self._cloned = [False] * self.n_feet
        for i, c in enumerate(contacts):
            if c and not self._in_contact[i]:
                self._needs_clone[i] = True
                self._touchdown_t[i] = t
            elif not c:
                self._needs_clone[i] = False
                self._touchdown_t[i] = math.inf
            self._in_contact[i] = c
            if not self._needs_clone[i]:
                continue
            fb = foot_in_base[i]
            if not _finite(fb):
                self.rejected["kinematics_nan"] += 1  # clone when the kinematics is valid
                continue
            k = 2 + i
            x, Pm = self.kf.x, self.kf.P
            x[k] = x[P] + self.R @ fb
            Pm[k, :] = Pm[P, :]
            Pm[:, k] = Pm[:, P]
            Pm[k, k] = Pm[P, P] + self.leg_var
            self._needs_clone[i] = False
            self._cloned[i] = True

    def _correct(self, t, contacts: list[bool], foot_in_base, mocap: MocapFrame | None) -> None:
        feet = []
        for i, c in enumerate(contacts):
            if not c or self._cloned[i] or self._needs_clone[i]:
                continue  # a foot is not measured on the tick it was cloned (same data)
            if not _finite(foot_in_base[i]):
                self.rejected["kinematics_nan"] += 1
                continue
            feet.append(i)
        z = [foot_in_base[feet] @ self.R.T] if feet else []
        n_fresh = n_held = 0
        if mocap is not None:
            n_fresh, n_held = self._mocap_rows(t, mocap, z)
        if z:
            H, R = self._rows(tuple(feet), n_fresh, n_held)
            self.kf.update(z[0] if len(z) == 1 else np.concatenate(z), R=R, H=H)

    def _rows(self, feet: tuple[int, ...], n_fresh: int, n_held: int):
        """(H, R) of a tick's measurements: stance feet, fresh LEDs, held LEDs (cached)."""
        key = (feet, n_fresh, n_held)
        hr = self._rows_cache.get(key)
        if hr is None:
            H = np.vstack([self._H_foot[i] for i in feet] + [self._H_led[: n_fresh + n_held]])
            var = [self.leg_var] * len(feet) + [self.mocap_var] * n_fresh
            var += [self.mocap_var * self.params.mocap.occluded_variance_scale] * n_held
            hr = self._rows_cache[key] = (H, np.diag(var))
        return hr

    def _mocap_rows(self, t: float, frame: MocapFrame, z: list) -> tuple[int, int]:
        """Append this frame's LED rows to z; return (fresh, held) row counts."""
        age = t - frame.t
        if math.isfinite(frame.t) and age < -_FUTURE_TOLERANCE_S:
            # captured after now: a bad stamp. Taken, it would make every real frame stale
            # and the MoCap gap negative (never tripping max_mocap_gap_s)
            self.rejected["mocap_future"] += 1
            return 0, 0
        if not math.isfinite(frame.t) or frame.t <= self._frame_t or age > self.max_frame_age:
            self.rejected["mocap_stale"] += 1
            return 0, 0
        self._frame_t = frame.t
        visible = np.asarray(frame.visible, dtype=bool)
        pos = frame.positions
        ok = visible & np.isfinite(pos).all(axis=1)
        n_ok = int(ok.sum())
        n_bad = int(visible.sum()) - n_ok
        self._leds_used = n_ok
        if n_ok:
            self._mocap_t = frame.t
        if n_bad:
            self.rejected["mocap_nan"] += n_bad  # a visible LED that reads NaN/inf
        all_ok = n_ok == len(self.leds)
        if n_ok >= 3:
            self._orientation_from_triad(frame.t, pos if all_ok else pos[ok], ok, all_ok)
        if all_ok:
            self._held_leds[:] = pos
            z.append(pos - self.leds @ self.R.T)
            return n_ok, 0
        if n_ok:
            self._held_leds[ok] = pos[ok]
            z.append(pos[ok] - self.leds[ok] @ self.R.T)
        n_held = 0
        if self.params.mocap.occlusion == "inflate":
            # The authors' trick: an occluded LED's last valid position, variance x 1e5.
            held = ~visible & np.isfinite(self._held_leds).all(axis=1)
            n_held = int(held.sum())
            if n_held:
                z.append(self._held_leds[held] - self.leds[held] @ self.R.T)
        return n_ok, n_held

    def _orientation_from_triad(self, tf: float, world: np.ndarray, ok, all_ok: bool) -> None:
        """Complementary correction toward the LED-triad orientation.

        Every full frame adds its LEDs, seen in the estimated base frame and centred, to a
        window; at `orientation_rate_hz` the window mean is fitted to the body LED positions
        (Kabsch: the orientation error M = R_est^T R_true) and R moves toward R M with the
        gain of a running mean over the first frames, then of the time constant
        `orientation_time_constant_s`. Averaging every frame but fitting at 50 Hz keeps the
        500 Hz frames cheap without throwing their information away.
        """
        tau = self.params.mocap.orientation_time_constant_s
        if (tau == 0 and self._n_orient >= 1) or not all_ok:
            return  # tau 0: gyro only after the first frame; partial frames: too few LEDs
        y = world @ self.R
        self._win += y - y.mean(axis=0)
        self._n_win += 1
        total = self._n_orient + self._n_win
        mean_phase = tau > 0 and total < tau / self.mocap_period
        if not mean_phase and tf - self._orient_t < self._orient_period:
            return
        try:
            M = triad_rotation(self._leds_centered, self._win / self._n_win, body_centered=True)
        except ValueError:
            self.rejected["mocap_triad"] += 1
            return
        gain = self._n_win / total
        if tau > 0:
            gain = max(gain, min(1.0, self._n_win * self.mocap_period / tau))
        self.R = self.R @ pin.exp3(gain * pin.log3(M))
        self._n_orient = total
        self._win[:] = 0.0
        self._n_win = 0
        self._orient_t = tf

    # ---- output -------------------------------------------------------------------------
    def state(self) -> BaseState:
        x, Pm, R = self.kf.x, self.kf.P, self.R
        p, v = x[P].copy(), x[V].copy()
        w_world = R @ self._omega
        r_bp = R @ self.base_point
        contacts = tuple(self._in_contact)
        td = self._touchdown_t
        first = min(range(self.n_feet), key=td.__getitem__)
        stance = self.sides[first] if math.isfinite(td[first]) else None
        fresh_frame = self.t - self._frame_t <= self.params.mocap.max_age_s
        return BaseState(
            t=self.t,
            position=p,
            velocity=v,
            quat_xyzw=quat_xyzw(R),
            rotation=R.copy(),
            angular_velocity=self._omega.copy(),
            covariance_axis=Pm[:2, :2].copy(),
            contacts=contacts,
            stance_foot=stance,
            foot_positions=x[2:].copy(),
            base_point_position=p + r_bp,
            base_point_velocity=v + cross3(w_world, r_bp),
            mocap_leds_used=self._leds_used if fresh_frame else 0,
            mocap_t=self._mocap_t,
        )
