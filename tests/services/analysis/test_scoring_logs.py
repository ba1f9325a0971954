"""The scenario checks on small synthetic MCAP logs (tests/services/analysis/synthlog.py) with
known answers: bounces are not steps, a fall is not a recovery, a bar that cannot be measured
fails and says why, a disturbance that never acted fails, and the summary fails a run whose
plant tick failed."""

from __future__ import annotations

import argparse
import math

import pytest

from tests.services.analysis.synthlog import CALM_PEAK, STEP_S, SynthRun, impulse_msg
from wblc_hil.services import msgs
from wblc_hil.services.analysis.checks import evaluate
from wblc_hil.services.analysis.landings import MIN_AIR_S
from wblc_hil.services.analysis.runlog import load
from wblc_hil.services.config.scenario import Scenario
from wblc_hil.services.launch.summary import build_summary

RELEASE = 1.0
BALL = {"kind": "impulse", "body": "body", "point": [0.0, 0.13, 0.22], "mass": 0.32,
        "speed": 9.0, "direction": [0.0, -1.0, 0.0]}  # fmt: skip
BALL_IMPULSE = (0.0, -0.32 * 9.0, 0.0)


def scenario(duration: float, disturbances: list[dict], **expect) -> Scenario:
    return Scenario.model_validate(
        {
            "name": "synthetic",
            "duration_s": duration,
            "disturbances": disturbances,
            "fall": {"min_base_height_m": 0.5, "max_tilt_rad": 0.6},
            "expect": expect or None,
        }
    )


def test_bounces_are_not_steps(tmp_path):
    """Every landing bounces twice (contact open 8 ms); the hit at 4.1 s leaves three fast
    steps (4.0-5.2 s), so the gait is back from the touchdown at 5.2 s: 4 steps, 1.1 s. Taking
    each contact rising edge as a touchdown, the few ms between bounces were 'steps' within the
    envelope and the check said 2 steps."""
    run = SynthRun(8.0, peaks={10: 0.8, 11: 0.7, 12: 0.6})
    run.disturbances = [impulse_msg(1, 4.1, BALL_IMPULSE)]
    d = load(run.write(tmp_path / "run.mcap"), threshold_n=5.0)
    real = run.touchdown_times()
    assert [ld.t for ld in d.by_truth.landings] == pytest.approx([t for t, _ in real])
    assert [td[0] for td in d.by_truth.touchdowns] == pytest.approx([t for t, _ in real])
    whole = [t for t, _ in real if t + 0.04 <= 8.0]  # landings whose bounces are in the log
    assert d.by_truth.bounces == 2 * len(whole)  # 8 ms < MIN_AIR_S: counted, not stepped on
    assert 0.008 < MIN_AIR_S < 0.3

    c = evaluate(scenario(8.0, [BALL | {"t": 4.1}], recovery_steps=4), d, RELEASE)
    rec = c["recovery_steps"]
    assert rec.ok, rec
    (row,) = rec.detail
    assert row["steps"] == 4 == rec.value
    assert row["seconds"] == pytest.approx(5.2 - 4.1)
    assert row["recovered_at"] == pytest.approx(5.2)
    assert row["envelope_m_s"] == pytest.approx(CALM_PEAK, rel=1e-3)
    assert c["disturbances"].ok and c["disturbances"].detail[0]["delivered_impulse_Ns"] == (
        pytest.approx(list(BALL_IMPULSE))
    )
    # a bar of 3 steps is then not met, and says so
    c3 = evaluate(scenario(8.0, [BALL | {"t": 4.1}], recovery_steps=3), d, RELEASE)
    assert not c3["recovery_steps"].ok and "4 steps" in c3["recovery_steps"].reason


