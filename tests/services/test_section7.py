"""The paper's section 7 experiments in short form, on the whole stack in one process
(`wblc-hil up --single-process`, the same service objects as the multi-process run, estimator in
the loop): each must not fall and must meet its own bar, scored from its log by the scenario's
`expect:` (services.analysis.checks). The shipped scenarios keep their full length and bars; a
short form here keeps the robot, terrain, overrides and disturbance kinds and compresses the
timeline (the bring-up support lets go at ~2.7 s).

Full-length runs: `wblc-hil up --robot R --scenario NAME --summary run.json` (see README)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from wblc_hil.services.config.scenario import SCENARIOS_DIR


def velocity_targets(*segments: tuple[float, tuple[float, float]]) -> list[dict]:
    """Scenario `targets:` walking at each (start time, x-y velocity)."""
    return [{"t": t, "mode": "velocity", "velocity": list(v)} for t, v in segments]


# name -> (robot, what the short form replaces in the shipped scenario)
SHORT: dict[str, tuple[str, dict]] = {
    "walk-directions": (
        "mercury",
        {
            "duration_s": 11.5,
            "targets": velocity_targets((0.0, (0.0, 0.0)), (3.0, (0.1, 0.0)), (6.5, (0.0, 0.1))),
        },
    ),
    "ball-impact": (
        "mercury",
        {
            "duration_s": 9.5,
            "disturbances_at": [4.5, 6.5],  # the shipped two hits (left, then right), earlier
        },
    ),
    "push": ("mercury", {"duration_s": 9.5, "disturbances_at": [4.0, 6.5]}),  # +x, +y
    "terrain": (
        "mercury",
        {
            "duration_s": 12.0,
            "targets": velocity_targets((0.0, (0.0, 0.0)), (3.0, (0.1, 0.0))),
            "terrain_start_clearance": 0.3,  # onto the blocks within the short run
            "expect": {"progress_m": 0.4},
        },
    ),
    # DRACO (paper Fig. 13), 8 s: ~14 steps after release, the shipped bars
    "draco-balance": ("draco", {"duration_s": 8.0}),
    # DRACO turns (issue 14): 0.9 rad in place, then forward along the turned heading; the
    # planned heading travels in the Plan message to the wblc, which turns the hip yaws
    "draco-walk": (
        "draco",
        {
            "duration_s": 8.5,
            "targets": [
                {"t": 0.0, "mode": "velocity", "velocity": [0.0, 0.0]},
                {"t": 3.0, "mode": "velocity", "velocity": [0.0, 0.0], "yaw_rate": 0.3},
                {"t": 6.0, "mode": "velocity", "velocity": [0.1, 0.0]},
            ],
            "expect": {"min_steps": 14},
        },
    ),
}


def short_form(name: str) -> tuple[str, dict]:
    """(robot, scenario dict) of the short form of a shipped scenario."""
    robot, change = SHORT[name]
    sc = yaml.safe_load((SCENARIOS_DIR / f"{name}.yaml").read_text())
    change = dict(change)
    sc["name"] = f"{name}-short"
    sc["duration_s"] = change.pop("duration_s")
    if "targets" in change:
        sc["targets"] = change.pop("targets")
    if "disturbances_at" in change:
        times = change.pop("disturbances_at")
        assert len(times) <= len(sc["disturbances"])
        kept = sc["disturbances"][: len(times)]  # the first ones, moved earlier
        sc["disturbances"] = [dict(d, t=t) for d, t in zip(kept, times, strict=True)]
    if "terrain_start_clearance" in change:
        sc["terrain"] = dict(sc["terrain"], start_clearance=change.pop("terrain_start_clearance"))
    if "expect" in change:
        sc["expect"] = dict(sc["expect"], **change.pop("expect"))
    assert not change, f"unused short-form keys {change}"
    assert sc.get("expect"), f"{name} has no expect: bars"
    return robot, sc


def run_short(name: str, tmp: Path) -> dict:
    robot, sc = short_form(name)
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(sc, sort_keys=False))
    log, summary = tmp / "run.mcap", tmp / "run.json"
    p = subprocess.run(
        [sys.executable, "-m", "wblc_hil.services.cli", "up", "--single-process", "--robot", robot,
         "--scenario", str(path), "--log", str(log), "--summary", str(summary), "--quiet"],
        capture_output=True, text=True, timeout=1200,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(summary.read_text())


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SHORT))
def test_short_form_stands_and_meets_its_bar(name, tmp_path):
    s = run_short(name, tmp_path)
    assert not s["fell"], s
    assert s["checks"], "the scenario's expect: bars were not scored"
    failed = {k: c for k, c in s["checks"].items() if not c["ok"]}
    assert not failed, json.dumps(failed, indent=1)
    assert s["checks_ok"]
    assert s["loop"]["misses"] == 0
