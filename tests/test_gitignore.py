"""What the README's commands leave in the work tree is ignored by git: logs, summaries,
per-service logs, reviews, benchmark results, videos."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LEFT_BY_COMMANDS = [
    "run.mcap",  # up --log run.mcap
    "run.json",  # up --summary run.json
    "run.mcap.d/plant.log",  # up: per-service logs (<log>.d/)
    "run.mcap.review/walk.png",  # review run.mcap (default <log>.review/)
    "review/timing.png",  # review run.mcap --out review
    "bench-results/wblc.json",  # bench TARGET
    "out.mp4",  # review --video out.mp4
    "docs/run.mp4",
]
KEPT = ["docs/results/terrain-20s-single-process.json", "configs/scenarios/stand.yaml"]


@pytest.mark.skipif(
    shutil.which("git") is None or not (ROOT / ".git").exists(), reason="not a git checkout"
)
def test_what_the_commands_leave_is_ignored():
    def ignored(path: str) -> bool:
        r = subprocess.run(
            ["git", "check-ignore", "-q", "--no-index", path], cwd=ROOT, capture_output=True
        )
        assert r.returncode in (0, 1), r.stderr
        return r.returncode == 0

    assert [p for p in LEFT_BY_COMMANDS if not ignored(p)] == []
    assert [p for p in KEPT if ignored(p)] == []
