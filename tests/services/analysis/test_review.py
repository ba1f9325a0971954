"""`wblc-hil review` on a real (short, seeded) single-process run: every figure and number,
landing errors equal to the run summary's, the walking reference x_des(t) of eq. (26) rebuilt
from the log, the section 5.2 ball from the observed errors, a truncated log reviewed as far
as it goes, and bad input refused with exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wblc_hil.services.analysis.metrics import (
    base_point_truth,
    quat_matrices,
    reference_path,
    reference_segments,
)
from wblc_hil.services.analysis.runlog import load
from wblc_hil.services.runtime.mcap_io import McapScan, NotMcapError, read_messages
from wblc_hil.services.util.stats import pct

DURATION_S = 6.0  # held until ~2.7 s: ~8 steps after it
WALK_AT_S = 3.5  # the second target: walk forward from here
WALK_V = (0.1, 0.0)
FIGURES = ("walk.png", "phase.png", "torque.png", "joints.png", "path.png", "uncertainty.png",
           "timing.png")  # fmt: skip
KEYS = {
    "log", "robot", "bytes", "messages", "truncated", "truncation", "salvaged_messages",
    "state_source", "sim_time_s", "steps", "landing_error_m", "landings", "phase",
    "tau_ff_max_jump_nm", "tau_ff_jump_p99_nm", "torque", "joints", "path", "uncertainty",
    "timing", "wblc_total_us", "figures", "events", "event_counts",
}  # fmt: skip
SCENARIO = f"""\
name: review-walk
description: step in place, then walk forward (tests/services/analysis/test_review.py)
duration_s: {DURATION_S}
seed: 0
targets:
  - {{t: 0.0, mode: velocity, velocity: [0.0, 0.0]}}
  - {{t: {WALK_AT_S}, mode: velocity, velocity: [{WALK_V[0]}, {WALK_V[1]}]}}
disturbances: []
fall: {{min_base_height_m: 0.5, max_tilt_rad: 0.6}}
"""


def _cli(*args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "wblc_hil.services.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _review(log: Path, out: Path) -> tuple[subprocess.CompletedProcess, dict | None]:
    p = _cli("review", str(log), "--out", str(out), "--json")
    data = json.loads(p.stdout) if p.returncode == 0 else None
    return p, data


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> dict:
    """One seeded run of the whole stack in one process, and its review."""
    tmp = tmp_path_factory.mktemp("review")
    scenario = tmp / "walk.yaml"
    scenario.write_text(SCENARIO)
    log, summary = tmp / "run.mcap", tmp / "run.json"
    up = _cli(
        "up", "--single-process", "--robot", "mercury", "--scenario", str(scenario),
        "--duration", str(DURATION_S), "--log", str(log), "--summary", str(summary), "--quiet",
    )  # fmt: skip
    assert up.returncode == 0, up.stderr[-3000:]
    p, review = _review(log, tmp / "review")
    assert p.returncode == 0, p.stderr[-3000:]
    return {
        "tmp": tmp,
        "log": log,
        "summary": json.loads(summary.read_text()),
        "review": review,
        "review_proc": p,
        "out": tmp / "review",
    }


def test_every_figure_and_key(run) -> None:
    r, out = run["review"], run["out"]
    assert KEYS <= set(r), KEYS - set(r)
    assert list(r["figures"]) == list(FIGURES)
    for name in FIGURES:
        png = (out / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000, name
    assert json.loads((out / "review.json").read_text()) == r  # --json: stdout is the file
    assert r["truncated"] is False and r["truncation"] is None
    # the count of a plain read of the same file: nothing dropped
    assert r["messages"] == sum(1 for _ in read_messages(run["log"]))
    assert r["state_source"] == "truth CoM"
    assert r["sim_time_s"] == pytest.approx(DURATION_S, abs=1e-3)
    # every joint of the robot, by name, with finite numbers (Fig. 9c, 9d)
    names = {"right_abduct", "right_hip", "right_knee", "left_abduct", "left_hip", "left_knee"}
    assert set(r["torque"]) == names
    assert set(r["joints"]["tracking_error_rad"]) == names
    knee = r["joints"]["tracking_error_rad"]["right_knee"]
    assert 0 < knee["p50"] <= knee["p99"] <= knee["max"] < 0.2  # rad: it tracks
    assert r["joints"]["command_modes"]["normal"] > 0
    assert r["timing"]["sensor_gaps"] == 0  # lockstep: not one tick lost
    assert r["timing"]["sensor_period_ms"]["p50"] == pytest.approx(1e3 / 1500, rel=1e-4)
    # progress on stderr: the log is larger than PROGRESS_MIN_BYTES
    err = run["review_proc"].stderr
    assert "review: 100%" in err and "review:  50%" in err, err


def test_events_are_the_logged_ones(run) -> None:
    """review.json lists every Foxglove Log the services recorded (read here on its own), in
    log order, robot-time stamped; the boards' motor-mode entry at start-up is among them."""
    levels = {1: "DEBUG", 2: "INFO", 3: "WARNING", 4: "ERROR", 5: "FATAL"}
    logged = [
        {"t": m.timestamp.seconds + m.timestamp.nanos / 1e9, "level": levels[m.level],
         "service": m.name, "text": m.message}
        for rec in read_messages(run["log"]) if rec.schema == "foxglove.Log"
        for m in [rec.message]
    ]  # fmt: skip
    r = run["review"]
    assert r["events"] == logged and len(logged) > 0
    assert any("entered motor mode" in e["text"] and e["service"] == "plant" for e in logged)
    assert sum(r["event_counts"].values()) == len(logged)
    assert all(0.0 <= e["t"] <= DURATION_S + 1e-3 for e in logged)


