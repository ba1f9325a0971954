"""`wblc-hil review RUN.mcap [--out DIR] [--json]`: figures and numbers from a recorded run.

Reads only the MCAP (messages decoded by their embedded schemas), so any run of the stack can
be reviewed: from the simulation (with GroundTruth) or from a real robot (no truth: the
estimated base point and the estimator's contacts stand in for it). Writes into DIR:

- `walk.png`: top view of the base and CoM with the TVR footsteps (commanded) and the actual
  touchdown points, and the landing error per step;
- `phase.png`: CoM phase portraits x-xdot, y-ydot (paper Fig. 8, 10): the whole run, then
  pairs of consecutive steps in the style of Fig. 10 (stance foot star, commanded landing
  circle, actual landing cross on the position axis, dotted LIP prediction from the decision);
- `torque.png`: commanded feedforward tau_ff and measured spring torque per joint, swings
  shaded and touchdowns as lines, whole run and a close-up (Fig. 9c);
- `joints.png`: joint position command q_des, joint-side q and motor-side motor_q per joint,
  whole run and close-up (Fig. 9d);
- `path.png`: CoM path against the walking reference x_des(t) (eq. 26, Fig. 9b) and the
  tracking error;
- `uncertainty.png`: the estimation error of the base point and the landing errors actually
  observed, against the section 5.2 ball (eq. 40) they imply and the feasible strip (eq. 41);
- `timing.png`: wblc compute per tick, its distribution, loop latency and sensor period;
- `review.json`: every number (printed too; `--json` prints only it, on stdout).

A truncated MCAP (crashed recorder, or a cut copy) is reviewed as far as it goes, with a
warning on stderr and `"truncated": true`. Progress goes to stderr for large logs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from array import array
from collections import Counter
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services import msgs
from services.mcap_io import McapScan, NotMcapError, ScanStatus
from services.planner.lip import lip_matrices, lip_omega, lip_state
from services.planner.messages import PlanDecodeError, reference_from_msg
from services.planner.tvr import WalkingTarget, step_width_offset, tvr_gain
from services.util.stats import pct

SWING = 5  # wblc_hil.Phase.PHASE_SWING
ZOOM_S = 1.6  # close-up window: four steps
TAIL_S = 2.0  # tracking error over the last TAIL_S of each reference segment (steady state)
PROGRESS_MIN_BYTES = 4_000_000  # about 2 s of robot time of the full stack
PROGRESS_STEP = 0.1  # a progress line every 10 % of the file
SIDE_COLORS = ("tab:red", "tab:blue")  # right, left (swing shading, Fig. 10's two steps)
WANTED = {
    "wblc_hil.RobotInfo",
    "wblc_hil.GroundTruth",
    "wblc_hil.BaseEstimate",
    "wblc_hil.JointCommand",
    "wblc_hil.JointState",
    "wblc_hil.WblcTiming",
    "wblc_hil.Plan",
    "wblc_hil.Health",
}


# ---- data ---------------------------------------------------------------------------------
class Table:
    """Append-only float64 columns keyed by name; a column's width is fixed by its first row.

    array('d') instead of lists of tuples: a long log holds millions of samples. A row whose
    widths disagree with the first one (a malformed message) is dropped and counted.
    """

    def __init__(self) -> None:
        self.t = array("d")
        self.cols: dict[str, array] = {}
        self.widths: dict[str, int] = {}
        self.dropped = 0

    def add(self, t: float, **cols) -> None:
        vals = {k: [float(x) for x in v] for k, v in cols.items()}
        if not self.widths:
            self.widths = {k: len(v) for k, v in vals.items()}
            self.cols = {k: array("d") for k in vals}
        if {k: len(v) for k, v in vals.items()} != self.widths:
            self.dropped += 1
            return
        self.t.append(t)
        for k, v in vals.items():
            self.cols[k].extend(v)

    def __len__(self) -> int:
        return len(self.t)

    def times(self) -> NDArray:
        return np.frombuffer(self.t, dtype=float) if len(self.t) else np.zeros(0)

    def col(self, name: str) -> NDArray:
        """(n, width) array of one column (n x 0 if the table is empty)."""
        w = self.widths.get(name, 0)
        if not len(self.t) or name not in self.cols:
            return np.zeros((0, w))
        return np.frombuffer(self.cols[name], dtype=float).reshape(-1, w)


@dataclass(frozen=True)
class Landing:
    """A touchdown paired with the footstep the TVR commanded for it (eq. 26)."""

    t: float  # touchdown time
    side: int  # 0 right, 1 left (cfg.sides order)
    actual: tuple[float, float]  # contact point at touchdown, world x-y
    commanded: tuple[float, float]  # TVR landing point of that swing (the latest decision)
    decided_t: float  # when that decision was first published
    stance: tuple[float, float]  # the other foot at touchdown

    @property
    def error(self) -> float:
        return math.hypot(self.actual[0] - self.commanded[0], self.actual[1] - self.commanded[1])


class LandingTracker:
    """Touchdowns and landing errors (also the `up` summary's, services.launcher_up.summarize):
    a touchdown is a contact rising edge (every foot starts in contact) and is paired with the
    latest footstep target of a swing plan of its side, which it consumes."""

    def __init__(self, n_sides: int = 2) -> None:
        self.n = n_sides
        self.pending: dict[int, tuple[float, float, float]] = {}  # side -> (x, y, decided t)
        self.in_contact = [True] * n_sides
        self.touchdowns: list[tuple[float, int, float, float]] = []
        self.landings: list[Landing] = []
        self.decisions: list[tuple[float, int, float, float]] = []  # (t, side, x, y)

    def plan(self, t: float, m) -> None:
        side = m.swing_side - 1  # SIDE_RIGHT = 1 -> index 0
        if m.phase == SWING and 0 <= side < self.n and m.HasField("footstep_target"):
            xy = (m.footstep_target.x, m.footstep_target.y)
            old = self.pending.get(side)
            if old is None or old[:2] != xy:
                self.pending[side] = (*xy, t)
                self.decisions.append((t, side, *xy))

    def contacts(self, t: float, touching: list[bool], feet: list[tuple[float, float]]) -> None:
        for i, on in enumerate(touching[: self.n]):
            if on and not self.in_contact[i]:
                x, y = feet[i]
                self.touchdowns.append((t, i, x, y))
                if i in self.pending:
                    cx, cy, td = self.pending.pop(i)
                    stance = feet[1 - i] if self.n == 2 else (math.nan, math.nan)
                    self.landings.append(Landing(t, i, (x, y), (cx, cy), td, tuple(stance)))
            self.in_contact[i] = on


@dataclass
class PlanEvent:
    t: float  # header stamp, s
    plan_id: int
    phase: int
    start_time: float
    swing_side: int
    reference: WalkingTarget | None


@dataclass
class RunData:
    """The series a review needs (robot time, s)."""

    robot: str | None = None
    joint_names: list[str] = field(default_factory=list)
    truth: Table = field(default_factory=Table)
    estimate: Table = field(default_factory=Table)
    command: Table = field(default_factory=Table)
    joint: Table = field(default_factory=Table)
    timing: Table = field(default_factory=Table)
    plans: list[PlanEvent] = field(default_factory=list)
    modes: Counter = field(default_factory=Counter)
    plant_loop: dict | None = None
    by_truth: LandingTracker = field(default_factory=LandingTracker)
    by_estimate: LandingTracker = field(default_factory=LandingTracker)
    status: ScanStatus | None = None

    @property
    def has_truth(self) -> bool:
        return len(self.truth) > 0

    @property
    def steps(self) -> LandingTracker:
        """Touchdowns from truth (contact force) if the log has it, else from the estimator."""
        return self.by_truth if self.has_truth else self.by_estimate


def _reference_of(m) -> WalkingTarget | None:
    """The x_des(t) a Plan carries; None in logs from before the field, or if not finite (the
    wblc would have refused that plan)."""
    try:
        return reference_from_msg(m)
    except PlanDecodeError:
        return None


def load(path: str | Path, threshold_n: float = 0.0, progress=None, n_sides: int = 2) -> RunData:
    """Read the log (tolerant of a truncated file: `d.status.truncated`)."""
    d = RunData(by_truth=LandingTracker(n_sides), by_estimate=LandingTracker(n_sides))
    scan = McapScan(path, progress=progress, progress_step=PROGRESS_STEP, schemas=WANTED)
    for rec in scan:
        s, m = rec.schema, rec.message
        t = m.header.stamp_ns / 1e9  # as services.msgs.seconds: the planner's times exactly
        if s == "wblc_hil.GroundTruth":
            feet = [msgs.xyz(p) for p in m.foot_positions]
            fz = [f.z for f in m.contact_forces]
            q = m.base_orientation
            d.truth.add(
                t,
                base=msgs.xyz(m.base_position),
                quat=(q.x, q.y, q.z, q.w),
                vel=msgs.xyz(m.base_linear_velocity),
                omega=msgs.xyz(m.base_angular_velocity),
                com=msgs.xyz(m.com_position),
                com_vel=msgs.xyz(m.com_velocity),
                feet=[c for p in feet for c in p],
                fz=fz,
            )
            d.by_truth.contacts(t, [f > threshold_n for f in fz], [p[:2] for p in feet])
        elif s == "wblc_hil.BaseEstimate":
            feet = [msgs.xyz(p) for p in m.foot_positions]
            d.estimate.add(
                t,
                pos=msgs.xyz(m.position),
                vel=msgs.xyz(m.velocity),
                feet=[c for p in feet for c in p],
            )
            d.by_estimate.contacts(t, list(m.contacts), [p[:2] for p in feet])
        elif s == "wblc_hil.JointCommand":
            d.command.add(t, q_des=m.q_des, tau_ff=m.tau_ff)
            d.modes[int(m.mode)] += 1
        elif s == "wblc_hil.JointState":
            d.joint.add(t, q=m.q, motor_q=m.motor_q, tau=m.tau)
        elif s == "wblc_hil.WblcTiming":
            d.timing.add(
                t,
                us=(m.total_us, m.kin_wbc_us, m.dyn_wbc_us, m.qp_us, m.loop_latency_us),
            )
        elif s == "wblc_hil.Plan":
            d.plans.append(
                PlanEvent(t, m.plan_id, m.phase, m.start_time_s, m.swing_side, _reference_of(m))
            )
            d.by_truth.plan(t, m)
            d.by_estimate.plan(t, m)
        elif s == "wblc_hil.RobotInfo":
            d.robot = m.robot or d.robot
            d.joint_names = list(m.joint_names) or d.joint_names
        elif s == "wblc_hil.Health" and m.service == "plant" and m.HasField("loop"):
            lp = m.loop
            d.plant_loop = {
                "ticks": lp.ticks,
                "misses": lp.misses,
                "commands": lp.commands,
                "overruns": lp.overruns,
                "latency_us": {
                    "p50": lp.latency_p50_us,
                    "p99": lp.latency_p99_us,
                    "max": lp.latency_max_us,
                },
                "jitter_p99_us": lp.jitter_p99_us,
            }
    d.status = scan.status
    return d


# ---- math ---------------------------------------------------------------------------------
ArrayLikeF = Any  # anything np.asarray takes


def _rms(x: NDArray) -> float | None:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else None


def quat_matrices(q: NDArray) -> NDArray:
    """(n, 3, 3) rotations of (n, 4) unit quaternions (x, y, z, w), body -> world."""
    x, y, z, w = (q[:, i] for i in range(4))
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def base_point_truth(
    base: NDArray, quat: NDArray, vel: NDArray, omega_world: NDArray, r_bp: ArrayLikeF
) -> tuple[NDArray, NDArray]:
    """True position and velocity of the base point (paper 6.3's CoM stand-in): the torso
    point r_bp (cfg.body.base.base_point, base frame), as the estimator defines it
    (services/estimator/base.py: p + R r, v + w x R r; GroundTruth's w is world frame)."""
    r = quat_matrices(quat) @ np.asarray(r_bp, dtype=float)
    return base + r, vel + np.cross(omega_world, r)


def align_previous(t_ref: NDArray, t: NDArray, strict: bool = False) -> NDArray:
    """Index of the sample of t_ref at (or, strict, before) each time of t; -1 if none.
    Times are exact multiples of the tick (integer ns in the log), so equal means equal."""
    side = "left" if strict else "right"
    return np.searchsorted(t_ref, t, side=side) - 1


def estimation_errors(d: RunData, r_bp: ArrayLikeF) -> dict[str, NDArray] | None:
    """Estimated base point (BaseEstimate) minus the true one at the same stamp: t, position
    error (n, 3), velocity error (n, 3); None without truth."""
    if not d.has_truth or not len(d.estimate):
        return None
    tt, te = d.truth.times(), d.estimate.times()
    i = align_previous(tt, te)
    ok = (i >= 0) & (np.abs(tt[np.clip(i, 0, None)] - te) < 1e-7)
    if not ok.any():
        return None
    p, v = base_point_truth(
        d.truth.col("base"), d.truth.col("quat"), d.truth.col("vel"), d.truth.col("omega"), r_bp
    )
    j = i[ok]
    return {
        "t": te[ok],
        "pos": d.estimate.col("pos")[ok] - p[j],
        "vel": d.estimate.col("vel")[ok] - v[j],
    }


def swing_intervals(plans: list[PlanEvent], t_end: float) -> list[tuple[float, float, int]]:
    """(start, end, side) of each swing phase (Fig. 6), from the plans' exact phase times."""
    out, cur = [], None
    for p in plans:
        if p.phase == SWING and cur is None:
            cur = (p.start_time, p.swing_side)
        elif p.phase != SWING and cur is not None:
            out.append((cur[0], p.start_time, cur[1]))
            cur = None
    if cur is not None:
        out.append((cur[0], t_end, cur[1]))
    return out


def reference_segments(plans: list[PlanEvent]) -> list[WalkingTarget]:
    """The walking references x_des(t) of the run in order of their start t0, each once.

    Keyed by t0 rather than by the plan that carried it: a target is applied between plans,
    and a plan published later still tells when it took effect."""
    seen: dict[tuple, WalkingTarget] = {}
    for p in plans:
        r = p.reference
        if r is not None:
            seen.setdefault((r.t0, r.position, r.velocity), r)
    return sorted(seen.values(), key=lambda r: r.t0)


def reference_path(segments: list[WalkingTarget], t: ArrayLikeF) -> NDArray:
    """x_des(t) = position + velocity (t - t0) of the segment in force at each t (eq. 26's
    moving target; paper Fig. 9b's commanded path), NaN before the first one."""
    t = np.asarray(t, dtype=float)
    out = np.full((t.size, 2), np.nan)
    if not segments:
        return out
    starts = np.array([s.t0 for s in segments])
    k = np.searchsorted(starts, t, side="right") - 1
    for i, s in enumerate(segments):
        m = k == i
        if m.any():
            out[m] = np.asarray(s.position) + np.outer(t[m] - s.t0, s.velocity)
    return out


def tracking_errors(
    t: NDArray, xy: NDArray, segments: list[WalkingTarget], t_end: float, tail_s: float
) -> dict[str, Any]:
    """Horizontal distance of the path from x_des(t) (Fig. 9b): over the run and over the
    last `tail_s` of each reference segment (its steady state)."""
    err = np.hypot(*(xy - reference_path(segments, t)).T) if len(t) else np.zeros(0)
    out: dict[str, Any] = {"all": pct(err), "segments": []}
    for i, s in enumerate(segments):
        last = i + 1 == len(segments)
        t1 = t_end if last else segments[i + 1].t0
        tail = (t >= max(s.t0, t1 - tail_s)) & ((t <= t1) if last else (t < t1))
        e = err[tail]
        out["segments"].append(
            {
                "t0": s.t0,
                "t1": t1,
                "position": list(s.position),
                "velocity": list(s.velocity),
                "tail_s": min(tail_s, t1 - s.t0),
                "tail_error_m": pct(e),
                "tail_mean_offset_m": (
                    (xy[tail] - reference_path(segments, t[tail])).mean(axis=0).tolist()
                    if tail.any()
                    else None
                ),
            }
        )
    return {"error": err, **out}


def joint_tracking(d: RunData) -> dict[str, Any]:
    """q_des - q per joint (Fig. 9d): each JointState against the command in force when it
    was measured (the latest one computed from an earlier tick), and the spring deflection
    motor_q - q that the motor command compensates (section 4.2)."""
    tc, tj = d.command.times(), d.joint.times()
    if not len(tc) or not len(tj):
        return {}
    i = align_previous(tc, tj, strict=True)
    ok = i >= 0
    q = d.joint.col("q")[ok]
    err = d.command.col("q_des")[i[ok]] - q
    defl = d.joint.col("motor_q")[ok] - q
    names = _names(d, err.shape[1])
    out = {"tracking_error_rad": {}, "spring_deflection_rad": {}}
    for k, name in enumerate(names):
        e = np.abs(err[:, k])
        out["tracking_error_rad"][name] = {
            **pct(e),
            "rms": _rms(err[:, k]),
        }
        out["spring_deflection_rad"][name] = pct(np.abs(defl[:, k]))
    return out


def _names(d: RunData, n: int) -> list[str]:
    return d.joint_names if len(d.joint_names) == n else [f"joint{k}" for k in range(n)]


@dataclass(frozen=True)
class StepSegment:
    """Step k of Fig. 10: from the previous touchdown to this landing, on its stance foot."""

    t0: float
    t1: float
    landing: Landing


def step_segments(landings: list[Landing]) -> list[StepSegment]:
    ls = sorted(landings, key=lambda x: x.t)
    return [StepSegment(a.t, b.t, b) for a, b in pairwise(ls)]


def nominal_orbit_y(cfg, side: int) -> tuple[float, float]:
    """(y - y_des, ydot) at the touchdown of a foot of `side` on the period-2 orbit the step
    width offset b sets up (services/planner/tvr.py): x_k = -(I + A_c)^-1 B s b, s = +1 for a
    left foot. Deviations from it obey the error dynamics of section 5 (A_c unchanged)."""
    pc = cfg.planner
    if not pc.step_width:
        return 0.0, 0.0
    omega = lip_omega(pc.gravity, pc.height)
    T = pc.step_time_s
    b_off = step_width_offset(omega, T, pc.t_prime[1], pc.kappa[1], pc.step_width)
    a, b = lip_matrices(omega, T)
    a_c = a + b @ tvr_gain(omega, pc.t_prime[1], pc.kappa[1])
    s = 1.0 if side == 1 else -1.0
    x = -np.linalg.solve(np.eye(2) + a_c, b[:, 0] * s * b_off)
    return float(x[0]), float(x[1])


def uncertainty_report(
    cfg, d: RunData, est: dict[str, NDArray] | None, state_t: NDArray, state: NDArray,
    state_vel: NDArray, segments: list[WalkingTarget], robot: str,
) -> dict[str, Any]:  # fmt: skip
    """Section 5.2 with the error bounds observed in this run.

    eta_M (landing error, per axis) = max |actual - commanded| of the landings; delta_M (state
    error fed to the TVR, eq. 29's delta) = max over every footstep decision of |[dx, dxdot]|
    of the estimated base point against the true one. The ball of eq. (40) for those bounds,
    computed by services.planner.uncertainty.analyze with the inputs `wblc-hil uncertainty`
    uses (cfg.planner: T = uncertainty.step_time_s or phases.swing_s, t', kappa, step limit,
    Q), is compared with the strip of eq. (41), with the paper's error sets, and with the
    state actually reached at each landing (deviation from the nominal orbit)."""
    from services.planner.uncertainty import analyze

    pc = cfg.planner
    omega = lip_omega(pc.gravity, pc.height)
    T = pc.uncertainty.step_time_s or pc.phases.swing_s
    limit = pc.uncertainty.step_limit
    lands = d.steps.landings
    out: dict[str, Any] = {
        "params": {
            "T": T,
            "omega": omega,
            "t_prime": list(pc.t_prime),
            "kappa": list(pc.kappa),
            "step_limit": limit,
            "lyapunov_q": list(pc.uncertainty.lyapunov_q),
        },
        "landing_error_m": {},
        "estimation_error": None,
        "observed": {},
        "paper_error_sets": [],
        "landing_states": {},
    }
    eta = {}
    for k, ax in enumerate("xy"):
        e = np.array([abs(x.actual[k] - x.commanded[k]) for x in lands])
        out["landing_error_m"][ax] = pct(e)
        eta[ax] = float(e.max()) if e.size else None
    delta: dict[str, float | None] = {"x": None, "y": None}
    if est is not None:
        ee: dict[str, Any] = {
            "position_m": pct(np.linalg.norm(est["pos"], axis=1)),
            "velocity_mps": pct(np.linalg.norm(est["vel"], axis=1)),
            "samples": len(est["t"]),
        }
        dec_t = np.array([t for t, *_ in d.steps.decisions])  # every TVR footstep (eq. 26)
        at = np.searchsorted(est["t"], dec_t - 1e-7) if dec_t.size else np.zeros(0, int)
        at = at[at < len(est["t"])]
        for k, ax in enumerate("xy"):
            state_err = np.hypot(est["pos"][:, k], est["vel"][:, k])
            ee[ax] = {
                "position_m": pct(np.abs(est["pos"][:, k])),
                "velocity_mps": pct(np.abs(est["vel"][:, k])),
                "state": pct(state_err),
                "at_decisions_max": float(state_err[at].max()) if at.size else None,
            }
            delta[ax] = ee[ax]["at_decisions_max"]
        out["estimation_error"] = ee
    for k, ax in enumerate("xy"):
        o: dict[str, Any] = {"eta_M": eta[ax], "delta_M": delta[ax]}
        if eta[ax] is not None and delta[ax] is not None:
            r = analyze(
                omega, T, pc.t_prime[k], pc.kappa[k], limit, eta[ax], delta[ax],
                pc.uncertainty.lyapunov_q,
            )  # fmt: skip
            o.update(
                radius=r.radius,
                strip_half_width=r.strip_half_width,
                contained=r.contained,
                eigenvalues=r.eigenvalues.tolist(),
                cli=f"wblc-hil uncertainty --robot {robot} --eta {eta[ax]!r} "
                f"--delta {delta[ax]!r} --axis {ax} --json",
            )
        out["observed"][ax] = o
    for e_m, d_m in pc.uncertainty.error_sets:
        row: dict[str, Any] = {"eta_M": e_m, "delta_M": d_m}
        for k, ax in enumerate("xy"):
            r = analyze(
                omega, T, pc.t_prime[k], pc.kappa[k], limit, e_m, d_m, pc.uncertainty.lyapunov_q
            )
            row[f"radius_{ax}"] = r.radius
            row[f"observed_within_{ax}"] = (
                None
                if eta[ax] is None or delta[ax] is None
                else bool(eta[ax] <= e_m and delta[ax] <= d_m)
            )
        out["paper_error_sets"].append(row)
    # the state at each landing relative to x_des (eq. 29's x_k), minus the nominal orbit
    if lands and len(state_t) and segments:
        idx = np.clip(align_previous(state_t, np.array([x.t for x in lands])), 0, None)
        xd = reference_path(segments, state_t[idx])
        for k, ax in enumerate("xy"):
            dev = np.column_stack([state[idx, k] - xd[:, k], state_vel[idx, k]])
            if ax == "y":
                dev -= np.array([nominal_orbit_y(cfg, x.side) for x in lands])
            norm = np.linalg.norm(dev, axis=1)
            radius = out["observed"][ax].get("radius")
            out["landing_states"][ax] = {
                "deviation": dev.tolist(),
                "norm": pct(norm),
                "inside_observed_ball": (
                    float(np.mean(norm[np.isfinite(norm)] <= radius)) if radius else None
                ),
            }
    return out


# ---- figures ------------------------------------------------------------------------------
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


def _zoom_window(t: NDArray, swings) -> tuple[float, float]:
    """ZOOM_S from the first swing after the middle of the run (a few contact switches)."""
    if not len(t):
        return 0.0, ZOOM_S
    mid = 0.5 * (t[0] + t[-1])
    start = next((a for a, _b, _s in swings if a >= mid), mid)
    start = min(start, max(t[0], t[-1] - ZOOM_S))
    return start - 0.05, start - 0.05 + ZOOM_S


def _per_joint_figure(plt, names, rows_fn, swings, marks, t_all, title: str, ylabel: str):
    """n joints x (whole run | close-up) with the phases marked; rows_fn(k, ax, window)."""
    n = max(len(names), 1)
    fig, axs = plt.subplots(n, 2, figsize=(14, 2.1 * n + 1), squeeze=False, sharex="col")
    z0, z1 = _zoom_window(t_all, swings)
    for k in range(n):
        for c, (ax, win) in enumerate(zip(axs[k], (None, (z0, z1)), strict=True)):
            rows_fn(k, ax, win)
            lo, hi = win if win else (-math.inf, math.inf)
            _shade_swings(ax, swings, lo, hi)
            _phase_lines(ax, *marks, lo, hi)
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
        "joint position: command, joint side, motor side", "rad",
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

    figs.append(_timing_figure(plt, out, d, stats))
    stats["figures"] = figs
    return stats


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
    and the robot-time period between sensor samples (gaps show lost ticks)."""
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
        lp = d.plant_loop
        note = "no wblc loop latency in this log"
        if lp and lp["commands"]:
            lat = lp["latency_us"]
            note += (
                f"\nplant (boards' view): p50 {lat['p50']:.0f} us, p99 {lat['p99']:.0f} us, "
                f"max {lat['max']:.0f} us over {lp['commands']} commands"
            )
        axs[1, 0].text(0.5, 0.5, note, ha="center", va="center", transform=axs[1, 0].transAxes)
    stats["wblc_total_us"] = timing.get("wblc_total_us", pct([]))
    tj = d.joint.times()
    if len(tj) > 1:
        dt = np.round(np.diff(tj) * 1e9) * 1e-9  # stamps are integer ns: drop float noise
        axs[1, 1].plot(tj[1:], 1e3 * dt, lw=0.5)
        axs[1, 1].set_ylim(0, 1e3 * max(dt.max(), 2 * np.median(dt)) * 1.1)
        nominal = float(np.median(dt))
        timing["sensor_period_ms"] = {k: 1e3 * v for k, v in pct(dt).items()}
        timing["sensor_gaps"] = int(np.sum(dt > 1.5 * nominal))
    timing["plant_loop"] = d.plant_loop
    stats["timing"] = timing
    axs[0, 0].set(xlabel="t [s]", ylabel="us", title="wblc compute per tick")
    _legend(axs[0, 0], fontsize=7)
    axs[0, 1].set(xlabel="total us", ylabel="ticks", title="wblc compute distribution")
    axs[1, 0].set(xlabel="t [s]", ylabel="us", title="loop latency (sensor -> command)")
    axs[1, 1].set(xlabel="t [s]", ylabel="ms", title="robot-time period between sensor samples")
    fig.tight_layout()
    fig.savefig(out / "timing.png", dpi=100)
    plt.close(fig)
    return "timing.png"


# ---- CLI ----------------------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", help="MCAP file of a run")
    p.add_argument("--out", default=None, help="output directory (default: <log>.review/)")
    p.add_argument(
        "--robot", default=None, help="robot name or YAML (default: the log's RobotInfo, mercury)"
    )
    p.add_argument("--json", action="store_true", help="print only the JSON, on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument(
        "--tail", type=float, default=TAIL_S, help="steady-state window per reference segment, s"
    )


def _progress_printer(size: int, quiet: bool):
    if quiet or size < PROGRESS_MIN_BYTES:
        return None

    def show(st: ScanStatus) -> None:
        print(
            f"review: {100 * st.fraction:3.0f}% ({st.bytes_read / 1e6:.1f} of "
            f"{st.size_bytes / 1e6:.1f} MB, {st.messages} messages)",
            file=sys.stderr,
            flush=True,
        )

    return show


def _peek_robot(log: Path) -> str | None:
    """The robot name from the log's first RobotInfo (stops reading as soon as it is found)."""
    for rec in McapScan(log):
        if rec.schema == "wblc_hil.RobotInfo":
            return rec.message.robot or None
        if rec.schema in ("wblc_hil.GroundTruth", "wblc_hil.JointState"):
            return None  # RobotInfo comes first when it is there at all
    return None


def review(log: Path, out: Path, robot: str | None, quiet: bool = True, tail_s: float = TAIL_S):
    """Read, plot and score one log; returns (stats, status)."""
    from services.config import load_robot

    name = robot or _peek_robot(log) or "mercury"
    cfg = load_robot(name)
    size = log.stat().st_size
    d = load(
        log,
        cfg.body.leg.foot.switch_threshold_n,
        progress=_progress_printer(size, quiet),
        n_sides=len(cfg.sides),
    )
    d.robot = d.robot or name
    st = d.status
    stats: dict[str, Any] = {
        "log": str(log),
        "robot": name,
        "bytes": st.size_bytes,
        "messages": st.messages,
        "truncated": st.truncated,
        "truncation": st.error if st.truncated else None,
        "salvaged_messages": st.salvaged,
    }
    stats.update(figures(cfg, d, out, tail_s))
    return stats, st


def run(args: argparse.Namespace) -> int:
    log = Path(args.log)
    if not log.is_file():
        print(f"wblc-hil review: no such file: {log}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path(str(log) + ".review")
    if out.exists() and not out.is_dir():
        print(f"wblc-hil review: --out {out} is a file, not a directory", file=sys.stderr)
        return 2
    try:
        stats, st = review(log, out, args.robot, quiet=args.quiet, tail_s=args.tail)
    except NotMcapError as e:
        print(f"wblc-hil review: {e}", file=sys.stderr)
        return 2
    if st.messages == 0:  # nothing to review: say so, do not exit as if it had been
        why = f" ({st.describe()})" if st.truncated else ""
        print(f"wblc-hil review: no messages in {log}{why}", file=sys.stderr)
        return 2
    if st.truncated:
        print(f"wblc-hil review: WARNING: {st.describe()}; reviewed as far as it goes",
              file=sys.stderr)  # fmt: skip
    text = json.dumps(_jsonable(stats), indent=2)
    (out / "review.json").write_text(text)
    print(text, flush=True)
    if not args.json:
        print(f"figures in {out}/", flush=True)
    return 0


def _jsonable(x):
    """NaN/inf -> None so review.json is strict JSON."""
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, np.generic):
        return _jsonable(x.item())
    return x
