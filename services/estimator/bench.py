"""Benchmark of one estimator tick (the 1.5 kHz critical path): `python -m services.estimator.bench`.

Feeds a synthetic standing-and-swaying robot (IMU every tick, MoCap at its own rate with
LED occlusions, alternating stance feet) through `BaseEstimator.update` and, separately,
the whole `StateEstimator.step` (leg kinematics + contacts + filter + (q, v)). Prints
p50/p99/max in microseconds and writes JSON.
"""

from __future__ import annotations

import argparse
import gc
import json
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

from services.config import load_robot
from services.estimator.base import BaseEstimator, MocapFrame
from services.estimator.pipeline import StateEstimator


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="mercury")
    p.add_argument("--ticks", type=int, default=6000, help="timed ticks (after 500 warm-up)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("bench-results/estimator.json"))


def _inputs(cfg, n: int, seed: int):
    """Per-tick sensor inputs of a base swaying about the standing pose."""
    rng = np.random.default_rng(seed)
    rate = cfg.wbc.rate_hz
    every = max(1, round(rate / cfg.sensors.mocap.rate_hz))
    leds = np.array(cfg.body.base.mocap_leds)
    g = pin.Model().gravity.linear
    ticks = []
    for k in range(n):
        t = k / rate
        p = np.array([0.02 * np.sin(3 * t), 0.03 * np.sin(5 * t), 0.9])
        R = pin.rpy.rpyToMatrix(0.01 * np.sin(5 * t), 0.06, 0.0)
        gyro = np.array([0.05 * np.cos(5 * t), 0.0, 0.0]) + rng.normal(0, 1e-3, 3)
        accel = R.T @ (np.array([-0.18 * np.sin(3 * t), -0.75 * np.sin(5 * t), 0]) - g)
        phase = (t % 0.8) / 0.8
        contacts = np.array([phase < 0.55, phase >= 0.45])
        feet = R.T @ (np.array([[p[0], -0.1, 0.0], [p[0], 0.1, 0.0]]) - p).T
        frame = None
        if k % every == 0:
            vis = rng.random(len(leds)) > 0.05
            pos = p + leds @ R.T + rng.normal(0, cfg.sensors.mocap.position_noise, leds.shape)
            frame = MocapFrame(t=t, positions=pos, visible=vis)
        ticks.append((t, gyro, accel, contacts, feet.T.copy(), frame))
    return ticks


def _stats(samples_s: list[float]) -> dict[str, float]:
    a = np.array(samples_s) * 1e6
    return {
        "p50_us": float(np.percentile(a, 50)),
        "p99_us": float(np.percentile(a, 99)),
        "max_us": float(a.max()),
        "n": len(a),
    }


def run(args: argparse.Namespace) -> int:
    cfg = load_robot(args.robot)
    warm = 500
    ticks = _inputs(cfg, warm + args.ticks, args.seed)
    results: dict[str, dict[str, float]] = {}

    est = BaseEstimator(cfg)
    t0, _, _, _, _, f0 = ticks[0]
    est.initialize(t0, f0.positions.mean(0) - np.mean(est.leds, 0), np.array([0, 0, 0, 1.0]))
    samples = []
    gc.disable()  # a collection pause is real but not the estimator's; reported separately
    try:
        for k, (t, gyro, accel, contacts, feet, frame) in enumerate(ticks[1:]):
            s = time.perf_counter()
            est.update(t, gyro, accel, contacts, feet, frame)
            if k >= warm:
                samples.append(time.perf_counter() - s)
    finally:
        gc.enable()
    results["base_update"] = _stats(samples)
    results["base_update_mocap_ticks"] = _stats(
        [s for s, tk in zip(samples, ticks[1 + warm :], strict=True) if tk[5] is not None]
    )

    pipe = StateEstimator(cfg)
    pipe.base.initialize(t0, f0.positions.mean(0) - np.mean(est.leds, 0), np.array([0, 0, 0, 1.0]))
    qj = pipe.robot.neutral()[pipe.robot.q_index]
    samples = []
    gc.disable()
    try:
        for k, (t, gyro, accel, contacts, _, frame) in enumerate(ticks[1:]):
            s = time.perf_counter()
            pipe.step(t, qj, np.zeros(len(qj)), gyro, accel, contacts, frame)
            if k >= warm:
                samples.append(time.perf_counter() - s)
    finally:
        gc.enable()
    results["full_step"] = _stats(samples)
    results["rejected"] = dict(est.rejected)

    for name, r in results.items():
        if "p50_us" in r:
            print(
                f"{name:26s} p50 {r['p50_us']:7.1f} us  p99 {r['p99_us']:7.1f} us  "
                f"max {r['max_us']:7.1f} us  (n={r['n']})"
            )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"robot": cfg.name, **results}, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m services.estimator.bench")
    add_arguments(parser)
    raise SystemExit(run(parser.parse_args()))
