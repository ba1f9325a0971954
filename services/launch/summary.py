"""The summary of a run (`wblc-hil up --summary`) and `up`'s exit code: scored from the log
(services.analysis), the loop figures from the services' Health, and whether the run is
complete."""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

import numpy as np

# `up`'s exit codes (also in `wblc-hil up --help`)
EXIT_CODES = {
    0: "the run is complete, nothing fell, every check passed",
    1: "a service died",
    2: "a config or usage error (nothing was started)",
    4: "the robot fell or a check failed",
    5: "the run is incomplete (interrupted, timed out, or the plant stopped early)",
}


def exit_code(summary: dict) -> int:
    if summary["deaths"]:
        return 1
    if not summary.get("complete", True):
        return 5
    if summary.get("fell") or summary.get("checks_ok") is False:
        return 4
    return 0


def robot_or_none(robot: str, overrides: dict | None = None):
    with contextlib.suppress(Exception):
        from wblc_hil.services.config import load_robot

        return load_robot(robot, overrides)
    return None


def summarize(d, fall) -> dict:
    """Score a run from its log, loaded once by services.analysis.runlog.load: `fell`
    from ground truth (base height or tilt; `fall_time_s` the first sample past it, as the
    checks use it), landings paired as the review pairs them (one per swing, bounces ignored),
    ticks from the plant's ground truth (one sample per tick, from tick 0)."""
    from wblc_hil.services.analysis.checks import fall_time
    from wblc_hil.services.util.stats import pct

    t = d.truth.times()
    out: dict = {
        "fell": False,
        "fall_time_s": None,
        "sim_time_s": 0.0,
        "steps": 0,
        "base_drift_m": None,
    }
    lands = d.by_truth.landings
    out["steps"] = len(lands)
    out["landing_error_m"] = {
        k: v for k, v in pct([ld.error for ld in lands]).items() if k != "p99"
    }
    out["loop"] = {"ticks": max(len(t) - 1, 0), "misses": None, "latency_us": pct([])}
    if len(t):
        base = d.truth.col("base")
        out["fall_time_s"] = fall_time(d, fall)
        out["fell"] = out["fall_time_s"] is not None
        out["sim_time_s"] = float(t[-1])
        out["base_drift_m"] = float(np.hypot(*(base[-1, :2] - base[0, :2])))
    return out


def loop_of(health: dict, mode: str) -> dict:
    """The summary's `loop` from Health.loop: the bridge's CAN cycles (commands that every board
    acknowledged, their latency, cycles without a new command) and the plant's own ticks
    (lockstep misses: bounded waits that expired; real-time overruns and step jitter). Real-time
    misses are the control periods (plant ticks and overruns) that brought the boards no new
    command."""
    plant, bridge = health.get("plant"), health.get("bridge")
    if plant is None and bridge is None:
        return {}
    out: dict = {}
    if plant is not None:
        lp = plant.loop
        out |= {"plant_ticks": lp.ticks, "overruns": lp.overruns}
        if mode == "lockstep":
            out["misses"] = lp.misses
        if lp.period_us:
            out["jitter_p99_us"] = lp.jitter_p99_us
    if bridge is not None:
        lb = bridge.loop
        lat = {"p50": None, "p99": None, "max": None}
        if lb.commands:
            lat = {"p50": lb.latency_p50_us, "p99": lb.latency_p99_us, "max": lb.latency_max_us}
        out |= {"cycles": lb.ticks, "commands": lb.commands, "latency_us": lat}
        if mode != "lockstep":
            out["misses"] = lb.misses
            if plant is not None:
                # the boards' view: a control period whose CAN cycle brought no new command,
                # whether the cycle ran without one, never ran (the robot process was busy with
                # an earlier tick: `cycles_skipped`), or the plant lost the whole period
                periods = plant.loop.ticks + plant.loop.overruns
                out["periods"] = periods
                out["cycles_skipped"] = max(plant.loop.ticks - lb.ticks, 0)
                out["misses"] = max(periods - (lb.ticks - lb.misses), lb.misses)
    return out


