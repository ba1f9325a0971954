"""The run video: ground truth replayed into the MuJoCo model, rendered offscreen (EGL) and
encoded as MP4; frame count and rate, the robot in the picture and followed by the camera,
bad input refused in one line, and `wblc-hil review --video` on a real stack run."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import av
import numpy as np
import pytest
from mcap_protobuf.writer import Writer

from wblc_hil.services import msgs
from wblc_hil.services.analysis.video import (
    SIDE_COLORS,
    frame_times,
    load_track,
    main,
    progress_printer,
    render_video,
)
from wblc_hil.services.config import load_robot

SPAN_S, RATE_HZ, WALK_M = 1.0, 300, 0.6
NS = 1_000_000_000


def _write_log(path: Path, cfg, truth: bool = True) -> None:
    """A synthetic run: the base moves WALK_M along x at its standing height, joints at the
    initial posture; plans: double stance at 0, right swing from SPAN_S / 2."""
    q0 = [cfg.plant.initial_joints.get(j, 0.0) for j in cfg.joint_names]
    with open(path, "wb") as f:
        w = Writer(f)
        info = msgs.RobotInfo(robot=cfg.name, joint_names=cfg.joint_names, sides=cfg.sides)
        w.write_message("wblc/mercury/info/robot", info, 0, 0)
        for k, (t, phase) in enumerate(((0.0, 3), (SPAN_S / 2, 5))):
            p = msgs.Plan(plan_id=k + 1, phase=phase, swing_side=1 if phase == 5 else 0)
            p.header.stamp_ns = round(t * NS)
            w.write_message("wblc/mercury/plan", p, p.header.stamp_ns, p.header.stamp_ns)
        n = round(SPAN_S * RATE_HZ) + 1
        for i in range(n if truth else 0):
            t = i / RATE_HZ
            gt = msgs.GroundTruth(q=q0)
            gt.header.stamp_ns = round(t * NS)
            gt.base_position.x, gt.base_position.z = WALK_M * t / SPAN_S, 0.89
            gt.base_orientation.w = 1.0
            w.write_message("wblc/mercury/truth/ground", gt, gt.header.stamp_ns, 0)
        w.finish()


@pytest.fixture(scope="module")
def mercury_cfg():
    return load_robot("mercury")


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory, mercury_cfg) -> Path:
    p = tmp_path_factory.mktemp("video") / "run.mcap"
    _write_log(p, mercury_cfg)
    return p


def _frames(path: Path) -> tuple[list[np.ndarray], float, float]:
    """Decoded frames, the stream's frame rate and its duration (s)."""
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
        return frames, float(s.average_rate), float(s.duration * s.time_base)


def _robot_mask(img: np.ndarray) -> np.ndarray:
    """Pixels of the robot's legs: saturated orange (right) or blue (left), which neither the
    grey floor nor the pale sky has."""
    r, g, b = (img[..., k].astype(int) for k in range(3))
    orange = (r - b > 90) & (r > 120)
    blue = (b - r > 90) & (b > 100) & (g < b - 40)
    return orange | blue


def test_video_frames_robot_and_tracking(synthetic, mercury_cfg, tmp_path):
    out = tmp_path / "run.mp4"
    fps = 20.0
    res = render_video(synthetic, out, mercury_cfg, fps=fps, size=(320, 240))
    expect = int(np.floor(SPAN_S * fps)) + 1  # 0, 0.05, ..., 1.0 s
    assert res.frames == len(frame_times(0.0, SPAN_S, fps)) == expect == 21
    frames, rate, duration = _frames(out)
    assert len(frames) == expect
    assert rate == pytest.approx(fps) and duration == pytest.approx(expect / fps, abs=1e-6)
    assert frames[0].shape == (240, 320, 3)
    for img in (frames[0], frames[-1]):  # the base moved 0.6 m: the camera followed it
        mask = _robot_mask(img)
        assert mask.sum() > 200, "no robot in the picture"
        ys, xs = np.nonzero(mask)
        assert abs(xs.mean() / 320 - 0.5) < 0.1 and abs(ys.mean() / 240 - 0.5) < 0.2
        centre = img[60:180, 100:220]
        assert _robot_mask(centre).sum() > 0.8 * mask.sum()  # in the centre, not a blank frame
        corner = img[200:, :40].reshape(-1, 3).mean(0)
        assert np.abs(centre.reshape(-1, 3).mean(0) - corner).max() > 3
    # the overlay: light text on the dark box at the top left
    box, sky = frames[10][2:30, 2:120].astype(int), frames[10][2:30, -60:].astype(int)
    assert np.median(box) < 0.6 * np.median(sky) and (box.min(axis=2) > 200).sum() > 20
    assert set(SIDE_COLORS) == set(mercury_cfg.sides)


