"""Benchmark of one estimator tick (the 1.5 kHz critical path),
`python -m wblc_hil.services.bench.estimator`
or `wblc-hil bench estimator`.

Inputs are recorded from the real plant (firmware_sim Plant + SensorSuite, seeded) with the base
on its support, the joints held by the boards' PD law and the torso swayed by seeded pushes:
IMU every tick, MoCap at its own rate (500 Hz: a frame every 3rd tick at 1.5 kHz) with the
sensor model's occlusions, both feet in stance (two kinematic rows every tick, the steady state
that costs most) and the SEA spring torques for the force test behind the switches. Recording
is outside the timing. Timed:
- `BaseEstimator.update` (the Kalman filter and orientation; feet from the kinematics,
  precomputed), over all ticks and over MoCap ticks only;
- `StateEstimator.step` (+ leg kinematics, the leg-force contact test, switches, joint checks
  and the pinocchio (q, v)): the full tick on arrays (the service runs the same tick on the
  plain lists it decodes, `step_values`, without the array conversions and views);
- the `EstimatorService` tick over an in-process bus (+ validation and decoding of the four
  input messages, encoding and publishing of BaseEstimate).
`--profile` adds the cost of each part of the full tick (orientation, kinematics, filter
predict / update, MoCap handling, contact detection): the part's methods wrapped in a timer
(~0.1 us of wrapper each), per tick and per call.

Prints p50/p99/max in microseconds, wall clock and the thread's CPU time (`*_cpu_us`: what the
estimator itself costs, without the time a shared machine takes the core away), garbage
collector off while timing, and writes JSON (default bench-results/estimator.json). A fixed
reference kernel timed after each full step gives the machine's slowdown at the time (its
p50 and p99 over its minimum): on a shared machine read the full step's numbers with it.
"""

from __future__ import annotations

import argparse
import gc
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from wblc_hil.firmware_sim.plant import ForceWindow, Plant
from wblc_hil.firmware_sim.sensors import SensorSuite
from wblc_hil.services import msgs
from wblc_hil.services.config import load_robot
from wblc_hil.services.config.deployment import load_deployment
from wblc_hil.services.estimator import kalman
from wblc_hil.services.estimator.base import BaseEstimator, MocapFrame
from wblc_hil.services.estimator.joints import LegKinematics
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
    p.add_argument("--profile", action="store_true", help="also time each part of the tick")
    p.add_argument("--json", action="store_true", help="print the JSON result")
    p.add_argument("--out", default=None, help="JSON file (default bench-results/estimator.json)")


@dataclass
class Tick:
    """One control tick's sensor readings, as the service hands them to the estimator."""

    t: float
    q: np.ndarray  # absolute joint encoders
    motor_qd: np.ndarray  # joint-referred motor rates
    gyro: np.ndarray
    accel: np.ndarray
    closed: np.ndarray  # contact switches
    tau: np.ndarray  # SEA spring torques
    frame: MocapFrame | None  # a new MoCap frame, else None
    frame_no: int  # number of the latest frame (service messages)
    capture_k: int  # the tick it was captured at


