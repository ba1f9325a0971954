"""`wblc-hil sweep ball-impact`: the paper's ball impact (Fig. 10, 0.32 kg at 9 m/s) at
random gait phases and sides, many seeded trials, success rate.

Each trial steps in place (configs/scenarios/step-in-place.yaml), then a ball hits the body
laterally at a time drawn uniformly over one full gait cycle (two steps) after the robot has
settled; the trial succeeds if the robot has not fallen `recover_s` after the impact. The
trials run the controller on the plant through services.closed_loop (truth state, no
middleware), which is what makes 100 trials affordable; `--state` chooses truth or true CoM.
Progress on stderr, one JSON object on stdout, the result also in bench-results/.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import time

import numpy as np

from services.config import load_robot
from services.config.scenario import Impulse, first_decision_time, load_scenario
from services.util.stats import write_result

BALL_MASS_KG = 0.32  # paper Fig. 10
BALL_SPEED_MS = 9.0


def trial_scenario(base, t_hit: float, side: float, recover_s: float, point: tuple[float, float]):
    """step-in-place with one lateral ball impact at t_hit from the +y (side=+1) or -y side;
    `point`: (half width, height) of the body box, where the ball hits its side."""
    hit = Impulse(
        kind="impulse",
        t=t_hit,
        body="body",
        point=(0.0, point[0] * side, point[1]),
        mass=BALL_MASS_KG,
        speed=BALL_SPEED_MS,
        direction=(0.0, -side, 0.0),
    )
    return base.model_copy(update={"duration_s": t_hit + recover_s, "disturbances": [hit]})


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("kind", choices=("ball-impact",))
    p.add_argument("--robot", default="mercury")
    p.add_argument("--trials", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--settle-s", type=float, default=3.0, help="walking before the window")
    p.add_argument("--recover-s", type=float, default=4.0, help="no fall this long after")
    p.add_argument("--state", choices=("truth", "com"), default="truth")
    p.add_argument("--workers", type=int, default=1, help="trials in parallel (processes)")
    p.add_argument("--out", default=None, help="JSON path (default bench-results/)")
    p.add_argument("--json", action="store_true", help="print the JSON result")


def run(args: argparse.Namespace) -> int:
    base = load_scenario("step-in-place")
    cfg = load_robot(args.robot, base.robot_overrides())
    ph = cfg.planner.phases
    cycle = 2.0 * (ph.double_stance_s + 2.0 * ph.transition_s + ph.swing_s)
    t0 = first_decision_time(cfg) + args.settle_s
    box = cfg.body.base.boxes[0]  # the ball hits the side of the body box (robot config)
    hit_point = (float(box.half_size[1]), float(box.pos[2]))
    jobs = []
    for i in range(args.trials):
        rng = np.random.default_rng([args.seed, i])  # trial i is the same however it is run
        t_hit = float(t0 + rng.uniform(0.0, cycle))
        side = float(rng.choice([-1.0, 1.0]))
        phase = (t_hit - t0) / cycle
        jobs.append((args.robot, t_hit, side, args.recover_s, hit_point, args.state, phase))
    trials: list[dict] = []
    w0 = time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
        for tr in pool.imap(_trial, jobs):
            trials.append(tr)
            n_ok = sum(t["success"] for t in trials)
            print(
                f"[sweep] {len(trials)}/{args.trials} t_hit={tr['t_hit']:.3f}s from "
                f"{tr['from']}: {'ok' if tr['success'] else 'FELL'}; {n_ok}/{len(trials)} so far "
                f"({time.perf_counter() - w0:.0f}s)",
                file=sys.stderr,
                flush=True,
            )
            _write(args, trials, cycle, final=len(trials) == args.trials)
    return 0


def _trial(job: tuple) -> dict:
    from services.closed_loop import run as closed_loop

    robot, t_hit, side, recover_s, hit_point, state, phase = job
    base = load_scenario("step-in-place")
    cfg = load_robot(robot, base.robot_overrides())
    sc = trial_scenario(base, t_hit, side, recover_s, hit_point)
    res = closed_loop(cfg, sc.duration_s, sc, state)
    return {
        "t_hit": t_hit,
        "phase": phase,
        "from": "+y" if side > 0 else "-y",
        "success": not res.fell,
        "fall_time": res.fall_time,
        "clipped_steps": res.clipped_steps,
    }


def _write(args: argparse.Namespace, trials: list[dict], cycle: float, final: bool) -> None:
    """The result so far (written after every trial, so a long sweep loses nothing)."""
    n_ok = sum(t["success"] for t in trials)
    result: dict = {
        "benchmark": "sweep-ball-impact",
        "robot": args.robot,
        "ball": {"mass_kg": BALL_MASS_KG, "speed_m_s": BALL_SPEED_MS},
        "state": args.state,
        "trials": len(trials),
        "successes": n_ok,
        "success_rate": n_ok / len(trials) if trials else None,
        "cycle_s": cycle,
        "complete": final,
        "per_trial": trials,
    }
    write_result(result, args.out, args.json and final, "sweep-ball-impact")