def build_summary(args: argparse.Namespace, result: dict) -> dict:
    services = {
        name: {
            "ticks": h.ticks,
            "errors": h.errors,
            "rejected": h.rejected,
            "misses": h.misses,
            "rejects": {f"{r.key} {r.reason}": r.count for r in h.rejects},
            "stages_us": {st.name: st.us for st in h.stages},  # loop time so far, by stage
            "pid": h.pid,
        }
        for name, h in result["health"].items()
    }
    summary: dict = {
        "mode": "single-process" if args.single_process else args.mode,
        "wall_s": result["wall_s"],
        "services": services,
        "deaths": result["deaths"],
        "exit_codes": result["exit_codes"],
        "interrupted": bool(result.get("interrupted")),
        "recorder_gaps": result.get("recorder_gaps", []),
    }
    if "endpoints" in result:
        summary["processes"] = result["processes"]
        summary["endpoints"] = result["endpoints"]
        summary["security"] = result["security"]
    log = Path(args.log)
    if log.exists() and args.scenario:
        from wblc_hil.services.config.scenario import load_scenario

        sc = load_scenario(args.scenario, args.duration)
        cfg = robot_or_none(args.robot, sc.robot_overrides())
        from wblc_hil.services.analysis.checks import as_json, evaluate, plant_errors
        from wblc_hil.services.analysis.runlog import load

        thr = cfg.body.leg.foot.switch_threshold_n if cfg else 0.0
        d = load(log, thr, n_sides=len(cfg.sides) if cfg else 2)
        summary.update(summarize(d, sc.fall))
        summary["segments"] = [list(x) for x in d.segments]
        summary["loop"].update(loop_of(result["health"], args.mode))
        if cfg is not None:
            found = evaluate(sc, d, sc.support_release_time(cfg), cfg)
            found["plant_errors"] = plant_errors(result["health"].get("plant"))
            checks = as_json(found)
            summary["disturbances"] = checks["disturbances"]["detail"] if sc.disturbances else []
            summary["checks"] = checks
            if "base_drift_m" in checks:  # one drift: the CoM's, from the support's release
                summary["base_drift_m"] = checks["base_drift_m"]["value"]
            summary["checks_ok"] = not summary["fell"] and all(c["ok"] for c in checks.values())
        run_s = result.get("run_s")
        summary["run_s"] = run_s
        summary["loop"]["ticks_per_s"] = summary["loop"]["ticks"] / run_s if run_s else None
        summary["realtime_factor"] = summary["sim_time_s"] / run_s if run_s else None
    _completeness(summary, args, result)
    if "segments" in summary:
        summary["recorder_gaps"] = recorder_gaps(summary["segments"], result)
        _log_coverage(summary)
    return summary


LOG_TAIL_TOLERANCE_S = 0.02  # the last GroundTruth is the plant's last tick (decimated or not)


def _log_coverage(summary: dict) -> None:
    """`log_complete`: the log holds the run to its last stepped tick and the recorder counted
    no message lost (`recorder_lost`: sequence gaps, by key). A log that stops early (the
    recorder starved in real time, its link congested) is a gap at the tail, and the checks,
    which saw only what was logged, do not pass."""
    rec = summary["services"].get("recorder", {}).get("rejects", {})
    lost = {k.rsplit(" ", 1)[0]: n for k, n in rec.items() if k.endswith(" lost")}
    summary["recorder_lost"] = lost
    stepped, segments = summary.get("stepped_s"), summary.get("segments") or []
    end = segments[-1][2] if segments else None
    tail = stepped is not None and end is not None and stepped - end > LOG_TAIL_TOLERANCE_S
    if tail:
        summary["recorder_gaps"].append(
            {"from_s": end, "to_s": stepped, "gap_s": stepped - end, "segment": "tail",
             "exit_code": None}
        )  # fmt: skip
    summary["log_complete"] = not tail and not lost and not summary["recorder_gaps"]
    if tail and "checks_ok" in summary:
        summary["checks_ok"] = False


def recorder_gaps(segments: list, result: dict) -> list[dict]:
    """The robot time between consecutive segments of the log that no segment holds (a
    recorder died and was started again)."""
    gaps = []
    for (_, _, end), (path, start, _), r in zip(
        segments, segments[1:], result.get("recorder_restarts", []), strict=False
    ):
        gaps.append({"from_s": end, "to_s": start, "gap_s": start - end, "segment": path,
                     "exit_code": r.get("exit_code")})  # fmt: skip
    return gaps


def _completeness(summary: dict, args, result: dict) -> None:
    """`complete`: the requested robot time ran, by the plant's own count (the log may be
    shorter: a recorder that died), nobody died, nobody stopped it early. A run that is not
    complete never passes its checks."""
    requested = args.duration
    rate = None
    if requested is None and args.scenario:
        from wblc_hil.services.config.scenario import load_scenario

        requested = load_scenario(args.scenario).duration_s
    cfg = robot_or_none(args.robot)
    if cfg is not None:
        rate = cfg.wbc.rate_hz
    plant = result["health"].get("plant")
    stepped = plant.loop.ticks if plant is not None and plant.HasField("loop") else None
    if stepped is None and rate and summary.get("sim_time_s") is not None:
        stepped = round(summary["sim_time_s"] * rate)  # no plant Health: the log's count
    summary["requested_s"] = requested
    summary["stepped_s"] = stepped / rate if stepped is not None and rate else None
    ran = requested is None or (
        stepped is not None and rate is not None and stepped >= round(requested * rate)
    )
    summary["complete"] = bool(ran and not summary["deaths"] and not summary["interrupted"])
    if "loop" in summary and stepped is not None:
        logged = summary["loop"].get("ticks")
        if rate and summary.get("sim_time_s") is not None:  # real time logs truth decimated
            logged = round(summary["sim_time_s"] * rate)
        summary["loop"]["ticks"] = stepped  # the plant's count: one source for every figure
        summary["loop"]["logged_ticks"] = logged
    if "checks_ok" in summary:
        summary["checks_ok"] = bool(summary["checks_ok"] and summary["complete"])
