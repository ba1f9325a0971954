"""`wblc-hil uncertainty`: the TVR uncertainty analysis of paper section 5.2 (Fig. 5)."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from wblc_hil.services.planner.lip import lip_omega, lip_state
from wblc_hil.services.planner.uncertainty import UncertaintyAnalysis, analyze

AXES = {"x": 0, "y": 1}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="mercury", help="robot name or YAML path")
    p.add_argument("--eta", type=float, required=True, help="eta_M: landing error bound, m")
    p.add_argument("--delta", type=float, required=True, help="delta_M: state error bound")
    p.add_argument("--axis", choices=sorted(AXES), default="x", help="t', kappa component")
    p.add_argument(
        "--step-time",
        type=float,
        default=None,
        help="T of eq. (22); default cfg.planner.uncertainty.step_time_s or phases.swing_s",
    )
    p.add_argument(
        "--step-limit",
        type=float,
        default=None,
        help="|p| limit of the feasible strip; default cfg.planner.uncertainty.step_limit",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE.png", help="draw a figure like paper Fig. 5")


def _report(r: UncertaintyAnalysis, height: float, gravity: float, axis: str) -> dict:
    return {
        "params": {
            "h": height,
            "T": r.duration,
            "t_prime": r.t_prime,
            "kappa": r.kappa,
            "step_limit": r.step_limit,
            "g": gravity,
            "omega": r.omega,
            "axis": axis,
            "eta_M": r.eta_m,
            "delta_M": r.delta_m,
        },
        "K": r.k[0].tolist(),
        "closed_loop": r.closed_loop.tolist(),
        "eigenvalues": r.eigenvalues.tolist(),
        "P": r.p.tolist(),
        "a": r.bound.a,
        "b": r.bound.b,
        "c": r.bound.c,
        "radius": r.radius,
        "strip_half_width": r.strip_half_width,
        "contained": r.contained,
        "sign_convention": "p = K x, x_{k+1} = (A + B K) x_k, K = [1 + kappa, coth(w t')/w]",
    }


def _step_trajectories(r: UncertaintyAnalysis, x0: np.ndarray, steps: int, n: int = 60):
    """Continuous LIP phase trajectory under TVR footsteps, starting at each step's landing."""
    pts, marks = [], [x0.copy()]
    x = x0.copy()
    t = np.linspace(0.0, r.duration, n)
    for _ in range(steps):
        p = float(r.k[0] @ x)
        xs, vs = lip_state(x[0], x[1], p, r.omega, t)
        pts.append(np.column_stack([xs, vs]))
        x = np.array([xs[-1], vs[-1]])
        marks.append(x.copy())
    return pts, np.array(marks)


def plot_figure(path: str, primary: UncertaintyAnalysis, sets: list[UncertaintyAnalysis]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 5.2), constrained_layout=True)
    colors = ["tab:green", "tab:purple", "tab:brown"]
    starts = [np.array([0.15, 0.35]), np.array([-0.2, 0.1]), np.array([0.05, -0.45])]
    for x0, col in zip(starts, colors, strict=True):
        segs, marks = _step_trajectories(primary, x0, steps=8)
        for seg in segs:
            ax1.plot(seg[:, 0], seg[:, 1], color=col, lw=1.4)
        ax1.plot(marks[:, 0], marks[:, 1], "o", color=col, ms=4)
        ax1.plot(*x0, "s", color=col, ms=7, label=f"start ({x0[0]:+.2f} m, {x0[1]:+.2f} m/s)")
    ax1.plot(0, 0, "k*", ms=10, label="target")
    ax1.set_title(
        f"(a) eight TVR steps, T = {primary.duration:.2f} s, t' = {primary.t_prime:.2f} s, "
        f"kappa = {primary.kappa:.2f}\n|eig(A+BK)| = "
        + ", ".join(f"{e:.3f}" for e in primary.eigenvalues)
    )

    lim = max([0.8] + [1.15 * s.radius for s in sets])
    lim = min(lim, 3.0)
    xs = np.linspace(-lim, lim, 400)
    k = primary.k[0]
    # strip |k0 x + k1 xd| <= L, drawn as xd between two lines
    lo, hi = (-primary.step_limit - k[0] * xs) / k[1], (primary.step_limit - k[0] * xs) / k[1]
    ax2.fill_between(
        xs, lo, hi, color="lightblue", alpha=0.7,
        label=f"feasible: |K x| <= {primary.step_limit:.2f} m",
    )  # fmt: skip
    ax2.plot(xs, lo, color="steelblue", lw=0.8)
    ax2.plot(xs, hi, color="steelblue", lw=0.8)
    ball_colors = ["tab:orange", "tab:blue", "tab:red", "tab:gray"]
    th = np.linspace(0, 2 * np.pi, 300)
    for s, col in zip(sets, ball_colors, strict=False):
        ax2.fill(s.radius * np.cos(th), s.radius * np.sin(th), color=col, alpha=0.25)
        ax2.plot(
            s.radius * np.cos(th), s.radius * np.sin(th), color=col, lw=2,
            label=f"eta_M {s.eta_m:.3g} m, delta_M {s.delta_m:.3g}: r = {s.radius:.3f}"
            + (" (inside)" if s.contained else " (NOT inside)"),
        )  # fmt: skip
    ax2.set_xlim(-lim, lim)
    ax2.set_ylim(-lim, lim)
    ax2.set_aspect("equal")
    ax2.set_title("(b) uncertainty balls (eq. 40) and the feasible strip (eq. 41)")
    for ax in (ax1, ax2):
        ax.set_xlabel("CoM position x - x_des (m)")
        ax.set_ylabel("CoM velocity (m/s)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        ax.axhline(0, color="k", lw=0.5)
        ax.axvline(0, color="k", lw=0.5)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    from wblc_hil.services.config import load_robot

    cfg = load_robot(args.robot)
    pc = cfg.planner
    if args.eta < 0 or args.delta < 0 or not np.isfinite([args.eta, args.delta]).all():
        print("wblc-hil uncertainty: --eta and --delta must be finite and >= 0", file=sys.stderr)
        return 2
    i = AXES[args.axis]
    duration = args.step_time or pc.uncertainty.step_time_s or pc.phases.swing_s
    limit = args.step_limit or pc.uncertainty.step_limit
    if duration <= 0 or limit <= 0:
        print("wblc-hil uncertainty: --step-time and --step-limit must be > 0", file=sys.stderr)
        return 2
    omega = lip_omega(pc.gravity, pc.height)

    def one(eta: float, delta: float) -> UncertaintyAnalysis:
        return analyze(
            omega, duration, pc.t_prime[i], pc.kappa[i], limit, eta, delta,
            pc.uncertainty.lyapunov_q,
        )  # fmt: skip

    try:
        r = one(args.eta, args.delta)
    except ValueError as e:
        print(f"wblc-hil uncertainty: {e}", file=sys.stderr)
        return 2
    out = _report(r, pc.height, pc.gravity, args.axis)
    if args.plot:
        pairs = list(pc.uncertainty.error_sets)
        if (args.eta, args.delta) not in pairs:
            pairs.append((args.eta, args.delta))
        plot_figure(args.plot, r, [one(e, d) for e, d in pairs])
        out["plot"] = args.plot
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"T={duration:.3f}s t'={r.t_prime} kappa={r.kappa} |eig|={r.eigenvalues.round(4)} "
            f"radius={r.radius:.4f} strip={r.strip_half_width:.4f} contained={r.contained}"
        )
    return 0