def test_a_fall_after_a_disturbance_is_not_a_recovery(tmp_path):
    """The speed is back at once after the hit at 4.1 s, but the robot falls at 6.5 s, before
    the end: not recovered. A second push at 7.0 s meets a robot on the ground (its feet chatter
    there, which once made 'steps' of low speed): not recovered either."""
    run = SynthRun(9.0, fall_at=6.5)
    run.disturbances = [impulse_msg(1, 4.1, BALL_IMPULSE), impulse_msg(2, 7.0, (0.0, 2.88, 0.0))]
    d = load(run.write(tmp_path / "run.mcap"), threshold_n=5.0)
    second = BALL | {"t": 7.0, "direction": [0.0, 1.0, 0.0]}
    c = evaluate(scenario(9.0, [BALL | {"t": 4.1}, second], recovery_steps=4), d, RELEASE)
    rec = c["recovery_steps"]
    assert not rec.ok and rec.value is None
    first, after = rec.detail
    assert first["steps"] is None and "fell at 6.500 s" in first["reason"]
    assert after["steps"] is None and "applied after the fall at 6.500 s" in after["reason"]
    assert c["disturbances"].ok  # both acted: the failure is the robot's, not the plant's

    # the same gait without the fall recovers from both
    ok_run = SynthRun(9.0)
    ok_run.disturbances = run.disturbances
    d2 = load(ok_run.write(tmp_path / "ok.mcap"), threshold_n=5.0)
    c2 = evaluate(scenario(9.0, [BALL | {"t": 4.1}, second], recovery_steps=4), d2, RELEASE)
    assert c2["recovery_steps"].ok and [r["steps"] for r in c2["recovery_steps"].detail] == [1, 1]


def test_a_segment_that_cannot_be_measured_fails_the_velocity_check(tmp_path):
    """Standing until 3 s, then walking at 0.05 m/s, falling at 6.3 s inside the walking
    segment: the velocity check fails naming the segment and the fall, rather than passing
    on the standing segment alone."""
    run = SynthRun(8.0, fall_at=6.3, walk_from=3.0)
    d = load(run.write(tmp_path / "run.mcap"), threshold_n=5.0)
    c = evaluate(scenario(8.0, [], velocity_error_m_s=0.05, tracking_error_m=0.3), d, RELEASE)
    v = c["velocity_error_m_s"]
    assert not v.ok
    assert "segment t0=3" in v.reason and "fell at 6.300 s" in v.reason
    standing, walking = v.detail
    assert standing["velocity_error_m_s"] is not None and standing["velocity_error_m_s"] < 0.05
    assert walking["velocity_error_m_s"] is None
    assert not c["tracking_error_m"].ok and "fell" in c["tracking_error_m"].reason


def test_a_segment_held_by_the_support_is_listed_not_scored(tmp_path):
    """Released at 2.7 s, walking from 3 s: the standing segment's tail [1, 3] s is under the
    bring-up support, so it is listed with why and is no part of the bar; the walking one is
    scored. Released at 6 s, no segment has its tail in free walking: the bar fails."""
    run = SynthRun(8.0, walk_from=3.0)
    d = load(run.write(tmp_path / "run.mcap"), threshold_n=5.0)
    v = evaluate(scenario(8.0, [], velocity_error_m_s=0.05), d, 2.7)["velocity_error_m_s"]
    assert v.ok, v
    standing, walking = v.detail
    assert not standing["scored"] and "bring-up support" in standing["reason"]
    assert walking["scored"] and walking["velocity_error_m_s"] == v.value < 1e-3
    late = evaluate(scenario(8.0, [], velocity_error_m_s=0.05), d, 6.5)["velocity_error_m_s"]
    assert not late.ok and late.value is None and "no walking-reference segment" in late.reason


def test_a_segment_without_a_stride_fails_with_its_reason(tmp_path):
    """Walking from 3 s, but the feet stop stepping at 4.5 s: the segment's 2 s tail holds no
    two landings of one foot, so no velocity can be measured over whole strides."""
    run = SynthRun(8.0, walk_from=3.0, stop_stepping_at=4.5)
    d = load(run.write(tmp_path / "run.mcap"), threshold_n=5.0)
    v = evaluate(scenario(8.0, [], velocity_error_m_s=0.05), d, RELEASE)["velocity_error_m_s"]
    assert not v.ok and "no foot landed twice" in v.reason and "segment t0=3" in v.reason


