"""services.analysis.sweep: trial generation, scenarios, bins and table, plot, and a tiny
sweep."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from wblc_hil.services.analysis import sweep
from wblc_hil.services.config.scenario import ForceWindow, Impulse, load_scenario

BASE = load_scenario(sweep.BASE_SCENARIO)


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    sweep.add_arguments(p)
    return p.parse_args(list(argv))


@pytest.fixture(scope="module")
def push_setup() -> sweep.Setup:
    return sweep.make_setup(_args("push", "--push-s", "0.1"))


@pytest.fixture(scope="module")
def ball_setup() -> sweep.Setup:
    return sweep.make_setup(_args("ball-impact"))


# --- trial generation ------------------------------------------------------------------------
def test_push_trial_i_is_rng_seed_i_whatever_the_trial_count(push_setup):
    s = push_setup
    ten = sweep.plan_trials(s, 7, 10, (1.0, 8.0))
    assert sweep.plan_trials(s, 7, 4, (1.0, 8.0)) == ten[:4]
    assert sweep.plan_trials(s, 7, 10, (1.0, 8.0)) == ten  # deterministic
    assert sweep.plan_trials(s, 8, 10, (1.0, 8.0)) != ten  # the seed matters
    for tr in ten:
        rng = np.random.default_rng([7, tr["i"]])
        t = s.t0 + rng.uniform(0.0, s.cycle_s)
        angle = rng.uniform(0.0, 2 * math.pi)
        impulse = rng.uniform(1.0, 8.0)
        assert tr["t_push"] == t
        assert tr["phase"] == pytest.approx((t - s.t0) / s.cycle_s)
        assert 0.0 <= tr["phase"] < 1.0
        assert tr["impulse_Ns"] == impulse
        assert tr["direction"] == pytest.approx([math.cos(angle), math.sin(angle)])
        assert tr["force_N"] == pytest.approx(impulse / 0.1)


def test_ball_trials_keep_their_original_draws(ball_setup):
    """rng([seed, i]): time over one cycle, then the side (the order before push existed)."""
    s = ball_setup
    for tr in sweep.plan_trials(s, 0, 6):
        rng = np.random.default_rng([0, tr["i"]])
        assert tr["t_hit"] == s.t0 + rng.uniform(0.0, s.cycle_s)
        side = float(rng.choice([-1.0, 1.0]))
        assert tr["side"] == side
        assert tr["from"] == ("+y" if side > 0 else "-y")


def _echo(job: tuple) -> dict:
    """A stand-in for run_trial (module level: the spawn pool pickles it by name)."""
    setup, trial = job
    return {**trial, "kind": setup.kind}


def test_runner_returns_the_same_trials_in_order_for_any_worker_count(push_setup):
    jobs = [(push_setup, t) for t in sweep.plan_trials(push_setup, 3, 5, (0.0, 8.0))]
    one = list(sweep.run_trials(jobs, 1, _echo))
    two = list(sweep.run_trials(jobs, 2, _echo))
    assert one == two
    assert [t["i"] for t in two] == [0, 1, 2, 3, 4]


# --- scenarios -------------------------------------------------------------------------------
def test_push_scenario_force_is_impulse_over_duration_along_a_unit_direction():
    sc = sweep.push_scenario(BASE, 6.25, (3.0, 4.0), 4.0, 0.1, 2.0, (-0.01, 0.0, 0.22))
    (d,) = sc.disturbances
    assert isinstance(d, ForceWindow)
    assert d.t == 6.25 and d.duration_s == 0.1
    assert d.force == pytest.approx((24.0, 32.0, 0.0))  # 40 N along (0.6, 0.8, 0)
    assert d.point == (-0.01, 0.0, 0.22)
    assert sc.duration_s == pytest.approx(6.25 + 0.1 + 2.0)
    assert sc.targets == BASE.targets and sc.fall == BASE.fall
    assert sweep.push_scenario(BASE, 6.0, (1.0, 0.0), 0.0, 0.1, 1.0, (0, 0, 0)).disturbances == []


def test_planned_push_trial_scenario(push_setup):
    s = push_setup
    for tr in sweep.plan_trials(s, 1, 5, (2.0, 6.0)):
        (d,) = sweep.scenario_for(s, BASE, tr).disturbances
        f = np.asarray(d.force)
        assert np.linalg.norm(f) == pytest.approx(tr["impulse_Ns"] / s.push_s)
        assert np.linalg.norm(f) * d.duration_s == pytest.approx(tr["impulse_Ns"])
        u = f / np.linalg.norm(f)
        assert u[2] == 0.0 and u[:2] == pytest.approx(tr["direction"])
        assert np.linalg.norm(tr["direction"]) == pytest.approx(1.0)
        assert d.t == tr["t_push"] and s.t0 <= d.t < s.t0 + s.cycle_s
        assert d.point == s.box_pos  # the body box centre (robot config)
        assert d.point[2] == pytest.approx(0.22)


def test_planned_ball_trial_scenario(ball_setup):
    s = ball_setup
    tr = sweep.plan_trials(s, 0, 1)[0]
    sc = sweep.scenario_for(s, BASE, tr)
    (d,) = sc.disturbances
    assert isinstance(d, Impulse)
    assert d.t == tr["t_hit"] and sc.duration_s == pytest.approx(tr["t_hit"] + s.recover_s)
    assert d.direction == (0.0, -tr["side"], 0.0)  # towards the body
    assert d.point == (0.0, 0.13 * tr["side"], 0.22)  # on the side it comes from
    assert (d.mass, d.speed) == (sweep.BALL_MASS_KG, sweep.BALL_SPEED_MS)


# --- bins and table --------------------------------------------------------------------------
def test_bin_rates_known_counts_and_empty_bins():
    values = [0.2, 0.7, 1.5, 3.2, 3.99, 4.0, 9.0]  # 4.0 = the top edge; 9.0 is outside
    ok = [True, False, True, False, False, True, True]
    bins = sweep.bin_rates(values, ok, sweep.impulse_edges(0.0, 4.0, 1.0))
    assert [(b["lo"], b["hi"]) for b in bins] == [(0, 1), (1, 2), (2, 3), (3, 4)]
    assert [b["n"] for b in bins] == [2, 1, 0, 3]
    assert [b["ok"] for b in bins] == [1, 1, 0, 1]
    assert [b["rate"] for b in bins] == [0.5, 1.0, None, pytest.approx(1 / 3)]
    assert all(b["n"] == 0 and b["rate"] is None for b in sweep.bin_rates([], [], [0, 1, 2]))


def test_edges():
    assert sweep.impulse_edges(0.5, 7.2, 1.0).tolist() == [0, 1, 2, 3, 4, 5, 6, 7, 8]
    assert sweep.impulse_edges(0.0, 8.0, 2.0).tolist() == [0, 2, 4, 6, 8]
    assert sweep.impulse_edges(3.0, 3.0, 1.0).tolist() == [3, 4]  # a fixed magnitude
    assert sweep.phase_edges(4).tolist() == [0, 0.25, 0.5, 0.75, 1.0]


def test_table():
    bins = sweep.bin_rates([0.5, 0.6, 2.5], [True, False, True], [0, 1, 2, 3])
    lines = sweep.format_table(bins, "impulse (N s)").splitlines()
    assert lines[1].split() == ["0.00", "-", "1.00", "2", "1", "50.0%"]
    assert lines[2].split() == ["1.00", "-", "2.00", "0", "-", "-"]
    assert lines[3].split() == ["2.00", "-", "3.00", "1", "1", "100.0%"]
    assert lines[4].split() == ["all", "3", "2", "66.7%"]


# --- plot ------------------------------------------------------------------------------------
def _synthetic(kind: str, n: int = 12) -> tuple[argparse.Namespace, sweep.Setup, list[dict]]:
    args = _args(kind, "--impulse-max", "6", "--phase-bins", "4")
    setup = sweep.make_setup(args)
    trials = sweep.plan_trials(setup, 0, n, (0.0, 6.0))
    for tr in trials:  # falls at large impulse (push) or late phase (ball)
        fell = tr["impulse_Ns"] > 4.0 if kind == "push" else tr["phase"] > 0.7
        tr.update(success=not fell, fell_before=False)
    return args, setup, trials


@pytest.mark.parametrize("kind", sweep.KINDS)
def test_plot_file_is_written(tmp_path, kind):
    args, setup, trials = _synthetic(kind)
    result = sweep.summarize(args, setup, trials, final=True)
    path = sweep.plot_result(result, tmp_path / "sub" / "p.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert path.stat().st_size > 10_000


def test_summary_bins_match_the_records():
    args, setup, trials = _synthetic("push", 30)
    r = sweep.summarize(args, setup, trials, final=False)
    assert r["trials"] == 30 and r["complete"] is False
    assert r["successes"] == sum(t["impulse_Ns"] <= 4.0 for t in trials)
    assert sum(b["n"] for b in r["impulse_bins"]) == 30
    assert len(r["impulse_bins"]) == 6 and len(r["phase_bins"]) == 4
    for b in r["impulse_bins"]:  # the synthetic rule: everything above 4 N s fell
        if b["lo"] >= 4.0 and b["n"]:
            assert b["rate"] == 0.0
        if b["hi"] <= 4.0 and b["n"]:
            assert b["rate"] == 1.0


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="impulse"):
        sweep.run(_args("push", "--impulse-min", "5", "--impulse-max", "2"))
    with pytest.raises(ValueError, match="push-s"):
        sweep.run(_args("push", "--push-s", "0"))


# --- end to end ------------------------------------------------------------------------------
def test_tiny_push_sweep_end_to_end(tmp_path, capsys):
    """2 short trials (no settling, 0.2 s after a small push) on the closed loop."""
    out = tmp_path / "push.json"
    argv = ["push", "--trials", "2", "--settle-s", "0", "--recover-s", "0.2", "--seed", "0"]
    argv += ["--impulse-min", "0.5", "--impulse-max", "1.5", "--push-s", "0.05"]
    assert sweep.run(_args(*argv, "--out", str(out))) == 0
    r = json.loads(out.read_text())
    assert r["benchmark"] == "sweep-push" and r["complete"] and r["trials"] == 2
    assert r["push"]["duration_s"] == 0.05
    assert [b["n"] for b in r["impulse_bins"]] == [1, 1]  # 0.54 and 1.30 N s (seed 0)
    assert sum(b["n"] for b in r["phase_bins"]) == 2
    for tr in r["per_trial"]:
        assert {"impulse_Ns", "direction_deg", "phase", "t_push", "success"} <= tr.keys()
        assert {"fall_time", "fell_before", "last_touchdown", "force_N"} <= tr.keys()
        assert tr["success"]  # 0.5-1.5 N s over 50 ms is a gentle push
    assert out.with_suffix(".png").stat().st_size > 0
    err = capsys.readouterr().err
    assert "[sweep] 2/2" in err and "impulse (N s)" in err
