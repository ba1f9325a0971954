"""Sensor models with the paper's figures (section 6.3), all seeded.

- absolute joint encoders (link side) and motor quadrature encoders (motor side, through the
  transmission ratio), both quantized; joint velocity from differenced quadrature counts;
- IMU gyro and accelerometer with turn-on bias, bias random walk and white noise;
- MoCap LEDs on the body with Gaussian noise and Markov occlusions, flagged, never a zero;
- contact switches at the front of the feet, debounced.

Pure functions of the plant state and a seeded generator: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from wblc_hil.firmware_sim.plant import Plant
from wblc_hil.services.config.sensors import Sensors

TWO_PI = 2.0 * np.pi


def quantize_joint_encoder(q: np.ndarray, bits: int) -> np.ndarray:
    """Absolute encoder reading: angle floored to one LSB of 2 pi / 2^bits."""
    lsb = TWO_PI / (1 << bits)
    return np.floor(np.asarray(q) / lsb) * lsb


class QuadratureEncoder:
    """Motor encoder: counts = floor(q_m N cpr / 2 pi), read back as a joint-referred angle.

    Velocity is the count difference over the sample period, as board firmware computes it.
    """

    def __init__(self, counts_per_rev: int, gear_ratios: np.ndarray, dt: float):
        self.scale = counts_per_rev * np.asarray(gear_ratios, dtype=float) / TWO_PI
        self.dt = dt
        self._last: np.ndarray | None = None

    def read(self, q_motor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        counts = np.floor(np.asarray(q_motor) * self.scale)
        vel = np.zeros_like(counts) if self._last is None else (counts - self._last) / self.dt
        self._last = counts
        return counts / self.scale, vel / self.scale


@dataclass(slots=True)
class ImuSample:
    t: float
    gyro: np.ndarray  # rad/s, IMU frame (= base frame axes)
    accel: np.ndarray  # specific force, m/s^2, IMU frame


@dataclass(slots=True)
class MocapSample:
    t: float
    positions: np.ndarray  # (n_led, 3) world, m; NaN where occluded
    occluded: np.ndarray  # (n_led,) bool
    new: bool  # a new MoCap frame arrived since the last sample


@dataclass(slots=True)
class EncoderSample:
    t: float
    q_joint: np.ndarray  # absolute joint encoders, rad
    q_motor: np.ndarray  # quadrature, joint-referred, rad
    qd_motor: np.ndarray  # from differenced counts, joint-referred, rad/s


class _NormalBlock:
    """Standard normal draws taken from a seeded generator in blocks (cheap per sample,
    same sequence as drawing one at a time in block order)."""

    def __init__(self, rng: np.random.Generator, width: int, block: int = 1024):
        self.rng, self.width, self.block = rng, width, block
        self._buf = rng.standard_normal((block, width))
        self._i = 0

    def next(self) -> np.ndarray:
        if self._i == self.block:
            self._buf = self.rng.standard_normal((self.block, self.width))
            self._i = 0
        row = self._buf[self._i]
        self._i += 1
        return row


class Imu:
    """Gyro and accelerometer: true value + bias (turn-on + random walk) + white noise.

    White noise standard deviation per sample is density * sqrt(rate); the bias walk step
    is walk density / sqrt(rate).
    """

    def __init__(self, cfg, rng: np.random.Generator):
        self.cfg = cfg
        self.bias = np.concatenate(
            [
                rng.normal(0.0, cfg.gyro_bias_instability, 3),
                rng.normal(0.0, cfg.accel_bias_instability, 3),
            ]
        )
        root_rate = np.sqrt(cfg.rate_hz)
        self.white_sigma = np.repeat(
            [cfg.gyro_noise_density * root_rate, cfg.accel_noise_density * root_rate], 3
        )
        self.walk_sigma = np.repeat(
            [cfg.gyro_bias_walk / root_rate, cfg.accel_bias_walk / root_rate], 3
        )
        self._noise = _NormalBlock(rng, 12)

    def sample(self, t: float, true6: np.ndarray) -> ImuSample:
        """`true6` = [gyro (rad/s), specific force (m/s^2)] in the IMU frame."""
        z = self._noise.next()
        self.bias += self.walk_sigma * z[6:]
        out = true6 + self.bias + self.white_sigma * z[:6]
        return ImuSample(t, out[:3], out[3:])


class Mocap:
    """LED positions with noise; each LED occluded by a two-state Markov chain whose
    stationary occluded fraction is `occlusion_rate` and mean run `occlusion_mean_duration_s`.
    """

    def __init__(self, cfg, n_leds: int, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self.period = 1.0 / cfg.rate_hz
        self.p_leave = 1.0 / max(1.0, cfg.occlusion_mean_duration_s * cfg.rate_hz)
        r = cfg.occlusion_rate
        self.p_enter = r / (1.0 - r) * self.p_leave if r > 0 else 0.0
        self.occluded = rng.random(n_leds) < r
        self._t0: float | None = None
        self._frames = 0
        self.last: MocapSample | None = None

    def due(self, t: float) -> bool:
        """Does `sample(t, ...)` take a new frame (else it returns the last one and does not
        read `led_world`)?"""
        t0 = t if self._t0 is None else self._t0
        return self.last is None or t >= t0 + self._frames * self.period - 1e-9

    def sample(self, t: float, led_world: np.ndarray | None) -> MocapSample:
        """Return the latest frame; a new frame is taken when its period has elapsed.

        Frame times are t0 + k / rate (counted, not accumulated, so they do not drift).
        """
        if self._t0 is None:
            self._t0 = t
        if not self.due(t):
            return MocapSample(self.last.t, self.last.positions, self.last.occluded, False)
        u = self.rng.random(len(self.occluded))
        self.occluded = np.where(self.occluded, u >= self.p_leave, u < self.p_enter)
        noisy = led_world + self.rng.normal(0.0, self.cfg.position_noise, led_world.shape)
        noisy[self.occluded] = np.nan
        self._frames += 1
        self.last = MocapSample(t, noisy, self.occluded.copy(), True)
        return self.last


class ContactSwitches:
    """Normal force on the switch volume at the front of each foot above the threshold,
    held for `debounce_s` before it reads closed."""

    def __init__(self, threshold: float, debounce_s: float, n: int = 2):
        self.threshold = threshold
        self.debounce_s = debounce_s
        self._since = [math.inf] * n  # when each was last pressed from released
        self.state = np.zeros(n, dtype=bool)

    def sample(self, t: float, force: np.ndarray) -> np.ndarray:
        # plain floats, one loop (the same comparisons and subtraction as on arrays; a
        # comprehension per step cost more than the arithmetic for two switches)
        th, hold = self.threshold, self.debounce_s - 1e-12
        since, state = self._since, []
        for k, x in enumerate(np.asarray(force, dtype=float).tolist()):
            if x > th:
                if t < since[k]:  # min(since, t): pressed from released (inf) sets it to t
                    since[k] = t
                state.append(t - since[k] >= hold)
            else:
                since[k] = math.inf
                state.append(False)
        self.state = np.array(state, dtype=bool)
        return self.state.copy()


@dataclass(slots=True)
class SensorFrame:
    """Everything the robot's sensors report at one control tick."""

    encoders: EncoderSample | None  # None: not sampled (SensorSuite.sample(encoders=False))
    imu: ImuSample
    mocap: MocapSample
    contacts: np.ndarray  # (2,) bool, in cfg.sides order