def test_a_disturbance_that_never_acted_fails(tmp_path):
    """The scenario schedules two hits; the log shows the plant applied only the first (as when
    the second's body was missing and the plant's tick raised): both the disturbance check and
    the recovery check fail for it, whatever the gait did."""
    run = SynthRun(9.0)
    run.disturbances = [impulse_msg(1, 4.1, BALL_IMPULSE)]
    d = load(run.write(tmp_path / "run.mcap"), threshold_n=5.0)
    torso = BALL | {"t": 6.5, "body": "torso"}
    sc = scenario(9.0, [BALL | {"t": 4.1}, torso], recovery_steps=4)
    c = evaluate(sc, d, RELEASE)
    dist = c["disturbances"]
    assert not dist.ok and dist.value == 1 and dist.bar == 2
    assert "t=6.5: never applied" in dist.reason
    rec = c["recovery_steps"]
    assert not rec.ok and rec.detail[0]["steps"] == 1
    assert "did not act as scheduled" in rec.detail[1]["reason"]


@pytest.mark.parametrize(
    "message, needle",
    [
        (impulse_msg(1, 4.1, (0.0, -1.44, 0.0)), "delivered [0.0, -1.44, 0.0] N s, not"),
        (impulse_msg(1, 4.1, BALL_IMPULSE, closed=False), "not over when the log ends"),
        (impulse_msg(1, 4.1, BALL_IMPULSE, body="torso"), "never applied"),
    ],
)
def test_a_disturbance_that_did_not_act_as_scheduled_fails(tmp_path, message, needle):
    if needle.startswith("delivered"):
        assert math.hypot(*BALL_IMPULSE) == pytest.approx(2.88)
    run = SynthRun(6.0)
    run.disturbances = [message]
    d = load(run.write(tmp_path / "run.mcap"), threshold_n=5.0)
    c = evaluate(scenario(6.0, [BALL | {"t": 4.1}]), d, RELEASE)
    assert set(c) == {"disturbances"}  # scored without any expect: bar
    assert not c["disturbances"].ok and needle in c["disturbances"].reason


def test_force_window_is_scored_from_its_closing_message(tmp_path):
    """A push announces itself when it opens and again, closed, with what it delivered."""
    push = {"kind": "force", "t": 4.1, "duration_s": 0.5, "body": "body", "force": [15, 0, 0]}
    run = SynthRun(6.0)
    opened = msgs.Disturbance(id=1, body="body", start_ns=4_100_000_000)
    opened.kind = msgs.DisturbanceKind.DISTURBANCE_FORCE_WINDOW
    opened.duration_ns = 500_000_000
    opened.header.stamp_ns = 4_100_000_000
    closed = msgs.Disturbance()
    closed.CopyFrom(opened)
    closed.closed = True
    closed.header.stamp_ns = 4_600_000_000
    msgs.set_vec3(closed.delivered_impulse, (15.0 * 0.5 + 15.0 / 1500, 0.0, 0.0))  # +1 step
    run.disturbances = [opened, closed]
    d = load(run.write(tmp_path / "run.mcap"), threshold_n=5.0)
    (ld,) = d.disturbances
    assert ld.applied == pytest.approx(4.1) and ld.closed and ld.duration == pytest.approx(0.5)
    c = evaluate(scenario(6.0, [push], recovery_steps=4), d, RELEASE)
    assert c["disturbances"].ok, c["disturbances"]
    assert c["recovery_steps"].ok and c["recovery_steps"].detail[0]["steps"] == 1
    run.disturbances = [opened]  # the log ends before it closed
    d = load(run.write(tmp_path / "open.mcap"), threshold_n=5.0)
    assert "not over" in evaluate(scenario(6.0, [push]), d, RELEASE)["disturbances"].reason


