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
- `tasks.png` (a robot with position frame tasks, wbc.tasks, e.g. Talos's hand with
  `--scenario humanoid-locomanipulation`): each task's error over the run;
- `cop.png` (a robot with surface feet, e.g. Talos): each loaded sole's centre of pressure
  in its sole frame against the rectangle of its contact wrench cone (eq. 12);
- `review.json`: every number (printed too; `--json` prints only it, on stdout), and every
  event the services logged (`events`: robot time, level, service, text; the warnings and
  errors are the dashed lines on torque.png and joints.png).

`--video OUT.mp4` also renders the ground truth into the robot's MuJoCo model, the camera
following the base, robot time and walking phase written on each frame (`--fps`, `--size`;
`--scenario` draws the run's terrain; services.analysis.video, needs the `[video]` extra).

A truncated MCAP (crashed recorder, or a cut copy) is reviewed as far as it goes, with a
warning on stderr and `"truncated": true`. Progress goes to stderr for large logs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from wblc_hil.services.analysis.figures import figures
from wblc_hil.services.analysis.metrics import TAIL_S
from wblc_hil.services.analysis.runlog import PROGRESS_MIN_BYTES, load
from wblc_hil.services.runtime.mcap_io import McapScan, NotMcapError, ScanStatus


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
    p.add_argument("--video", default=None, metavar="OUT.mp4", help="also render an MP4")
    p.add_argument("--fps", type=float, default=30.0, help="video frames per s of robot time")
    p.add_argument("--size", default="640x480", help="video WIDTHxHEIGHT (even)")
    p.add_argument(
        "--scenario",
        default=None,
        help="the run's scenario: its robot overrides apply (the frame tasks it adds are "
        "plotted in tasks.png; its terrain is drawn in the video)",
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


def review(
    log: Path,
    out: Path,
    robot: str | None,
    quiet: bool = True,
    tail_s: float = TAIL_S,
    scenario: str | None = None,
):
    """Read, plot and score one log (the robot with `scenario`'s overrides, if given);
    returns (stats, status)."""
    from wblc_hil.services.config import load_robot

    name = robot or _peek_robot(log) or "mercury"
    overrides = None
    if scenario is not None:
        from wblc_hil.services.config.scenario import load_scenario

        overrides = load_scenario(scenario).robot_overrides()
    cfg = load_robot(name, overrides)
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
    stats["events"] = [
        {"t": e.t, "level": e.level, "service": e.service, "text": e.text} for e in d.events
    ]
    stats["event_counts"] = dict(Counter(e.level for e in d.events))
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
    if args.scenario is not None:  # checked before any work, one line if it is bad
        from wblc_hil.services.config.scenario import load_scenario

        try:
            load_scenario(args.scenario)
        except (ValueError, OSError) as e:  # ConfigError is a ValueError
            print(f"wblc-hil review: --scenario: {e}", file=sys.stderr)
            return 2
    track = None
    if args.video is not None:  # every video input checked before the review's work
        from wblc_hil.services.analysis import video

        try:
            video.check_output(args.video)
            size = video.parse_size(args.size)
            if not 0 < args.fps <= video.MAX_FPS:
                raise video.VideoError(f"--fps must be in (0, {video.MAX_FPS:g}], got {args.fps}")
            track = video.load_track(log, _progress_printer(log.stat().st_size, args.quiet))
        except (video.VideoError, ValueError) as e:  # NotMcapError is a ValueError
            print(f"wblc-hil review: {e}", file=sys.stderr)
            return 2
    try:
        stats, st = review(
            log, out, args.robot, quiet=args.quiet, tail_s=args.tail, scenario=args.scenario
        )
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
    if track is not None:
        from wblc_hil.services.config import load_robot

        cfg = load_robot(stats["robot"], video.scenario_overrides(args.scenario))
        try:
            res = video.render_video(
                log, args.video, cfg, args.fps, size, track,
                None if args.quiet else video.progress_printer(),
            )  # fmt: skip
        except video.VideoError as e:
            print(f"wblc-hil review: {e}", file=sys.stderr)
            return 2
        stats["video"] = {
            "path": res.path, "frames": res.frames, "fps": res.fps, "size": [res.width, res.height],
            "t_start": res.t_start, "t_end": res.t_end, "render_fps": res.render_fps,
        }  # fmt: skip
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
