"""`wblc-hil bench wblc` smoke test: a few ticks, the JSON layout the issue asks for."""

from __future__ import annotations

import argparse
import json

import numpy as np

from wblc_hil.services.bench import TARGETS
from wblc_hil.services.bench import wblc as bench
from wblc_hil.services.wbc.wblc import WBLC


def test_bench_json_layout(tmp_path) -> None:
    assert TARGETS["wblc"] == "wblc_hil.services.bench.wblc"
    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    out = tmp_path / "wblc.json"
    args = p.parse_args(["--ticks", "15", "--warmup", "3", "--out", str(out)])
    assert bench.run(args) == 0
    r = json.loads(out.read_text())
    assert r["default_solver"] == "daqp" and r["robot"] == "mercury"
    solvers = bench.installed_solvers()
    for phase in ("double_support", "swing"):
        assert set(r[phase]["total_us"]) >= {"p50", "p99", "max"}
        assert set(r[phase]["solvers"]) == set(solvers)
        for s in solvers:
            sec = r[phase]["solvers"][s]
            for key in ("total_us", "kinwbc_us", "model_us", "dynwbc_build_us", "dynwbc_solve_us"):
                assert sec[key]["n"] == 15 and sec[key]["p50"] > 0, (phase, s, key)
            assert sec["failed_ticks"] == 0
            assert sec["max_rel_deviation_from_daqp"] < 1e-5
        assert r[phase]["calibration"]["slowdown_p50"] >= 1.0


def test_swing_state_lifts_the_left_foot(mercury) -> None:
    """The mid-swing state: left contact point lifted by (0.03, 0, 0.07), right foot and base
    where they stand (joint-space IK)."""
    w = WBLC(mercury)
    r = w.robot
    q0, _ = w.standing_state()
    r.update(q0, np.zeros(r.nv))
    right0, left0 = (r.frame_position(f) for f in r.contact_frames)
    q = bench.swing_state(w, lift=0.07, forward=0.03)
    r.update(q, np.zeros(r.nv))
    right, left = (r.frame_position(f) for f in r.contact_frames)
    np.testing.assert_allclose(left - left0, [0.03, 0.0, 0.07], atol=1e-6)
    np.testing.assert_allclose(right, right0, atol=1e-12)
    np.testing.assert_allclose(q[:7], q0[:7], atol=1e-12)
