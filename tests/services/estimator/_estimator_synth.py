"""Synthetic walking-like ground truth and sensor streams for the estimator tests.

Generated independently of the estimator: the base follows known sinusoids in position and
roll/pitch/yaw, the feet alternate stance (fixed in the world, optionally slipping by a
random walk) and swing; the IMU is the exact body rate and specific force at the IMU point
(by central differences of the pose) plus bias and white noise from cfg.sensors.imu; the
MoCap LEDs are the exact LED positions plus noise, with seeded occlusions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.estimator import MocapFrame

G = np.array([0.0, 0.0, -9.81])
H_FD = 1e-4  # central-difference step for the truth's derivatives


def base_position(t: np.ndarray) -> np.ndarray:
    w = 2 * np.pi
    return np.stack(
        (
            0.1 * np.sin(w * 0.7 * t) + 0.05 * t,
            0.04 * np.sin(w * 1.25 * t + 0.3),
            0.9 + 0.01 * np.sin(w * 2.5 * t),
        ),
        axis=-1,
    )


def base_rpy(t: np.ndarray) -> np.ndarray:
    w = 2 * np.pi
    return np.stack(
        (
            0.03 * np.sin(w * 1.25 * t),
            0.06 + 0.02 * np.sin(w * 0.9 * t + 1.0),
            0.05 * np.sin(w * 0.4 * t),
        ),
        axis=-1,
    )


def rotations(t: np.ndarray) -> np.ndarray:
    return np.array([pin.rpy.rpyToMatrix(*r) for r in base_rpy(np.atleast_1d(t))])


GAIT_PERIOD, STANCE = 0.8, 0.44  # right stance [0, 0.44), left [0.4, 0.84) (mod period)


def in_contact(t: float, side: int) -> bool:
    phase = (t - side * 0.4) % GAIT_PERIOD
    return phase < STANCE


@dataclass
class Run:
    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    R: np.ndarray
    omega_body: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    contacts: np.ndarray
    foot_world: np.ndarray  # (n, 2, 3) truth contact points
    foot_in_base: np.ndarray  # (n, 2, 3) measured
    mocap: list  # MocapFrame or None per tick
    occluded_all: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))


def make_run(
    cfg: RobotConfig,
    *,
    duration: float,
    seed: int,
    full_occlusions: tuple[tuple[float, float], ...] = (),
    random_occlusions: bool = True,
    leg_noise: float = 0.001,
    slip_noise: float = 0.0,
    accel_noise_density: float | None = None,
    imu_bias: bool = True,
    occluded_value: float = 0.0,
    contacts_on: bool = True,
) -> Run:
    rng = np.random.default_rng(seed)
    rate = cfg.wbc.rate_hz
    dt = 1.0 / rate
    n = round(duration * rate) + 1
    t = np.arange(n) * dt
    p = base_position(t)
    v = (base_position(t + H_FD) - base_position(t - H_FD)) / (2 * H_FD)
    R, Rm, Rp = rotations(t), rotations(t - H_FD), rotations(t + H_FD)
    omega = np.array([pin.log3(a.T @ b) for a, b in zip(Rm, Rp, strict=True)]) / (2 * H_FD)
    r_imu = np.array(cfg.body.base.imu_pos)

    def imu_point(tt, RR):
        return base_position(tt) + RR @ r_imu

    a_imu = (imu_point(t + H_FD, Rp) - 2 * imu_point(t, R) + imu_point(t - H_FD, Rm)) / H_FD**2
    imu = cfg.sensors.imu
    g_sig = imu.gyro_noise_density * np.sqrt(rate)
    a_dens = imu.accel_noise_density if accel_noise_density is None else accel_noise_density
    a_sig = a_dens * np.sqrt(rate)
    bg = rng.normal(0, imu.gyro_bias_instability, 3) if imu_bias else np.zeros(3)
    ba = rng.normal(0, imu.accel_bias_instability, 3) if imu_bias else np.zeros(3)
    gyro = omega + bg + rng.normal(0, g_sig, (n, 3))
    accel = np.einsum("nji,nj->ni", R, a_imu - G) + ba + rng.normal(0, a_sig, (n, 3))

    # Feet: a stance foot stays where it touched down (plus slip); swing is an arc.
    lateral = np.array([-0.1, 0.1])
    contacts = np.array(
        [[contacts_on and in_contact(tk, s) for s in range(2)] for tk in t], dtype=bool
    )
    foot = np.zeros((n, 2, 3))
    for s in range(2):
        anchor = None
        for k in range(n):
            if contacts[k, s]:
                if anchor is None or not contacts[k - 1, s]:
                    anchor = np.array([p[k, 0], p[k, 1] + lateral[s], 0.0])
                anchor = anchor + rng.normal(0, slip_noise * np.sqrt(dt), 3)
                foot[k, s] = anchor
            else:
                foot[k, s] = [p[k, 0], p[k, 1] + lateral[s], 0.05]
    fib = np.einsum("nji,nsj->nsi", R, foot - p[:, None, :])
    fib = fib + rng.normal(0, leg_noise, fib.shape)

    # MoCap at its own rate, LED noise, Markov occlusions per LED plus forced windows.
    leds = np.array(cfg.body.base.mocap_leds)
    m = cfg.sensors.mocap
    every = round(rate / m.rate_hz)
    leave = 1.0 / max(1.0, m.occlusion_mean_duration_s * m.rate_hz)
    enter = m.occlusion_rate / (1 - m.occlusion_rate) * leave
    occl = np.zeros(len(leds), bool)
    frames: list = []
    occluded_all = np.zeros(n, bool)
    for k in range(n):
        if k % every:
            frames.append(None)
            continue
        if random_occlusions:
            flip = rng.random(len(leds))
            occl = np.where(occl, flip >= leave, flip < enter)
        vis = ~occl.copy()
        for a, b in full_occlusions:
            if a <= t[k] < b:
                vis[:] = False
        pos = p[k] + leds @ R[k].T + rng.normal(0, m.position_noise, leds.shape)
        pos[~vis] = occluded_value  # what an occluded LED reads: must never be used
        occluded_all[k] = not vis.any()
        frames.append(MocapFrame(t=float(t[k]), positions=pos, visible=vis))
    return Run(t, p, v, R, omega, gyro, accel, contacts, foot, fib, frames, occluded_all)


def run_estimator(est, run: Run, *, start: int = 0):
    """Feed a run through a BaseEstimator; returns the list of states (None before start)."""
    out = []
    for k in range(start, len(run.t)):
        out.append(
            est.update(
                run.t[k], run.gyro[k], run.accel[k], run.contacts[k], run.foot_in_base[k],
                run.mocap[k],
            )
        )  # fmt: skip
    return out
