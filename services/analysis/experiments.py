"""`wblc-hil experiment NAME`: two of the paper's measurements, each a pair of seeded runs of the
plain closed loop (services.analysis.closed_loop: MuJoCo plant, planner, WBLC, truth state) on
the same scenario, stepping in place (configs/scenarios/step-in-place.yaml). Only the time after
the bring-up support lets go (scenario.support_release_time) is measured.

contact-smoothness (section 4.1.2, Fig. 9c): DynWBC's soft contacts, eq. (11)-(18) with the
contact weights and force bounds of Table 4, versus the hard-contact variant that adds
xdd_c = 0 for the feet in contact (the "conventional" formulation the paper says causes
torque discontinuities at contact switches). Both variants keep Table 4's ramps; the only
difference is the equality rows. Metric: the torque command's rate d tau_ff / dt (the paper's
"jerk" of the torque commands), by finite differences at the control rate, RMS and max per
joint within +-window of each planned liftoff and touchdown and away from them.

spring-compensation (section 4.2, eq. 20, Fig. 9d): the motor position command
q_m^d = q_j^d + tau_cmd / k_s versus q_m^d = q_j^d (the spring's deflection under the
feedforward torque left uncompensated). Metric: the joint-side tracking error q_des - q
(both at the same tick, as Fig. 9d plots them), RMS and max per joint, also over each leg's
stance alone (where the knee carries the body and eq. 20 matters, section 7.1).

Writes one JSON (bench-results/experiment-NAME.json by default) with the configuration,
both variants' metrics and a one-line verdict, and a PNG figure next to it; progress on
stderr. The verdict is computed from the numbers; nothing here assumes the paper's claims.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from wblc_hil.services.util.cli import positive_seconds

EXPERIMENTS = ("contact-smoothness", "spring-compensation")
SCENARIO = "step-in-place"
DEFAULT_DURATION_S = 10.0  # ~7.3 s measured after the 2.7 s bring-up: ~18 steps, ~36 switches
SWITCH_WINDOW_S = 0.05

SwitchKind = Literal["liftoff", "touchdown"]


# --- math: plain functions on arrays, no I/O ------------------------------------------------
@dataclass(frozen=True)
class Switch:
    """A contact switch of the controller's contact state: the first tick after the change."""

    time: float
    side: int  # index into cfg.sides
    kind: SwitchKind


def planned_contact(
    phase: Sequence[str], swing_side: Sequence[str | None], sides: Sequence[str]
) -> np.ndarray:
    """(N, n_sides) bool: the feet the controller treats as supporting at each tick.

    Same rule as services.wbc.walking.supporting: every foot but the swinging one in the swing
    phase. These are the feet whose xdd_c = 0 rows the hard variant switches on and off, and
    the end points of the soft variant's weight and Fz_max ramps (Table 4, eq. 11 and 13).
    """
    out = np.ones((len(phase), len(sides)), dtype=bool)
    for k, (ph, sw) in enumerate(zip(phase, swing_side, strict=True)):
        if ph == "swing" and sw is not None:
            out[k, list(sides).index(sw)] = False
    return out


def contact_switches(t: np.ndarray, contact: np.ndarray) -> list[Switch]:
    """Liftoffs (contact -> no contact) and touchdowns (no contact -> contact) of a per-tick
    (N, n_sides) contact sequence, stamped at the first tick of the new state, time order."""
    t = np.asarray(t, dtype=float)
    c = np.asarray(contact, dtype=bool)
    out: list[Switch] = []
    for side in range(c.shape[1]):
        for k in np.flatnonzero(c[1:, side] != c[:-1, side]) + 1:
            out.append(Switch(float(t[k]), side, "touchdown" if c[k, side] else "liftoff"))
    return sorted(out, key=lambda s: (s.time, s.side))


