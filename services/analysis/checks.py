"""A scenario's `expect:` bars, scored from a run's log (the `up` summary's `checks`).

Each scenario says what a run of it must show (services.config.scenario.Expect); this module
measures it from the MCAP alone (services.analysis.runlog.load), so a run from any host, or a real
robot's log of the same stack, is scored the same way:

- `landing_error_p50_m`: TVR landing point (eq. 26) vs the actual touchdown, p50;
- `base_drift_m`: final horizontal distance of the CoM from where it was at release;
- `min_steps`: touchdowns paired with a TVR footstep;
- `tracking_error_m`: per walking-reference segment, the p50 distance of the CoM from x_des(t)
  over the segment's last `tail_s` (paper Fig. 9b);
- `velocity_error_m_s`: per velocity segment, |mean CoM velocity over that tail - v_des|
  ("the robot follows" the moving reference frame, Fig. 9). The mean is over whole strides
  (`stride_velocity`): the CoM sways +/-7 cm laterally every step, which an end-point
  difference over an arbitrary window would read as up to 0.07 m/s of velocity. A segment
  whose tail begins before the bring-up support lets go is listed, `scored: false`, with why,
  and is no part of either bar (nothing to track yet); every other one must be measured;
- `recovery_steps`: per disturbance, the steps (touchdown to touchdown) after it ends until the
  peak CoM speed of a step is back within the undisturbed gait's envelope (the steps before
  the first disturbance) for two steps in a row (paper Fig. 10-11: "recovers within a few
  steps"), and the seconds from its end to the touchdown from which the gait is back;
- `progress_m`: CoM displacement along x from release to the end (terrain: walked across);
- `task_tracking`: a configured frame task (the hand, wbc.tasks) from the release to the end
  (or a fall): p50 and max of |frame - target|, the frame by forward kinematics of the logged
  true state (base pose, joints) on the exact model, the target as the controller sets it
  (services.wbc.wblc.frame_target) in the pelvis's measured heading (the body task holds it);
- `in_place_drift_m`: stepping in place, the largest horizontal distance of the CoM from where
  it was at release until the first target that moves (a nonzero velocity) or the end;
- `heading_error_rad`: per walking-reference segment, the p50 of |base yaw - planned heading|
  over its last `tail_s` (the heading reached after a turn; services.planner.tvr.WalkingTarget).

And, for any scenario with disturbances, `disturbances`: each one as the plant applied it (the
Disturbance messages: time, body, the impulse it measured delivered) against the scenario; and
in the `up` summary, `plant_errors`: an exception in the plant's tick fails the run.

What a step is: a landing (services.analysis.landings.LandingTracker), one touchdown per swing,
paired with that swing's TVR footstep; a contact that re-closes less than MIN_AIR_S after it
opened is a bounce of the same landing, not a step.

Nothing passes by omission: a bar that cannot be measured (no samples in a segment, no stride to
average over, a fall before the segment ends, a disturbance that never acted, no undisturbed gait
to compare with) fails, and its `reason` says why. The robot's fall (the scenario's `fall`
criterion, `fall_time`) ends what can be measured: steps, landings and segments after it are not
counted, a fall before the next disturbance (or the end of the run) means the robot did not
recover from the last one, whatever the speed did in between, and a disturbance applied after a
fall is not recovered from.

Plain functions over arrays; no plotting.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from wblc_hil.services.analysis.metrics import (
    base_yaw,
    frame_task_errors,
    heading_errors,
    quat_matrices,
    reference_segments,
    sample_stride,
    tracking_errors,
)
from wblc_hil.services.util.stats import pct

ENVELOPE_WINDOW_S = 2.0  # the undisturbed gait: steps in this window before a disturbance
ENVELOPE_MARGIN = 1.25  # a recovered step's peak speed is within this factor of the envelope
ENVELOPE_SLACK_M_S = 0.03  # plus this, so a very calm gait does not fail on noise
RECOVERED_RUN = 2  # consecutive steps within the envelope
# A disturbance acted as scheduled if the plant measured it delivered its nominal impulse within
# this fraction, plus (a force window) one tick of its force: a window's edges fall between
# plant steps, so it may act one step more or less (0.1 % of a 0.5 s window at 1.5 kHz).
DELIVERY_TOLERANCE = 0.01


@dataclass
class Check:
    """One bar: the measured value, the bar, and whether it holds; `reason` says why not
    (a bar that could not be measured fails: value None, or the worst of what was)."""

    value: float | int | None
    bar: float | int
    ok: bool
    detail: Any = None
    reason: str | None = None


def fall_time(d, fall) -> float | None:
    """Robot time of the first ground-truth sample past the scenario's fall criterion
    (services.config.scenario.FallCriterion: base below its height, or tilted past its angle);
    None if the robot never fell."""
    t = d.truth.times()
    if not len(t):
        return None
    z = d.truth.col("base")[:, 2]
    tilt = np.arccos(np.clip(quat_matrices(d.truth.col("quat"))[:, 2, 2], -1.0, 1.0))
    down = (z < fall.min_base_height_m) | (tilt > fall.max_tilt_rad)
    return float(t[int(np.argmax(down))]) if down.any() else None


def step_peaks(t: NDArray, speed: NDArray, touchdowns: NDArray) -> list[tuple[float, float, float]]:
    """(start, end, peak speed) of every step: touchdown to the next touchdown (any foot)."""
    out = []
    for t0, t1 in itertools.pairwise(touchdowns):
        m = (t >= t0) & (t < t1)
        if m.any():
            out.append((float(t0), float(t1), float(speed[m].max())))
    return out


def gait_envelope(steps: list[tuple[float, float, float]], t_first: float) -> float | None:
    """The undisturbed gait's largest peak CoM speed: over the steps that ended in the
    ENVELOPE_WINDOW_S before the first disturbance (None if there are none)."""
    before = [p for a, b, p in steps if t_first - ENVELOPE_WINDOW_S <= b <= t_first]
    return max(before) if before else None


@dataclass(frozen=True)
class Recovery:
    """Back in the undisturbed gait after a disturbance."""

    steps: int  # steps counted from the one during which it ended, the first good one included
    seconds: float  # from its end to the touchdown from which the gait is back (0: never left)
    at: float  # that touchdown's robot time


def recovery(
    steps: list[tuple[float, float, float]],
    t_end: float,
    envelope: float | None,
    until: float = math.inf,
) -> Recovery | None:
    """Recovery from a disturbance that ended at t_end.

    Counting from the first step that ends after t_end, `steps` is the number of steps up to
    and including the first one that begins RECOVERED_RUN consecutive steps within
    ENVELOPE_MARGIN * envelope + ENVELOPE_SLACK_M_S, all ended by `until` (the next
    disturbance; the end of the run). None without an envelope or if the gait is not back by
    then."""
    if envelope is None:
        return None
    bound = ENVELOPE_MARGIN * envelope + ENVELOPE_SLACK_M_S
    after = [s for s in steps if t_end < s[1] <= until]
    for k in range(len(after) - RECOVERED_RUN + 1):
        if all(p <= bound for _, _, p in after[k : k + RECOVERED_RUN]):
            a = after[k][0]
            return Recovery(k + 1, max(a - t_end, 0.0), a)
    return None


def stride_velocity(
    t: NDArray, xy: NDArray, touchdowns: list[tuple[float, int]], t0: float, t1: float
) -> float | None:
    """Mean horizontal CoM velocity over whole strides in [t0, t1]: between the first and the
    last touchdown of one foot in the window (the same gait phase, so the sway cancels), the
    foot whose strides span longer; None without two touchdowns of one foot in it."""
    best = None
    for side in {s for _, s in touchdowns}:
        ts = [tt for tt, s in touchdowns if s == side and t0 <= tt <= t1]
        if len(ts) >= 2 and (best is None or ts[-1] - ts[0] > best[1] - best[0]):
            best = (ts[0], ts[-1])
    if best is None:
        return None
    a, b = (min(int(np.searchsorted(t, x)), len(t) - 1) for x in best)
    return (xy[b] - xy[a]) / (t[b] - t[a])


def _vec(v) -> list[float]:
    return [float(x) for x in v]


def applied_disturbances(scenario, d) -> list[dict[str, Any]]:
    """Each of the scenario's disturbances (in time order) as the log says the plant applied
    it: paired with the logged one of the same kind, body and scheduled time; `ok` if it was
    applied and the plant measured it delivered its nominal impulse (DELIVERY_TOLERANCE), else
    `reason` says what went wrong."""
    t = d.truth.times()
    tick = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    logged = list(d.disturbances)
    rows = []
    for sd in sorted(scenario.disturbances, key=lambda x: x.t):
        nominal = np.asarray(sd.nominal_impulse())
        row: dict[str, Any] = {
            "t": sd.t,
            "kind": sd.kind,
            "body": sd.body,
            "applied_t": None,
            "nominal_impulse_Ns": _vec(nominal),
            "delivered_impulse_Ns": None,
            "ok": False,
            "reason": None,
        }
        rows.append(row)
        ld = next(
            (x for x in logged if x.kind == sd.kind and x.body == sd.body
             and abs(x.start - sd.t) < 1e-6),
            None,
        )  # fmt: skip
        if ld is None:
            row["reason"] = "never applied: the log has no Disturbance message for it"
            continue
        logged.remove(ld)
        row["applied_t"] = ld.applied
        if not ld.measured:
            row["reason"] = "not measured: the log's Disturbance schema predates the measurement"
            continue
        if not ld.closed:
            row["reason"] = "not over when the log ends: its delivered impulse was never reported"
            continue
        if ld.delivered is None:
            row["reason"] = "not measured: the plant reported no delivered impulse"
            continue
        got = np.asarray(ld.delivered)
        row["delivered_impulse_Ns"] = _vec(got)
        tol = DELIVERY_TOLERANCE * float(np.linalg.norm(nominal))
        if sd.kind == "force":
            tol += float(np.linalg.norm(sd.force)) * tick
        err = float(np.linalg.norm(got - nominal))
        if err > tol:
            row["reason"] = (
                f"delivered {np.round(got, 3).tolist()} N s, not {np.round(nominal, 3).tolist()}"
                f" (off by {err:.3g}, more than {tol:.3g})"
            )
            continue
        row["ok"] = True
    return rows


def _reasons(rows: list[dict], key: str = "t") -> str | None:
    bad = [f"{key}={r[key]:g}: {r['reason']}" for r in rows if r.get("reason")]
    return "; ".join(bad) or None


def _recovery_check(scenario, d, t, speed, release_time, t_fall, applied, bar) -> Check:
    """The `recovery_steps` bar (module docstring)."""
    lands = [ld.t for ld in d.by_truth.landings if ld.t >= release_time]
    tds = np.array(sorted(x for x in lands if t_fall is None or x < t_fall))
    steps = step_peaks(t, speed, tds)
    dists = sorted(scenario.disturbances, key=lambda x: x.t)
    env = gait_envelope(steps, dists[0].t) if dists else None
    rows: list[dict[str, Any]] = []
    for i, (dist, ap) in enumerate(zip(dists, applied, strict=True)):
        until = dists[i + 1].t if i + 1 < len(dists) else math.inf
        row: dict[str, Any] = {"t": dist.t, "kind": dist.kind, "steps": None,
                               "seconds": None, "recovered_at": None, "envelope_m_s": env,
                               "reason": None}  # fmt: skip
        rows.append(row)
        then = "the next disturbance" if until < math.inf else "the end of the run"
        if not ap["ok"]:
            row["reason"] = f"it did not act as scheduled ({ap['reason']})"
        elif t_fall is not None and t_fall <= dist.t:
            row["reason"] = f"applied after the fall at {t_fall:.3f} s"
        elif env is None:
            row["reason"] = (
                f"no undisturbed step ended in the {ENVELOPE_WINDOW_S:g} s before the first "
                "disturbance: no gait envelope to return to"
            )
        elif t_fall is not None and t_fall < until:
            row["reason"] = f"fell at {t_fall:.3f} s, before {then}"
        elif (r := recovery(steps, dist.end, env, until)) is None:
            row["reason"] = (
                f"not back within the gait envelope for {RECOVERED_RUN} steps in a row "
                f"before {then}"
            )
        else:
            row.update(steps=r.steps, seconds=r.seconds, recovered_at=r.at)
    if not rows:
        return Check(None, bar, False, rows, "the scenario has no disturbance to recover from")
    failed = [r for r in rows if r["steps"] is None]
    worst = None if failed else max(r["steps"] for r in rows)
    ok = worst is not None and worst <= bar
    reason = _reasons(rows)
    if reason is None and not ok:
        reason = f"{worst} steps to recover, more than {bar}"
    return Check(worst, bar, ok, rows, reason)


def _segment_checks(ex, d, t, com, release_time, t_fall, out: dict[str, Check]) -> None:
    """The `tracking_error_m` and `velocity_error_m_s` bars, per walking-reference segment."""
    segs = reference_segments(d.plans)
    tds = [(ld.t, ld.side) for ld in d.by_truth.landings]  # one per swing, no bounces
    tr = tracking_errors(t, com[:, :2], segs, float(t[-1]), ex.tail_s)
    rows, shown = [], []
    for s, row in zip(segs, tr["segments"], strict=True):
        t0, t1 = row["t1"] - row["tail_s"], row["t1"]
        out_row: dict[str, Any] = {"t0": s.t0, "t1": t1, "velocity": list(s.velocity),
                                   "scored": t0 >= release_time, "tail_error_p50_m": None,
                                   "velocity_error_m_s": None, "reason": None,
                                   "velocity_reason": None}  # fmt: skip
        shown.append(out_row)
        if not out_row["scored"]:  # listed with its reason, and no part of the bar
            out_row["reason"] = (
                f"not scored: its tail [{t0:.3f}, {t1:.3f}] s begins while the bring-up support "
                f"holds the robot (released at {release_time:.3f} s): nothing to track yet"
            )
            continue
        rows.append(out_row)
        if t_fall is not None and t_fall < t1:
            out_row["reason"] = f"the robot fell at {t_fall:.3f} s, before the segment ended"
            continue
        tail = (t >= t0) & (t <= t1)
        out_row["tail_error_p50_m"] = row["tail_error_m"]["p50"]
        if out_row["tail_error_p50_m"] is None:
            out_row["reason"] = f"no ground truth in its tail [{t0:.3f}, {t1:.3f}] s"
            continue
        v_mean = None
        if tail.sum() > 1 and row["tail_s"] > 0:
            v_mean = stride_velocity(t, com[:, :2], tds, t0, t1)
        if v_mean is None:
            out_row["velocity_reason"] = (
                f"no foot landed twice in its tail [{t0:.3f}, {t1:.3f}] s: no stride to "
                "average the velocity over"
            )
        else:
            v_des = np.asarray(s.velocity) if not s.turns else s.velocity_at(t1)
            out_row["velocity_error_m_s"] = float(np.hypot(*(v_mean - v_des)))
    none = "no walking-reference segment has its tail after the release" + (
        "" if shown else " (no Plan carries a reference)"
    )
    for bar, key, why in (
        (ex.tracking_error_m, "tail_error_p50_m", "reason"),
        (ex.velocity_error_m_s, "velocity_error_m_s", "velocity_reason"),
    ):
        if bar is None:
            continue
        name = "tracking_error_m" if key == "tail_error_p50_m" else "velocity_error_m_s"
        vals = [r[key] for r in rows if r[key] is not None]
        worst = max(vals) if vals else None
        unmeasured = [
            f"segment t0={r['t0']:g}: {r['reason'] or r[why]}" for r in rows if r[key] is None
        ]
        reason = "; ".join(unmeasured) or (None if rows else none)
        ok = bool(rows) and not unmeasured and worst is not None and worst < bar
        if reason is None and not ok:
            reason = f"worst segment {worst:.4g}, not below {bar}"
        out[name] = Check(worst, bar, ok, shown, reason)


def _heading_check(ex, d, t, release_time, t_fall) -> Check:
    """The `heading_error_rad` bar: the worst segment's tail p50 (module docstring)."""
    segs = reference_segments(d.plans)
    err = heading_errors(t, base_yaw(d.truth.col("quat")), segs)
    rows: list[dict[str, Any]] = []
    for i, s in enumerate(segs):
        t1 = segs[i + 1].t0 if i + 1 < len(segs) else float(t[-1])
        t0 = max(s.t0, t1 - ex.tail_s)
        row: dict[str, Any] = {"t0": s.t0, "t1": t1, "heading_rad": s.heading_at(t1),
                               "tail_error_p50_rad": None, "reason": None}  # fmt: skip
        if t0 < release_time:
            continue  # the bring-up: nothing steered yet
        rows.append(row)
        tail = (t >= t0) & (t <= t1)
        if t_fall is not None and t_fall < t1:
            row["reason"] = f"the robot fell at {t_fall:.3f} s, before the segment ended"
        elif not tail.any():
            row["reason"] = f"no ground truth in its tail [{t0:.3f}, {t1:.3f}] s"
        else:
            row["tail_error_p50_rad"] = float(np.median(err[tail]))
    vals = [r["tail_error_p50_rad"] for r in rows if r["tail_error_p50_rad"] is not None]
    worst = max(vals) if vals else None
    bad = [f"segment t0={r['t0']:g}: {r['reason']}" for r in rows if r["reason"]]
    reason = "; ".join(bad) or (None if rows else "no reference segment after the release")
    ok = bool(rows) and not bad and worst < ex.heading_error_rad
    if reason is None and not ok:
        reason = f"worst segment {worst:.4g} rad, not below {ex.heading_error_rad}"
    return Check(worst, ex.heading_error_rad, ok, rows, reason)