def test_warnings_and_errors_are_marked_in_their_window() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from wblc_hil.services.analysis.figures import _event_lines
    from wblc_hil.services.analysis.runlog import LoggedEvent

    events = [LoggedEvent(1.0, "INFO", "plant", "mode"), LoggedEvent(2.0, "ERROR", "plant", "trip"),
              LoggedEvent(2.5, "WARNING", "bridge", "refused"),
              LoggedEvent(9.0, "ERROR", "wblc-standby", "failover")]  # fmt: skip
    fig, ax = plt.subplots()
    _event_lines(ax, events, 0.0, 5.0)
    xs = sorted(line.get_xdata()[0] for line in ax.lines)
    assert xs == [2.0, 2.5]  # INFO not drawn, 9.0 outside the window
    labels = sorted(line.get_label() for line in ax.lines)
    assert labels == ["error event", "warning event"]
    plt.close(fig)


def test_landing_errors_agree_with_the_summary(run) -> None:
    r, s = run["review"], run["summary"]
    assert s["fell"] is False
    assert r["steps"] == s["steps"] >= 5
    assert r["landing_error_m"]["max"] == s["landing_error_m"]["max"]
    assert r["landing_error_m"]["p50"] == s["landing_error_m"]["p50"]
    errs = [x["error_m"] for x in r["landings"]]
    assert max(errs) == s["landing_error_m"]["max"] and len(errs) == s["steps"]
    sides = [x["side"] for x in r["landings"]]
    assert sides[:4] == ["right", "left", "right", "left"]  # cfg.planner.first_swing: right


def test_reference_is_the_scenario_target(run) -> None:
    """x_des(t) = position + velocity (t - t0): position is where the (estimated) base point
    was when the target was applied, at the first planner tick at or after its time."""
    est = {
        rec.message.header.stamp_ns: rec.message
        for rec in read_messages(run["log"])
        if rec.schema == "wblc_hil.BaseEstimate"
    }
    stamps = np.array(sorted(est))
    refs = run["review"]["path"]["reference"]
    assert [x["velocity"] for x in refs] == [[0.0, 0.0], list(WALK_V)]
    for ref, t_target in zip(refs, (0.0, WALK_AT_S), strict=True):
        first = int(stamps[np.searchsorted(stamps, round(t_target * 1e9))])
        assert ref["t0"] == first / 1e9  # services.msgs.seconds
        e = est[first]
        assert ref["position"] == [e.position.x, e.position.y]
    d = load(run["log"])
    segs = reference_segments(d.plans)
    t = np.linspace(0.0, DURATION_S, 601)
    want = np.where(
        (t >= refs[1]["t0"])[:, None],
        np.asarray(refs[1]["position"]) + np.outer(t - refs[1]["t0"], WALK_V),
        np.asarray(refs[0]["position"]),
    )
    np.testing.assert_allclose(reference_path(segs, t), want, rtol=0, atol=1e-15)
    # the path is scored against it: after 2.5 s at 0.1 m/s, the robot is behind the target
    seg = run["review"]["path"]["segments"][1]
    assert seg["tail_mean_offset_m"][0] < -0.02
    assert run["review"]["path"]["tracking_error_m"]["max"] > 0.02


