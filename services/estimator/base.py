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

Why one filter for three axes: the axes share F, B, Q, H and R (isotropic sensor noise,
world-frame input, LED occlusion and contacts are per LED/foot, not per axis), so the three
per-axis filters have identical covariances and gains. One filter whose state is a (4, 3)
matrix (one column per axis) runs all three for the price of one. Its predict and update are
hand-written for this structure on Python floats (services.estimator.kalman; the tests check
them against filterpy's KalmanFilter on the stacked 12-state model): the LEDs of a frame all
measure p, so they enter as one measurement, their inverse-variance weighted mean with
variance 1 / sum(1 / r_i), the exact equivalent of stacking them.

The orientation comes from integrating the gyro (tactical grade, paper Fig. 2a), initialised
from the LED triad (or given) and pulled slowly toward the triad (complementary filter).
Bad input never reaches the filter: NaN samples and stale frames are rejected and counted
in `rejected`; wrong shapes raise ValueError naming the input.

The tick's math is on Python floats (services.estimator.scalar: rotations as row-major
9-tuples); numpy arrays are made only for the returned BaseState.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.config.estimator import Estimator
from wblc_hil.services.estimator import kalman
from wblc_hil.services.estimator.orientation import rotation_from_quat_xyzw, triad_rotation
from wblc_hil.services.estimator.scalar import (
    all_finite,
    exp3,
    mat_mul,
    mat_t_vec,
    mat_vec,
    quat_xyzw,
)

_FUTURE_TOLERANCE_S = 1e-6  # a capture stamp this far after the tick is refused

P, V = 0, 1  # state rows; feet follow at 2 + side index
_I3 = np.eye(3)


def _within(values, bound: float) -> bool:
    """Every entry in [-bound, bound] (a plain loop: cheaper than numpy for 3 values)."""
    return all(-bound <= x <= bound for x in values)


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


