"""The whole stack: Mercury steps in place, every service in its own
process, lockstep; the same run in one process gives the same footsteps; the MCAP decodes by
its embedded schemas; a killed service is reported and the boards' watchdog takes over."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import psutil
import pytest

from tests.services.runtime.test_transport import free_port_deployment
from wblc_hil.services.runtime.mcap_io import planned_footsteps, read_messages

DURATION_S = float(os.environ.get("WBLC_STACK_TEST_S", "16"))  # >= 15 s of stepping
pytestmark = pytest.mark.slow


def _up(tmp: Path, name: str, *extra: str, duration: float = DURATION_S) -> subprocess.Popen:
    cmd = [
        sys.executable, "-m", "wblc_hil.services.cli", "up", "--robot", "mercury",
        "--scenario", "step-in-place", "--duration", str(duration), "--mode", "lockstep",
        "--log", str(tmp / f"{name}.mcap"), "--summary", str(tmp / f"{name}.json"), "--quiet",
        "--deployment", str(free_port_deployment(tmp)),
        *extra,
    ]  # fmt: skip
    return subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)


def _wait(p: subprocess.Popen, timeout: float) -> str:
    """The launcher's stderr once it exits; on timeout it is interrupted (it then stops its
    services) so no stack outlives the test."""
    try:
        return p.communicate(timeout=timeout)[1]
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGINT)
        try:
            p.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()
        raise


def _finish(p: subprocess.Popen, timeout: float = 1200) -> str:
    err = _wait(p, timeout)
    assert p.returncode == 0, f"wblc-hil up failed ({p.returncode}):\n{err[-4000:]}"
    return err


def _child(p: subprocess.Popen, service: str, timeout: float = 120) -> psutil.Process:
    """The launcher's child process running `service`."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for c in psutil.Process(p.pid).children(recursive=True):
            with contextlib.suppress(psutil.Error):
                cmd = c.cmdline()
                if "run" in cmd and service in cmd:
                    return c
        time.sleep(0.2)
    raise AssertionError(f"the {service} process never started")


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
        "wblc_hil.GroundTruth", "wblc_hil.SensorFrame", "wblc_hil.JointCommand",
        "wblc_hil.JointState", "wblc_hil.BaseEstimate", "wblc_hil.Plan",
        "foxglove.FrameTransforms", "foxglove.SceneUpdate", "foxglove.Log",
    ):  # fmt: skip
        assert counts[schema] > 0, f"no {schema} in the log: {dict(counts)}"
    ticks = round(DURATION_S * 1500)
    for schema in (
        "wblc_hil.GroundTruth", "wblc_hil.SensorFrame", "wblc_hil.JointCommand",
        "wblc_hil.JointState",
    ):  # fmt: skip
        assert counts[schema] >= ticks - 2, f"{schema}: {counts[schema]} of {ticks} ticks"


def test_killed_wblc_is_reported_and_watchdog_engages(tmp_path) -> None:
    p = _up(tmp_path, "kill", duration=3.0)
    try:
        wblc = _child(p, "wblc")
        # let it command through part of the bring-up (the log grows ~2 MB per robot second)
        log, deadline = tmp_path / "kill.mcap", time.monotonic() + 300
        while time.monotonic() < deadline and (not log.exists() or log.stat().st_size < 2e6):
            time.sleep(0.2)
        wblc.kill()
        err = _wait(p, 600)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode != 0
    assert "'wblc' died" in err, err[-3000:]
    s = json.loads((tmp_path / "kill.json").read_text())
    assert any(d["service"] == "wblc" for d in s["deaths"])
    # the MCAP is readable to its end; after the kill no board answers (nobody commands it),
    # so the bridge reports every joint stale, never an old value as new
    states = [
        rec.message for rec in read_messages(tmp_path / "kill.mcap")
        if rec.schema == "wblc_hil.JointState"
    ]  # fmt: skip
    last_fresh = max(i for i, m in enumerate(states) if any(m.fresh))
    assert len(states) - last_fresh > 100, "the run ended too soon after the kill"
    # every board's watchdog tripped (the boards report it in the plant's log)
    log = (tmp_path / "kill.mcap.d" / "robot.log").read_text()
    assert "watchdog trips [1, 1, 1, 1, 1, 1]" in log, log[-2000:]
