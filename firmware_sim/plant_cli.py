"""`wblc-hil plant`: step the MuJoCo plant alone, its motors held at the initial pose by a
simple motor-position PD (the board gains of the config), and report what happened.

Unsupported, a passive-ankle biped with locked joints is an inverted pendulum and falls;
`--support` holds the base with the bring-up PD instead.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from wblc_hil.firmware_sim.plant import Plant
from wblc_hil.firmware_sim.sensors import SensorSuite
from wblc_hil.services.config import load_robot


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="mercury", help="name in configs/robots/ or a YAML path")
    p.add_argument("--duration", type=float, default=2.0, help="sim seconds")
    p.add_argument("--support", action="store_true", help="hold the base with the bring-up PD")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    if not args.duration > 0:
        raise SystemExit("wblc-hil plant: --duration must be > 0")
    cfg = load_robot(args.robot)
    plant = Plant(cfg, seed=args.seed)
    sensors = SensorSuite(plant, cfg.sensors, plant.seed, 1.0 / cfg.wbc.rate_hz)
    plant.set_support(args.support)
    acts = [cfg.actuator_of(n) for n in plant.joint_names]
    kp = np.array([a.kp for a in acts])
    kd = np.array([a.kd for a in acts])
    q0 = plant.motor_position()
    zero = np.zeros_like(q0)
    ticks = round(args.duration * cfg.wbc.rate_hz)
    min_height = np.inf
    t0 = time.perf_counter()
    for _ in range(ticks):
        plant.set_motor_command(q0, zero, kp, kd, zero)
        plant.step(cfg.substeps)
        sensors.sample()
        min_height = min(min_height, plant.data.qpos[2])
    wall = time.perf_counter() - t0
    gt = plant.ground_truth()
    out = {
        "robot": cfg.name,
        "sim_time_s": plant.time,
        "wall_time_s": wall,
        "realtime_factor": plant.time / wall,
        "support": bool(args.support),
        "final_base_pos": gt.base_pos.tolist(),
        "min_base_height": float(min_height),
        "finite": bool(np.all(np.isfinite(plant.data.qpos))),
        "contact_forces": gt.contact_forces.tolist(),
    }
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>18s}: {v}")
    return 0
