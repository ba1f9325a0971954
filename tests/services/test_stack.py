"""The whole stack (issue 5 "Must show"): Mercury steps in place, every service in its own
process, lockstep; the same run in one process gives the same footsteps; the MCAP decodes by
its embedded schemas; a killed service is reported and the boards' watchdog takes over."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from services.mcap_io import planned_footsteps, read_messages

DURATION_S = float(os.environ.get("WBLC_STACK_TEST_S", "16"))  # >= 15 s (issue 5)
pytestmark = pytest.mark.slow


def _up(tmp: Path, name: str, *extra: str, duration: float = DURATION_S) -> subprocess.Popen:
    cmd = [
        sys.executable, "-m", "services.cli", "up", "--robot", "mercury",
        "--scenario", "step-in-place", "--duration", str(duration), "--mode", "lockstep",
        "--log", str(tmp / f"{name}.mcap"), "--summary", str(tmp / f"{name}.json"), "--quiet",
        *extra,
    ]  # fmt: skip
    return subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)


def _finish(p: subprocess.Popen, timeout: float = 900) -> str:
    _, err = p.communicate(timeout=timeout)
    assert p.returncode == 0, f"wblc-hil up failed ({p.returncode}):\n{err[-4000:]}"
    return err


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, tuple[dict, Path]]:
    tmp = tmp_path_factory.mktemp("stack")
    out = {}
    for name, extra in (("multi", ()), ("single", ("--single-process",))):
        _finish(_up(tmp, name, *extra))
        out[name] = (json.loads((tmp / f"{name}.json").read_text()), tmp / f"{name}.mcap")
    return out


def test_steps_in_place_without_falling(runs) -> None:
    s, _ = runs["multi"]
    assert s["fell"] is False
    assert s["sim_time_s"] >= DURATION_S - 0.01
    assert s["steps"] >= 0.8 * (DURATION_S - 3.0) / 0.4  # a step every ~0.4 s after bring-up
    assert s["base_drift_m"] < 0.3
    assert s["landing_error_m"]["p50"] < 0.01
    for name, svc in s["services"].items():
        assert svc["errors"] == 0, f"{name}: {svc}"
    assert s["loop"]["misses"] == 0  # lockstep: every command arrived within the bounded wait


def test_single_process_gives_the_same_footsteps(runs) -> None:
    multi = planned_footsteps(runs["multi"][1])
    single = planned_footsteps(runs["single"][1])
    assert len(multi) > 10
    assert len(single) == len(multi)
    for a, b in zip(multi, single, strict=True):
        assert a[:2] == b[:2]
        assert abs(a[2] - b[2]) <= 1e-9 and abs(a[3] - b[3]) <= 1e-9


def test_mcap_decodes_everything_it_should_hold(runs) -> None:
    counts = Counter(rec.schema for rec in read_messages(runs["multi"][1]))
    for schema in (
        "wblc_hil.GroundTruth", "wblc_hil.Imu", "wblc_hil.Mocap", "wblc_hil.ContactSwitches",
        "wblc_hil.JointCommand", "wblc_hil.JointState", "wblc_hil.BaseEstimate",
        "wblc_hil.Plan", "wblc_hil.WblcTiming", "foxglove.FrameTransforms",
        "foxglove.SceneUpdate",
    ):  # fmt: skip
        assert counts[schema] > 0, f"no {schema} in the log: {dict(counts)}"
    ticks = round(DURATION_S * 1500)
    for schema in ("wblc_hil.GroundTruth", "wblc_hil.JointCommand", "wblc_hil.JointState"):
        assert counts[schema] >= ticks - 2, f"{schema}: {counts[schema]} of {ticks} ticks"


def test_killed_wblc_is_reported_and_watchdog_engages(tmp_path) -> None:
    p = _up(tmp_path, "kill", "--duration", "6")
    deadline = time.monotonic() + 120
    pid = None
    while time.monotonic() < deadline and pid is None:
        out = subprocess.run(
            ["pgrep", "-f", "services.cli run wblc"], capture_output=True, text=True
        ).stdout.split()
        pid = int(out[0]) if out else None
        time.sleep(0.2)
    assert pid is not None, "the wblc process never started"
    time.sleep(8.0)  # let it command for a while (start-up and bring-up)
    os.kill(pid, signal.SIGKILL)
    _, err = p.communicate(timeout=300)
    assert p.returncode != 0
    assert "wblc" in err and "died" in err, err[-3000:]
    s = json.loads((tmp_path / "kill.json").read_text())
    assert any(d["service"] == "wblc" for d in s["deaths"])
    faults = [
        rec.message.fault for rec in read_messages(tmp_path / "kill.mcap")
        if rec.schema == "wblc_hil.JointState"
    ]  # fmt: skip
    assert faults and any(any(f) for f in faults[-100:]), "no watchdog fault after the kill"