def evaluate(scenario, d, release_time: float, cfg=None) -> dict[str, Check]:
    """Score `scenario.expect` on a loaded log `d` (services.analysis.runlog.RunData), and
    (any scenario with disturbances) how the disturbances were applied. `cfg`: the run's
    RobotConfig (what `task_tracking` needs)."""
    out: dict[str, Check] = {}
    t = d.truth.times()
    if not len(t):
        raise ValueError("the log holds no ground truth: a scenario's checks need it")
    t_fall = fall_time(d, scenario.fall)
    applied = applied_disturbances(scenario, d)
    if applied:
        n_ok = sum(r["ok"] for r in applied)
        out["disturbances"] = Check(
            n_ok, len(applied), n_ok == len(applied), applied, _reasons(applied)
        )
    ex = scenario.expect
    if ex is None:
        return out
    com = d.truth.col("com")
    com_vel = d.truth.col("com_vel")
    free = t >= release_time
    before_fall = (lambda x: x < t_fall) if t_fall is not None else (lambda x: True)
    lands = [ld for ld in d.by_truth.landings if ld.t >= release_time and before_fall(ld.t)]
    fell = f" (the robot fell at {t_fall:.3f} s)" if t_fall is not None else ""
    if ex.landing_error_p50_m is not None:
        v = pct([ld.error for ld in lands])["p50"]
        ok = v is not None and v < ex.landing_error_p50_m
        why = None if ok else ("no landing after the release" + fell if v is None else None)
        out["landing_error_p50_m"] = Check(v, ex.landing_error_p50_m, ok, None, why)
    if ex.min_steps is not None:
        ok = len(lands) >= ex.min_steps
        why = None if ok else f"{len(lands)} landings after the release{fell}"
        out["min_steps"] = Check(len(lands), ex.min_steps, ok, None, why)
    i0 = int(np.argmax(free)) if free.any() else len(t) - 1
    lay = None if t_fall is None else f"the robot fell at {t_fall:.3f} s: the end is where it lay"
    if ex.base_drift_m is not None:
        v = float(np.hypot(*(com[-1, :2] - com[i0, :2])))
        ok = lay is None and v < ex.base_drift_m
        out["base_drift_m"] = Check(v, ex.base_drift_m, ok, None, lay)
    if ex.progress_m is not None:
        v = float(com[-1, 0] - com[i0, 0])
        ok = lay is None and v >= ex.progress_m
        out["progress_m"] = Check(v, ex.progress_m, ok, None, lay)
    if ex.in_place_drift_m is not None:
        moving = [
            g.t
            for g in scenario.targets
            if g.mode == "position" or (g.velocity and any(g.velocity))
        ]
        t_end = min([*moving, t[-1] + 1.0])
        span = free & (t < t_end)
        v = float(np.hypot(*(com[span, :2] - com[i0, :2]).T).max()) if span.any() else None
        ok = v is not None and (t_fall is None or t_fall >= t_end) and v < ex.in_place_drift_m
        why = None if v is not None else "no sample between the release and the first move"
        if v is not None and not ok and t_fall is not None and t_fall < t_end:
            why = f"the robot fell at {t_fall:.3f} s, while stepping in place"
        out["in_place_drift_m"] = Check(v, ex.in_place_drift_m, ok, None, why)
    if ex.task_tracking is not None:
        out["task_tracking"] = _task_tracking(ex.task_tracking, cfg, d, t, free, t_fall)
    if ex.tracking_error_m is not None or ex.velocity_error_m_s is not None:
        _segment_checks(ex, d, t, com, release_time, t_fall, out)
    if ex.heading_error_rad is not None:
        out["heading_error_rad"] = _heading_check(ex, d, t, release_time, t_fall)
    if ex.recovery_steps is not None:
        speed = np.hypot(com_vel[:, 0], com_vel[:, 1])
        out["recovery_steps"] = _recovery_check(
            scenario, d, t, speed, release_time, t_fall, applied, ex.recovery_steps
        )
    for c in out.values():
        if not c.ok and c.reason is None:
            c.reason = f"measured {c.value:.4g}, against the bar {c.bar}"
    return out


