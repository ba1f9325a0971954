"""`wblc-hil review run.mcap --out DIR`: figures and numbers from a recorded run.

Reads only the MCAP (messages decoded by their embedded schemas), so any run, from any host,
can be reviewed. Writes PNG figures and `review.json` into DIR:

- `walk.png`: top view of the base and CoM (truth) with the TVR footsteps (planned) and the
  actual touchdown points, plus the landing error per step;
- `phase.png`: the CoM phase portraits x-xdot and y-ydot (paper Fig. 8);
- `torque.png`: the feedforward torque commands over time with the swing phases shaded
  (the paper's claim: smooth through contact switches), with the largest per-tick jump;
- `timing.png`: the wblc compute time per tick (KinWBC, DynWBC, total).
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.mcap_io import read_messages

SWING = 5  # wblc_hil.Phase.PHASE_SWING
ZOOM_S = 1.6  # torque close-up: four steps


@dataclass
class RunData:
    """The series a review needs, as arrays (robot time in s)."""

    t_truth: list[float] = field(default_factory=list)
    base: list[tuple[float, float, float]] = field(default_factory=list)
    com: list[tuple[float, float, float]] = field(default_factory=list)
    com_vel: list[tuple[float, float, float]] = field(default_factory=list)
    feet: list[list[tuple[float, float, float]]] = field(default_factory=list)
    forces_z: list[list[float]] = field(default_factory=list)
    t_cmd: list[float] = field(default_factory=list)
    tau_ff: list[list[float]] = field(default_factory=list)
    t_timing: list[float] = field(default_factory=list)
    timing: list[tuple[float, float, float]] = field(default_factory=list)  # total, kin, dyn
    swings: list[tuple[float, float, int]] = field(default_factory=list)  # start, end, side
    footsteps: list[tuple[float, int, float, float]] = field(default_factory=list)


def load(path: str | Path) -> RunData:
    d = RunData()
    swing: tuple[float, int] | None = None  # (start, side) of the swing in progress
    seen_steps: set[tuple[int, float, float]] = set()
    for rec in read_messages(path):
        m = rec.message
        t = m.header.stamp_ns * 1e-9 if hasattr(m, "header") else rec.log_time_ns * 1e-9
        if rec.schema == "wblc_hil.GroundTruth":
            d.t_truth.append(t)
            d.base.append((m.base_position.x, m.base_position.y, m.base_position.z))
            d.com.append((m.com_position.x, m.com_position.y, m.com_position.z))
            d.com_vel.append((m.com_velocity.x, m.com_velocity.y, m.com_velocity.z))
            d.feet.append([(p.x, p.y, p.z) for p in m.foot_positions])
            d.forces_z.append([f.z for f in m.contact_forces])
        elif rec.schema == "wblc_hil.JointCommand":
            d.t_cmd.append(t)
            d.tau_ff.append(list(m.tau_ff))
        elif rec.schema == "wblc_hil.WblcTiming":
            d.t_timing.append(t)
            d.timing.append((m.total_us, m.kin_wbc_us, m.dyn_wbc_us))
        elif rec.schema == "wblc_hil.Plan":
            side = m.swing_side
            if m.phase == SWING and swing is None:
                swing = (m.start_time_s, side)
            elif m.phase != SWING and swing is not None:
                d.swings.append((swing[0], m.start_time_s, swing[1]))
                swing = None
            key = (side, m.footstep_target.x, m.footstep_target.y)
            if m.has_footstep and key not in seen_steps:
                seen_steps.add(key)
                d.footsteps.append((t, side, m.footstep_target.x, m.footstep_target.y))
    return d


def touchdowns(d: RunData, threshold_n: float) -> list[tuple[float, int, float, float]]:
    """Actual touchdowns from truth: (time, side index, x, y) where a foot's normal force
    first rises above threshold after being below it."""
    out = []
    if not d.forces_z:
        return out
    fz = np.asarray(d.forces_z)
    feet = np.asarray(d.feet)
    for i in range(fz.shape[1]):
        on = fz[:, i] > threshold_n
        for k in np.flatnonzero(on[1:] & ~on[:-1]) + 1:
            out.append((d.t_truth[k], i, float(feet[k, i, 0]), float(feet[k, i, 1])))
    return sorted(out)


def landing_errors(d: RunData, threshold_n: float) -> list[tuple[float, float]]:
    """(touchdown time, horizontal error) pairing each footstep with the first touchdown of
    its side after the decision."""
    tds = touchdowns(d, threshold_n)
    errs = []
    for t, side, x, y in d.footsteps:
        i = side - 1
        hit = next((td for td in tds if td[1] == i and td[0] > t), None)
        if hit is not None:
            errs.append((hit[0], math.hypot(hit[2] - x, hit[3] - y)))
    return errs


def _shade_swings(ax, d: RunData) -> None:
    colors = {1: "tab:red", 2: "tab:blue"}
    for t0, t1, side in d.swings:
        ax.axvspan(t0, t1, color=colors.get(side, "grey"), alpha=0.08, lw=0)


def figures(d: RunData, out: Path, threshold_n: float) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    stats: dict = {}
    errs = landing_errors(d, threshold_n)
    tds = touchdowns(d, threshold_n)

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5))
    if d.base:
        b, c = np.asarray(d.base), np.asarray(d.com)
        ax.plot(b[:, 0], b[:, 1], lw=0.8, label="base (truth)")
        ax.plot(c[:, 0], c[:, 1], lw=0.8, label="CoM (truth)")
    if d.footsteps:
        fs = np.asarray([(x, y) for _, _, x, y in d.footsteps])
        ax.plot(fs[:, 0], fs[:, 1], "kx", ms=5, label="TVR footstep (planned)")
    if tds:
        td = np.asarray([(x, y) for _, _, x, y in tds])
        ax.plot(td[:, 0], td[:, 1], "o", mfc="none", ms=5, color="tab:green", label="touchdown")
    ax.set(xlabel="x [m]", ylabel="y [m]", title="top view", aspect="equal")
    ax.legend(fontsize=8)
    if errs:
        e = np.asarray(errs)
        ax2.plot(e[:, 0], 1e3 * e[:, 1], ".-")
        stats["landing_error_m"] = {
            "p50": float(np.median(e[:, 1])),
            "max": float(e[:, 1].max()),
            "n": len(errs),
        }
    ax2.axhline(5.0, color="r", ls="--", lw=0.8, label="0.5 cm (paper)")
    ax2.set(xlabel="t [s]", ylabel="landing error [mm]", title="landing error per step")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "walk.png", dpi=110)
    plt.close(fig)

    fig, axs = plt.subplots(1, 2, figsize=(10, 4.5))
    if d.com:
        c, cv = np.asarray(d.com), np.asarray(d.com_vel)
        for k, (ax, name) in enumerate(zip(axs, ("x", "y"), strict=True)):
            ax.plot(c[:, k] - c[0, k], cv[:, k], lw=0.5)
            ax.set(xlabel=f"{name} - {name}0 [m]", ylabel=f"d{name}/dt [m/s]", title=f"CoM {name}")
    fig.tight_layout()
    fig.savefig(out / "phase.png", dpi=110)
    plt.close(fig)

    fig, (ax, zoom) = plt.subplots(2, 1, figsize=(12, 7))
    if d.tau_ff:
        tau = np.asarray(d.tau_ff)
        tc = np.asarray(d.t_cmd)
        ax.plot(tc, tau, lw=0.6)
        # a window of a few steps in the middle of the run, where the switches can be seen
        t_mid = 0.5 * (tc[0] + tc[-1])
        win = (tc >= t_mid) & (tc <= t_mid + ZOOM_S)
        zoom.plot(tc[win], tau[win], lw=0.8)
        for a in (ax, zoom):
            _shade_swings(a, d)
        zoom.set_xlim(t_mid, t_mid + ZOOM_S)
        jump = np.abs(np.diff(tau, axis=0)).max(axis=1) if len(tau) > 1 else np.zeros(1)
        stats["tau_ff_max_jump_nm"] = float(jump.max())
        stats["tau_ff_jump_p99_nm"] = float(np.percentile(jump, 99))
    ax.set(ylabel="tau_ff [N m]", title="feedforward torque per joint (swings shaded)")
    zoom.set(xlabel="t [s]", ylabel="tau_ff [N m]", title=f"{ZOOM_S} s in the middle of the run")
    fig.tight_layout()
    fig.savefig(out / "torque.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(10, 4))
    if d.timing:
        tm = np.asarray(d.timing)
        for k, name in enumerate(("total", "KinWBC", "DynWBC")):
            ax.plot(d.t_timing, tm[:, k], lw=0.4, label=name)
        stats["wblc_total_us"] = {
            "p50": float(np.percentile(tm[:, 0], 50)),
            "p99": float(np.percentile(tm[:, 0], 99)),
            "max": float(tm[:, 0].max()),
        }
    ax.set(xlabel="t [s]", ylabel="us", title="wblc compute per tick")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "timing.png", dpi=110)
    plt.close(fig)
    stats["steps"] = len(d.footsteps)
    stats["sim_time_s"] = d.t_truth[-1] if d.t_truth else 0.0
    return stats


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", help="MCAP file of a run")
    p.add_argument("--out", default=None, help="output directory (default: <log>.review/)")
    p.add_argument("--robot", default="mercury", help="robot name or YAML (touchdown threshold)")


def run(args: argparse.Namespace) -> int:
    from services.config import load_robot

    log = Path(args.log)
    if not log.exists():
        raise SystemExit(f"wblc-hil review: no such file {log}")
    out = Path(args.out) if args.out else Path(str(log) + ".review")
    cfg = load_robot(args.robot)
    stats = figures(load(log), out, cfg.body.leg.foot.switch_threshold_n)
    (out / "review.json").write_text(json.dumps(stats, indent=2))
    print(json.dumps(stats, indent=2))
    print(f"figures in {out}/", flush=True)
    return 0
