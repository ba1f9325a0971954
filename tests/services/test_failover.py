"""A controller that dies does not drop the robot: a hot-standby wblc (`up --standby`)
takes over when the active one is killed (SIGKILL at a seeded robot time), inside the boards'
watchdog, and a restarted old primary never commands again (the epoch). Lockstep, every
service in its own process, the default deployment (security on)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from wblc_hil.services.runtime.mcap_io import read_messages

pytestmark = pytest.mark.slow
DURATION_S = 4.0


def _up(tmp: Path, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "wblc_hil.services.cli", "up", "--robot", "mercury"]
    cmd += ["--scenario", "step-in-place", "--duration", str(DURATION_S), "--standby"]
    cmd += ["--log", str(tmp / "run.mcap"), "--summary", str(tmp / "run.json"), "--quiet"]
    return subprocess.Popen([*cmd, *extra], stderr=subprocess.PIPE, text=True)


def _events(log: Path) -> list[tuple[float, str, str]]:
    return [
        (r.message.timestamp.seconds + r.message.timestamp.nanos * 1e-9, r.message.name,
         r.message.message)
        for r in read_messages(log) if r.schema == "foxglove.Log"
    ]  # fmt: skip


def _bindings(log: Path) -> list[tuple[int, str, int]]:
    """(tick, controller, epoch) of every JointState."""
    return [
        (r.message.tick, r.message.controller, r.message.epoch)
        for r in read_messages(log) if r.schema == "wblc_hil.JointState"
    ]  # fmt: skip


@pytest.mark.parametrize("seed", [0])
def test_the_standby_takes_over_a_killed_wblc(tmp_path, seed):
    kill_at = float(np.random.default_rng(seed).uniform(2.0, 3.5))
    p = _up(tmp_path, "--kill", f"wblc@{kill_at:.4f}")
    err = p.communicate(timeout=900)[1]
    s = json.loads((tmp_path / "run.json").read_text())
    assert p.returncode == 1 and [d["service"] for d in s["deaths"]] == ["wblc"], err[-3000:]
    assert s["deaths"][0]["exit_code"] == -9
    assert not s["fell"] and s["sim_time_s"] >= DURATION_S - 1e-6
    assert s["landing_error_m"]["p50"] < 0.01
    robot_log = (tmp_path / "run.mcap.d" / "robot.log").read_text()
    assert "watchdog tripped" not in robot_log
    events = _events(tmp_path / "run.mcap")
    failover = [e for e in events if e[1] == "wblc-standby" and "failover at tick" in e[2]]
    assert len(failover) == 1 and abs(failover[0][0] - kill_at) < 0.01, failover
    binds = _bindings(tmp_path / "run.mcap")
    before = [b for b in binds if b[0] < round(kill_at * 1500) - 2]
    after = binds[-100:]
    assert {b[1:] for b in before[100:]} == {("wblc", 0)}
    assert {b[1:] for b in after} == {("wblc-standby", 1)}


def test_a_restarted_primary_never_commands_again(tmp_path):
    p = _up(tmp_path, "--kill", "wblc@1.5")
    logdir = tmp_path / "run.mcap.d"
    deadline = time.monotonic() + 600
    while "takes over" not in _read(logdir / "robot.log"):
        assert p.poll() is None and time.monotonic() < deadline, p.communicate()[1][-3000:]
        time.sleep(0.2)
    cmd = [sys.executable, "-m", "wblc_hil.services.cli", "run", "wblc", "--robot", "mercury"]
    cmd += ["--deployment", str(logdir / "deployment.yaml")]
    cmd += ["--identity", str(logdir / "keys" / "wblc"), "--scenario", "step-in-place"]
    with open(tmp_path / "again.log", "w") as err:
        again = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
    try:
        p.communicate(timeout=900)
    finally:
        again.terminate()
        again.wait(30)
    binds = _bindings(tmp_path / "run.mcap")
    takeover = next(k for k, who, _ in binds if who == "wblc-standby")
    assert {b[1:] for b in binds if b[0] > takeover} == {("wblc-standby", 1)}
    assert "stepping down" in _read(tmp_path / "again.log")


def _read(path: Path) -> str:
    return path.read_text() if path.exists() else ""
