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
in `rejected`; wrong shapes raise ValueError naming the input. A finite outlier (an LED
swapped or reflected, a foot's kinematics off) is refused by the innovation gate, which also
recovers a filter that has drifted (services.estimator.gate; counted in `rejected` and
`recovered`).

The tick's math is on Python floats (services.estimator.scalar: rotations as row-major
9-tuples); numpy arrays are made only for the returned BaseState.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pinocchio as pin

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.config.estimator import Estimator
from wblc_hil.services.estimator import kalman
from wblc_hil.services.estimator.gate import Gate
from wblc_hil.services.estimator.orientation import (
    TriadCorrection,
    rotation_from_quat_xyzw,
    triad_rotation,
)
from wblc_hil.services.estimator.scalar import (
    all_finite,
    exp3,
    led_minus_body,
    lever_arm_free,
    mat_mul,
    mat_t_vec,
    mat_vec,
    quat_xyzw,
    rot9,
    within,
)
from wblc_hil.services.estimator.state import BaseState, MocapFrame, StateValues

_FUTURE_TOLERANCE_S = 1e-6  # a capture stamp this far after the tick is refused
_RESET = object()  # _mocap_rows: this frame reset the base (the gate's recovery)

P, V = 0, 1  # state rows; feet follow at 2 + side index
__all__ = ["BaseEstimator", "BaseState", "MocapFrame"]


