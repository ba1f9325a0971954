"""`wblc-hil bench wblc`: one WBLC tick (model update, KinWBC, DynWBC build and solve) per
phase and QP backend; microseconds p50/p99/max.

States: a standing configuration (both feet on the floor, double support, Table 4 stance
weights) and a mid-swing one (left foot lifted by IK, right foot in contact, swing weights
with Fz_max = 0 on the left, a swing-foot target moving up and forward). Every tick adds a
small seeded random perturbation to q and v and to the targets, so the QP's active set moves
as in a real loop. The solvers run interleaved on the same states (tick by tick), at the
config's tolerance (`wbc.qp_tolerance`; quadprog is exact), so load changes hit them alike;
the config's default (`wbc.solver`, daqp) runs first and is the reference of
`max_rel_deviation_from_<default>` and of the top-level `total_us`.

Sections (per tick, from `WblcOutput.timing_us`): `model_us` state check and pinocchio
update (A with rotor inertia, b + g, J_c, Jc-dot q-dot); `kinwbc_us` task targets and
Jacobians, KinWBC and eq. (17); `dynwbc_build_us`, `dynwbc_solve_us` the QP's build and the
backend call; `dynwbc_us` all of DynWBC; `total_us` the whole `WBLC.step`, timed outside.

The machine's share: per tick, wall time and the thread's CPU time are both recorded; wall
minus CPU (`descheduled_us`) is time the scheduler gave to someone else. CPU time itself
swells when the sibling hyperthread or the hypervisor is busy, so a fixed reference kernel
(`calibration`, ten small matrix products, 20-50 us here) is timed after every tick: its
p50 / p99 over its min is the slowdown the machine imposed at that time, independently of
the controller. Compare runs by their calibration too: on a shared machine the same code
measured 1.5-2x apart within an hour.
"""

from __future__ import annotations

import argparse
import gc
import importlib.util
import os
import time

import numpy as np
import pinocchio as pin

from wblc_hil.services.config import RobotConfig, load_robot
from wblc_hil.services.robot.model import RobotModel
from wblc_hil.services.util.stats import format_us, percentiles_us, write_result
from wblc_hil.services.wbc.qp import SOLVERS
from wblc_hil.services.wbc.wblc import WBLC, BodyTarget, SwingTarget, WblcInput

PHASES = ("double_support", "swing")
SECTIONS = ("model_us", "kinwbc_us", "dynwbc_build_us", "dynwbc_solve_us", "dynwbc_us")


def installed_solvers() -> list[str]:
    return [s for s in SOLVERS if importlib.util.find_spec(s) is not None]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="mercury")
    p.add_argument("--ticks", type=int, default=3000, help="timed ticks per phase and solver")
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--solvers", nargs="+", default=None, help=f"default: the installed ones of {SOLVERS}"
    )
    p.add_argument("--formulation", choices=["full", "reduced"], default=None)
    p.add_argument("--json", action="store_true", help="print the JSON result")
    p.add_argument("--out", default=None, help="JSON file (default bench-results/wblc.json)")


def swing_state(w: WBLC, lift: float = 0.07, forward: float = 0.03) -> np.ndarray:
    """Standing q with the left foot moved by (forward, 0, lift) by joint-space IK."""
    r = w.robot
    q, _ = w.standing_state()
    side = r.cfg.sides.index("left")
    frame = r.contact_frames[side]
    r.update(q, np.zeros(r.nv))
    goal = r.frame_position(frame) + np.array([forward, 0.0, lift])
    for _ in range(30):
        r.update(q, np.zeros(r.nv))
        err = goal - r.frame_position(frame)
        if np.linalg.norm(err) < 1e-9:
            break
        J = r.frame_jacobian(frame)[:3].copy()
        J[:, :6] = 0.0
        dq = np.linalg.lstsq(J, err, rcond=None)[0]
        q = pin.integrate(r.model, q, dq)
    return q


class Scenario:
    """Seeded per-tick states and targets of one phase."""

    def __init__(self, w: WBLC, phase: str, n: int, seed: int):
        r = w.robot
        rng = np.random.default_rng(seed)
        if phase == "double_support":
            q0, _ = w.standing_state()
            contact = (True, True)
        else:
            q0 = swing_state(w)
            contact = (True, False)
        r.update(q0, np.zeros(r.nv))
        foot = r.frame_position(r.contact_frames[1])
        height = q0[2]
        feet = w.default_feet(contact)
        self.ticks = []
        for _ in range(n):
            q = q0.copy()
            q[:3] += rng.normal(0, 0.002, 3)
            rot = pin.exp3(rng.normal(0, 0.01, 3))
            q[3:7] = pin.Quaternion(rot @ pin.Quaternion(q0[3:7]).matrix()).coeffs()
            q[7:] += rng.normal(0, 0.01, r.n_joints)
            v = rng.normal(0, 0.05, r.nv)
            body = BodyTarget(height + rng.normal(0, 0.002), *rng.normal(0, 0.01, 2))
            swing = None
            if phase == "swing":
                swing = SwingTarget(
                    "left",
                    foot + np.array([0.01, 0.0, 0.01]) + rng.normal(0, 0.002, 3),
                    np.array([0.3, 0.0, 0.2]) + rng.normal(0, 0.02, 3),
                    np.array([0.0, 0.0, -2.0]) + rng.normal(0, 0.2, 3),
                )
            self.ticks.append((q, v, WblcInput(body, feet, contact, swing)))


