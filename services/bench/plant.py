"""`wblc-hil bench plant`: one control tick of the plant with sensors (motor command, plant
steps, sensor sampling), for each robot; microseconds p50/p99/max and real-time factor.

Two loads: `held` (base held by the bring-up support, feet loaded: the standing case) and
`free` (joints held by the board PD, unsupported: the robot falls and lies on the ground,
the contact-heavy case).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from wblc_hil.firmware_sim.plant import Plant
from wblc_hil.firmware_sim.sensors import SensorSuite
from wblc_hil.services.config import load_robot
from wblc_hil.services.util.stats import format_us, percentiles_us, write_result


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", nargs="+", default=["mercury", "draco"])
    p.add_argument("--duration", type=float, default=3.0, help="sim seconds per load")
    p.add_argument("--json", action="store_true", help="print the JSON result")
    p.add_argument("--out", default=None, help="JSON file (default bench-results/plant.json)")


def bench_robot(robot: str, duration: float, held: bool) -> dict:
    cfg = load_robot(robot)
    plant = Plant(cfg)
    sensors = SensorSuite(plant, cfg.sensors, cfg.seed, 1.0 / cfg.wbc.rate_hz)
    plant.set_support(held)
    acts = [cfg.actuator_of(n) for n in plant.joint_names]
    kp = np.array([a.kp for a in acts])
    kd = np.array([a.kd for a in acts])
    q0 = plant.motor_position()
    zero = np.zeros_like(q0)
    n = round(duration * cfg.wbc.rate_hz)
    samples = np.empty(n)
    clock = time.perf_counter
    t_start, cpu_start = clock(), time.process_time()
    for i in range(n):
        t0 = clock()
        plant.set_motor_command(q0, zero, kp, kd, zero)
        plant.step(cfg.substeps)
        sensors.sample()
        samples[i] = clock() - t0
    wall, cpu = clock() - t_start, time.process_time() - cpu_start
    return {
        "tick_us": percentiles_us(samples),
        "realtime_factor": plant.time / wall,
        # sim time per CPU second of this process: what the plant sustains on an idle core
        # (wall-clock RTF also counts the time other processes held the CPU)
        "realtime_factor_cpu": plant.time / cpu,
        "realtime_factor_p50": 1.0 / (cfg.wbc.rate_hz * float(np.median(samples))),
        "control_rate_hz": cfg.wbc.rate_hz,
        "plant_timestep_s": cfg.plant.timestep_s,
        "substeps": cfg.substeps,
    }


def run(args: argparse.Namespace) -> int:
    result: dict = {"benchmark": "plant", "robots": {}}
    for robot in args.robots:
        result["robots"][robot] = {}
        for load in ("held", "free"):
            r = bench_robot(robot, args.duration, held=(load == "held"))
            result["robots"][robot][load] = r
            if not args.json:
                print(
                    format_us(f"{robot} {load} tick", r["tick_us"]),
                    f"  RTF {r['realtime_factor']:.1f}x (CPU {r['realtime_factor_cpu']:.1f}x,"
                    f" p50 {r['realtime_factor_p50']:.1f}x)",
                )
    write_result(result, args.out, args.json, "plant")
    return 0