def _vec(name: str, x, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    return a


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
        self._b2 = [bx * bx + by * by + bz * bz for bx, by, bz in self._leds_t]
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
        # the innovation gate and its recovery (services.estimator.gate); None: no gate
        g = params.gate
        self.gate = Gate(g, self.n_feet, self.leds, self.mocap_var) if g.enabled else None
        self.recovered: Counter[str] = Counter()  # resets by the gate's recovery, by kind
        self.n = 2 + self.n_feet
        self._dt_cached = -1.0
        self._model: tuple[float, ...] = ()
        self._triad = TriadCorrection(
            self.leds,
            params.mocap.orientation_time_constant_s,
            params.mocap.orientation_rate_hz,
            self.mocap_period,
            self.mocap_var,
        )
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
        self._start(t, p.tolist(), rot9(R), v.tolist(), n_orientation_frames=10**9)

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
        self._quat_of: tuple | None = None  # the rotation `orientation` last converted
        self.t = t
        self._ticked = False
        self._omega_prev: tuple | None = None
        self._acc_prev: tuple | None = None
        self._omega = (0.0, 0.0, 0.0)
        g = self._g
        self._accel_body = mat_t_vec(R9, (-g[0], -g[1], -g[2]))  # at rest until a sample
        self._triad.start(n_orientation_frames)
        self._frame_t = -np.inf
        self._leds_used = 0
        self._mocap_t = t  # the start counts as a fix (MoCap or a trusted pose)
        self._held_leds: list[tuple | None] = [None] * self.n_leds
        self._in_contact = [False] * self.n_feet
        self._needs_clone = [False] * self.n_feet
        self._cloned = [False] * self.n_feet
        self._clone_var = [0.0] * self.n_feet  # orientation variance when each foot was cloned
        self._touchdown_t = [math.inf] * self.n_feet
        if self.gate is not None:
            self.gate.reset(n_orientation_frames)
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
        if self.gate is not None and not self.gate.consistent(
            self.leds[ok], frame.positions[ok], R
        ):
            self.rejected["mocap_rigid"] += 1  # not the body's triad (a swapped LED): wait
            return False
        p = np.mean(frame.positions[ok] - self.leds[ok] @ R.T, axis=0)
        self._start(t, p.tolist(), rot9(R), [0.0, 0.0, 0.0], n_orientation_frames=1)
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
        frame = None if mocap is None else self._mocap_lists(mocap)
        return self._step(t, gyro, accel, [bool(x) for x in c.tolist()], feet, frame)

    def _mocap_lists(self, mocap: MocapFrame) -> tuple[float, list, list]:
        """A frame's (t, positions, visible) as lists, shapes checked."""
        pos = _vec("mocap.positions", mocap.positions, self.leds.shape)
        vis = np.asarray(mocap.visible, dtype=bool)
        if vis.shape != (self.n_leds,):
            raise ValueError(f"mocap.visible: expected shape ({self.n_leds},), got {vis.shape}")
        return float(mocap.t), pos.tolist(), vis.tolist()

    def _step(
        self, t, gyro, accel, contacts: list, feet: list, frame, extra=None
    ) -> BaseState | None:
        """`update` on checked inputs: gyro/accel 3-tuples of floats or None, contacts a list
        of bools, feet a list of [x, y, z] per side (base frame), the MoCap frame as
        (t, positions, visible) lists (`_mocap_lists`) or None; `extra`: see `state`."""
        return self.state(extra) if self._advance(t, gyro, accel, contacts, feet, frame) else None

    def _advance(self, t, gyro, accel, contacts: list, feet: list, frame) -> bool:
        """`_step` without the output; False: no estimate (not started, a non-finite time)."""
        t = float(t)
        if not math.isfinite(t):
            self.rejected["time"] += 1
            return False
        if not self.initialized:
            if frame is None or not self._try_start_from_mocap(
                t, MocapFrame(frame[0], np.array(frame[1]), np.array(frame[2], dtype=bool))
            ):
                self.rejected["not_started"] += 1
                return False
            frame = None  # this frame started the filter

        dt = t - self.t
        if dt < 0 or (dt == 0 and self._ticked):
            self.rejected["time"] += 1  # out of order: never integrate backwards
            return True
        if dt > self.params.max_gap_s:
            self.rejected["time_gap"] += 1  # still propagated; the covariance grows

        if gyro is None:
            pass  # no sample: hold the last valid one
        elif not (all_finite(gyro) and all_finite(accel)):
            self.rejected["imu_nan"] += 1  # hold the last valid sample
        elif not (
            within(gyro, self.params.gyro_range_rad_s)
            and within(accel, self.params.accel_range_m_s2)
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
        return True

    def _propagate(self, dt: float) -> None:
        omega = self._omega
        w_prev = omega if self._omega_prev is None else self._omega_prev
        h = 0.5 * dt  # midpoint rate over the step
        R = self._R = mat_mul(
            self._R,
            exp3(
                h * (w_prev[0] + omega[0]), h * (w_prev[1] + omega[1]), h * (w_prev[2] + omega[2])
            ),
        )
        f_base = lever_arm_free(self._accel_body, omega, w_prev, dt, self._imu_pos_t)
        fx, fy, fz = mat_vec(R, f_base)
        g = self._g
        acc = (fx + g[0], fy + g[1], fz + g[2])
        a_prev = acc if self._acc_prev is None else self._acc_prev
        self._omega_prev, self._acc_prev = omega, acc
        if abs(dt - self._dt_cached) > 1e-9 * dt:  # tick jitter below 1 ns: same model
            self._model = kalman.model(dt, self.q_accel, self.q_slip)
            self._dt_cached = dt
        u = (0.5 * (a_prev[0] + acc[0]), 0.5 * (a_prev[1] + acc[1]), 0.5 * (a_prev[2] + acc[2]))
        kalman.predict(self._x, self._P, self._model, u)  # the trapezoid world acceleration

    def _contacts(self, t: float, contacts: list[bool], feet: list) -> None:
        """Touchdown: clone the foot state from the base state and the kinematics."""
        if contacts == self._in_contact and True not in self._needs_clone:
            if True in self._cloned:  # the usual tick: no touchdown, no clone pending
                self._cloned = [False] * self.n_feet
            return
        self._cloned = [False] * self.n_feet
        for i, c in enumerate(contacts):
            if c and not self._in_contact[i]:
                self._needs_clone[i] = True
                self._touchdown_t[i] = t
            elif not c:
                self._needs_clone[i] = False
                self._touchdown_t[i] = math.inf
                if self.gate is not None:
                    self.gate.leg_out[i] = 0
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
            self._clone_var[i] = self._triad.variance()

    def _correct(self, t, contacts: list[bool], feet: list, frame) -> None:
        """This tick's measurements: the stance feet (in the world with the orientation before
        this frame's triad correction, as they were taken), then the frame's LEDs."""
        rows = []  # (state a, state b, z, variance)
        gate = self.gate is not None and self.gate.armed
        var_r = self._triad.variance() if gate else 0.0
        for i, c in enumerate(contacts):
            if not c or self._cloned[i] or self._needs_clone[i]:
                continue  # a foot is not measured on the tick it was cloned (same data)
            fb = feet[i]
            if not all_finite(fb):
                self.rejected["kinematics_nan"] += 1
                continue
            z = mat_vec(self._R, fb)
            if not gate or self._leg_passes(i, z, var_r):
                rows.append((2 + i, P, z, self.leg_var))
        if frame is not None:
            led = self._mocap_rows(t, frame)
            if led is _RESET:  # the gate's recovery reset the base from this frame: the feet
                self._reanchor(contacts, feet)  # (anchored to the old base) follow, no update
                return
            if led is not None:
                rows.append((P, -1, *led))
        kalman.update_rows(self._x, self._P, rows)  # independent: fused one after another

    def _reanchor(self, contacts: list[bool], feet: list) -> None:
        """After a reset of the base: every stance foot cloned anew from it (no information
        enters; a foot without valid kinematics now is cloned when it has some)."""
        for i, c in enumerate(contacts):
            if not c:
                continue
            if all_finite(feet[i]):
                kalman.clone(self._x, self._P, 2 + i, P, mat_vec(self._R, feet[i]), self.leg_var)
                self._clone_var[i] = self._triad.variance()
            else:
                self._needs_clone[i] = True
            self.gate.leg_out[i] = 0

    def _leg_passes(self, i: int, z, var_r: float) -> bool:
        """The leg gate on foot i's measurement z (services.estimator.gate); a foot refused
        `leg_recovery_ticks` times in a row is re-anchored (cloned) instead. var_r: the
        orientation's error variance now."""
        g = self.gate
        # + the orientation's part: R's error now and when the foot was cloned, times |z|
        r = self.leg_var + (var_r + self._clone_var[i]) * (z[0] * z[0] + z[1] * z[1] + z[2] * z[2])
        if kalman.d2_difference(self._x, self._P, 2 + i, P, z, r) <= g.leg_chi2:
            g.leg_out[i] = 0
            return True
        self.rejected["leg_gate"] += 1
        g.leg_out[i] += 1
        if g.leg_out[i] >= g.params.leg_recovery_ticks:
            kalman.clone(self._x, self._P, 2 + i, P, z, self.leg_var)
            self._clone_var[i] = self._triad.variance()
            self.recovered["leg"] += 1
            g.leg_out[i] = 0
        return False

    def _mocap_rows(self, t: float, frame):
        """This frame's LEDs as one measurement of p, (z, variance): the inverse-variance
        weighted mean of the LEDs' p_led - R b_led (module docstring); None if none is usable,
        _RESET if the frame reset the base instead (the gate's recovery)."""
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
        if n_bad:
            self.rejected["mocap_nan"] += n_bad  # a visible LED that reads NaN/inf
        R = self._R  # the prediction's orientation: before this frame's triad correction
        z = led_minus_body(R, self._leds_t, pos, ok)  # per LED p_led - R b_led (None: not usable)
        if self.gate is not None:
            self.gate.frames += 1
            if self.gate.armed and n_ok:
                ok = self._leds_passing(ok, pos, z)
                if ok is None:  # the frame reset the filter (recovery): nothing more to fuse
                    return _RESET
                n_ok = sum(ok)
        self._leds_used = n_ok
        if n_ok:
            self._mocap_t = tf
        all_ok = n_ok == self.n_leds
        if n_ok >= 3:
            self._orientation_from_triad(tf, pos, all_ok)
            if self._R is not R:  # corrected: the LEDs again, with the new orientation
                z = led_minus_body(self._R, self._leds_t, pos, ok)
        held = self._held_leds
        sx = sy = sz = sw = 0.0
        for i, zi in enumerate(z):
            if ok[i]:
                held[i] = pos[i]
                w = 1.0
            elif self._inflate and not vis[i] and held[i] is not None:
                # The authors' trick: an occluded LED's last valid position, variance x 1e5.
                zi = led_minus_body(self._R, self._leds_t[i : i + 1], [held[i]], [True])[0]
                w = self.mocap_var / self.held_var
            else:
                continue
            sx += w * zi[0]
            sy += w * zi[1]
            sz += w * zi[2]
            sw += w
        if not sw:
            return None
        # weights relative to a fresh LED's: z = sum w_i z_i / sum w_i, r = r_fresh / sum w_i
        return (sx / sw, sy / sw, sz / sw), self.mocap_var / sw

    def _leds_passing(self, ok: list, pos: list, z: list) -> list | None:
        """The LED gate on the LEDs' z = p_led - R b_led: `ok` with the LEDs refused by it
        cleared (services.estimator.gate); None if this frame reset the filter instead."""
        g = self.gate
        px, py, pz = self._x[P]
        s = self._P[P][P] + self.mocap_var
        var_r = self._triad.variance()  # + the orientation's part, times |b_led|^2
        passing = ok[:]
        for i, zi in enumerate(z):
            if zi is None:
                continue
            ex, ey, ez = zi[0] - px, zi[1] - py, zi[2] - pz
            if (ex * ex + ey * ey + ez * ez) / (s + var_r * self._b2[i]) > g.mocap_chi2:
                passing[i] = False
                self.rejected["mocap_gate"] += 1
        if any(passing):
            g.mocap_out = 0
            return passing
        g.mocap_out += 1
        if g.mocap_out >= g.params.mocap_recovery_frames and sum(ok) >= 3 and self._reset(ok, pos):
            return None
        return passing

    def _reset(self, ok: list, pos: list) -> bool:
        """Recovery: reset the base position (and the orientation if the LEDs contradict it)
        from a consistent frame (services.estimator.gate). False if the frame is not one."""
        idx = np.flatnonzero(ok)
        world = np.array([pos[i] for i in idx.tolist()])
        try:
            R_fit, p_fit, consistent = self.gate.rigid_fit(idx, world)
        except ValueError:
            self.rejected["mocap_triad"] += 1
            return False
        if not consistent:
            self.rejected["mocap_rigid"] += 1  # e.g. a swapped LED: never a reset
            return False
        body = self.leds[idx]
        R = self.R
        if self.gate.consistent(body, world, R):  # the orientation explains the frame: keep it
            p_new = np.mean(world - body @ R.T, axis=0)
        else:  # the orientation is off too: the fit's, and its running mean restarts
            p_new = p_fit
            self._R = rot9(R_fit)
            self._triad.start(1)
            self.gate.reset(1)  # one triad's orientation: the gate waits for it to settle
        kalman.reset(self._x, self._P, P, p_new.tolist(), self.params.initial_position_std**2)
        kalman.inflate(self._P, V, self.params.initial_velocity_std**2)
        for i in idx.tolist():
            self._held_leds[i] = pos[i]
        self._leds_used = len(idx)
        self._mocap_t = self._frame_t
        self.recovered["mocap"] += 1
        self.gate.mocap_out = 0
        return True

    def _orientation_from_triad(self, tf: float, world: list, all_ok: bool) -> None:
        """Complementary correction toward the LED-triad orientation (orientation.py's
        TriadCorrection); only full frames (every LED used) feed it."""
        if not all_ok:
            return
        try:
            self._R = self._triad.add(tf, self._R, world)
        except ValueError:
            self.rejected["mocap_triad"] += 1

    # ---- output -------------------------------------------------------------------------
    def orientation(self) -> tuple[tuple, tuple]:
        """The rotation (row-major 9-tuple) and its quaternion xyzw, converted once per rotation."""
        if self._R is not self._quat_of:
            self._quat_of, self._quat = self._R, quat_xyzw(self._R)
        return self._quat_of, self._quat

    def state_values(self) -> StateValues:
        """The estimate as tuples of floats, without numpy (the service's message; `state`
        holds the same floats in arrays, but the world angular velocity: R omega here on
        floats, as the base point velocity uses it; numpy's BLAS product may differ in the
        last bit)."""
        return StateValues(*self._outputs())

    def _outputs(self) -> tuple:
        """StateValues' fields as a plain tuple (`state` takes them without the NamedTuple)."""
        x, Pm = self._x, self._P
        R, quat = self.orientation()
        p, v = x[P], x[V]
        wx, wy, wz = mat_vec(R, self._omega)
        rx, ry, rz = mat_vec(R, self._bp_t)
        td = self._touchdown_t
        if self.n_feet == 2:  # min()'s first minimum, without its key calls
            first = 1 if td[1] < td[0] else 0
        else:
            first = min(range(self.n_feet), key=td.__getitem__)
        return (
            tuple(p), tuple(v), quat, (wx, wy, wz),
            (Pm[P][P], Pm[P][V], Pm[V][P], Pm[V][V]),
            (p[0] + rx, p[1] + ry, p[2] + rz),
            (v[0] + (wy * rz - wz * ry), v[1] + (wz * rx - wx * rz), v[2] + (wx * ry - wy * rx)),
            tuple(self._in_contact),
            self.sides[first] if math.isfinite(td[first]) else None,  # in contact longest
            self._leds_used if self.t - self._frame_t <= self.max_frame_age else 0,
            self._mocap_t,
        )  # fmt: skip

    def state(self, extra=None) -> BaseState:
        """The estimate as arrays. One array holds every field (each a view of its own slice):
        one numpy call instead of nine. `extra(p, v, quat, R, omega)` (floats): a list of
        floats to hold in the same array right after the quaternion (the pipeline's joints, so
        that [p, quat, joints] is pinocchio's q as one view); the array is left in
        `self.buffer`, the extra floats from index 7."""
        p, v, quat, _, cov, bp, bpv, contacts, stance, leds, mocap_t = self._outputs()
        x, R, w = self._x, self._R, self._omega
        vals = [*p, *quat]
        if extra is not None:
            vals += extra(x[P], x[V], quat, R, w)
        i = len(vals)
        vals += [*v, *R, *w, *cov, *bp, *bpv]
        for f in x[2:]:
            vals += f
        a = self.buffer = np.array(vals)
        return BaseState(
            t=self.t, position=a[0:3], velocity=a[i : i + 3], quat_xyzw=a[3:7],
            rotation=a[i + 3 : i + 12].reshape(3, 3), angular_velocity=a[i + 12 : i + 15],
            covariance_axis=a[i + 15 : i + 19].reshape(2, 2), contacts=contacts,
            stance_foot=stance, foot_positions=a[i + 25 :].reshape(self.n_feet, 3),
            base_point_position=a[i + 19 : i + 22], base_point_velocity=a[i + 22 : i + 25],
            mocap_leds_used=leds, mocap_t=mocap_t,
        )  # fmt: skip