def plant_errors(health) -> Check:
    """The summary's `plant_errors` check from the plant's Health (its `errors`: exceptions in
    its tick, which the runtime counts and carries on from): any fails the run, naming the last;
    no Health from the plant: its errors are unknown, failed."""
    if health is None:
        return Check(None, 0, False, None, "no Health from the plant: its errors are unknown")
    n = int(health.errors)
    why = None if n == 0 else f"the plant's tick failed {n} times (last: {health.last_error})"
    return Check(n, 0, n == 0, None, why)


def as_json(checks: dict[str, Check]) -> dict[str, Any]:
    return {k: asdict(c) for k, c in checks.items()}


def _task_tracking(tt, cfg, d, t: NDArray, free: NDArray, t_fall: float | None) -> Check:
    """`task_tracking` (see the module doc), every 10 ms of ground truth after the release."""
    bar = {"p50_m": tt.p50_m, "max_m": tt.max_m}
    specs = {c.name: c for c in cfg.wbc.tasks} if cfg is not None else {}
    c = specs.get(tt.task)
    if c is None or c.kind == "orientation":
        why = f"no position task '{tt.task}' in the robot's wbc.tasks ({sorted(specs)})"
        return Check(None, bar, False, None, why)
    q_j = d.truth.col("q")
    span = free & ((t < t_fall) if t_fall is not None else True)
    idx = np.flatnonzero(span)[:: sample_stride(t)]
    if not len(idx) or q_j.shape[1] != len(cfg.joint_names):
        return Check(None, bar, False, None, "no ground truth with joints after the release")
    errs = frame_task_errors(cfg, d, c, idx).tolist()
    p = pct(errs)
    ok = p["p50"] < tt.p50_m and p["max"] < tt.max_m and t_fall is None
    fell = f" (the robot fell at {t_fall:.3f} s)" if t_fall is not None else ""
    why = None if ok else f"p50 {p['p50']:.4g} m, max {p['max']:.4g} m{fell}"
    return Check({"p50_m": p["p50"], "max_m": p["max"]}, bar, ok, None, why)