def _inputs(cfg, n: int, seed: int) -> list[Tick]:
    """n ticks of the held, swayed plant (module docstring)."""
    period = 1.0 / cfg.wbc.rate_hz
    plant = Plant(cfg, seed=seed)
    sensors = SensorSuite(plant, cfg.sensors, seed=seed, period=period)
    plant.set_support(True)
    nj = len(cfg.joint_names)
    act = [cfg.actuator_of(j) for j in cfg.joint_names]
    kp, kd = np.array([a.kp for a in act]), np.array([a.kd for a in act])
    plant.set_motor_command(plant.joint_position(), np.zeros(nj), kp, kd, np.zeros(nj))
    rng = np.random.default_rng(seed)
    freq, phase = rng.uniform(0.7, 1.8, 3), rng.uniform(0, 2 * np.pi, 3)
    amp = 150.0 * np.array([1.0, 0.7, 0.5])
    w = 0.01
    for t0 in np.arange(0.0, n * period + w, w):
        f = amp * np.sin(2 * np.pi * freq * t0 + phase)
        plant.add_force(ForceWindow(cfg.body.base.name, f, float(t0), w, point=np.r_[0, 0, 0.3]))
    out, frame_no, capture_k = [], 0, 0
    for k in range(n):
        s = sensors.sample()
        tau = plant.spring_torque().copy()
        m = s.mocap
        frame = None
        if m.new:
            frame_no, capture_k = frame_no + 1, k
            frame = MocapFrame(m.t, m.positions.copy(), ~m.occluded)
        e = s.encoders
        out.append(Tick(s.imu.t, e.q_joint.copy(), e.qd_motor.copy(), s.imu.gyro.copy(),
                        s.imu.accel.copy(), s.contacts.copy(), tau, frame, frame_no,
                        capture_k))  # fmt: skip
        plant.step(cfg.substeps)
    return out


_CAL_V = np.arange(12.0)


def _calibration_kernel() -> None:
    """Fixed work in the estimator tick's op mix (float arithmetic on tuples, a few small
    numpy calls), ~10 us: timed after each tick, its p50 / p99 over its min is the slowdown
    the machine imposed at the time (a busy sibling hyperthread or hypervisor swells CPU
    time too), independently of the estimator."""
    a, b, c = 0.1, 0.2, 0.3
    for _ in range(40):
        a, b, c = b * c - a * 0.5, c * a + b * 0.25, a * b - c * 0.125
    v = np.array((a, b, c, a, b, c))
    (_CAL_V[:6] + v).tolist()


def _timed(
    fn: Callable[[int], object], n: int, calibration: list[float] | None = None
) -> tuple[list[float], list[float]]:
    """(wall, thread CPU) seconds of fn(i) for i in 0..n-1, the first WARMUP calls untimed;
    `calibration`: also time the reference kernel after each call (seconds appended)."""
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
            if calibration is not None:
                s = clock()
                _calibration_kernel()
                if i >= WARMUP:
                    calibration.append((clock() - s) * 1e-9)
    finally:
        gc.enable()
    return wall, own


def _stats(name: str, timed: tuple[list[float], list[float]]) -> dict:
    return {f"{name}_us": percentiles_us(timed[0]), f"{name}_cpu_us": percentiles_us(timed[1])}


def _only(timed: tuple[list[float], list[float]], keep: list[bool]):
    return tuple([s for s, k in zip(x, keep, strict=True) if k] for x in timed)


def _service_messages(ticks: list[Tick], period_ns: int) -> list[list[tuple[K.Topic, object]]]:
    """The two input messages of each tick, as the plant and the bridge send them: the
    SensorFrame (IMU, MoCap every tick: the latest frame with its number and capture stamp,
    occluded LEDs flagged, value 0; the contact switches) and the JointState, tick k stamped
    (k + 1) period (0 reads as no stamp)."""
    out = []

    def v3(dst, a) -> None:
        dst.x, dst.y, dst.z = float(a[0]), float(a[1]), float(a[2])

    last = None
    for i, tk in enumerate(ticks):
        last = tk.frame or last
        f = msgs.SensorFrame(tick=i + 1, period_ns=period_ns)
        v3(f.imu.gyro, tk.gyro)
        v3(f.imu.accel, tk.accel)
        f.mocap.frame, f.mocap.capture_stamp_ns = tk.frame_no, (tk.capture_k + 1) * period_ns
        if last is not None:
            for p, vis in zip(last.positions, last.visible, strict=True):
                led = f.mocap.leds.add(occluded=not vis)
                v3(led.position, p if vis else np.zeros(3))
        f.contacts.closed.extend(tk.closed.tolist())
        n = len(tk.q)
        js = msgs.JointState(q=tk.q, qd=tk.motor_qd, motor_q=tk.q, motor_qd=tk.motor_qd,
                             tau=tk.tau, fresh=[True] * n)  # fmt: skip
        out.append([(K.SENSORS, f), (K.JOINT_STATE, js)])
    return out


