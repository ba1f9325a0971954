"""Sensor statistics against their configured figures (seeded)."""

from __future__ import annotations

import numpy as np
import pytest

from wblc_hil.firmware_sim.plant import Plant
from wblc_hil.firmware_sim.sensors import (
    ContactSwitches,
    Imu,
    Mocap,
    QuadratureEncoder,
    SensorSuite,
    quantize_joint_encoder,
)
from wblc_hil.services.config import RobotConfig

N = 10_000


def test_imu_noise_and_bias_match_config(mercury: RobotConfig) -> None:
    cfg = mercury.sensors.imu
    imu = Imu(cfg, np.random.default_rng(1))
    bias0 = imu.bias.copy()
    x = np.array([imu.sample(i / cfg.rate_hz, np.zeros(6)) for i in range(N)], dtype=object)
    gyro = np.array([s.gyro for s in x])
    accel = np.array([s.accel for s in x])
    sigma_g = cfg.gyro_noise_density * np.sqrt(cfg.rate_hz)
    sigma_a = cfg.accel_noise_density * np.sqrt(cfg.rate_hz)
    # White noise dominates the per-sample spread (the bias walk over 10^4 samples is
    # orders of magnitude smaller): std within 10 % of density * sqrt(rate).
    np.testing.assert_allclose(gyro.std(axis=0), sigma_g, rtol=0.1)
    np.testing.assert_allclose(accel.std(axis=0), sigma_a, rtol=0.1)
    np.testing.assert_allclose(gyro.mean(axis=0), bias0[:3], atol=4 * sigma_g / np.sqrt(N) + 1e-7)


def test_turn_on_bias_spread_matches_config(mercury: RobotConfig) -> None:
    cfg = mercury.sensors.imu
    rng = np.random.default_rng(2)
    biases = np.array([Imu(cfg, rng).bias for _ in range(N)])
    np.testing.assert_allclose(biases[:, :3].std(axis=0), cfg.gyro_bias_instability, rtol=0.1)
    np.testing.assert_allclose(biases[:, 3:].std(axis=0), cfg.accel_bias_instability, rtol=0.1)


def test_mocap_noise_and_occlusions(mercury: RobotConfig) -> None:
    cfg = mercury.sensors.mocap
    n_leds = 3
    mocap = Mocap(cfg, n_leds, np.random.default_rng(3))
    truth = np.array([[0.1, 0.2, 0.3], [-0.1, 0.0, 0.5], [0.0, 0.3, 0.9]])
    n = 10 * N  # occlusions are correlated in time: more samples for a 10 % rate estimate
    pos = np.empty((n, n_leds, 3))
    occ = np.empty((n, n_leds), dtype=bool)
    for i in range(n):
        s = mocap.sample(i / cfg.rate_hz, truth)
        assert s.new
        pos[i], occ[i] = s.positions, s.occluded
    # Flagged samples carry NaN (never a zero or a stale value); visible ones are finite.
    assert np.all(np.isnan(pos[occ])) and np.all(np.isfinite(pos[~occ]))
    assert occ.mean() == pytest.approx(cfg.occlusion_rate, rel=0.1)
    err = (pos - truth)[~occ]
    np.testing.assert_allclose(err.std(axis=0), cfg.position_noise, rtol=0.1)
    # Mean occlusion run length, in samples.
    runs = []
    for k in range(n_leds):
        edges = np.diff(np.concatenate([[0], occ[:, k].astype(int), [0]]))
        runs += list(np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1))
    assert np.mean(runs) / cfg.rate_hz == pytest.approx(cfg.occlusion_mean_duration_s, rel=0.15)


def test_mocap_holds_between_frames(mercury: RobotConfig) -> None:
    cfg = mercury.sensors.mocap
    mocap = Mocap(cfg, 1, np.random.default_rng(0))
    dt = 1.0 / 1500.0
    new = [mocap.sample(i * dt, np.zeros((1, 3))).new for i in range(1500)]
    assert sum(new) == pytest.approx(cfg.rate_hz, abs=1)


def test_encoders_quantize_within_one_lsb() -> None:
    rng = np.random.default_rng(4)
    q = rng.uniform(-3, 3, N)
    bits = 14
    lsb = 2 * np.pi / (1 << bits)
    e = q - quantize_joint_encoder(q, bits)
    assert np.all((e >= 0) & (e < lsb))
    enc = QuadratureEncoder(8192, np.full(N, 60.0), dt=1e-3)
    qm, _ = enc.read(q)
    lsb_m = 2 * np.pi / (8192 * 60.0)
    assert np.all((q - qm >= 0) & (q - qm < lsb_m + 1e-15))
    _, vel = enc.read(q + 0.01 * 1e-3)  # 0.01 rad/s for one period
    np.testing.assert_allclose(vel, 0.01, atol=lsb_m / 1e-3)


def test_contact_switch_debounce() -> None:
    sw = ContactSwitches(threshold=5.0, debounce_s=0.002)
    assert not sw.sample(0.0, np.array([10.0, 0.0]))[0]
    assert not sw.sample(0.001, np.array([10.0, 0.0]))[0]
    assert sw.sample(0.002, np.array([10.0, 0.0]))[0]
    assert not sw.sample(0.003, np.array([1.0, 0.0]))[0]


def test_sensor_suite_reads_the_plant(mercury: RobotConfig) -> None:
    plant = Plant(mercury)
    plant.reset(clearance=0.0)
    plant.set_support(True)
    suite = SensorSuite(plant, mercury.sensors, seed=5, period=plant.dt)
    for _ in range(1500):
        plant.step()
        f = suite.sample()
    # Standing: both switches closed, accelerometer reads +g up, encoders near truth.
    assert f.contacts.all()
    assert f.imu.accel[2] == pytest.approx(9.81, abs=0.2)
    np.testing.assert_allclose(f.encoders.q_joint, plant.joint_position(), atol=1e-3)
    visible = ~f.mocap.occluded
    truth = plant.data.site_xpos[plant.led_sites]
    np.testing.assert_allclose(f.mocap.positions[visible], truth[visible], atol=0.03)