class SensorSuite:
    """All sensors of a plant, sampled at the control rate."""

    def __init__(self, plant: Plant, cfg: Sensors, seed: int, period: float):
        self.plant = plant
        self.cfg = cfg
        rng = np.random.default_rng(seed)
        # Independent streams per sensor, so adding one does not reshuffle the others.
        imu_rng, mocap_rng = (np.random.default_rng(s) for s in rng.bit_generator.seed_seq.spawn(2))
        self.imu = Imu(cfg.imu, imu_rng)
        self.mocap = Mocap(cfg.mocap, len(plant.led_sites), mocap_rng)
        gear = [plant.cfg.actuator_of(n).gear_ratio for n in plant.joint_names]
        self.quadrature = QuadratureEncoder(cfg.encoders.motor_counts_per_rev, gear, period)
        self.switches = ContactSwitches(
            plant.cfg.body.leg.foot.switch_threshold_n, cfg.contact_switch.debounce_s
        )
        m = plant.model
        self._sensordata = plant.data.sensordata  # a view into mjData's arena (as Plant's)
        gyro = m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "imu_gyro")]
        accel = m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "imu_accel")]
        if accel != gyro + 3:
            raise RuntimeError("plant model must declare imu_accel right after imu_gyro")
        self._imu = gyro
        self._touch = [
            m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, f"{s}_contact_switch")]
            for s in plant.cfg.sides
        ]
        self._touch = np.array(self._touch)

    def encoders(self) -> EncoderSample:
        p = self.plant
        q_m, qd_m = self.quadrature.read(p.motor_position())
        q_j = quantize_joint_encoder(p.joint_position(), self.cfg.encoders.joint_bits)
        return EncoderSample(p.time, q_j, q_m, qd_m)

    def sample(self, encoders: bool = True) -> SensorFrame:
        """Every sensor at the plant's present state. `encoders=False` leaves the encoders out
        (the plant service: its boards read them and report them over CAN)."""
        p = self.plant
        d = p.data
        t = p.time
        imu = self.imu.sample(t, self._sensordata[self._imu : self._imu + 6])
        leds = d.site_xpos[p.led_sites] if self.mocap.due(t) else None  # read when used
        mocap = self.mocap.sample(t, leds)
        contacts = self.switches.sample(t, self._sensordata.take(self._touch))
        return SensorFrame(self.encoders() if encoders else None, imu, mocap, contacts)