def bench_service(cfg, ticks: list[Tick]) -> tuple[list[float], list[float]]:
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
    for k, tick in enumerate(_service_messages(ticks, period), start=1):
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


def _step_fn(pipe: StateEstimator, ticks: list[Tick]) -> Callable[[int], object]:
    fresh = np.ones(len(ticks[0].q), dtype=bool)

    def step(i: int) -> None:
        tk = ticks[i]
        pipe.step(tk.t, tk.q, tk.motor_qd, tk.gyro, tk.accel, tk.closed, tk.frame, fresh,
                  joint_torque=tk.tau)  # fmt: skip

    return step


# The parts of the full tick, as (label, object path from the StateEstimator or "kalman" for
# services.estimator.kalman's functions, method): the profile wraps each method in a timer.
# Nested parts (the filter's predict inside propagate) are reported on their own and are
# included in their parent's time too. A method this estimator lacks is left out (the list is
# of the current code; the numbers of the code before the float-based tick are in that
# commit's message).
PARTS = (
    ("joint checks", "", "_joints"),
    ("leg forces + kinematics (contact test)", "leg_load", "update_lists"),
    ("contact switches", "contact", "update_reading"),
    ("leg kinematics (no force test)", "kinematics", "foot_in_base_list"),
    ("base: all below", "base", "_step"),
    ("base: propagate (gyro, accel)", "base", "_propagate"),
    ("base: filter predict", "kalman", "predict"),
    ("base: touchdown clones", "base", "_contacts"),
    ("base: correct (feet + MoCap)", "base", "_correct"),
    ("base: MoCap rows (+ orientation)", "base", "_mocap_rows"),
    ("base: orientation from LEDs", "base", "_orientation_from_triad"),
    ("base: filter update", "kalman", "update_rows"),
    ("base: state out", "base", "state"),
)


def profile(cfg, ticks: list[Tick], start) -> dict:
    """Per part of the full tick: mean us per tick and p50 per call (module docstring). The
    parts are this version's methods; a tick's rest (input conversion, (q, v), the Estimate) is
    the full step minus the top-level parts."""
    pipe = StateEstimator(cfg, motor_velocity_is_joint_referred=True)
    pipe.base.initialize(*start)
    clock = time.perf_counter_ns
    spent: dict[str, list[int]] = {}
    patched = []  # (module, name, function): restored at the end
    for label, path, name in PARTS:
        obj = kalman if path == "kalman" else pipe
        for a in filter(None, path.split(".")) if obj is pipe else ():
            obj = getattr(obj, a, None)
        inner = getattr(obj, name, None)
        if inner is None:  # a part this version of the estimator does not have
            continue
        calls = spent.setdefault(label, [])

        def timed(*a, _f=inner, _c=calls, **kw):
            s = clock()
            r = _f(*a, **kw)
            _c.append(clock() - s)
            return r

        if obj is kalman:
            patched.append((obj, name, inner))
        setattr(obj, name, timed)
    step = _step_fn(pipe, ticks)
    n = len(ticks) - WARMUP
    try:
        for i in range(WARMUP):
            step(i)
        for calls in spent.values():
            calls.clear()
        gc.disable()
        for i in range(WARMUP, len(ticks)):
            step(i)
    finally:
        gc.enable()
        for module, name, f in patched:
            setattr(module, name, f)
    return {
        label: {
            "us_per_tick": sum(c) * 1e-3 / n,
            "calls_per_tick": len(c) / n,
            "p50_us_per_call": float(np.median(c)) * 1e-3 if c else 0.0,
        }
        for label, c in spent.items()
    }


