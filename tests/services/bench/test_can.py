"""`wblc-hil bench can` smoke test: a few samples of each part, the JSON it writes."""

from __future__ import annotations

import argparse
import json

from wblc_hil.services.bench import TARGETS
from wblc_hil.services.bench import can as bench


def test_bench_can_runs_and_writes_every_part(tmp_path) -> None:
    assert TARGETS["can"] == "wblc_hil.services.bench.can"
    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    out = tmp_path / "can.json"
    assert bench.run(p.parse_args(["--n", "50", "--robot-ticks", "30", "--out", str(out)])) == 0
    r = json.loads(out.read_text())
    for key in ("command_frame_us", "answer_frames_us", "board_step_us", "bridge_tick_us",
                "round_trip_in_process_us", "robot_process_tick_us"):  # fmt: skip
        assert r[key]["p50"] > 0, key
    assert r["joints"] == 6 and r["robot_process_stale_joint_ticks"] == 0
    stages = r["robot_process_stages_us"]
    assert stages["plant"]["can"] > 0 and stages["bridge"]["can"] > 0
