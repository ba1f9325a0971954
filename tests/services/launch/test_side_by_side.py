"""Runs that never collide: two `wblc-hil up` started at the same moment on one host, on the
default deployment (ports picked per run, keys per run), both finish, and what they did equals
what a lone run does; a pinned port that is taken stops a start with one line."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from wblc_hil.services.config.deployment import load_deployment

pytestmark = pytest.mark.slow
DURATION_S = 2.0
SAME = ("fell", "steps", "landing_error_m", "base_drift_m", "sim_time_s", "complete")


def _up(tmp: Path, name: str, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "wblc_hil.services.cli", "up", "--robot", "mercury"]
    cmd += ["--scenario", "step-in-place", "--duration", str(DURATION_S), "--quiet"]
    cmd += ["--log", str(tmp / f"{name}.mcap"), "--summary", str(tmp / f"{name}.json")]
    return subprocess.Popen([*cmd, *extra], stderr=subprocess.PIPE, text=True)


def test_two_runs_side_by_side_equal_a_lone_run(tmp_path):
    procs = {"a": _up(tmp_path, "a"), "b": _up(tmp_path, "b")}
    errs = {n: p.communicate(timeout=600)[1] for n, p in procs.items()}
    procs["lone"] = _up(tmp_path, "lone")
    errs["lone"] = procs["lone"].communicate(timeout=600)[1]
    runs = {}
    for n, err in errs.items():
        summary = tmp_path / f"{n}.json"
        assert summary.exists(), (n, procs[n].returncode, err[-4000:])
        runs[n] = json.loads(summary.read_text())
        deaths = [(d["service"], d["exit_code"], *d["last_lines"]) for d in runs[n]["deaths"]]
        assert not deaths, "\n".join(map(str, (n, *(ln for d in deaths for ln in d))))
        assert runs[n]["complete"], (n, err[-2000:])
    assert {k: runs["a"][k] for k in SAME} == {k: runs["b"][k] for k in SAME}
    assert {k: runs["a"][k] for k in SAME} == {k: runs["lone"][k] for k in SAME}
    ports = [set(runs[n]["endpoints"].values()) for n in ("a", "b")]
    assert not ports[0] & ports[1], ports  # each run on its own ports, said in its summary


def test_a_pinned_port_that_is_taken_is_one_line(tmp_path):
    dep = load_deployment().insecure()
    holder = socket.socket()
    holder.bind(("127.0.0.1", 0))
    holder.listen()
    taken = holder.getsockname()[1]
    endpoints = {n: f"tcp/127.0.0.1:{taken if n == 'robot' else 0}" for n in dep.endpoints}
    path = tmp_path / "pinned.yaml"
    path.write_text(yaml.safe_dump(dep.with_endpoints(endpoints).model_dump(mode="json")))
    try:
        p = _up(tmp_path, "x", "--deployment", str(path))
        err = p.communicate(timeout=120)[1]
    finally:
        holder.close()
    assert p.returncode == 2, err
    lines = [ln for ln in err.splitlines() if ln and not ln.startswith("[up] SECURITY OFF")]
    assert len(lines) == 2 and f"port {taken} of 'robot'" in lines[1], lines
    assert not (tmp_path / "x.mcap.d").exists()  # nothing was started