_CAL_A = np.random.default_rng(0).normal(size=(12, 12))


def _calibration_kernel() -> None:
    """Fixed small-numpy work: the same op mix as a WBLC tick, for the machine's slowdown."""
    x = _CAL_A
    for _ in range(10):
        x = (x @ _CAL_A) * 0.1
        x[3:6] -= x[:3]


def _summary(rec: dict[str, list[float]]) -> dict:
    out = {}
    for k, v in rec.items():
        a = np.asarray(v)
        out[k] = {**percentiles_us(a * 1e-6), "min": float(a.min())}
    return out


def bench(cfg: RobotConfig, solvers: list[str], args: argparse.Namespace) -> dict:
    robot = RobotModel(cfg)
    ws = {s: WBLC(cfg, robot, solver=s, formulation=args.formulation) for s in solvers}
    ref = solvers[0]
    result: dict = {}
    for k, phase in enumerate(PHASES):
        sc = Scenario(ws[ref], phase, args.warmup + args.ticks, args.seed + k)
        keys = ("total_us", "cpu_total_us", "descheduled_us", *SECTIONS, "iterations")
        rec = {s: {key: [] for key in keys} for s in solvers}
        cal: list[float] = []
        failed = dict.fromkeys(solvers, 0)
        dev = dict.fromkeys(solvers, 0.0)
        clock, cpu = time.perf_counter_ns, time.thread_time_ns
        gc.collect()
        gc.disable()  # a collection pause is real but not the controller's; see README
        try:
            for i, (q, v, inp) in enumerate(sc.ticks):
                x_ref = None
                for s, w in ws.items():
                    c0, t0 = cpu(), clock()
                    out = w.step(q, v, inp)
                    t1, c1 = clock(), cpu()
                    if x_ref is None:
                        x_ref = out.dyn.x
                    if i < args.warmup:
                        continue
                    r = rec[s]
                    r["total_us"].append((t1 - t0) * 1e-3)
                    r["cpu_total_us"].append((c1 - c0) * 1e-3)
                    r["descheduled_us"].append(max(0, (t1 - t0) - (c1 - c0)) * 1e-3)
                    for key in SECTIONS:
                        r[key].append(out.timing_us[key])
                    r["iterations"].append(out.dyn.iterations)
                    failed[s] += not out.ok
                    d = np.abs(out.dyn.x - x_ref) / (1 + np.abs(x_ref))
                    dev[s] = max(dev[s], float(d.max()))
                t0 = clock()
                _calibration_kernel()
                if i >= args.warmup:
                    cal.append((clock() - t0) * 1e-3)
        finally:
            gc.enable()
        per = {}
        for s in solvers:
            its = rec[s].pop("iterations")
            per[s] = {
                **_summary(rec[s]),
                "iterations": {"p50": float(np.median(its)), "max": int(max(its))},
                "failed_ticks": failed[s],
                "max_rel_deviation_from_" + ref: dev[s],
            }
        c = _summary({"kernel_us": cal})["kernel_us"]
        result[phase] = {
            "total_us": per[ref]["total_us"],
            "solvers": per,
            "calibration": {
                "kernel_us": c,
                "slowdown_p50": c["p50"] / c["min"],
                "slowdown_p99": c["p99"] / c["min"],
            },
        }
    return result


def run(args: argparse.Namespace) -> int:
    cfg = load_robot(args.robot)
    solvers = args.solvers or installed_solvers()
    default = cfg.wbc.solver
    solvers = [default, *[s for s in solvers if s != default]]  # the default first: reference
    res = bench(cfg, solvers, args)
    w = cfg.wbc
    result = {
        "benchmark": "wblc",
        "robot": cfg.name,
        "default_solver": default,
        "formulation": args.formulation or w.formulation,
        "contact_model": w.contact_model,
        "qp_tolerance": w.qp_tolerance,
        "ticks": args.ticks,
        "machine": {"cpus": os.cpu_count(), "loadavg": list(os.getloadavg())},
        **res,
    }
    if not args.json:
        for phase in PHASES:
            for s, r in res[phase]["solvers"].items():
                for key in ("total_us", "cpu_total_us", "descheduled_us", *SECTIONS):
                    print(format_us(f"{phase} {s} {key}", r[key]))
                print(f"{phase} {s}: iterations {r['iterations']}, failed {r['failed_ticks']}")
            c = res[phase]["calibration"]
            print(
                f"{phase} machine: reference kernel slowdown p50 {c['slowdown_p50']:.2f}x, "
                f"p99 {c['slowdown_p99']:.2f}x (min {c['kernel_us']['min']:.1f} us)"
            )
    write_result(result, args.out, args.json, "wblc")
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m wblc_hil.services.bench.wblc")
    add_arguments(parser)
    raise SystemExit(run(parser.parse_args()))
