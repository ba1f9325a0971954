"""`wblc-hil sweep {ball-impact,push}`: seeded disturbance trials while stepping in place.

Each trial steps in place (configs/scenarios/step-in-place.yaml); after the robot has settled
(`--settle-s` past the support release) it receives one disturbance at a time drawn uniformly
over one full gait cycle (two steps), and succeeds if it has not fallen `--recover-s` later.

- `ball-impact`: the paper's ball (Fig. 10, 0.32 kg at 9 m/s) hits the side of the body box
  from +y or -y (random side). Its failures cluster by gait phase, so the success rate is
  tabled and plotted per phase bin (`--phase-bins`).
- `push` ("N pushes of random direction, magnitude and gait phase; success rate versus
  impulse"): a horizontal push of uniform direction and impulse magnitude uniform in
  [`--impulse-min`, `--impulse-max`] N s, tabled and plotted per impulse bin (`--bin-ns`), with
  a polar plot of direction vs impulse marking the falls.

The trials run the controller on the plant through services.analysis.closed_loop (truth state, no
middleware), which is what makes 100 trials affordable; `--state` chooses truth or true CoM.
Trial i draws from np.random.default_rng([seed, i]) only, so it is the same trial whatever
`--trials` and `--workers` are. Progress and the final table on stderr; the JSON result (per
trial records and the bins) is rewritten after every trial in bench-results/ (or `--out`),
the PNG plot next to it (or `--plot`); `--json` also prints the final JSON on stdout.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import multiprocessing
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from wblc_hil.services.config import load_robot
from wblc_hil.services.config.scenario import (
    ForceWindow,
    Impulse,
    Scenario,
    first_decision_time,
    load_scenario,
)
from wblc_hil.services.util.stats import write_result

BALL_MASS_KG = 0.32  # paper Fig. 10
BALL_SPEED_MS = 9.0
BASE_SCENARIO = "step-in-place"
KINDS = ("ball-impact", "push")


@dataclass(frozen=True)
class Setup:
    """What every trial of a sweep shares (picklable: it goes to the worker processes)."""

    kind: str
    robot: str
    state: str
    t0: float  # robot time the disturbance window opens (support release + settle)
    cycle_s: float  # one gait cycle, two steps (nominal phase durations)
    recover_s: float
    push_s: float  # push: force window length
    box_half_size: tuple[float, float, float]  # the body box (robot config), body frame
    box_pos: tuple[float, float, float]


def gait_cycle_s(cfg) -> float:
    """Nominal two-step cycle: each step is double stance, two transitions and a swing."""
    ph = cfg.planner.phases
    return 2.0 * (ph.double_stance_s + 2.0 * ph.transition_s + ph.swing_s)


def make_setup(args: argparse.Namespace) -> Setup:
    base = load_scenario(BASE_SCENARIO)
    cfg = load_robot(args.robot, base.robot_overrides())
    box = cfg.body.base.boxes[0]  # disturbances act on the body box (robot config)
    return Setup(
        kind=args.kind,
        robot=args.robot,
        state=args.state,
        t0=first_decision_time(cfg) + args.settle_s,
        cycle_s=gait_cycle_s(cfg),
        recover_s=args.recover_s,
        push_s=args.push_s,
        box_half_size=tuple(float(v) for v in box.half_size),
        box_pos=tuple(float(v) for v in box.pos),
    )


# --- trial generation ------------------------------------------------------------------------
def plan_trials(
    setup: Setup, seed: int, n: int, impulse_range: tuple[float, float] = (0.0, 8.0)
) -> list[dict]:
    """The n trials' random draws; trial i uses only rng([seed, i]) (never the worker count).

    The draw order is fixed per kind; ball-impact keeps its original order (time, then side)
    so earlier ball-impact results stay reproducible."""
    trials = []
    for i in range(n):
        rng = np.random.default_rng([seed, i])
        t = float(setup.t0 + rng.uniform(0.0, setup.cycle_s))
        tr: dict = {"i": i, "phase": (t - setup.t0) / setup.cycle_s}
        if setup.kind == "ball-impact":
            side = float(rng.choice([-1.0, 1.0]))
            tr.update({"t_hit": t, "side": side, "from": "+y" if side > 0 else "-y"})
        elif setup.kind == "push":
            angle = float(rng.uniform(0.0, 2.0 * math.pi))  # uniform in the horizontal plane
            impulse = float(rng.uniform(*impulse_range))
            tr.update(
                t_push=t,
                impulse_Ns=impulse,
                direction=[math.cos(angle), math.sin(angle)],
                direction_deg=math.degrees(angle),
                push_s=setup.push_s,
                force_N=impulse / setup.push_s,
            )
        else:
            raise ValueError(f"unknown sweep kind {setup.kind!r}")
        trials.append(tr)
    return trials


# --- scenarios -------------------------------------------------------------------------------
def _with_disturbances(base: Scenario, duration_s: float, disturbances: list) -> Scenario:
    """`base` with a new length and disturbances, validated (model_copy would skip the
    scenario's checks, e.g. a disturbance after the end)."""
    data = base.model_dump()
    data.update(duration_s=duration_s, disturbances=[d.model_dump() for d in disturbances])
    return Scenario.model_validate(data)


def ball_scenario(
    base: Scenario, t_hit: float, side: float, recover_s: float, point: tuple[float, float]
) -> Scenario:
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
    return _with_disturbances(base, t_hit + recover_s, [hit])


def push_scenario(
    base: Scenario,
    t_push: float,
    direction: tuple[float, float],
    impulse_Ns: float,
    push_s: float,
    recover_s: float,
    point: tuple[float, float, float],
) -> Scenario:
    """step-in-place with one horizontal push: force impulse/push_s along `direction` (world
    x/y, normalised here) over [t_push, t_push + push_s), through `point` (body frame).

    A force window rather than an Impulse: the issue asks for pushes (Fig. 11, a person's
    hands), which last a good fraction of a step, so the robot's feet and controller act
    while it is pushed; an Impulse is an instantaneous velocity jump (a ball, Fig. 10). The
    point is the body box centre: a horizontal force's moment is the same anywhere on its
    line of action, so this is a push on the box side at centre height from any direction.
    The trial runs recover_s past the end of the push. A zero impulse is no disturbance (a
    force window must have a nonzero force)."""
    d = np.array([direction[0], direction[1], 0.0], dtype=float)
    d /= np.linalg.norm(d)
    force = d * (impulse_Ns / push_s)
    pushes = []
    if impulse_Ns > 0:
        pushes.append(
            ForceWindow(
                kind="force",
                t=t_push,
                duration_s=push_s,
                body="body",
                point=point,
                force=tuple(float(f) for f in force),
            )
        )
    return _with_disturbances(base, t_push + push_s + recover_s, pushes)


def scenario_for(setup: Setup, base: Scenario, trial: dict) -> Scenario:
    """The scenario of one planned trial."""
    if setup.kind == "ball-impact":
        hit_point = (setup.box_half_size[1], setup.box_pos[2])
        return ball_scenario(base, trial["t_hit"], trial["side"], setup.recover_s, hit_point)
    return push_scenario(
        base,
        trial["t_push"],
        tuple(trial["direction"]),
        trial["impulse_Ns"],
        setup.push_s,
        setup.recover_s,
        setup.box_pos,
    )


def event_time(trial: dict) -> float:
    return trial["t_hit"] if "t_hit" in trial else trial["t_push"]


# --- running ---------------------------------------------------------------------------------
@lru_cache(maxsize=4)
def _base_and_cfg(robot: str):
    """Loaded once per process (a worker runs many trials; both are frozen)."""
    base = load_scenario(BASE_SCENARIO)
    return base, load_robot(robot, base.robot_overrides())


def run_trial(job: tuple[Setup, dict]) -> dict:
    """One trial on the closed loop: the planned trial plus its outcome."""
    from wblc_hil.services.analysis.closed_loop import run as closed_loop

    setup, trial = job
    base, cfg = _base_and_cfg(setup.robot)
    sc = scenario_for(setup, base, trial)
    res = closed_loop(cfg, sc.duration_s, sc, setup.state)
    t = event_time(trial)
    # Where in the step the disturbance really came: the nominal phase drifts from the
    # planner's, since a swing ends early on contact.
    last = [td for td in res.touchdowns if td.time <= t]
    return {
        **trial,
        "success": not res.fell,
        "fall_time": res.fall_time,
        "fall_reason": res.fall_reason,
        "fell_before": bool(res.fell and res.fall_time is not None and res.fall_time < t),
        "last_touchdown": None
        if not last
        else {"side": last[-1].side, "since_s": t - last[-1].time},
        "clipped_steps": res.clipped_steps,
    }


def run_trials(jobs: list, workers: int, fn: Callable[[tuple], dict] = run_trial) -> Iterator[dict]:
    """fn over jobs, results in job order; in this process for one worker (no spawn cost),
    else in a spawn pool (fresh processes, no forked copies of loaded native libraries)."""
    if workers <= 1 or len(jobs) <= 1:
        yield from map(fn, jobs)
        return
    with multiprocessing.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
        yield from pool.imap(fn, jobs)


# --- bins, table, plot -----------------------------------------------------------------------
def impulse_edges(lo: float, hi: float, width: float) -> np.ndarray:
    """Bin edges of `width` on a grid of `width` covering [lo, hi]."""
    a = math.floor(lo / width + 1e-9) * width
    b = math.ceil(hi / width - 1e-9) * width
    n = max(1, round((b - a) / width))
    return a + width * np.arange(n + 1)


def phase_edges(n: int) -> np.ndarray:
    return np.linspace(0.0, 1.0, n + 1)


def bin_rates(values, successes, edges) -> list[dict]:
    """Success counts per bin [lo, hi) (the last bin also holds hi); rate None for an empty
    bin. Values outside the edges are in no bin."""
    v = np.asarray(values, dtype=float)
    ok = np.asarray(successes, dtype=bool)
    edges = np.asarray(edges, dtype=float)
    idx = np.searchsorted(edges, v, side="right") - 1
    idx[v == edges[-1]] = len(edges) - 2
    out = []
    for k in range(len(edges) - 1):
        m = idx == k
        n, n_ok = int(m.sum()), int(ok[m].sum())
        out.append(
            {
                "lo": float(edges[k]),
                "hi": float(edges[k + 1]),
                "n": n,
                "ok": n_ok,
                "rate": n_ok / n if n else None,
            }
        )
    return out


def format_table(bins: list[dict], label: str, fmt: str = "5.2f") -> str:
    """The bins as a text table, with a total row."""
    rows = [f"{label:<18s} {'n':>5s} {'ok':>5s} {'success':>8s}"]
    for b in bins:
        rate = "-" if b["rate"] is None else f"{100 * b['rate']:.1f}%"
        ok = "-" if b["n"] == 0 else str(b["ok"])
        rng = f"{b['lo']:{fmt}} - {b['hi']:{fmt}}"
        rows.append(f"{rng:<18s} {b['n']:>5d} {ok:>5s} {rate:>8s}")
    n, n_ok = sum(b["n"] for b in bins), sum(b["ok"] for b in bins)
    total = f"{100 * n_ok / n:.1f}%" if n else "-"
    rows.append(f"{'all':<18s} {n:>5d} {n_ok:>5d} {total:>8s}")
    return "\n".join(rows)


def _rate_bars(ax, bins: list[dict], xlabel: str) -> None:
    for b in bins:
        w, c = b["hi"] - b["lo"], 0.5 * (b["lo"] + b["hi"])
        if b["n"]:
            color = "tab:green" if b["rate"] >= 0.95 else "tab:orange"
            ax.bar(b["lo"], b["rate"], width=w, align="edge", color=color, edgecolor="k", lw=0.5)
            ax.text(c, b["rate"] + 0.02, f"{b['ok']}/{b['n']}", ha="center", fontsize=8)
        else:  # say so, rather than a bar of height 0 that reads as "all fell"
            ax.text(c, 0.02, "none", ha="center", fontsize=8, color="grey")
    ax.set(xlabel=xlabel, ylabel="success rate", ylim=(0.0, 1.12))
    ax.set_xlim(bins[0]["lo"], bins[-1]["hi"])
    ax.axhline(0.95, color="grey", lw=0.6, ls="--")


def plot_result(result: dict, path: Path) -> Path:
    """Success rate per bin (with counts) and the trials' scatter, falls marked, as a PNG;
    `result` is the JSON result, so a saved one can be re-plotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trials = result["per_trial"]
    ok = [t for t in trials if t["success"]]
    bad = [t for t in trials if not t["success"]]
    fig = plt.figure(figsize=(12, 5))
    ax = fig.add_subplot(1, 2, 1)
    if result["benchmark"] == "sweep-push":
        _rate_bars(ax, result["impulse_bins"], "push impulse [N s]")
        ax.set_title(f"push {result['push']['duration_s']:.2f} s: success vs impulse")
        pol = fig.add_subplot(1, 2, 2, projection="polar")
        for group, style in ((ok, "o"), (bad, "x")):
            th = [math.radians(t["direction_deg"]) for t in group]
            r = [t["impulse_Ns"] for t in group]
            color = "tab:green" if style == "o" else "tab:red"
            label = f"recovered ({len(ok)})" if style == "o" else f"fell ({len(bad)})"
            pol.scatter(th, r, marker=style, c=color, s=22, label=label)
        pol.set_ylim(0.0, max(result["push"]["impulse_max_Ns"], 1e-9))
        pol.set_title("push direction (world; 0 deg = +x) and impulse [N s]", fontsize=9)
        pol.legend(loc="lower left", bbox_to_anchor=(-0.15, -0.12), fontsize=8)
    else:
        _rate_bars(ax, result["phase_bins"], "gait phase at impact [fraction of 2 steps]")
        ax.set_title("ball impact: success vs gait phase")
        ax2 = fig.add_subplot(1, 2, 2)
        for group, style in ((ok, "o"), (bad, "x")):
            x = [t["phase"] for t in group]
            # a small deterministic spread so that points at one side do not overlap
            y = [t["side"] + 0.3 * ((t["i"] * 0.618) % 1.0 - 0.5) for t in group]
            color = "tab:green" if style == "o" else "tab:red"
            label = f"recovered ({len(ok)})" if style == "o" else f"fell ({len(bad)})"
            ax2.scatter(x, y, marker=style, c=color, s=22, label=label)
        ax2.set(xlabel="gait phase at impact [fraction of 2 steps]", xlim=(0.0, 1.0))
        ax2.set_yticks([-1.0, 1.0], ["ball from -y", "ball from +y"])
        ax2.set_ylim(-1.6, 1.6)
        ax2.set_title("trials (x = fell)")
        ax2.legend(fontsize=8)
    n_ok = result["successes"]
    fig.suptitle(f"{result['benchmark']} ({result['robot']}): {n_ok}/{result['trials']} recovered")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --- result ----------------------------------------------------------------------------------
def summarize(args: argparse.Namespace, setup: Setup, trials: list[dict], final: bool) -> dict:
    """The JSON result of the trials so far."""
    n_ok = sum(t["success"] for t in trials)
    ok = [t["success"] for t in trials]
    result: dict = {"benchmark": f"sweep-{setup.kind}", "robot": setup.robot}
    if setup.kind == "ball-impact":
        result["ball"] = {"mass_kg": BALL_MASS_KG, "speed_m_s": BALL_SPEED_MS}
    else:
        result["push"] = {
            "duration_s": setup.push_s,
            "point_body": list(setup.box_pos),
            "impulse_min_Ns": args.impulse_min,
            "impulse_max_Ns": args.impulse_max,
            "bin_Ns": args.bin_ns,
        }
    result.update(
        state=setup.state,
        seed=args.seed,
        settle_s=args.settle_s,
        recover_s=setup.recover_s,
        trials=len(trials),
        successes=n_ok,
        success_rate=n_ok / len(trials) if trials else None,
        fell_before_disturbance=sum(t["fell_before"] for t in trials),
        cycle_s=setup.cycle_s,
        complete=final,
    )
    if setup.kind == "push":
        edges = impulse_edges(args.impulse_min, args.impulse_max, args.bin_ns)
        result["impulse_bins"] = bin_rates([t["impulse_Ns"] for t in trials], ok, edges)
    # phase bins for both: ball-impact failures cluster by phase, and pushes may too
    result["phase_bins"] = bin_rates([t["phase"] for t in trials], ok, phase_edges(args.phase_bins))
    result["per_trial"] = trials
    return result


def _write(args: argparse.Namespace, result: dict, final: bool) -> Path:
    """JSON and plot so far (rewritten after every trial, so a long sweep loses nothing)."""
    name = result["benchmark"]
    if final:
        path = write_result(result, args.out, args.json, name)
    else:  # quietly: write_result echoes every write on stdout, which is for the final one
        with contextlib.redirect_stdout(io.StringIO()):
            path = write_result(result, args.out, False, name)
    plot_result(result, Path(args.plot) if args.plot else path.with_suffix(".png"))
    return path


def describe(trial: dict) -> str:
    """One progress line's trial part."""
    if "t_hit" in trial:
        return f"t_hit={trial['t_hit']:.3f}s (phase {trial['phase']:.2f}) from {trial['from']}"
    return (
        f"{trial['impulse_Ns']:.2f} N s toward {trial['direction_deg']:.0f} deg "
        f"at t={trial['t_push']:.3f}s (phase {trial['phase']:.2f})"
    )


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("kind", choices=KINDS)
    p.add_argument("--robot", default="mercury")
    p.add_argument("--trials", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--settle-s", type=float, default=3.0, help="walking before the window")
    p.add_argument("--recover-s", type=float, default=4.0, help="no fall this long after")
    p.add_argument("--state", choices=("truth", "com"), default="truth")
    p.add_argument("--workers", type=int, default=1, help="trials in parallel (processes)")
    p.add_argument("--phase-bins", type=int, default=8, help="gait-phase bins per cycle")
    g = p.add_argument_group("push")
    g.add_argument("--impulse-min", type=float, default=0.0, help="N s")
    g.add_argument("--impulse-max", type=float, default=8.0, help="N s")
    g.add_argument("--push-s", type=float, default=0.1, help="push duration (force window)")
    g.add_argument("--bin-ns", type=float, default=1.0, help="impulse bin width, N s")
    p.add_argument("--out", default=None, help="JSON path (default bench-results/)")
    p.add_argument("--plot", default=None, help="PNG path (default: the JSON path, .png)")
    p.add_argument("--json", action="store_true", help="print the JSON result")


def _check(args: argparse.Namespace) -> None:
    if args.trials < 1 or args.phase_bins < 1:
        raise ValueError("--trials and --phase-bins must be at least 1")
    if args.settle_s < 0 or args.recover_s <= 0:
        raise ValueError("--settle-s must be >= 0 and --recover-s > 0")
    if args.kind == "push":
        if not 0.0 <= args.impulse_min <= args.impulse_max or args.impulse_max <= 0:
            raise ValueError("need 0 <= --impulse-min <= --impulse-max, --impulse-max > 0")
        if args.push_s <= 0 or args.bin_ns <= 0:
            raise ValueError("--push-s and --bin-ns must be > 0")


def run(args: argparse.Namespace) -> int:
    _check(args)
    setup = make_setup(args)
    planned = plan_trials(setup, args.seed, args.trials, (args.impulse_min, args.impulse_max))
    trials: list[dict] = []
    w0 = time.perf_counter()
    result: dict = {}
    for tr in run_trials([(setup, p) for p in planned], args.workers):
        trials.append(tr)
        n_ok = sum(t["success"] for t in trials)
        note = " (fell before the disturbance)" if tr["fell_before"] else ""
        print(
            f"[sweep] {len(trials)}/{args.trials} {describe(tr)}: "
            f"{'ok' if tr['success'] else 'FELL'}{note}; {n_ok}/{len(trials)} so far "
            f"({time.perf_counter() - w0:.0f}s)",
            file=sys.stderr,
            flush=True,
        )
        result = summarize(args, setup, trials, final=len(trials) == args.trials)
        _write(args, result, final=result["complete"])
    if setup.kind == "push":
        print(format_table(result["impulse_bins"], "impulse (N s)"), file=sys.stderr)
    else:
        print(format_table(result["phase_bins"], "phase (cycle)", "5.3f"), file=sys.stderr)
    return 0