def _vec(name: str, x, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    return a


def _lever_arm_free(f, w, w_prev, dt: float, r) -> tuple[float, float, float]:
    """Specific force at the base origin from the IMU's at r (base frame):
    f - alpha x r - w x (w x r), with alpha = (w - w_prev) / dt."""
    fx, fy, fz = f
    wx, wy, wz = w
    px, py, pz = w_prev
    rx, ry, rz = r
    ax, ay, az = (wx - px) / dt, (wy - py) / dt, (wz - pz) / dt
    wr = wx * rx + wy * ry + wz * rz
    ww = wx * wx + wy * wy + wz * wz
    return (
        fx - (ay * rz - az * ry) - (wx * wr - rx * ww),
        fy - (az * rx - ax * rz) - (wy * wr - ry * ww),
        fz - (ax * ry - ay * rx) - (wz * wr - rz * ww),
    )


def _r9(R: np.ndarray) -> tuple[float, ...]:
    return tuple(np.asarray(R, dtype=float).ravel().tolist())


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
        self.n_leds = len(self.leds)
        self._leds_t = [tuple(b) for b in self.leds.tolist()]
        self.imu_pos = np.array(base.imu_pos, dtype=float)
        self._imu_pos_t = tuple(float(c) for c in base.imu_pos)
        self.base_point = np.array(base.base_point, dtype=float)
        self._bp_t = tuple(self.base_point.tolist())
        # pinocchio's standard gravity, the same the control model uses; no number here.
        self.gravity = pin.Model().gravity.linear.copy() if gravity is None else gravity
        self._g = tuple(np.asarray(self.gravity, dtype=float).tolist())
        sm = cfg.sensors.mocap
        self.mocap_var = (params.mocap.position_noise or sm.position_noise) ** 2
        self.held_var = self.mocap_var * params.mocap.occluded_variance_scale
        self.mocap_period = 1.0 / sm.rate_hz
        self.max_frame_age = params.mocap.max_age_s
        self._inflate = params.mocap.occlusion == "inflate"
        self.leg_var = params.leg.position_noise**2
        self.q_accel = params.accel_noise_density**2
        self.q_slip = params.leg.foot_slip_noise**2
        self.rejected: Counter[str] = Counter()
        self.n = 2 + self.n_feet
        self._dt_cached = -1.0
        self._model: tuple[float, ...] = ()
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
        # trusted: constant gain only
        self._start(t, p.tolist(), _r9(R), v.tolist(), n_orientation_frames=10**9)

    def _start(self, t: float, p, R9, v, n_orientation_frames):
        n = self.n
        self._x = [list(p), list(v)] + [[0.0, 0.0, 0.0] for _ in range(self.n_feet)]
        Pm = [[0.0] * n for _ in range(n)]
        Pm[P][P] = self.params.initial_position_std**2
        Pm[V][V] = self.params.initial_velocity_std**2
        for i in range(self.n_feet):  # unknown until touchdown clones them
            Pm[2 + i][2 + i] = 1.0
        self._P = Pm
        self._R = R9
        self.t = t
        self._ticked = False
        self._omega_prev: tuple | None = None
        self._acc_prev: tuple | None = None
        self._omega = (0.0, 0.0, 0.0)
        g = self._g
        self._accel_body = mat_t_vec(R9, (-g[0], -g[1], -g[2]))  # at rest until a sample
        self._n_orient = n_orientation_frames
        self._frame_t = -np.inf
        self._leds_used = 0
        self._mocap_t = t  # the start counts as a fix (MoCap or a trusted pose)
        self._held_leds: list[tuple | None] = [None] * self.n_leds
        self._in_contact = [False] * self.n_feet
        self._needs_clone = [False] * self.n_feet
        self._cloned = [False] * self.n_feet
        self._touchdown_t = [math.inf] * self.n_feet
        self._orient_t = -math.inf
        self._win = [[0.0, 0.0, 0.0] for _ in range(self.n_leds)]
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
        self._start(t, p.tolist(), _r9(R), [0.0, 0.0, 0.0], n_orientation_frames=1)
        self._frame_t = frame.t
        for i in np.flatnonzero(ok).tolist():
            self._held_leds[i] = tuple(frame.positions[i].tolist())
        self._leds_used = int(np.count_nonzero(ok))
        return True

    # ---- the filter's state, as arrays (tests, diagnostics) -------------------------------
    @property
    def R(self) -> np.ndarray:
        """Current base -> world rotation (3, 3)."""
        return np.array(self._R).reshape(3, 3)

    @property
    def state_mean(self) -> np.ndarray:
        """Filter mean (n, 3): rows p, v, feet; one column per world axis."""
        return np.array(self._x)

    @property
    def state_covariance(self) -> np.ndarray:
        """Filter covariance (n, n), the same along every world axis."""
        return np.array(self._P)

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
        if gyro is not None and accel is not None:
            gyro = tuple(_vec("gyro", gyro, (3,)).tolist())
            accel = tuple(_vec("accel", accel, (3,)).tolist())
        else:
            gyro = accel = None
        c = np.asarray(contacts)
        if c.shape != (self.n_feet,):
            raise ValueError(f"contacts: expected shape ({self.n_feet},), got {c.shape}")
        feet = _vec("foot_in_base", foot_in_base, (self.n_feet, 3)).tolist()
        return self._step(t, gyro, accel, [bool(x) for x in c.tolist()], feet, mocap)

    def _mocap_lists(self, mocap: MocapFrame) -> tuple[float, list, list]:
        """A frame's (t, positions, visible) as lists, shapes checked."""
        pos = _vec("mocap.positions", mocap.positions, self.leds.shape)
        vis = np.asarray(mocap.visible, dtype=bool)
        if vis.shape != (self.n_leds,):
            raise ValueError(f"mocap.visible: expected shape ({self.n_leds},), got {vis.shape}")
        return float(mocap.t), pos.tolist(), vis.tolist()

    def _step(self, t, gyro, accel, contacts: list, feet: list, mocap) -> BaseState | None:
        """`update` on checked inputs: gyro/accel 3-tuples of floats or None, contacts a list
        of bools, feet a list of [x, y, z] per side (base frame)."""
        frame = None if mocap is None else self._mocap_lists(mocap)
        t = float(t)
        if not math.isfinite(t):
            self.rejected["time"] += 1
            return None
        if not self.initialized:
            if frame is None or not self._try_start_from_mocap(
                t, MocapFrame(frame[0], np.array(frame[1]), np.array(frame[2], dtype=bool))
            ):
                self.rejected["not_started"] += 1
                return None
            frame = None  # this frame started the filter

        dt = t - self.t
        if dt < 0 or (dt == 0 and self._ticked):
            self.rejected["time"] += 1  # out of order: never integrate backwards
            return self.state()
        if dt > self.params.max_gap_s:
            self.rejected["time_gap"] += 1  # still propagated; the covariance grows

        if gyro is None:
            pass  # no sample: hold the last valid one
        elif not (all_finite(gyro) and all_finite(accel)):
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
        self._contacts(t, contacts, feet)
        self._correct(t, contacts, feet, frame)
        return self.state()

    def _propagate(self, dt: float) -> None:
        omega = self._omega
        w_prev = omega if self._omega_prev is None else self._omega_prev
        h = 0.5 * dt  # midpoint rate over the step
        wx, wy, wz = (h * (a + b) for a, b in zip(w_prev, omega, strict=True))
        R = self._R = mat_mul(self._R, exp3(wx, wy, wz))
        f_base = _lever_arm_free(self._accel_body, omega, w_prev, dt, self._imu_pos_t)
        fx, fy, fz = mat_vec(R, f_base)
        g = self._g
        acc = (fx + g[0], fy + g[1], fz + g[2])
        a_prev = acc if self._acc_prev is None else self._acc_prev
        self._omega_prev, self._acc_prev = omega, acc
        if abs(dt - self._dt_cached) > 1e-9 * dt:  # tick jitter below 1 ns: same model
            self._model = kalman.model(dt, self.q_accel, self.q_slip)
            self._dt_cached = dt
        u = (0.5 * (a_prev[0] + acc[0]), 0.5 * (a_prev[1] + acc[1]), 0.5 * (a_prev[2] + acc[2]))
        self._predict(u)

    def _predict(self, u) -> None:
        """The filter's predict with the trapezoid input u (world acceleration)."""
        kalman.predict(self._x, self._P, self._model, u)

    def _contacts(self, t: float, contacts: list[bool], feet: list) -> None:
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
            fb = feet[i]
            if not all_finite(fb):
                self.rejected["kinematics_nan"] += 1  # clone when the kinematics is valid
                continue
            kalman.clone(self._x, self._P, 2 + i, P, mat_vec(self._R, fb), self.leg_var)
            self._needs_clone[i] = False
            self._cloned[i] = True

    def _correct(self, t, contacts: list[bool], feet: list, frame) -> None:
        """This tick's measurements: the stance feet (in the world with the orientation before
        this frame's triad correction, as they were taken), then the frame's LEDs."""
        rows = []  # (state a, state b, z, variance)
        for i, c in enumerate(contacts):
            if not c or self._cloned[i] or self._needs_clone[i]:
                continue  # a foot is not measured on the tick it was cloned (same data)
            fb = feet[i]
            if not all_finite(fb):
                self.rejected["kinematics_nan"] += 1
                continue
            rows.append((2 + i, P, mat_vec(self._R, fb), self.leg_var))
        if frame is not None:
            led = self._mocap_rows(t, frame)
            if led is not None:
                rows.append((P, -1, *led))
        self._update(rows)

    def _update(self, rows: list) -> None:
        """The filter's update: independent measurements fused one after another (exact)."""
        kalman.update_rows(self._x, self._P, rows)

    def _mocap_rows(self, t: float, frame) -> tuple | None:
        """This frame's LEDs as one measurement of p, (z, variance): the inverse-variance
        weighted mean of the LEDs' p_led - R b_led (module docstring); None if none is usable."""
        tf, pos, vis = frame
        age = t - tf
        if math.isfinite(tf) and age < -_FUTURE_TOLERANCE_S:
            # captured after now: a bad stamp. Taken, it would make every real frame stale
            # and the MoCap gap negative (never tripping max_mocap_gap_s)
            self.rejected["mocap_future"] += 1
            return None
        if not math.isfinite(tf) or tf <= self._frame_t or age > self.max_frame_age:
            self.rejected["mocap_stale"] += 1
            return None
        self._frame_t = tf
        ok = [v and all_finite(p) for p, v in zip(pos, vis, strict=True)]
        n_ok = sum(ok)
        n_bad = sum(vis) - n_ok
        self._leds_used = n_ok
        if n_ok:
            self._mocap_t = tf
        if n_bad:
            self.rejected["mocap_nan"] += n_bad  # a visible LED that reads NaN/inf
        all_ok = n_ok == self.n_leds
        if n_ok >= 3:
            self._orientation_from_triad(tf, pos, all_ok)
        held = self._held_leds
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = self._R  # after this frame's triad correction
        sx = sy = sz = sw = 0.0
        for i, (bx, by, bz) in enumerate(self._leds_t):
            if ok[i]:
                pi = held[i] = pos[i]
                w = 1.0
            elif self._inflate and not vis[i] and held[i] is not None:
                # The authors' trick: an occluded LED's last valid position, variance x 1e5.
                pi = held[i]
                w = self.mocap_var / self.held_var
            else:
                continue
            sx += w * (pi[0] - (r0 * bx + r1 * by + r2 * bz))
            sy += w * (pi[1] - (r3 * bx + r4 * by + r5 * bz))
            sz += w * (pi[2] - (r6 * bx + r7 * by + r8 * bz))
            sw += w
        if not sw:
            return None
        # weights relative to a fresh LED's: z = sum w_i z_i / sum w_i, r = r_fresh / sum w_i
        return (sx / sw, sy / sw, sz / sw), self.mocap_var / sw

    def _orientation_from_triad(self, tf: float, world: list, all_ok: bool) -> None:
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
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = R = self._R
        y = [
            (r0 * a + r3 * b + r6 * c, r1 * a + r4 * b + r7 * c, r2 * a + r5 * b + r8 * c)
            for a, b, c in world
        ]  # the LEDs in the estimated base frame: world @ R
        n = len(y)
        mx = sum(c[0] for c in y) / n
        my = sum(c[1] for c in y) / n
        mz = sum(c[2] for c in y) / n
        for acc, (a, b, c) in zip(self._win, y, strict=True):
            acc[0] += a - mx
            acc[1] += b - my
            acc[2] += c - mz
        self._n_win += 1
        total = self._n_orient + self._n_win
        mean_phase = tau > 0 and total < tau / self.mocap_period
        if not mean_phase and tf - self._orient_t < self._orient_period:
            return
        win = np.array(self._win) / self._n_win
        try:
            M = triad_rotation(self._leds_centered, win, body_centered=True)
        except ValueError:
            self.rejected["mocap_triad"] += 1
            return
        gain = self._n_win / total
        if tau > 0:
            gain = max(gain, min(1.0, self._n_win * self.mocap_period / tau))
        self._R = _r9(np.array(R).reshape(3, 3) @ pin.exp3(gain * pin.log3(M)))
        self._n_orient = total
        for acc in self._win:
            acc[0] = acc[1] = acc[2] = 0.0
        self._n_win = 0
        self._orient_t = tf

    # ---- output -------------------------------------------------------------------------
    def state(self) -> BaseState:
        """The estimate as arrays. One array holds every field (each a view of its own slice):
        one numpy call instead of nine. `self._out` keeps (p, v, quat, R, omega) as floats for
        the pipeline's (q, v)."""
        x, Pm, R = self._x, self._P, self._R
        p, v = x[P], x[V]
        w = self._omega
        wx, wy, wz = mat_vec(R, w)
        rx, ry, rz = mat_vec(R, self._bp_t)
        q = quat_xyzw(R)
        self._out = (p, v, q, R, w)
        td = self._touchdown_t
        first = min(range(self.n_feet), key=td.__getitem__)
        stance = self.sides[first] if math.isfinite(td[first]) else None
        fresh_frame = self.t - self._frame_t <= self.params.mocap.max_age_s
        P0, P1 = Pm[P], Pm[V]
        vals = [
            *p, *v, *q, *R, *w, P0[P], P0[V], P1[P], P1[V],
            p[0] + rx, p[1] + ry, p[2] + rz,
            v[0] + (wy * rz - wz * ry), v[1] + (wz * rx - wx * rz), v[2] + (wx * ry - wy * rx),
        ]  # fmt: skip
        for f in x[2:]:
            vals += f
        a = np.array(vals)
        return BaseState(
            t=self.t,
            position=a[0:3],
            velocity=a[3:6],
            quat_xyzw=a[6:10],
            rotation=a[10:19].reshape(3, 3),
            angular_velocity=a[19:22],
            covariance_axis=a[22:26].reshape(2, 2),
            contacts=tuple(self._in_contact),
            stance_foot=stance,
            foot_positions=a[32:].reshape(self.n_feet, 3),
            base_point_position=a[26:29],
            base_point_velocity=a[29:32],
            mocap_leds_used=self._leds_used if fresh_frame else 0,
            mocap_t=self._mocap_t,
        )
