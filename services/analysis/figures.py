"""The review figures (PNG) of a loaded run, and the numbers behind them."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from wblc_hil.services.analysis.landings import Landing, StepSegment, step_segments
from wblc_hil.services.analysis.metrics import (
    TAIL_S,
    _names,
    _rms,
    align_previous,
    estimation_errors,
    frame_task_errors,
    joint_tracking,
    reference_path,
    reference_segments,
    sample_stride,
    swing_intervals,
    tracking_errors,
)
from wblc_hil.services.analysis.runlog import RunData
from wblc_hil.services.analysis.uncertainty_report import uncertainty_report
from wblc_hil.services.planner.lip import lip_omega, lip_state
from wblc_hil.services.planner.tvr import tvr_gain
from wblc_hil.services.util.stats import pct

ZOOM_S = 1.6  # close-up window: four steps


SIDE_COLORS = ("tab:red", "tab:blue")  # right, left (swing shading, Fig. 10's two steps)


def _legend(ax, **kw) -> None:
    """A legend only when something is labelled (a short or empty log plots nothing)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


def _shade_swings(ax, swings: list[tuple[float, float, int]], t0=-math.inf, t1=math.inf) -> None:
    for a, b, side in swings:
        if b >= t0 and a <= t1:
            ax.axvspan(a, b, color=SIDE_COLORS[(side - 1) % 2], alpha=0.08, lw=0)


def _phase_lines(ax, landings: list[float], phases: list[float], t0=-math.inf, t1=math.inf):
    """Touchdowns that ended a swing (solid) and, in a close-up, every phase start of the
    walking state machine (dotted, Fig. 9c's vertical lines)."""
    for t in landings:
        if t0 <= t <= t1:
            ax.axvline(t, color="k", lw=0.7, alpha=0.7)
    if math.isfinite(t0):
        for t in phases:
            if t0 <= t <= t1:
                ax.axvline(t, color="0.3", lw=0.5, ls=":")


EVENT_COLORS = {"WARNING": "tab:orange", "ERROR": "tab:red", "FATAL": "darkred"}


def _event_lines(ax, events, t0=-math.inf, t1=math.inf) -> None:
    """The services' warnings and errors (watchdog trips, failovers, refusals) as dashed
    lines, one label per level."""
    seen = set()
    for e in events:
        color = EVENT_COLORS.get(e.level)
        if color and t0 <= e.t <= t1:
            label = None if e.level in seen else f"{e.level.lower()} event"
            seen.add(e.level)
            ax.axvline(e.t, color=color, lw=0.9, ls="--", alpha=0.8, label=label)


def _zoom_window(t: NDArray, swings) -> tuple[float, float]:
    """ZOOM_S from the first swing after the middle of the run (a few contact switches)."""
    if not len(t):
        return 0.0, ZOOM_S
    mid = 0.5 * (t[0] + t[-1])
    start = next((a for a, _b, _s in swings if a >= mid), mid)
    start = min(start, max(t[0], t[-1] - ZOOM_S))
    return start - 0.05, start - 0.05 + ZOOM_S


def _per_joint_figure(
    plt, names, rows_fn, swings, marks, t_all, title: str, ylabel: str, events=()
):
    """n joints x (whole run | close-up) with the phases and the services' warning and error
    events marked; rows_fn(k, ax, window)."""
    n = max(len(names), 1)
    fig, axs = plt.subplots(n, 2, figsize=(14, 2.1 * n + 1), squeeze=False, sharex="col")
    z0, z1 = _zoom_window(t_all, swings)
    for k in range(n):
        for c, (ax, win) in enumerate(zip(axs[k], (None, (z0, z1)), strict=True)):
            rows_fn(k, ax, win)
            lo, hi = win if win else (-math.inf, math.inf)
            _shade_swings(ax, swings, lo, hi)
            _phase_lines(ax, *marks, lo, hi)
            _event_lines(ax, events, lo, hi)
            if win:
                ax.set_xlim(*win)
            ax.set_ylabel(f"{names[k] if k < len(names) else k}\n{ylabel}", fontsize=8)
            ax.tick_params(labelsize=7)
            if k == 0:
                ax.set_title(title if c == 0 else f"{ZOOM_S} s close-up", fontsize=9)
                _legend(ax, fontsize=7, loc="upper right")
    for ax in axs[-1]:
        ax.set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def _window(t: NDArray, win) -> NDArray:
    return np.ones(len(t), bool) if win is None else (t >= win[0]) & (t <= win[1])