def test_summary_fails_a_run_whose_plant_tick_failed(tmp_path):
    """build_summary: the plant's counted tick errors are a failed check, with its last error;
    the disturbances are listed as applied."""
    run = SynthRun(6.0)
    run.disturbances = [impulse_msg(1, 4.1, BALL_IMPULSE)]
    log = run.write(tmp_path / "run.mcap")
    sc_path = tmp_path / "s.yaml"
    sc_path.write_text(
        "name: s\nduration_s: 6\nsupport_release_s: 1.0\n"
        "fall: {min_base_height_m: 0.5, max_tilt_rad: 0.6}\n"
        "disturbances:\n  - {kind: impulse, t: 4.1, body: body, point: [0, 0.13, 0.22], "
        "mass: 0.32, speed: 9.0, direction: [0, -1, 0]}\n"
    )
    args = argparse.Namespace(
        single_process=True, mode="lockstep", log=str(log), scenario=str(sc_path),
        duration=None, robot="mercury",
    )  # fmt: skip

    def summary(errors: int) -> dict:
        h = msgs.Health(service="plant", errors=errors, last_error="KeyError: 'x'")
        result = {"health": {"plant": h}, "deaths": [], "exit_codes": {}, "wall_s": 1.0}
        return build_summary(args, result)

    good = summary(0)
    assert good["checks_ok"] and good["checks"]["plant_errors"]["ok"]
    assert good["disturbances"][0]["delivered_impulse_Ns"] == pytest.approx(list(BALL_IMPULSE))
    assert good["disturbances"][0]["applied_t"] == pytest.approx(4.1)
    bad = summary(1)
    assert not bad["checks_ok"] and not bad["checks"]["plant_errors"]["ok"]
    assert "failed 1 times (last: KeyError: 'x')" in bad["checks"]["plant_errors"]["reason"]
    assert not bad["fell"]


def test_step_period_of_the_synthetic_gait():
    """The helper's own answer key: one touchdown per STEP_S, alternating feet."""
    tds = SynthRun(2.0).touchdown_times()
    assert [t for t, _ in tds] == pytest.approx([STEP_S * (k + 1) for k in range(5)])
    assert [s for _, s in tds] == [0, 1, 0, 1, 0]


def test_in_place_drift_stops_at_the_first_moving_target(tmp_path):
    """Stepping in place the CoM sways +/- CALM_PEAK x 0.4 s x 2 / pi laterally; from 4 s it
    walks at 0.05 m/s (0.2 m by 8 s). The in-place drift is the sway's largest distance from
    the release point, measured here by integrating the synthetic gait independently; the walk
    is no part of it (nor of a fall after it)."""
    run = SynthRun(8.0, walk_from=4.0)
    d = load(run.write(tmp_path / "run.mcap"), threshold_n=5.0)
    t = [k * 1e-3 for k in range(8001)]
    y, ys = 0.0, []
    for tk in t:
        y += (
            CALM_PEAK
            * abs(math.sin(math.pi * (tk % STEP_S) / STEP_S))
            * 1e-3
            * (1 if int(tk // STEP_S) % 2 else -1)
        )
        ys.append(y)
    y0 = ys[round(RELEASE / 1e-3)]
    want = max(abs(v - y0) for tk, v in zip(t, ys, strict=True) if RELEASE <= tk < 4.0)
    sc = Scenario.model_validate(
        {
            "name": "synthetic",
            "duration_s": 8.0,
            "targets": [
                {"t": 0.0, "mode": "velocity", "velocity": [0.0, 0.0]},
                {"t": 4.0, "mode": "velocity", "velocity": [0.05, 0.0]},
            ],
            "fall": {"min_base_height_m": 0.5, "max_tilt_rad": 0.6},
            "expect": {"in_place_drift_m": 0.1, "base_drift_m": 0.1},
        }
    )
    c = evaluate(sc, d, RELEASE)
    assert c["in_place_drift_m"].value == pytest.approx(want, abs=2e-4)
    assert 0.02 < want < 0.1 and c["in_place_drift_m"].ok
    assert not c["base_drift_m"].ok  # the whole run's end point: the walk counts there
    tight = sc.model_copy(
        update={"expect": sc.expect.model_copy(update={"in_place_drift_m": 0.02})}
    )
    assert not evaluate(tight, d, RELEASE)["in_place_drift_m"].ok