def run(args: argparse.Namespace) -> int:
    cfg = load_robot(args.robot)
    n = WARMUP + args.ticks
    ticks = _inputs(cfg, n + 1, args.seed)
    f0 = ticks[0].frame
    start = (ticks[0].t, f0.positions.mean(0) - np.mean(cfg.body.base.mocap_leds, 0),
             np.r_[0, 0, 0, 1.0])  # fmt: skip
    on_mocap = [tk.frame is not None for tk in ticks[1 + WARMUP :]]

    kin = LegKinematics(StateEstimator(cfg).robot)
    feet = [kin.foot_in_base(tk.q) for tk in ticks]
    est = BaseEstimator(cfg)
    est.initialize(*start)

    def base_update(i: int) -> None:
        tk = ticks[i + 1]
        est.update(tk.t, tk.gyro, tk.accel, tk.closed, feet[i + 1], tk.frame)

    base = _timed(base_update, n)

    pipe = StateEstimator(cfg, motor_velocity_is_joint_referred=True)
    pipe.base.initialize(*start)
    step = _step_fn(pipe, ticks)
    cal: list[float] = []
    full = _timed(lambda i: step(i + 1), n, cal)
    c = percentiles_us(cal)
    c["min"] = min(cal) * 1e6

    result = {
        "benchmark": "estimator",
        "robot": cfg.name,
        "ticks": args.ticks,
        "inputs": "held, swayed plant (seeded): IMU every tick, MoCap every 3rd, both feet loaded",
        "machine": {"cpus": os.cpu_count(), "loadavg": list(os.getloadavg())},
        **_stats("base_update", base),
        **_stats("base_update_mocap_ticks", _only(base, on_mocap)),
        **_stats("full_step", full),
        **_stats("full_step_mocap_ticks", _only(full, on_mocap)),
        **_stats("full_step_other_ticks", _only(full, [not m for m in on_mocap])),
        **_stats("service_tick", bench_service(cfg, ticks)),
        "calibration": {
            "kernel_us": c,
            "slowdown_p50": c["p50"] / c["min"],
            "slowdown_p99": c["p99"] / c["min"],
        },
        "rejected": {"base": dict(est.rejected), "full_step": dict(pipe.rejected)},
    }
    if args.profile:
        result["profile"] = profile(cfg, ticks, start)
    if not args.json:
        for key, label in (
            ("base_update", "BaseEstimator.update"),
            ("base_update_mocap_ticks", "BaseEstimator.update, MoCap ticks"),
            ("full_step", "StateEstimator.step (full tick)"),
            ("full_step_mocap_ticks", "StateEstimator.step, MoCap ticks"),
            ("full_step_other_ticks", "StateEstimator.step, other ticks"),
            ("service_tick", "EstimatorService tick (+ messages)"),
        ):
            print(format_us(label, result[f"{key}_us"]))
            print(format_us(label + ", CPU", result[f"{key}_cpu_us"]))
        for label, p in result.get("profile", {}).items():
            per_tick, calls, per_call = p["us_per_tick"], p["calls_per_tick"], p["p50_us_per_call"]
            print(f"  {label:<36s} {per_tick:7.2f} us/tick", end="")
            print(f" {calls:5.2f} calls/tick {per_call:7.2f} us/call")
        k = result["calibration"]
        load = ", ".join(f"{x:.2f}" for x in result["machine"]["loadavg"])
        print(
            f"machine during the full step: reference kernel slowdown p50 {k['slowdown_p50']:.2f}x"
            f", p99 {k['slowdown_p99']:.2f}x (min {k['kernel_us']['min']:.1f} us); load {load}"
        )
        print(f"rejected: {result['rejected']}")
    write_result(result, args.out, args.json, "estimator")
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m wblc_hil.services.bench.estimator")
    add_arguments(parser)
    raise SystemExit(run(parser.parse_args()))
