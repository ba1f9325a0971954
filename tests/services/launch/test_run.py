"""`wblc-hil run`: a process that SIGINT does not stop in time gets SIGTERM from the launcher,
and then writes every thread's stack to its log, so a stuck stop says where it was."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from tests.services.runtime.test_transport import free_ports, wait_for
from wblc_hil.services.config.deployment import load_deployment
from wblc_hil.services.runtime.service import Service

ROOT = Path(__file__).resolve().parents[3]


class Stuck(Service):
    """A step that does not return for a minute (a blocking call that never comes back)."""

    name = "stuck"
    idle_timeout_s = 0.01

    def on_idle(self) -> None:
        time.sleep(60)


def _log_has(path: Path, text: str, timeout_s: float) -> str:
    """The log once it holds `text` (bounded wait); its tail in the failure otherwise."""
    ok = wait_for(lambda: path.exists() and text in path.read_text(), timeout_s)
    got = path.read_text() if path.exists() else ""
    assert ok, f"{text!r} not in {path} after {timeout_s} s:\n{got[-2000:]}"
    return got


def test_a_process_stuck_past_sigint_writes_its_stacks_on_sigterm(tmp_path):
    dep = load_deployment().insecure()
    port = free_ports(1)[0]
    data = dep.with_processes(
        {"stuck": [f"{__name__}:Stuck"]}, {"stuck": f"tcp/127.0.0.1:{port}"}
    ).model_dump(mode="json")
    path = tmp_path / "d.yaml"
    path.write_text(yaml.safe_dump(data))
    cmd = [sys.executable, "-m", "wblc_hil.services.cli", "run", "stuck", "--mode", "lockstep"]
    log = tmp_path / "stuck.log"
    with open(log, "w") as err:
        p = subprocess.Popen([*cmd, "--deployment", str(path)], stderr=err, cwd=ROOT)
    try:
        _log_has(log, "process stuck up", 60)
        time.sleep(0.5)  # inside on_idle's sleep
        p.send_signal(signal.SIGINT)
        time.sleep(0.5)
        assert p.poll() is None, "the stuck step returned"  # SIGINT: no trace, still stuck
        assert "most recent call first" not in log.read_text()
        p.send_signal(signal.SIGTERM)
        got = _log_has(log, "in on_idle", 10)
    finally:
        p.kill()
        p.wait(30)
    assert "(most recent call first)" in got
    assert f'File "{Path(__file__)}"' in got, got[-2000:]