def test_track_phase_and_times(synthetic):
    tr = load_track(synthetic)
    assert tr.robot == "mercury" and len(tr.t) == round(SPAN_S * RATE_HZ) + 1
    assert tr.phase_at(0.1) == "double stance" and tr.phase_at(0.9) == "swing (right leg)"
    assert tr.phase_at(-1.0) == "no plan yet"
    assert np.allclose(frame_times(0.0, 1.0, 30.0)[-2:], [29 / 30, 1.0])
    assert len(frame_times(2.0, 2.0, 30.0)) == 1


def test_bad_input_is_one_line_exit_2(synthetic, mercury_cfg, tmp_path, capsys):
    no_truth = tmp_path / "no_truth.mcap"
    _write_log(no_truth, mercury_cfg, truth=False)
    cases = [
        ([str(tmp_path / "missing.mcap"), str(tmp_path / "a.mp4")], "no such file"),
        ([str(synthetic), str(tmp_path / "nodir" / "a.mp4")], "does not exist"),
        ([str(synthetic), str(tmp_path / "a.avi")], "must end in .mp4"),
        ([str(no_truth), str(tmp_path / "a.mp4")], "no GroundTruth"),
        ([str(synthetic), str(tmp_path / "a.mp4"), "--size", "641x480"], "even"),
        ([str(synthetic), str(tmp_path / "a.mp4"), "--size", "big"], "WIDTHxHEIGHT"),
        ([str(synthetic), str(tmp_path / "a.mp4"), "--fps", "0"], "fps"),
    ]
    for argv, why in cases:
        assert main([*argv, "--quiet"]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert why in err and len(err.splitlines()) == 1, (argv, err)
    assert not (tmp_path / "a.mp4").exists()


def test_progress_lines():
    buf = io.StringIO()
    show = progress_printer(every_s=2.0, out=buf)
    for done, wall in ((1, 0.1), (2, 0.5), (60, 2.1), (61, 2.2), (1800, 60.0)):
        show(done, 1800, wall)
    lines = buf.getvalue().splitlines()
    assert len(lines) == 3  # the first, one 2 s later, and the last
    assert lines[1].startswith("video: 60/1800 frames (  3 %), 28.6 fps, ~61 s left")
    assert lines[2] == "video: 1800/1800 frames (100 %), 30.0 fps, 60.0 s"


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "wblc_hil.services.cli", *args],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip


def test_review_video_on_a_stack_run(tmp_path):
    log = tmp_path / "x.mcap"
    up = _cli("up", "--single-process", "--robot", "mercury", "--scenario", "stand",
              "--duration", "1", "--log", str(log), "--quiet")  # fmt: skip
    assert up.returncode == 0, up.stderr[-2000:]
    out = tmp_path / "x.mp4"
    p = _cli("review", str(log), "--out", str(tmp_path / "review"), "--json", "--quiet",
             "--video", str(out), "--fps", "10", "--size", "320x240")  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    v = json.loads(p.stdout)["video"]
    assert v["frames"] == 11 and v["t_start"] == 0.0 and v["t_end"] == pytest.approx(1.0)
    frames, _, _ = _frames(out)
    assert len(frames) == 11 and _robot_mask(frames[-1]).sum() > 200
    bad = _cli("review", str(log), "--video", str(tmp_path / "missing" / "x.mp4"))
    assert bad.returncode == 2 and "does not exist" in bad.stderr
    assert not (tmp_path / "x.mcap.review").exists()  # refused before any work
