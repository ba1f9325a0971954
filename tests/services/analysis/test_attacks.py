"""The security review's attacks against a lockstep stack with the default deployment
(`wblc-hil attack`, services.analysis.attacks): every check of its report holds."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow


def test_the_attacks_change_nothing(tmp_path):
    cmd = [sys.executable, "-m", "wblc_hil.services.cli", "attack", "--duration", "1.2"]
    cmd += ["--workdir", str(tmp_path)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    report = json.loads((tmp_path / "attacks.json").read_text())
    failed = [name for name, ok in report["checks"].items() if not ok]  # first: pytest cuts
    assert p.returncode == 0 and report["ok"], (failed, report["bridge_rejects"], p.stderr[-3000:])
    rogues = report["attacked"]["rogues"]
    assert rogues["wblc"]["sent"]["race"] > 500 and rogues["wblc"]["sent"]["flood"] == 50
    assert rogues["recorder"]["seen_states"] > 500  # it listened all along, and changed nothing
    assert report["ticks_compared"] >= 1800