def test_uncertainty_ball_from_the_observed_errors(run) -> None:
    """eta_M, delta_M of the run fed to section 5.2 give exactly `wblc-hil uncertainty`'s ball."""
    u = run["review"]["uncertainty"]
    lands = run["review"]["landings"]
    for k, ax in enumerate("xy"):
        o = u["observed"][ax]
        eta = max(abs(x["actual"][k] - x["commanded"][k]) for x in lands)
        assert o["eta_M"] == eta > 0
        assert 0 < o["delta_M"] < 0.05  # the estimator's state error at the TVR decisions
        p = _cli(
            "uncertainty", "--robot", "mercury", "--eta", repr(o["eta_M"]),
            "--delta", repr(o["delta_M"]), "--axis", ax, "--json",
        )  # fmt: skip
        assert p.returncode == 0, p.stderr
        assert json.loads(p.stdout)["radius"] == pytest.approx(o["radius"], rel=1e-12)
        assert o["contained"] is True
        ee = u["estimation_error"][ax]
        assert ee["position_m"]["p50"] < 0.005 and ee["at_decisions_max"] <= ee["state"]["max"]
        assert u["landing_states"][ax]["norm"]["max"] is not None
    # smaller errors than the paper's first (pre-upgrade) set: its ball is larger
    first = u["paper_error_sets"][0]
    assert first["observed_within_x"] and first["radius_x"] > u["observed"]["x"]["radius"]


def test_base_point_truth_matches_the_estimator_definition() -> None:
    """p + R r and v + w x R r (services/estimator/base.py) with R from (x, y, z, w)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    q = Rotation.random(5, random_state=1).as_quat()  # (x, y, z, w)
    np.testing.assert_allclose(quat_matrices(q), Rotation.from_quat(q).as_matrix(), atol=1e-12)
    r = np.array([0.02, 0.0, -0.012])
    base, vel, w = rng.normal(size=(3, 5, 3))
    p, v = base_point_truth(base, q, vel, w, r)
    rr = Rotation.from_quat(q).apply(r)
    np.testing.assert_allclose(p, base + rr, atol=1e-12)
    np.testing.assert_allclose(v, vel + np.cross(w, rr), atol=1e-12)
    assert pct([]) == {"p50": None, "p99": None, "max": None}
    assert pct([3.0, 1.0, 2.0])["p50"] == 2.0


def test_truncated_log_is_reviewed_as_far_as_it_goes(run) -> None:
    """Cut at 60 % of the bytes (a crashed recorder): a warning, truncated = true, and every
    message of every complete chunk before the cut (counted with the mcap library)."""
    from mcap.data_stream import ReadDataStream
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    full = run["log"].read_bytes()
    cut = int(0.6 * len(full))
    log = run["tmp"] / "cut.mcap"
    log.write_bytes(full[:cut])
    with open(run["log"], "rb") as f:
        expected = 0
        for ci in make_reader(f).get_summary().chunk_indexes:
            if ci.chunk_start_offset + ci.chunk_length <= cut:
                f.seek(ci.chunk_start_offset + 9)  # opcode + length
                chunk = Chunk.read(ReadDataStream(f))
                expected += sum(isinstance(x, Message) for x in breakup_chunk(chunk))
    p, r = _review(log, run["tmp"] / "cut-review")
    assert p.returncode == 0, p.stderr[-3000:]
    assert "WARNING" in p.stderr and "truncated" in p.stderr, p.stderr
    assert r["truncated"] is True and "torn" in r["truncation"]
    assert r["messages"] == expected
    assert 0 < r["messages"] < run["review"]["messages"]
    assert r["sim_time_s"] < run["review"]["sim_time_s"]
    for name in FIGURES:
        assert (run["tmp"] / "cut-review" / name).stat().st_size > 0
    # what it saw is the same as the full run's review up to there
    n = len(r["landings"])
    assert 0 < n < len(run["review"]["landings"])
    assert r["landings"] == run["review"]["landings"][:n]


def _synthetic_log(path: Path, n: int, compression: str) -> list[int]:
    """n Health messages (seq 1..n) through the recorder's own sink; returns the seqs."""
    from wblc_hil.services import msgs
    from wblc_hil.services.recorder.service import McapSink

    sink = McapSink(path, chunk_size=4096, compression=compression)
    for i in range(1, n + 1):
        m = msgs.Health(service="x" * (i % 37), ticks=i)
        m.header.seq, m.header.stamp_ns = i, 1000 * i
        sink.write("t/health", msgs.Health, m.SerializeToString(), 1000 * i)
    sink.finish()
    return list(range(1, n + 1))