def figures(cfg, d: RunData, out: Path, tail_s: float = TAIL_S) -> dict[str, Any]:
    """Write the PNGs; return the numbers (review.json)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    stats: dict[str, Any] = {}
    steps = d.steps
    lands = steps.landings
    marks = ([x.t for x in lands], sorted({p.start_time for p in d.plans}))
    # the state plotted and scored: the true CoM, or on a real robot the estimated base point
    if d.has_truth:
        st_t, st_p, st_v = d.truth.times(), d.truth.col("com"), d.truth.col("com_vel")
        base_xy = d.truth.col("base")[:, :2]
    else:
        st_t, st_p, st_v = d.estimate.times(), d.estimate.col("pos"), d.estimate.col("vel")
        base_xy = st_p[:, :2]
    t_end = float(max([st_t[-1]] if len(st_t) else [0.0]))
    swings = swing_intervals(d.plans, t_end)
    segments = reference_segments(d.plans)
    stats["state_source"] = "truth CoM" if d.has_truth else "estimated base point"
    stats["sim_time_s"] = t_end
    stats["steps"] = len(lands)
    errs = np.array([x.error for x in lands])
    stats["landing_error_m"] = {**pct(errs), "n": len(lands)}
    stats["landings"] = [
        {
            "t": x.t,
            "side": cfg.sides[x.side] if x.side < len(cfg.sides) else x.side,
            "commanded": list(x.commanded),
            "actual": list(x.actual),
            "error_m": x.error,
        }
        for x in lands
    ]
    figs = []

    # walk.png: top view and landing error per step
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5))
    if len(st_t):
        ax.plot(base_xy[:, 0], base_xy[:, 1], lw=0.8, label="base")
        ax.plot(st_p[:, 0], st_p[:, 1], lw=0.8, label=stats["state_source"])
    if lands:
        c = np.array([x.commanded for x in lands])
        a = np.array([x.actual for x in lands])
        ax.plot(c[:, 0], c[:, 1], "o", mfc="none", color="tab:red", ms=6, label="commanded")
        ax.plot(a[:, 0], a[:, 1], "x", color="tab:blue", ms=6, label="actual touchdown")
        ax2.plot([x.t for x in lands], 1e3 * errs, ".-")
    ax.set(xlabel="x [m]", ylabel="y [m]", title="top view", aspect="equal")
    _legend(ax, fontsize=8)
    ax2.axhline(5.0, color="r", ls="--", lw=0.8, label="0.5 cm (paper)")
    ax2.set(xlabel="t [s]", ylabel="landing error [mm]", title="landing error per step")
    _legend(ax2, fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "walk.png", dpi=110)
    plt.close(fig)
    figs.append("walk.png")

    t_walk = swings[0][0] if swings else (st_t[0] if len(st_t) else 0.0)
    figs.append(_phase_figure(plt, cfg, out, st_t, st_p, st_v, lands, t_walk))
    stats["phase"] = {"steps_plotted": _last_pairs(step_segments(lands))}

    # torque.png: commanded tau_ff and measured spring torque per joint (Fig. 9c)
    tc, tj = d.command.times(), d.joint.times()
    tau_ff, tau = d.command.col("tau_ff"), d.joint.col("tau")
    names = _names(d, tau_ff.shape[1] if tau_ff.size else tau.shape[1] if tau.size else 0)

    def torque_rows(k, ax, win):
        if tau_ff.size:
            w = _window(tc, win)
            ax.plot(tc[w], tau_ff[w, k], lw=0.7, color="tab:orange", label="tau_ff (command)")
        if tau.size and k < tau.shape[1]:
            w = _window(tj, win)
            ax.plot(tj[w], tau[w, k], lw=0.7, color="tab:green", label="spring torque (sensed)")

    fig = _per_joint_figure(
        plt, names, torque_rows, swings, marks, tc if len(tc) else tj,
        "joint torque: command and sensed (swings shaded, touchdowns as lines)", "N m",
        d.events,
    )  # fmt: skip
    fig.savefig(out / "torque.png", dpi=100)
    plt.close(fig)
    figs.append("torque.png")
    if len(tau_ff) > 1:
        jump = np.abs(np.diff(tau_ff, axis=0)).max(axis=1)
        stats["tau_ff_max_jump_nm"] = float(jump.max())
        stats["tau_ff_jump_p99_nm"] = pct(jump)["p99"]
    torque: dict[str, Any] = {}
    if tau_ff.size and tau.size:
        i = align_previous(tc, tj, strict=True)
        ok = i >= 0
        diff = tau[ok] - tau_ff[i[ok]]
        for k, name in enumerate(names):
            torque[name] = {
                "tau_ff_max_abs_nm": float(np.abs(tau_ff[:, k]).max()),
                "sensed_max_abs_nm": float(np.abs(tau[:, k]).max()),
                "sensed_minus_ff_rms_nm": _rms(diff[:, k]),
            }
    stats["torque"] = torque

    # joints.png: q_des, q, motor_q per joint (Fig. 9d)
    q_des, q, mq = d.command.col("q_des"), d.joint.col("q"), d.joint.col("motor_q")

    def joint_rows(k, ax, win):
        if q_des.size:
            w = _window(tc, win)
            ax.plot(tc[w], q_des[w, k], lw=0.8, color="k", ls="--", label="q_des (command)")
        if q.size:
            w = _window(tj, win)
            ax.plot(tj[w], q[w, k], lw=0.7, color="tab:blue", label="q (joint encoder)")
            if mq.size:
                ax.plot(tj[w], mq[w, k], lw=0.7, color="tab:red", label="motor_q (motor side)")

    fig = _per_joint_figure(
        plt, names, joint_rows, swings, marks, tc if len(tc) else tj,
        "joint position: command, joint side, motor side", "rad", d.events,
    )  # fmt: skip
    fig.savefig(out / "joints.png", dpi=100)
    plt.close(fig)
    figs.append("joints.png")
    stats["joints"] = joint_tracking(d)
    stats["joints"]["command_modes"] = {
        {0: "normal", 1: "safe_hold", 2: "damp"}.get(k, str(k)): v for k, v in d.modes.items()
    }

    # path.png: the path against x_des(t) (Fig. 9b) and the tracking error
    tr = tracking_errors(st_t, st_p[:, :2], segments, t_end, tail_s)
    figs.append(_path_figure(plt, out, st_t, st_p, base_xy, segments, tr, stats["state_source"]))
    stats["path"] = {
        "reference": [
            {"t0": s.t0, "position": list(s.position), "velocity": list(s.velocity)}
            for s in segments
        ],
        "tracking_error_m": tr["all"],
        "segments": tr["segments"],
        "tail_s": tail_s,
        "note": None if segments else "the log's plans carry no walking reference (older log)",
    }

    # uncertainty.png: the errors observed against section 5.2's ball
    est = estimation_errors(d, cfg.body.base.base_point)
    unc = uncertainty_report(cfg, d, est, st_t, st_p, st_v, segments, d.robot or "mercury")
    figs.append(_uncertainty_figure(plt, cfg, out, est, lands, unc))
    stats["uncertainty"] = unc

    tasks = _tasks_figure(plt, cfg, out, d, swings)
    if tasks is not None:
        figs.append(tasks[0])
        stats["tasks"] = tasks[1]
    cop = _cop_figure(plt, cfg, out, d, swings)
    if cop is not None:
        figs.append(cop[0])
        stats["cop"] = cop[1]
    figs.append(_timing_figure(plt, out, d, stats))
    stats["figures"] = figs
    return stats


def _tasks_figure(plt, cfg, out: Path, d: RunData, swings) -> tuple[str, dict] | None:
    """tasks.png: the error of each configured position frame task (wbc.tasks: the Valkyrie
    set's hand) over the run, every 10 ms of ground truth, by forward kinematics of the
    true state (metrics.frame_task_errors, as the `task_tracking` check); swings shaded,
    events marked. None when the robot has no such task or the log no joints."""
    specs = [c for c in cfg.wbc.tasks if c.kind != "orientation"]
    q_j = d.truth.col("q")
    if not specs or not len(d.truth) or q_j.shape[1] != len(cfg.joint_names):
        return None
    t = d.truth.times()
    idx = np.arange(0, len(t), sample_stride(t))
    fig, ax = plt.subplots(figsize=(12, 3.6))
    numbers: dict[str, Any] = {}
    for c in specs:
        e = frame_task_errors(cfg, d, c, idx)
        ax.plot(t[idx], 100 * e, lw=0.8, label=f"{c.name} ({c.frame})")
        numbers[c.name] = pct(e.tolist())
    _shade_swings(ax, swings)
    _event_lines(ax, d.events)
    ax.set(xlabel="t [s]", ylabel="|frame - target| [cm]",
           title="frame tasks: error against the controller's target (true state)")  # fmt: skip
    _legend(ax, fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "tasks.png", dpi=100)
    plt.close(fig)
    return "tasks.png", numbers


def _cop_figure(plt, cfg, out: Path, d: RunData, swings) -> tuple[str, dict] | None:
    """cop.png: each loaded sole's centre of pressure (GroundTruth.sole_cop: surface feet,
    an actuated ankle) in its sole frame, against the rectangle that bounds it (SoleSurface,
    the contact wrench cone's CoP rows, eq. 12): top views of the soles, then x and y over
    time with the bounds. Samples of a foot under `min_force_n` are left out (unloaded, its
    CoP undefined). None when the robot has point feet or the log no CoP."""
    sole = cfg.body.leg.foot.surface
    if sole is None or not len(d.cop):
        return None
    min_force_n = cfg.body.leg.foot.switch_threshold_n
    t, cop, fz = d.cop.times(), d.cop.col("cop"), d.cop.col("fz")
    hl, hw = sole.half_length, sole.half_width
    fig = plt.figure(figsize=(12, 6.5))
    grid = fig.add_gridspec(2, 3, width_ratios=[1, 1, 3])
    numbers: dict[str, Any] = {"half_length_m": hl, "half_width_m": hw}
    over_time = [fig.add_subplot(grid[row, 2]) for row in range(2)]  # x, then y
    for k, side in enumerate(cfg.sides):
        loaded = fz[:, k] >= min_force_n
        x, y = cop[loaded, 2 * k], cop[loaded, 2 * k + 1]
        inside = (np.abs(x) <= hl) & (np.abs(y) <= hw)
        # how close to the edge: the larger of |x| / half length, |y| / half width
        margin = np.maximum(np.abs(x) / hl, np.abs(y) / hw)
        numbers[side] = {
            "loaded_samples": int(loaded.sum()),
            "inside_fraction": float(inside.mean()) if loaded.any() else None,
            "edge_ratio": pct(margin.tolist()),
        }
        ax = fig.add_subplot(grid[:, k])
        ax.add_patch(
            plt.Rectangle((-hw, -hl), 2 * hw, 2 * hl, fill=False, color="k", lw=1.0, ls="--")
        )
        ax.scatter(y, x, s=2, c=t[loaded], cmap="viridis")
        ax.set(xlim=(-1.4 * hw, 1.4 * hw), ylim=(-1.2 * hl, 1.2 * hl), aspect="equal",
               xlabel="y [m]", ylabel="x (forward) [m]", title=f"{side} sole")  # fmt: skip
        for ax2, val in zip(over_time, (x, y), strict=True):
            ax2.plot(t[loaded], val, ".", ms=1.5, label=side)
    for row, (ax2, bound, name) in enumerate(zip(over_time, (hl, hw), "xy", strict=True)):
        for b in (-bound, bound):
            ax2.axhline(b, color="k", ls="--", lw=0.8)
        _shade_swings(ax2, swings)
        _event_lines(ax2, d.events)
        ax2.set(xlabel="t [s]" if row else "", ylabel=f"CoP {name} in the sole [m]")
        _legend(ax2, fontsize=8, markerscale=6)
    fig.suptitle("centre of pressure in each loaded sole (true contact forces), bounds dashed")
    fig.tight_layout()
    fig.savefig(out / "cop.png", dpi=100)
    plt.close(fig)
    return "cop.png", numbers


def _last_pairs(segs: list[StepSegment], n: int = 4) -> list[int]:
    """Indices of the first step of up to n pairs of consecutive steps, the last ones of the
    run (the settled gait; a disturbance review can look at the JSON landings for others)."""
    if len(segs) < 2:
        return []
    starts = list(range(0, len(segs) - 1, 2))
    return starts[-n:]


def _phase_figure(plt, cfg, out: Path, t, p, v, lands: list[Landing], t_walk: float) -> str:
    """Fig. 10 style: rows x and y; first column the whole run with every commanded (circle)
    and actual (cross) landing on the position axis; then pairs of consecutive steps, step k
    blue and k+1 red, stance foot star, dotted the LIP prediction (eq. 21) from the TVR
    decision state about the stance foot to the landing, then about the commanded foot for
    t' (the time to velocity reversal TVR aims at, eq. 26). The whole-run column starts at the
    first swing (the bring-up is not gait)."""
    segs = step_segments(lands)
    pairs = _last_pairs(segs)
    ncol = 1 + len(pairs)
    fig, axs = plt.subplots(2, ncol, figsize=(4.2 * ncol, 7.5), squeeze=False)
    omega = lip_omega(cfg.planner.gravity, cfg.planner.height)
    walk = t >= t_walk
    for r, ax_name in enumerate("xy"):
        t_rev = cfg.planner.t_prime[r]
        ax = axs[r, 0]
        if walk.any():
            ax.plot(p[walk, r], v[walk, r], lw=0.4, color="0.4")
        for x in lands:
            ax.plot(x.commanded[r], 0, "o", mfc="none", color="tab:red", ms=6)
            ax.plot(x.actual[r], 0, "x", color="tab:blue", ms=6)
        ax.set(title=f"CoM {ax_name}: whole run", xlabel=f"{ax_name} [m]")
        ax.set_ylabel(f"d{ax_name}/dt [m/s]")
        for c, k0 in enumerate(pairs, start=1):
            ax = axs[r, c]
            for j, color in zip((k0, k0 + 1), ("tab:blue", "tab:red"), strict=True):
                sg = segs[j]
                w = (t >= sg.t0) & (t <= sg.t1)
                ax.plot(p[w, r], v[w, r], color=color, lw=1.3, label=f"step {j + 1}")
                la = sg.landing
                ax.plot(la.stance[r], 0, "*", color=color, ms=10)
                ax.plot(la.commanded[r], 0, "o", mfc="none", color=color, ms=8)
                ax.plot(la.actual[r], 0, "x", color=color, ms=8, mew=2)
                i = int(np.clip(np.searchsorted(t, la.decided_t), 0, max(len(t) - 1, 0)))
                if len(t) and sg.t0 <= la.decided_t <= sg.t1:
                    h1 = np.linspace(0, max(sg.t1 - la.decided_t, 0.0), 40)
                    x1, v1 = lip_state(p[i, r], v[i, r], la.stance[r], omega, h1)
                    h2 = np.linspace(0, t_rev, 40)
                    x2, v2 = lip_state(x1[-1], v1[-1], la.commanded[r], omega, h2)
                    ax.plot(np.r_[x1, x2], np.r_[v1, v2], ":", color=color, lw=1.1)
            ax.axhline(0, color="k", lw=0.4)
            ax.set(title=f"{ax_name}: steps {k0 + 1}-{k0 + 2}", xlabel=f"{ax_name} [m]")
            _legend(ax, fontsize=7, loc="best")
    fig.suptitle(
        "phase portraits; star: stance foot, circle: commanded landing, cross: actual landing, "
        "dotted: LIP prediction from the TVR decision",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(out / "phase.png", dpi=100)
    plt.close(fig)
    return "phase.png"


def _path_figure(plt, out: Path, t, p, base_xy, segments, tr, source: str) -> str:
    """Fig. 9b: x(t), y(t) of the path against x_des(t); top view; tracking error."""
    fig = plt.figure(figsize=(13, 8))
    gs = fig.add_gridspec(3, 2)
    xd = reference_path(segments, t)
    for k, name in enumerate("xy"):
        ax = fig.add_subplot(gs[k, 0])
        if len(t):
            ax.plot(t, p[:, k], lw=0.8, label=source)
            ax.plot(t, base_xy[:, k], lw=0.6, alpha=0.7, label="base")
            ax.plot(t, xd[:, k], "k--", lw=1.0, label="reference x_des(t)")
        for s in segments:
            ax.axvline(s.t0, color="0.6", lw=0.6)
        ax.set(ylabel=f"{name} [m]")
        _legend(ax, fontsize=7)
    ax = fig.add_subplot(gs[2, 0])
    if len(t):
        ax.plot(t, 1e3 * tr["error"], lw=0.8)
    ax.set(xlabel="t [s]", ylabel="|path - x_des| [mm]", title="tracking error")
    ax = fig.add_subplot(gs[:, 1])
    if len(t):
        ax.plot(p[:, 0], p[:, 1], lw=0.8, label=source)
        ax.plot(xd[:, 0], xd[:, 1], "k--", lw=1.2, label="reference")
    ax.set(xlabel="x [m]", ylabel="y [m]", title="path vs reference (top view)", aspect="equal")
    _legend(ax, fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "path.png", dpi=100)
    plt.close(fig)
    return "path.png"


def _uncertainty_figure(plt, cfg, out: Path, est, lands: list[Landing], unc: dict) -> str:
    """Top: estimation error over time and landing error per step and axis, with the bounds
    eta_M, delta_M they set (and the paper's sets); bottom: the ball of eq. (40) for the
    observed bounds, the strip of eq. (41), and the landing states (Fig. 5b style)."""
    fig, axs = plt.subplots(2, 2, figsize=(13, 9))
    ax = axs[0, 0]
    if est is not None:
        dec = np.array([x.decided_t for x in lands])
        for k, ax_name in enumerate("xy"):
            # eq. (29)'s delta of one axis: |[dx, dxdot]| of the state the TVR is fed
            e = np.hypot(est["pos"][:, k], est["vel"][:, k])
            (line,) = ax.semilogy(est["t"], e, lw=0.5, label=f"|delta_{ax_name}|")
            if dec.size:
                at = np.clip(np.searchsorted(est["t"], dec - 1e-7), 0, len(e) - 1)
                ax.plot(est["t"][at], e[at], "o", ms=4, color=line.get_color(),
                        label=f"at the TVR decisions ({ax_name})")  # fmt: skip
        for _e, d_m in cfg.planner.uncertainty.error_sets:
            ax.axhline(d_m, color="0.5", ls="--", lw=0.8)
            ax.text(0.01, d_m, f"delta_M {d_m:g} (paper)", fontsize=7, va="bottom",
                    transform=ax.get_yaxis_transform())  # fmt: skip
        ax.set(title="base point estimate - truth: state error [m, m/s]", xlabel="t [s]")
        _legend(ax, fontsize=7)
    else:
        ax.text(0.5, 0.5, "no GroundTruth in the log", ha="center", transform=ax.transAxes)
    ax = axs[0, 1]
    for k, (ax_name, m) in enumerate(zip("xy", ("o", "s"), strict=True)):
        if lands:
            e = [1e3 * abs(x.actual[k] - x.commanded[k]) for x in lands]
            ax.plot(
                [x.t for x in lands], e, m + "-", ms=4, lw=0.8, label=f"|landing error {ax_name}|"
            )
    for e_m, _d in cfg.planner.uncertainty.error_sets:
        ax.axhline(1e3 * e_m, color="0.5", ls="--", lw=0.8)
        ax.text(
            0.01, 1e3 * e_m, f"eta_M {1e3 * e_m:.0f} mm (paper)", fontsize=7, va="bottom",
            transform=ax.get_yaxis_transform(),
        )  # fmt: skip
    ax.set(title="landing error per step", xlabel="t [s]", ylabel="mm")
    if lands:
        _legend(ax, fontsize=7)
    th = np.linspace(0, 2 * np.pi, 200)
    pc = cfg.planner
    for k, ax_name in enumerate("xy"):
        ax = axs[1, k]
        o = unc["observed"][ax_name]
        r = o.get("radius")
        k_gain = tvr_gain(lip_omega(pc.gravity, pc.height), pc.t_prime[k], pc.kappa[k])[0]
        lim = max(0.3, 1.2 * (r or 0.0))
        lim = min(lim, 3.0)
        xs = np.linspace(-lim, lim, 200)
        step_limit = pc.uncertainty.step_limit
        lo, hi = (
            (-step_limit - k_gain[0] * xs) / k_gain[1],
            (step_limit - k_gain[0] * xs) / k_gain[1],
        )
        ax.fill_between(xs, lo, hi, color="lightblue", alpha=0.5, label="feasible strip (eq. 41)")
        for row in unc["paper_error_sets"]:
            rr = row[f"radius_{ax_name}"]
            ax.plot(rr * np.cos(th), rr * np.sin(th), color="0.5", ls="--", lw=0.8)
        if r:
            label = f"observed eta {o['eta_M']:.3g}, delta {o['delta_M']:.3g}: r {r:.3f}"
            ax.plot(r * np.cos(th), r * np.sin(th), color="tab:orange", lw=2, label=label)
        ls = unc["landing_states"].get(ax_name)
        if ls and ls["deviation"]:
            dev = np.asarray(ls["deviation"])
            ax.plot(dev[:, 0], dev[:, 1], ".", color="k", ms=4, label="state at landings")
        ax.set(xlim=(-lim, lim), ylim=(-lim, lim), aspect="equal",
               xlabel=f"{ax_name} - {ax_name}_des (m)", ylabel=f"d{ax_name}/dt (m/s)",
               title=f"{ax_name}: ball of eq. (40) (dashed: paper's error sets)")  # fmt: skip
        _legend(ax, fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(out / "uncertainty.png", dpi=100)
    plt.close(fig)
    return "uncertainty.png"


def _timing_figure(plt, out: Path, d: RunData, stats: dict) -> str:
    """wblc compute per tick (KinWBC, DynWBC, QP), its histogram, the measured loop latency
    and the robot-time period between sensor samples (gaps show lost ticks). A panel without
    data says so inside its frame, with no axes to collide with."""
    import textwrap

    def empty(ax, what: str, note: str = "") -> None:
        ax.set_xticks([])
        ax.set_yticks([])
        ax.text(0.5, 0.6, f"no {what} data", ha="center", va="center", fontsize=11,
                transform=ax.transAxes)  # fmt: skip
        if note:
            wrapped = "\n".join(textwrap.fill(line, 60) for line in note.splitlines())
            ax.text(0.5, 0.35, wrapped, ha="center", va="center", fontsize=8, color="0.3",
                    transform=ax.transAxes)  # fmt: skip

    fig, axs = plt.subplots(2, 2, figsize=(13, 7))
    tt, us = d.timing.times(), d.timing.col("us")
    timing: dict[str, Any] = {}
    if us.size:
        for k, name in enumerate(("total", "KinWBC", "DynWBC", "QP")):
            axs[0, 0].plot(tt, us[:, k], lw=0.4, label=name)
        axs[0, 1].hist(us[:, 0], bins=80, log=True)
        for k, key in enumerate(("wblc_total_us", "kin_wbc_us", "dyn_wbc_us", "qp_us")):
            timing[key] = pct(us[:, k])
        if np.any(us[:, 4] > 0):
            axs[1, 0].plot(tt, us[:, 4], lw=0.4)
            timing["loop_latency_us"] = pct(us[:, 4])
    if not (us.size and np.any(us[:, 4] > 0)):
        lp = d.loop
        note = "no wblc loop latency in this log"
        if lp and lp["commands"]:
            lat = lp["latency_us"]
            note += (
                f"\nbridge (boards' view): p50 {lat['p50']:.0f} us, p99 {lat['p99']:.0f} us, "
                f"max {lat['max']:.0f} us over {lp['commands']} commands"
            )
        empty(axs[1, 0], "latency", note)
    stats["wblc_total_us"] = timing.get("wblc_total_us", pct([]))
    tj = d.joint.times()
    if len(tj) > 1:
        dt = np.round(np.diff(tj) * 1e9) * 1e-9  # stamps are integer ns: drop float noise
        axs[1, 1].plot(tj[1:], 1e3 * dt, lw=0.5)
        axs[1, 1].set_ylim(0, 1e3 * max(dt.max(), 2 * np.median(dt)) * 1.1)
        nominal = float(np.median(dt))
        timing["sensor_period_ms"] = {k: 1e3 * v for k, v in pct(dt).items()}
        timing["sensor_gaps"] = int(np.sum(dt > 1.5 * nominal))
    timing["loop"] = d.loop
    stats["timing"] = timing
    if not us.size:
        empty(axs[0, 0], "wblc timing")
        empty(axs[0, 1], "wblc timing")
    if len(tj) < 2:
        empty(axs[1, 1], "joint state")
    labels = (
        (axs[0, 0], "t [s]", "us", "wblc compute per tick"),
        (axs[0, 1], "total us", "ticks", "wblc compute distribution"),
        (axs[1, 0], "t [s]", "us", "loop latency (sensor -> command)"),
        (axs[1, 1], "t [s]", "ms", "robot-time period between sensor samples"),
    )
    for ax, xlabel, ylabel, title in labels:
        ax.set_title(title)
        if ax.lines or ax.patches:  # an empty panel gets no axis labels
            ax.set(xlabel=xlabel, ylabel=ylabel)
    _legend(axs[0, 0], fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "timing.png", dpi=100)
    plt.close(fig)
    return "timing.png"
