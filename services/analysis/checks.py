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
  difference over an arbitrary window would read as up to 0.07 m/s of velocity;
- `recovery_steps`: per disturbance, the steps (touchdown to touchdown) after it ends until the
  peak CoM speed of a step is back within the undisturbed gait's envelope (the steps before
  the first disturbance) for two steps in a row (paper Fig. 10-11: "recovers within a few
  steps");
- `progress_m`: CoM displacement along x from release to the end (terrain: walked across).

Plain functions over arrays; no plotting.
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from wblc_hil.services.analysis.metrics import reference_segments, tracking_errors
from wblc_hil.services.config.scenario import Impulse
from wblc_hil.services.util.stats import pct

ENVELOPE_WINDOW_S = 2.0  # the undisturbed gait: steps in this window before a disturbance
ENVELOPE_MARGIN = 1.25  # a recovered step's peak speed is within this factor of the envelope
ENVELOPE_SLACK_M_S = 0.03  # plus this, so a very calm gait does not fail on noise
RECOVERED_RUN = 2  # consecutive steps within the envelope


@dataclass
class Check:
    """One bar: the measured value, the bar, and whether it holds (None: nothing to score)."""

    value: float | int | None
    bar: float | int
    ok: bool
    detail: Any = None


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


def recovery_steps(
    steps: list[tuple[float, float, float]], t_end: float, envelope: float | None
) -> int | None:
    """Steps to recover from a disturbance that ended at t_end.

    Counting from the first step that ends after t_end, the number of steps up to and
    including the first one that begins RECOVERED_RUN consecutive steps within
    ENVELOPE_MARGIN * envelope + ENVELOPE_SLACK_M_S. None without an envelope or if the run
    ends before the gait is back."""
    if envelope is None:
        return None
    bound = ENVELOPE_MARGIN * envelope + ENVELOPE_SLACK_M_S
    after = [p for a, b, p in steps if b > t_end]
    for k in range(len(after) - RECOVERED_RUN + 1):
        if all(p <= bound for p in after[k : k + RECOVERED_RUN]):
            return k + 1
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


def evaluate(scenario, d, release_time: float) -> dict[str, Check]:
    """Score `scenario.expect` on a loaded log `d` (services.analysis.runlog.RunData)."""
    ex = scenario.expect
    if ex is None:
        return {}
    out: dict[str, Check] = {}
    t = d.truth.times()
    if not len(t):
        raise ValueError("the log holds no ground truth: a scenario's checks need it")
    com = d.truth.col("com")
    com_vel = d.truth.col("com_vel")
    free = t >= release_time
    lands = [ld for ld in d.by_truth.landings if ld.t >= release_time]
    errs = [ld.error for ld in lands]
    if ex.landing_error_p50_m is not None:
        v = pct(errs)["p50"]
        out["landing_error_p50_m"] = Check(
            v, ex.landing_error_p50_m, v is not None and v < ex.landing_error_p50_m
        )
    if ex.min_steps is not None:
        out["min_steps"] = Check(len(lands), ex.min_steps, len(lands) >= ex.min_steps)
    i0 = int(np.argmax(free)) if free.any() else len(t) - 1
    if ex.base_drift_m is not None:
        v = float(np.hypot(*(com[-1, :2] - com[i0, :2])))
        out["base_drift_m"] = Check(v, ex.base_drift_m, v < ex.base_drift_m)
    if ex.progress_m is not None:
        v = float(com[-1, 0] - com[i0, 0])
        out["progress_m"] = Check(v, ex.progress_m, v >= ex.progress_m)
    if ex.tracking_error_m is not None or ex.velocity_error_m_s is not None:
        segs = reference_segments(d.plans)
        tds = [(ld.t, ld.side) for ld in d.by_truth.landings]  # one per swing, no bounces
        tr = tracking_errors(t, com[:, :2], segs, float(t[-1]), ex.tail_s)
        worst_pos, worst_vel, rows = None, None, []
        for s, row in zip(segs, tr["segments"], strict=True):
            tail = (t >= row["t1"] - row["tail_s"]) & (t <= row["t1"])
            e = row["tail_error_m"]["p50"]
            v_err = None
            if tail.sum() > 1 and row["tail_s"] > 0:
                v_mean = stride_velocity(t, com[:, :2], tds, row["t1"] - row["tail_s"], row["t1"])
                if v_mean is not None:
                    v_err = float(np.hypot(*(v_mean - np.asarray(s.velocity))))
            rows.append({"t0": s.t0, "t1": row["t1"], "velocity": list(s.velocity),
                         "tail_error_p50_m": e, "velocity_error_m_s": v_err})  # fmt: skip
            if row["t1"] <= release_time:
                continue  # held by the support: nothing to track yet
            if e is not None:
                worst_pos = e if worst_pos is None else max(worst_pos, e)
            if v_err is not None:
                worst_vel = v_err if worst_vel is None else max(worst_vel, v_err)
        if ex.tracking_error_m is not None:
            ok = worst_pos is not None and worst_pos < ex.tracking_error_m
            out["tracking_error_m"] = Check(worst_pos, ex.tracking_error_m, ok, rows)
        if ex.velocity_error_m_s is not None:
            ok = worst_vel is not None and worst_vel < ex.velocity_error_m_s
            out["velocity_error_m_s"] = Check(worst_vel, ex.velocity_error_m_s, ok, rows)
    if ex.recovery_steps is not None:
        tds = np.array(sorted(td[0] for td in d.by_truth.touchdowns if td[0] >= release_time))
        speed = np.hypot(com_vel[:, 0], com_vel[:, 1])
        steps = step_peaks(t, speed, tds)
        dists = sorted(scenario.disturbances, key=lambda x: x.t)
        env = gait_envelope(steps, dists[0].t) if dists else None
        rows, worst, ok = [], 0, bool(dists)
        for dist in dists:
            t1 = dist.t if isinstance(dist, Impulse) else dist.t + dist.duration_s
            n = recovery_steps(steps, t1, env)
            rows.append({"t": dist.t, "kind": dist.kind, "steps": n, "envelope_m_s": env})
            ok = ok and n is not None and n <= ex.recovery_steps
            worst = None if (n is None or worst is None) else max(worst, n)
        out["recovery_steps"] = Check(worst, ex.recovery_steps, ok, rows)
    return out


def as_json(checks: dict[str, Check]) -> dict[str, Any]:
    return {k: asdict(c) for k, c in checks.items()}