def test_a_torn_uncompressed_chunk_keeps_its_complete_messages(tmp_path) -> None:
    """Each message whose bytes are all in the file is returned, even inside a torn chunk."""
    from wblc_hil.services import msgs

    log = tmp_path / "plain.mcap"
    _synthetic_log(log, 400, "none")
    full = log.read_bytes()
    ends = []  # byte offset where each message's record ends
    for i in range(1, 401):
        m = msgs.Health(service="x" * (i % 37), ticks=i)
        m.header.seq, m.header.stamp_ns = i, 1000 * i
        payload = m.SerializeToString()
        ends.append(full.index(payload) + len(payload))
    assert ends == sorted(ends)
    cut_log = tmp_path / "cut.mcap"
    for cut in (ends[3] - 1, ends[150], ends[150] + 1, ends[299] - 5, ends[-1]):
        cut_log.write_bytes(full[:cut])
        scan = McapScan(cut_log)
        seqs = [rec.message.header.seq for rec in scan]
        want = sum(e <= cut for e in ends)
        assert seqs == list(range(1, want + 1)), cut
        assert scan.status.truncated
    scan = McapScan(log)
    assert len(list(scan)) == 400 and not scan.status.truncated


def test_zstd_log_cut_anywhere_never_raises(tmp_path) -> None:
    """Whatever byte the file ends at: a prefix of the messages, in order, and a status."""
    log = tmp_path / "z.mcap"
    _synthetic_log(log, 600, "zstd")
    full = log.read_bytes()
    total = [rec.message.header.seq for rec in read_messages(log)]
    assert total == list(range(1, 601))
    rng = np.random.default_rng(0)
    cut_log = tmp_path / "cut.mcap"
    for cut in [9, 17, 60, *rng.integers(8, len(full), 40).tolist(), len(full) - 1]:
        cut_log.write_bytes(full[:cut])
        scan = McapScan(cut_log)
        seqs = [rec.message.header.seq for rec in scan]
        assert seqs == total[: len(seqs)]
        assert scan.status.truncated and scan.status.error


@pytest.mark.parametrize("content", [b"", b"not an mcap log\n" * 100, b"\x89MCAX0\r\n" + b"0" * 99])
def test_bad_input_exits_2_with_one_line(tmp_path, content) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    with pytest.raises(NotMcapError):
        list(McapScan(bad))
    p = _cli("review", str(bad), "--out", str(tmp_path / "out"))
    assert p.returncode == 2
    assert "not an MCAP file" in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and p.stdout == ""


def test_a_log_without_messages_or_a_file_as_out_exits_2(tmp_path) -> None:
    """A well-formed MCAP with no messages is an error, not an empty review that exits 0;
    --out naming a file is refused before any work (it was a FileExistsError traceback)."""
    from wblc_hil.services.recorder.service import McapSink

    empty = tmp_path / "empty.mcap"
    McapSink(empty, chunk_size=4096, compression="none").finish()
    p = _cli("review", str(empty), "--out", str(tmp_path / "out"))
    assert p.returncode == 2 and "no messages in" in p.stderr and "Traceback" not in p.stderr
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    p = _cli("review", str(empty), "--out", str(a_file))
    assert p.returncode == 2 and "is a file, not a directory" in p.stderr


def test_missing_file_exits_2(tmp_path) -> None:
    for target in (tmp_path / "nope.mcap", tmp_path):
        p = _cli("review", str(target))
        assert p.returncode == 2 and "no such file" in p.stderr and "Traceback" not in p.stderr


def _without_truth(src: Path, dst: Path) -> None:
    """A copy of the log minus GroundTruth: what a real robot's run of the stack records."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as f, open(dst, "wb") as g:
        w = Writer(g)
        w.start()
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, msg in make_reader(f).iter_messages(log_time_order=False):
            if schema.name == "wblc_hil.GroundTruth":
                continue
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id]
                )
            w.add_message(channels[channel.id], msg.log_time, msg.data, msg.publish_time)
        w.finish()


def test_a_log_without_truth_is_reviewed_from_the_estimate(run) -> None:
    """No GroundTruth (a real robot): touchdowns from the estimator's contacts, the path from
    the estimated base point, no estimation error; the same footsteps were commanded."""
    log = run["tmp"] / "robot.mcap"
    _without_truth(run["log"], log)
    p, r = _review(log, run["tmp"] / "robot-review")
    assert p.returncode == 0, p.stderr[-3000:]
    assert r["state_source"] == "estimated base point"
    assert r["uncertainty"]["estimation_error"] is None
    assert r["uncertainty"]["observed"]["x"]["delta_M"] is None
    full = run["review"]["landings"]
    assert abs(r["steps"] - len(full)) <= 1
    commanded = {tuple(x["commanded"]) for x in full}
    assert sum(tuple(x["commanded"]) in commanded for x in r["landings"]) >= len(full) - 1
    assert r["landing_error_m"]["max"] < 0.05  # the estimate's feet: close to the truth's
    assert r["path"]["reference"] == run["review"]["path"]["reference"]
    for name in FIGURES:
        assert (run["tmp"] / "robot-review" / name).stat().st_size > 0
