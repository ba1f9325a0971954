"""Numbers from a loaded run: base-point truth, estimation and tracking errors, swings, the
walking reference x_des(t) (eq. 26), joint tracking."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from wblc_hil.services.analysis.landings import SWING
from wblc_hil.services.analysis.runlog import PlanEvent, RunData
from wblc_hil.services.planner.tvr import WalkingTarget
from wblc_hil.services.util.stats import pct

TAIL_S = 2.0  # tracking error over the last TAIL_S of each reference segment (steady state)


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
            seen.setdefault((r.t0, r.position, r.velocity, r.heading, r.yaw_rate), r)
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
            if s.turns:  # the velocity is in a heading frame (WalkingTarget.at)
                out[m] = np.array([s.at(float(x)) for x in t[m]])
            else:
                out[m] = np.asarray(s.position) + np.outer(t[m] - s.t0, s.velocity)
    return out


def base_yaw(quat: NDArray) -> NDArray:
    """Heading (rad) of (n, 4) base quaternions (x, y, z, w): the yaw of the x axis."""
    R = quat_matrices(quat)
    return np.arctan2(R[:, 1, 0], R[:, 0, 0])


def heading_errors(t: NDArray, yaw: NDArray, segments: list[WalkingTarget]) -> NDArray:
    """|yaw - psi(t)| (rad, wrapped) against the planned heading of the segment in force
    (WalkingTarget.heading_at), NaN before the first one."""
    out = np.full(t.size, np.nan)
    if not segments:
        return out
    k = np.searchsorted(np.array([s.t0 for s in segments]), t, side="right") - 1
    for i, s in enumerate(segments):
        m = k == i
        psi = s.heading + s.yaw_rate * (t[m] - s.t0)
        out[m] = np.abs(np.angle(np.exp(1j * (yaw[m] - psi))))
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


TASK_SAMPLE_S = 0.01  # frame-task errors are taken about this often (forward kinematics each)


def sample_stride(t: NDArray, every_s: float = TASK_SAMPLE_S) -> int:
    """Samples of the series `t` (s) per `every_s`: 10 at Talos's 1 kHz ground truth, fewer
    where the truth comes decimated (real time)."""
    if len(t) < 2:
        return 1
    return max(1, round(every_s / float(np.median(np.diff(t)))))


def frame_task_errors(cfg, d: RunData, spec, idx: NDArray) -> NDArray:
    """|frame - target| (m) of a configured position frame task (`spec`, one of
    cfg.wbc.tasks) at the ground-truth samples `idx`: the frame by forward kinematics of the
    logged true state (base pose, joints) on the plant's own model, the target as the
    controller sets it (services.wbc.wblc.frame_target) in the pelvis's true heading."""
    import pinocchio as pin

    from wblc_hil.services.robot.model import RobotModel
    from wblc_hil.services.wbc.tasks import FrameTask
    from wblc_hil.services.wbc.wblc import frame_target

    robot = RobotModel(cfg, model_error=False)
    task = FrameTask(robot, spec.frame, spec.kind, spec.name)
    t, q_j = d.truth.times(), d.truth.col("q")
    base, quat = d.truth.col("base"), d.truth.col("quat")
    errs = np.empty(len(idx))
    v0 = np.zeros(robot.nv)
    for n, i in enumerate(idx):
        q = np.concatenate([base[i], quat[i], q_j[i]])
        robot.update(q, v0)
        yaw = float(pin.rpy.matrixToRpy(robot.data.oMf[robot.base_frame].rotation)[2])
        frame_target(task, spec, float(t[i]), yaw)
        task.compute(robot, q)
        errs[n] = float(np.linalg.norm(task.error))
    return errs