def torque_jerk(t: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """d tau / dt by first differences between consecutive control ticks, (N-1, n_joints),
    stamped at the midpoints: the "jerk" of the torque commands of section 4.1.2 (the rate
    of tau_cmd of eq. 15, sent as the feedforward of eq. 19)."""
    t = np.asarray(t, dtype=float)
    tau = np.asarray(tau, dtype=float)
    dt = np.diff(t)
    if (dt <= 0).any():
        raise ValueError("tick times must increase")
    return 0.5 * (t[1:] + t[:-1]), np.diff(tau, axis=0) / dt[:, None]


def switch_windows(
    t: np.ndarray, switches: Sequence[Switch], half_width: float
) -> dict[str, np.ndarray]:
    """Partition of the samples t: within half_width of a switch, by the kind of the nearest
    switch ("touchdown", "liftoff"; together "switch"), and "away" from every switch.

    Stepping in place a touchdown and the other foot's liftoff are only the contact
    transitions and double stance apart (0.07 s on Mercury), so +-50 ms windows overlap;
    the nearest switch decides which kind a sample counts for."""
    t = np.asarray(t, dtype=float)
    near = {k: np.zeros(t.shape, dtype=bool) for k in ("touchdown", "liftoff")}
    if switches:
        ts = np.array([s.time for s in switches])
        kinds = np.array([s.kind for s in switches])
        nearest = np.abs(t[:, None] - ts[None, :]).argmin(axis=1)
        close = np.abs(t - ts[nearest]) <= half_width + 1e-12
        for kind, mask in near.items():
            mask[:] = close & (kinds[nearest] == kind)
    switch = near["touchdown"] | near["liftoff"]
    return {**near, "switch": switch, "away": ~switch}


def rms_max(x: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per column RMS and max |x| over the rows in mask (NaN if none)."""
    sel = np.asarray(x, dtype=float)[np.asarray(mask, dtype=bool)]
    if sel.shape[0] == 0:
        nan = np.full(np.shape(x)[1], np.nan)
        return nan, nan.copy()
    return np.sqrt((sel**2).mean(axis=0)), np.abs(sel).max(axis=0)


def _per_joint(values: np.ndarray, names: Sequence[str]) -> dict[str, float | None]:
    return {
        n: (None if not np.isfinite(v) else float(v)) for n, v in zip(names, values, strict=True)
    }


def _pooled(x: np.ndarray, mask: np.ndarray) -> tuple[float | None, float | None]:
    """RMS and max |x| over every joint and sample in mask."""
    sel = np.asarray(x, dtype=float)[np.asarray(mask, dtype=bool)]
    if sel.size == 0:
        return None, None
    return float(np.sqrt((sel**2).mean())), float(np.abs(sel).max())


def smoothness_metrics(
    trace: dict[str, list],
    joint_names: Sequence[str],
    sides: Sequence[str],
    t_from: float,
    half_width: float = SWITCH_WINDOW_S,
) -> dict[str, Any]:
    """Torque-command jerk (torque_jerk) of one run after t_from, per window of
    switch_windows: per joint RMS and max (N m / s), pooled over joints, sample counts."""
    t = np.asarray(trace["t"], dtype=float)
    contact = planned_contact(trace["phase"], trace["swing_side"], sides)
    switches = [s for s in contact_switches(t, contact) if s.time >= t_from]
    tm, jerk = torque_jerk(t, np.asarray(trace["tau_ff"], dtype=float))
    measured = t[:-1] >= t_from - 1e-12  # both ticks of a difference after t_from
    windows = switch_windows(tm, switches, half_width)
    out: dict[str, Any] = {
        "measured_s": [float(t[measured.argmax()]) if measured.any() else None, float(t[-1])],
        "switches": {k: sum(s.kind == k for s in switches) for k in ("liftoff", "touchdown")},
        "window_s": half_width,
    }
    for name, mask in windows.items():
        m = mask & measured
        rms, mx = rms_max(jerk, m)
        p_rms, p_max = _pooled(jerk, m)
        out[name] = {
            "samples": int(m.sum()),
            "rms": _per_joint(rms, joint_names),
            "max": _per_joint(mx, joint_names),
            "rms_all": p_rms,
            "max_all": p_max,
        }
    return out


def tracking_metrics(
    trace: dict[str, list], joint_names: Sequence[str], sides: Sequence[str], t_from: float
) -> dict[str, Any]:
    """Joint-side tracking error e = q_des - q after t_from (rad): per joint RMS and max |e|,
    pooled RMS, RMS over the joint's leg's stance alone; and the spring deflection q_m - q
    and the eq. (20) term q_m^d - q_des actually commanded (RMS per joint)."""
    t = np.asarray(trace["t"], dtype=float)
    keep = t >= t_from - 1e-12
    q = np.asarray(trace["q"], dtype=float)
    e = np.asarray(trace["q_des"], dtype=float) - q
    contact = planned_contact(trace["phase"], trace["swing_side"], sides)
    leg = [next(i for i, s in enumerate(sides) if n.startswith(s)) for n in joint_names]
    stance = contact[:, leg] & keep[:, None]  # per joint: its foot supports
    rms, mx = rms_max(e, keep)
    st_rms = np.array(
        [
            np.sqrt((e[stance[:, j], j] ** 2).mean()) if stance[:, j].any() else np.nan
            for j in range(e.shape[1])
        ]
    )
    p_rms, p_max = _pooled(e, keep)
    defl_rms, _ = rms_max(np.asarray(trace["q_motor"], dtype=float) - q, keep)
    comp_rms, _ = rms_max(
        np.asarray(trace["q_motor_cmd"], dtype=float) - np.asarray(trace["q_des"], dtype=float),
        keep,
    )
    return {
        "measured_s": [float(t[keep][0]) if keep.any() else None, float(t[-1])],
        "samples": int(keep.sum()),
        "rms": _per_joint(rms, joint_names),
        "max": _per_joint(mx, joint_names),
        "stance_rms": _per_joint(st_rms, joint_names),
        "rms_all": p_rms,
        "max_all": p_max,
        "spring_deflection_rms": _per_joint(defl_rms, joint_names),
        "motor_offset_cmd_rms": _per_joint(comp_rms, joint_names),
    }


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or b == 0:
        return None
    return a / b


def _x(r: float | None) -> str:
    return "n/a" if r is None else f"{r:.2f}x"


def _mrad(v: float | None) -> str:
    return "n/a" if v is None else f"{v * 1e3:.1f} mrad"


def _falls(runs: dict[str, dict]) -> str:
    fell = [f"{k} fell at {r['fall_time']:.2f} s" for k, r in runs.items() if r["fell"]]
    qp = [f"{k} {r['qp_failures']} QP failures" for k, r in runs.items() if r["qp_failures"]]
    return "; ".join(fell + qp)


def smoothness_verdict(soft: dict, hard: dict, runs: dict[str, dict]) -> str:
    """One line from the numbers: is the soft variant's torque jerk around switches lower?"""
    r = _ratio(soft["switch"]["rms_all"], hard["switch"]["rms_all"])
    tail = _falls(runs)
    if r is None:
        line = "no contact switches measured: no verdict"
    else:
        rm = _ratio(soft["switch"]["max_all"], hard["switch"]["max_all"])
        ra = _ratio(soft["away"]["rms_all"], hard["away"]["rms_all"])
        joints = [
            n
            for n, v in soft["switch"]["rms"].items()
            if v is not None and hard["switch"]["rms"][n] is not None
        ]
        lower = sum(soft["switch"]["rms"][n] < hard["switch"]["rms"][n] for n in joints)
        line = (
            f"{'soft smoother' if r < 1 else 'soft NOT smoother'}: RMS jerk around switches "
            f"{r:.2f}x hard (max {_x(rm)}; lower on {lower}/{len(joints)} joints), "
            f"away from switches {_x(ra)}"
        )
    return f"{line}; {tail}" if tail else line


def spring_verdict(on: dict, off: dict, runs: dict[str, dict], joint: str) -> str:
    """One line from the numbers: does eq. (20) reduce the joint tracking error?"""
    r = _ratio(on["rms_all"], off["rms_all"])
    tail = _falls(runs)
    if r is None:
        line = "no samples after release: no verdict"
    else:
        j_on, j_off = on["stance_rms"][joint], off["stance_rms"][joint]
        line = (
            f"{'compensation reduces' if r < 1 else 'compensation does NOT reduce'} joint "
            f"tracking error: RMS {r:.2f}x uncompensated ({_mrad(on['rms_all'])} vs "
            f"{_mrad(off['rms_all'])}; {joint} in stance {_mrad(j_on)} vs {_mrad(j_off)})"
        )
    return f"{line}; {tail}" if tail else line


# --- runs ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Variant:
    name: str
    options: dict[str, Any]  # keyword arguments of services.analysis.closed_loop.run
    label: str


VARIANTS: dict[str, tuple[Variant, Variant]] = {
    "contact-smoothness": (
        Variant("soft", {"contact_model": "soft"}, "soft contacts (WBLC, eq. 11-18)"),
        Variant("hard", {"contact_model": "hard"}, "hard contacts (xdd_c = 0 in contact)"),
    ),
    "spring-compensation": (
        Variant("on", {"spring_compensation": True}, "eq. (20): q_m^d = q_des + tau / k_s"),
        Variant("off", {"spring_compensation": False}, "q_m^d = q_des"),
    ),
}


def _run_summary(res) -> dict[str, Any]:
    tr = res.trace
    return {
        "fell": res.fell,
        "fall_time": res.fall_time,
        "fall_reason": res.fall_reason,
        "sim_time_s": res.sim_time_s,
        "steps": res.steps,
        "qp_failures": res.qp_failures,
        "ticks_not_ok": int(sum(not ok for ok in tr["ok"])) if tr else None,
        "landing_error_m": res.landing_error_m,
        "base_drift_max_m": res.base_drift_max_m,
        "wall_time_s": res.wall_time_s,
    }


def _progress(experiment: str, variant: str, duration: float) -> Callable:
    w0 = time.perf_counter()

    def report(loop) -> None:
        g = loop.plant.ground_truth()
        print(
            f"[experiment {experiment}/{variant}] t={g.t:5.1f}/{duration:.1f}s "
            f"phase={loop._plan.phase.value:<22} touchdowns={len(loop.touchdowns):3d} "
            f"z={g.base_pos[2]:.3f} ({time.perf_counter() - w0:.0f}s wall)",
            file=sys.stderr,
            flush=True,
        )

    return report


def run_experiment(
    name: str,
    robot: str = "mercury",
    duration_s: float = DEFAULT_DURATION_S,
    seed: int = 0,
    window_s: float = SWITCH_WINDOW_S,
    overrides: dict[str, Any] | None = None,
    progress: bool = True,
) -> tuple[dict[str, Any], dict[str, dict[str, list]]]:
    """Both variants of experiment `name` on the seeded scenario; (result, traces).

    `overrides`: deep-merged into the robot config on top of the scenario's (tests use it
    to shorten the bring-up)."""
    from wblc_hil.services.analysis.closed_loop import run as closed_loop
    from wblc_hil.services.config import deep_merge, load_robot
    from wblc_hil.services.config.scenario import load_scenario

    if name not in VARIANTS:
        raise ValueError(f"unknown experiment {name!r}; one of {list(VARIANTS)}")
    sc = load_scenario(SCENARIO, duration_s).model_copy(update={"seed": seed})
    ov = sc.robot_overrides()
    if overrides:
        ov = deep_merge(ov, overrides)
    cfg = load_robot(robot, ov)
    release = sc.support_release_time(cfg)
    runs: dict[str, dict] = {}
    traces: dict[str, dict[str, list]] = {}
    metrics: dict[str, dict] = {}
    w0 = time.perf_counter()
    for v in VARIANTS[name]:
        res = closed_loop(
            cfg,
            duration_s,
            sc,
            "truth",
            trace=True,
            progress=_progress(name, v.name, duration_s) if progress else None,
            **v.options,
        )
        runs[v.name] = _run_summary(res)
        traces[v.name] = res.trace
        if name == "contact-smoothness":
            metrics[v.name] = smoothness_metrics(
                res.trace, cfg.joint_names, cfg.sides, release, window_s
            )
        else:
            metrics[v.name] = tracking_metrics(res.trace, cfg.joint_names, cfg.sides, release)
    a, b = (v.name for v in VARIANTS[name])
    result: dict[str, Any] = {
        "benchmark": f"experiment-{name}",
        "config": {
            "robot": robot,
            "scenario": SCENARIO,
            "duration_s": duration_s,
            "seed": seed,
            "state": "truth",
            "model_error": True,
            "control_rate_hz": cfg.wbc.rate_hz,
            "support_release_s": release,
            "joint_names": list(cfg.joint_names),
            "sides": list(cfg.sides),
            "overrides": overrides or {},
        },
        "variants": {v.name: {"description": v.label, **v.options} for v in VARIANTS[name]},
        "runs": runs,
        "metrics": metrics,
    }
    if name == "contact-smoothness":
        s, h = metrics[a], metrics[b]
        result["config"]["switch_window_s"] = window_s
        result["units"] = "N m / s (d tau_ff / dt)"
        result["ratios_soft_over_hard"] = {
            k: {
                "rms_all": _ratio(s[k]["rms_all"], h[k]["rms_all"]),
                "max_all": _ratio(s[k]["max_all"], h[k]["max_all"]),
            }
            for k in ("switch", "touchdown", "liftoff", "away")
        }
        result["verdict"] = smoothness_verdict(s, h, runs)
    else:
        joint = _plot_joints(cfg.joint_names, cfg.sides[0])[0]
        result["units"] = "rad (q_des - q)"
        result["ratio_on_over_off"] = {
            "rms_all": _ratio(metrics[a]["rms_all"], metrics[b]["rms_all"]),
            "max_all": _ratio(metrics[a]["max_all"], metrics[b]["max_all"]),
        }
        result["verdict"] = spring_verdict(metrics[a], metrics[b], runs, joint)
    result["wall_time_s"] = time.perf_counter() - w0
    return result, traces


# --- figures ------------------------------------------------------------------------------
def _plot_joints(names: Sequence[str], side: str) -> list[str]:
    """The knee and the hip pitch of one leg (Mercury: hip; DRACO: hip_pitch), as available."""
    picks = [n for n in (f"{side}_knee", f"{side}_hip", f"{side}_hip_pitch") if n in names]
    return picks[:2] or [names[0]]


def _figure_window(t: np.ndarray, t_from: float, length: float = 1.2) -> tuple[float, float]:
    """A stretch of steady stepping: 1 s after release (or the start of what was measured)."""
    t0 = min(t_from + 1.0, max(t_from, float(t[-1]) - length))
    return t0, min(t0 + length, float(t[-1]))


def smoothness_figure(result: dict[str, Any], traces: dict[str, dict], path: Path) -> None:
    """tau_ff of the knee and hip around a few switches, soft vs hard; RMS jerk per joint."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg_names, sides = result["config"]["joint_names"], result["config"]["sides"]
    joints = _plot_joints(cfg_names, sides[0])
    release = result["config"]["support_release_s"]
    soft, hard = traces["soft"], traces["hard"]
    t_s = np.asarray(soft["t"])
    w = _figure_window(t_s, release)
    fig, axs = plt.subplots(len(joints) + 1, 1, figsize=(11, 3.2 * (len(joints) + 1)))
    colors = {"soft": "tab:blue", "hard": "tab:red"}
    for ax, jn in zip(axs, joints, strict=False):
        j = list(cfg_names).index(jn)
        for name, tr in (("soft", soft), ("hard", hard)):
            t = np.asarray(tr["t"])
            m = (t >= w[0]) & (t <= w[1])
            ax.plot(t[m], np.asarray(tr["tau_ff"])[m, j], color=colors[name], lw=1.0, label=name)
            sw = contact_switches(t, planned_contact(tr["phase"], tr["swing_side"], sides))
            for s in sw:
                if w[0] <= s.time <= w[1]:
                    ax.axvline(
                        s.time,
                        color=colors[name],
                        alpha=0.35,
                        lw=0.8,
                        ls="--" if s.kind == "touchdown" else ":",
                    )
        ax.set_ylabel(f"tau_ff {jn} [N m]")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axs[len(joints) - 1].set_xlabel("t [s]  (dashed: touchdown, dotted: liftoff)")
    axs[0].set_title(result["verdict"], fontsize=9)
    ax = axs[-1]
    x = np.arange(len(cfg_names))
    ms = result["metrics"]
    bars = [
        ("soft", "switch", colors["soft"], None),
        ("hard", "switch", colors["hard"], None),
        ("soft", "away", colors["soft"], "//"),
        ("hard", "away", colors["hard"], "//"),
    ]
    for i, (v, win, c, hatch) in enumerate(bars):
        vals = [ms[v][win]["rms"][n] or 0.0 for n in cfg_names]
        ax.bar(
            x + (i - 1.5) * 0.2,
            vals,
            0.2,
            color=c,
            alpha=1.0 if hatch is None else 0.45,
            hatch=hatch,
            label=f"{v}, {'around switches' if win == 'switch' else 'away'}",
        )
    ax.set_xticks(x, cfg_names, fontsize=8)
    ax.set_ylabel("RMS d tau_ff / dt [N m / s]")
    ax.set_title(f"torque-command jerk per joint (+-{ms['soft']['window_s'] * 1e3:.0f} ms)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def spring_figure(result: dict[str, Any], traces: dict[str, dict], path: Path) -> None:
    """Fig. 9d style: q_des, q and the motor position of one knee, with and without eq. (20)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg_names, sides = result["config"]["joint_names"], result["config"]["sides"]
    jn = _plot_joints(cfg_names, sides[0])[0]
    j = list(cfg_names).index(jn)
    release = result["config"]["support_release_s"]
    w = _figure_window(np.asarray(traces["on"]["t"]), release)
    fig, axs = plt.subplots(3, 1, figsize=(11, 10))
    for ax, name in zip(axs[:2], ("on", "off"), strict=True):
        tr = traces[name]
        t = np.asarray(tr["t"])
        m = (t >= w[0]) & (t <= w[1])
        st = planned_contact(tr["phase"], tr["swing_side"], sides)[:, 0]
        ax.fill_between(
            t[m], 0, 1, where=st[m], transform=ax.get_xaxis_transform(), color="0.9", lw=0
        )
        ax.plot(t[m], np.asarray(tr["q_des"])[m, j], "k-", lw=1.2, label="q_des (joint)")
        ax.plot(t[m], np.asarray(tr["q"])[m, j], "tab:blue", lw=1.0, label="q (joint)")
        ax.plot(t[m], np.asarray(tr["q_motor"])[m, j], "tab:orange", lw=1.0, label="q_m (motor)")
        ax.plot(
            t[m],
            np.asarray(tr["q_motor_cmd"])[m, j],
            "tab:orange",
            ls="--",
            lw=0.8,
            label="q_m^d (motor command)",
        )
        e = result["metrics"][name]
        ax.set_title(
            f"spring compensation {name}: {jn} RMS q_des - q {_mrad(e['rms'][jn])} "
            f"(stance {_mrad(e['stance_rms'][jn])}); grey: {sides[0]} stance",
            fontsize=9,
        )
        ax.set_ylabel(f"{jn} [rad]")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axs[1].set_xlabel("t [s]")
    ax = axs[2]
    x = np.arange(len(cfg_names))
    for i, (name, c) in enumerate((("on", "tab:green"), ("off", "tab:gray"))):
        vals = [(result["metrics"][name]["rms"][n] or 0.0) * 1e3 for n in cfg_names]
        ax.bar(x + (i - 0.5) * 0.35, vals, 0.35, color=c, label=f"compensation {name}")
    ax.set_xticks(x, cfg_names, fontsize=8)
    ax.set_ylabel("RMS q_des - q [mrad]")
    ax.set_title(result["verdict"], fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def execute(
    name: str,
    robot: str = "mercury",
    duration_s: float = DEFAULT_DURATION_S,
    seed: int = 0,
    out: str | None = None,
    as_json: bool = False,
    window_s: float = SWITCH_WINDOW_S,
    overrides: dict[str, Any] | None = None,
) -> Path:
    """Run, draw the figure next to the JSON, write the JSON; returns the JSON path."""
    from wblc_hil.services.util.stats import write_result

    result, traces = run_experiment(name, robot, duration_s, seed, window_s, overrides)
    default = f"experiment-{name}"
    json_path = Path(out) if out else Path("bench-results") / f"{default}.json"
    png = json_path.with_suffix(".png")
    png.parent.mkdir(parents=True, exist_ok=True)
    draw = smoothness_figure if name == "contact-smoothness" else spring_figure
    draw(result, traces, png)
    result["figure"] = str(png)
    print(f"[experiment {name}] {result['verdict']}", file=sys.stderr, flush=True)
    return write_result(result, str(json_path), as_json, default)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", choices=EXPERIMENTS)
    p.add_argument("--robot", default="mercury")
    p.add_argument(
        "--duration", type=positive_seconds, default=DEFAULT_DURATION_S, help="sim s per run"
    )
    p.add_argument("--seed", type=int, default=0, help="scenario seed (every random source)")
    p.add_argument(
        "--window", type=float, default=SWITCH_WINDOW_S, help="half width around switches, s"
    )
    p.add_argument("--out", default=None, help="JSON path (default bench-results/); PNG beside")
    p.add_argument("--json", action="store_true", help="print the JSON result")


def run(args: argparse.Namespace) -> int:
    execute(args.name, args.robot, args.duration, args.seed, args.out, args.json, args.window)
    return 0
