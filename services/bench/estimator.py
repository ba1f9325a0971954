"""Benchmark of one estimator tick (the 1.5 kHz critical path),
`python -m wblc_hil.services.bench.estimator`
or `wblc-hil bench estimator`.

Feeds a synthetic standing-and-swaying robot (IMU every tick, MoCap at its own rate with
LED occlusions, alternating stance feet) through
- `BaseEstimator.update` (the Kalman filter and orientation),
- `StateEstimator.step` (+ leg kinematics, contacts, joint checks and the pinocchio (q, v)),
- the `EstimatorService` tick over an in-process bus (+ validation and decoding of the four
  input messages, encoding and publishing of BaseEstimate).
Prints p50/p99/max in microseconds, wall clock and the thread's CPU time (`*_cpu_us`: what the
estimator itself costs, without the time a shared machine takes the core away), garbage
collector off while timing, and writes JSON (default bench-results/estimator.json).
"""

from __future__ import annotations

import argparse
import gc
import os
import time
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from wblc_hil.services import msgs
from wblc_hil.services.config import load_robot
from wblc_hil.services.config.deployment import load_deployment
from wblc_hil.services.estimator.base import BaseEstimator, MocapFrame
from wblc_hil.services.estimator.pipeline import StateEstimator
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.keys import Keys
from wblc_hil.services.runtime.service import ServiceContext
from wblc_hil.services.runtime.transport import LocalBus, LocalHub
from wblc_hil.services.util.stats import format_us, percentiles_us, write_result

WARMUP = 500


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="mercury")
    p.add_argument("--ticks", type=int, default=6000, help=f"timed ticks (after {WARMUP} warm-up)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print the JSON result")
    p.add_argument("--out", default=None, help="JSON file (default bench-results/estimator.json)")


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


def _timed(fn: Callable[[int], object], n: int) -> tuple[list[float], list[float]]:
    """(wall, thread CPU) seconds of fn(i) for i in 0..n-1, the first WARMUP calls untimed."""
    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    wall, own = [], []
    gc.disable()  # a collection pause is real but not the estimator's
    try:
        for i in range(n):
            s, c = clock(), cpu()
            fn(i)
            c1, s1 = cpu(), clock()
            if i >= WARMUP:
                wall.append((s1 - s) * 1e-9)
                own.append((c1 - c) * 1e-9)
    finally:
        gc.enable()
    return wall, own


def _stats(name: str, timed: tuple[list[float], list[float]]) -> dict:
    return {f"{name}_us": percentiles_us(timed[0]), f"{name}_cpu_us": percentiles_us(timed[1])}


def _service_messages(cfg, ticks, qj: np.ndarray) -> list[list[tuple[K.Topic, msgs.Message]]]:
    """The four input messages of each tick, as the plant and the bridge send them."""
    out = []
    n = len(qj)

    def v3(a) -> msgs.Vec3:
        return msgs.Vec3(x=a[0], y=a[1], z=a[2])

    for _, gyro, accel, contacts, _, frame in ticks:
        tick = [(K.IMU, msgs.Imu(gyro=v3(gyro), accel=v3(accel)))]
        if frame is not None:
            m = msgs.Mocap()
            for p, vis in zip(frame.positions, frame.visible, strict=True):
                m.leds.add(position=v3(p if vis else np.zeros(3)), occluded=not vis)
            tick.append((K.MOCAP, m))
        tick.append((K.CONTACTS, msgs.ContactSwitches(closed=contacts.tolist())))
        js = msgs.JointState(q=qj, qd=np.zeros(n), motor_q=qj, motor_qd=np.zeros(n),
                             fresh=[True] * n)  # fmt: skip
        tick.append((K.JOINT_STATE, js))
        out.append(tick)
    return out


def bench_service(cfg, ticks, qj: np.ndarray) -> tuple[list[float], list[float]]:
    """One EstimatorService tick: inputs published on an in-process bus, step() publishes."""
    from wblc_hil.services.estimator.service import EstimatorService

    deployment = load_deployment(None)
    hub, keys = LocalHub(), Keys(cfg.name, deployment.prefix)
    src = LocalBus(hub, deployment, keys, "plant")
    bus = LocalBus(hub, deployment, keys, "estimator")
    ctx = ServiceContext("estimator", cfg.name, deployment, bus, _robot=cfg)
    svc = EstimatorService(ctx)
    svc.setup()
    period = msgs.period_ns(cfg.wbc.rate_hz)
    # Stamped and serialised once, outside the timing: the plant's and the bridge's work.
    payloads = []
    for k, tick in enumerate(_service_messages(cfg, ticks, qj), start=1):
        for _, m in tick:
            m.header.stamp_ns, m.header.seq, m.header.source = k * period, k, "plant"
        payloads.append([(topic, m.SerializeToString()) for topic, m in tick])
    published = svc.counts

    def one(i: int) -> None:
        for topic, payload in payloads[i]:
            src.put_raw(topic, payload)
        svc.step()

    samples = _timed(one, len(payloads))
    if published["published"] < len(payloads) - 10:  # the start waits for a full MoCap frame
        raise RuntimeError(f"estimator service published only {dict(published)}")
    return samples


def run(args: argparse.Namespace) -> int:
    cfg = load_robot(args.robot)
    n = WARMUP + args.ticks
    ticks = _inputs(cfg, n, args.seed)
    t0, _, _, _, _, f0 = ticks[0]
    start = (t0, f0.positions.mean(0) - np.mean(cfg.body.base.mocap_leds, 0), np.r_[0, 0, 0, 1.0])

    est = BaseEstimator(cfg)
    est.initialize(*start)
    base = _timed(lambda i: est.update(*ticks[i + 1]), n - 1)
    on_mocap = [tk[5] is not None for tk in ticks[1 + WARMUP :]]
    mocap_ticks = tuple([s for s, m in zip(b, on_mocap, strict=True) if m] for b in base)

    pipe = StateEstimator(cfg)
    pipe.base.initialize(*start)
    qj = pipe.robot.neutral()[pipe.robot.q_index]
    z = np.zeros(len(qj))

    def step(i: int) -> None:
        t, gyro, accel, contacts, _, frame = ticks[i + 1]
        pipe.step(t, qj, z, gyro, accel, contacts, frame)

    result = {
        "benchmark": "estimator",
        "robot": cfg.name,
        "ticks": args.ticks,
        "machine": {"cpus": os.cpu_count(), "loadavg": list(os.getloadavg())},
        **_stats("base_update", base),
        **_stats("base_update_mocap_ticks", mocap_ticks),
        **_stats("full_step", _timed(step, n - 1)),
        **_stats("service_tick", bench_service(cfg, ticks, qj)),
        "rejected": dict(est.rejected),
    }
    if not args.json:
        for key, label in (
            ("base_update", "BaseEstimator.update"),
            ("base_update_mocap_ticks", "BaseEstimator.update, MoCap ticks"),
            ("full_step", "StateEstimator.step (+ kinematics, q, v)"),
            ("service_tick", "EstimatorService tick (+ messages)"),
        ):
            print(format_us(label, result[f"{key}_us"]))
            print(format_us(label + ", CPU", result[f"{key}_cpu_us"]))
    write_result(result, args.out, args.json, "estimator")
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m wblc_hil.services.bench.estimator")
    add_arguments(parser)
    raise SystemExit(run(parser.parse_args()))
