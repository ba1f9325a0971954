"""The stack across hosts: three network namespaces (robot side, controllers, planner and
recorder), each process started in its own by `up` through the deployment's launch prefix."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from wblc_hil.services.analysis.attacks import truth_of
from wblc_hil.services.config.deployment import load_deployment
from wblc_hil.services.launch.netns import NetLab, unavailable

PLACEMENT = {"recorder": "aux", "robot": "robot", "estimator": "ctl", "planner": "aux",
             "wblc": "ctl"}  # fmt: skip

pytestmark = pytest.mark.skipif(unavailable() is not None, reason=str(unavailable()))


def _up(tmp_path, name: str, deployment: str | None = None) -> dict:
    log = tmp_path / f"{name}.mcap"
    cmd = [sys.executable, "-m", "wblc_hil.services.cli", "up", "--scenario", "step-in-place"]
    cmd += ["--duration", "0.5", "--quiet", "--log", str(log), "--summary", str(log) + ".json"]
    if deployment:
        cmd += ["--deployment", deployment]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    summary = json.loads(Path(str(log) + ".json").read_text())
    # 0.5 s is before the first landing: the landing check has nothing to score (exit 4)
    assert summary["complete"] and not summary["deaths"], p.stderr[-3000:]
    assert summary["loop"]["misses"] == 0 and summary["fell"] is False
    return truth_of(log)


def test_three_hosts_in_lockstep_equal_one_host(tmp_path):
    """Lockstep across namespaces (TLS over veth links and a bridge) steps exactly as on one
    host: the same ground truth at every tick. (Each process listens on its host's address,
    which exists only in that host's namespace: the run starts only if each ran there.)"""
    with NetLab.create(["robot", "ctl", "aux"]) as lab:
        dep = lab.deployment(load_deployment(), PLACEMENT)
        path = tmp_path / "hosts.yaml"
        path.write_text(yaml.safe_dump(dep.model_dump(mode="json")))
        apart = _up(tmp_path, "hosts", str(path))
    together = _up(tmp_path, "one")
    assert len(apart) >= 750 and apart.keys() == together.keys()
    assert all(apart[t] == together[t] for t in apart)


def test_a_placement_must_cover_every_process():
    with NetLab.create(["robot"]) as lab, pytest.raises(ValueError, match="no host for"):
        lab.deployment(load_deployment(), {"robot": "robot"})


def test_a_partitioned_host_is_cut_off_and_rejoins(tmp_path):
    """partition() drops the host's packets silently (a connect times out, it is not refused);
    rejoin() restores the link."""
    probe = tmp_path / "probe.py"
    probe.write_text(
        "import socket, sys\n"
        "try:\n"
        "    socket.create_connection((sys.argv[1], 9), timeout=0.5)\n"
        "except TimeoutError:\n"
        "    print('timeout')\n"
        "except OSError as e:\n"
        "    print('answered', e.errno)\n"
    )
    with NetLab.create(["a", "b"]) as lab:

        def connect() -> str:
            cmd = [*lab.exec_prefix("a"), sys.executable, str(probe), lab.addrs["b"]]
            return subprocess.run(cmd, capture_output=True, text=True, timeout=30).stdout.strip()

        assert connect().startswith("answered")  # b's kernel refuses port 9: reachable
        lab.partition("b")
        assert connect() == "timeout"
        lab.rejoin("b")
        assert connect().startswith("answered")


def test_a_100ms_partition_of_the_controllers_in_lockstep_is_ridden_through(tmp_path):
    """The controllers' host cut off for 100 ms of wall time in the middle of a lockstep run
    (its link down: packets dropped, TCP re-sends them): the run completes, the robot does not
    fall, the boards' watchdog (robot time) does not trip, the log is whole; at most a few
    lockstep misses (a command re-sent after more than the bounded wait; 1 measured)."""
    with NetLab.create(["robot", "ctl", "aux"]) as lab:
        dep = lab.deployment(load_deployment(), PLACEMENT)
        path = tmp_path / "hosts.yaml"
        path.write_text(yaml.safe_dump(dep.model_dump(mode="json")))
        log, summary = tmp_path / "cut.mcap", tmp_path / "cut.json"
        cmd = [sys.executable, "-m", "wblc_hil.services.cli", "up", "--scenario",
               "step-in-place", "--duration", "1.0", "--quiet", "--log", str(log),
               "--summary", str(summary), "--deployment", str(path)]  # fmt: skip
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # robot time is moving once the recorder has written a few hundred kB
        deadline = time.monotonic() + 300
        while not (log.exists() and log.stat().st_size > 300_000):
            assert p.poll() is None and time.monotonic() < deadline, "the run never got going"
            time.sleep(0.01)
        lab.partition("ctl")
        time.sleep(0.1)
        lab.rejoin("ctl")
        _, err = p.communicate(timeout=600)
    s = json.loads(summary.read_text())
    assert s["complete"] and not s["deaths"] and s["fell"] is False, err[-3000:]
    assert s["log_complete"] is True and s["loop"]["misses"] <= 3, s["loop"]
    assert "watchdog tripped" not in (log.parent / "cut.mcap.d" / "robot.log").read_text()
