"""`wblc-hil experiment` (services.analysis.experiments): the two closed-loop options really change
what the controller and the boards do, the metrics are right on signals with a known answer, and
a short run writes the JSON and the figure.

The closed-loop tests shorten the bring-up (lift 0.3 s, hold 0.1 s: first swing at 0.44 s,
release at 0.605 s) so that a few seconds of sim cover the walking phases."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wblc_hil.bridge.gateway import motor_setpoint
from wblc_hil.services import cli
from wblc_hil.services.analysis.closed_loop import ClosedLoop
from wblc_hil.services.analysis.experiments import (
    EXPERIMENTS,
    Switch,
    contact_switches,
    execute,
    planned_contact,
    rms_max,
    smoothness_metrics,
    switch_windows,
    torque_jerk,
    tracking_metrics,
)
from wblc_hil.services.config import deep_merge, load_robot
from wblc_hil.services.config.scenario import load_scenario
from wblc_hil.services.wbc.walking import WalkingController

FAST = {"planner": {"phases": {"lift_s": 0.3, "initial_hold_s": 0.1}}}
SCENARIO = load_scenario("step-in-place", 3.0)
CFG = load_robot("mercury", deep_merge(SCENARIO.robot_overrides(), FAST))
JOINTS = list(CFG.joint_names)
SIDES = list(CFG.sides)


def _dyn(loop: ClosedLoop):
    return loop.controller.wblc.dyn


# --- the options ----------------------------------------------------------------------------
def test_contact_model_reaches_dynwbc():
    assert WalkingController(CFG, contact_model="hard").wblc.dyn.contact_model == "hard"
    assert _dyn(ClosedLoop(CFG, SCENARIO)).contact_model == "soft"  # the paper's default


def test_hard_contact_pins_the_supporting_feet_in_the_closed_loop():
    """Hard: xdd_c = 0 equality rows for the feet in contact (both in the lift, the stance
    foot alone in the swing), and the solution meets them; soft: no such rows."""
    hard = ClosedLoop(CFG, SCENARIO, contact_model="hard")
    soft = ClosedLoop(CFG, SCENARIO, contact_model="soft")
    for loop in (hard, soft):
        loop.step()
    assert _dyn(hard).full_problem().n_eq == 12 + 6  # eq. (14), (15) and 2 x 3 pinned rows
    assert _dyn(soft).full_problem().n_eq == 12
    np.testing.assert_allclose(hard.controller.last.dyn.xdd_c, 0.0, atol=1e-7)
    assert np.abs(soft.controller.last.dyn.xdd_c).max() > 1e-6  # soft contacts give a little
    while hard._plan.phase.value != "swing":
        hard.step()
        assert hard.plant.time < 0.6, "no swing phase by 0.6 s"
    hard.step()  # the plan above was this tick's; one more tick inside the swing
    assert hard._plan.phase.value == "swing"
    stance = SIDES.index(hard._plan.stance_side)
    xdd_c = hard.controller.last.dyn.xdd_c.reshape(2, 3)
    assert _dyn(hard).full_problem().n_eq == 12 + 3
    np.testing.assert_allclose(xdd_c[stance], 0.0, atol=1e-7)
    assert np.abs(xdd_c[1 - stance]).max() > 1e-3  # the swing foot is free


@pytest.mark.parametrize("compensate", [True, False])
def test_spring_compensation_option_sets_the_motor_command(compensate):
    """On: the boards get eq. (20)'s q_des + tau_ff / k_s; off: q_des itself. Checked in the
    trace and in what the plant's motor law (eq. 19) was actually given."""
    loop = ClosedLoop(CFG, SCENARIO, spring_compensation=compensate)
    loop.trace = {}
    for _ in range(5):
        loop.step()
    tr = loop.trace
    q_des, tau, q_m = (np.asarray(tr[k][-1]) for k in ("q_des", "tau_ff", "q_motor_cmd"))
    expected = motor_setpoint(q_des, tau, loop.k_s) if compensate else q_des
    np.testing.assert_array_equal(q_m, expected)
    np.testing.assert_array_equal(loop.motor_cmd, expected)
    # the plant's ctrl is kp q_m^d + kd qd_des + tau_ff (firmware_sim.plant.set_motor_command)
    out = loop.controller.last
    ctrl = loop.plant.data.ctrl[loop.plant._act]
    np.testing.assert_allclose((ctrl - loop.kd * out.qd_des - tau) / loop.kp, expected, atol=1e-9)
    knee = JOINTS.index("right_knee")
    assert abs(tau[knee]) > 5.0  # the knee carries the body: the term is not negligible
    assert (abs(q_m[knee] - q_des[knee]) > 1e-3) == compensate


# --- metrics on synthetic signals -----------------------------------------------------------
def test_torque_jerk_of_ramp_and_sine():
    dt = 1.0 / 1500.0
    t = np.arange(1500) * dt
    ramp = np.c_[3.0 * t - 1.0, -40.0 * t]
    tm, j = torque_jerk(t, ramp)
    np.testing.assert_allclose(tm, t[:-1] + dt / 2)
    np.testing.assert_allclose(j, np.tile([3.0, -40.0], (len(tm), 1)), rtol=1e-9)
    w = 2 * np.pi * 2.0  # 2 Hz, two full periods: RMS of w cos is w / sqrt(2), max w
    t = np.arange(1501) * dt
    tm, j = torque_jerk(t, np.sin(w * t)[:, None])
    np.testing.assert_allclose(j[:, 0], w * np.cos(w * tm), atol=1e-4 * w)
    rms, mx = rms_max(j, np.ones(len(tm), dtype=bool))
    assert rms[0] == pytest.approx(w / np.sqrt(2), rel=1e-4)
    assert mx[0] == pytest.approx(w, rel=1e-4)
    with pytest.raises(ValueError):
        torque_jerk(np.array([0.0, 0.1, 0.1]), np.zeros((3, 1)))


def test_switches_and_windows_from_a_contact_sequence():
    phase = ["double_stance", "liftoff_transition", "swing", "swing", "touchdown_transition"]
    side = [None, "left", "left", "left", "left"]
    np.testing.assert_array_equal(
        planned_contact(phase, side, SIDES), [[1, 1], [1, 1], [1, 0], [1, 0], [1, 1]]
    )
    t = np.arange(1001) * 1e-3
    c = np.ones((len(t), 2), dtype=bool)
    c[(t >= 0.3) & (t < 0.6), 0] = False  # right swings 0.3-0.6 s
    c[(t >= 0.7) & (t < 0.9), 1] = False  # left swings 0.7-0.9 s
    sw = contact_switches(t, c)
    assert [(s.side, s.kind) for s in sw] == [
        (0, "liftoff"),
        (0, "touchdown"),
        (1, "liftoff"),
        (1, "touchdown"),
    ]
    np.testing.assert_allclose([s.time for s in sw], [0.3, 0.6, 0.7, 0.9], atol=1e-12)
    win = switch_windows(np.array([0.26, 0.36, 0.5, 0.64, 0.66, 0.95, 0.951]), sw, 0.05)
    np.testing.assert_array_equal(win["liftoff"], [1, 0, 0, 0, 1, 0, 0])  # 0.66: nearer 0.7
    np.testing.assert_array_equal(win["touchdown"], [0, 0, 0, 1, 0, 1, 0])
    np.testing.assert_array_equal(win["away"], [0, 1, 1, 0, 0, 0, 1])
    assert switch_windows(np.array([0.1, 0.2]), [], 0.05)["away"].all()


def _synthetic_trace(n: int = 600, dt: float = 1e-3) -> dict:
    """Stepping trace: right swing 0.2-0.4 s; tau_ff a ramp with a jump at the touchdown."""
    t = np.arange(n) * dt
    swing = (t >= 0.2) & (t < 0.4)
    tau = np.zeros((n, len(JOINTS)))
    tau[:, 2] = 10.0 * t + np.where(t >= 0.4, 2.0, 0.0)  # right knee: 10 N m/s, 2 N m step
    q = np.zeros((n, len(JOINTS)))
    q_des = q + np.where(swing, 0.0, 0.01)[:, None]  # 10 mrad error in stance only
    return {
        "t": t.tolist(),
        "phase": np.where(swing, "swing", "double_stance").tolist(),
        "swing_side": np.where(swing, "right", None).tolist(),
        "tau_ff": tau.tolist(),
        "q": q.tolist(),
        "q_des": q_des.tolist(),
        "q_motor": (q + 0.02).tolist(),
        "q_motor_cmd": q_des.tolist(),
    }


def test_smoothness_and_tracking_metrics_on_a_synthetic_trace():
    tr = _synthetic_trace()
    m = smoothness_metrics(tr, JOINTS, SIDES, t_from=0.1, half_width=0.05)
    assert m["switches"] == {"liftoff": 1, "touchdown": 1}
    knee = "right_knee"
    assert m["touchdown"]["max"][knee] == pytest.approx(10.0 + 2.0 / 1e-3)  # the step's rate
    assert m["away"]["max"][knee] == pytest.approx(10.0)
    assert m["liftoff"]["max"][knee] == pytest.approx(10.0)
    assert m["away"]["max"]["left_knee"] == 0.0
    assert m["switch"]["samples"] + m["away"]["samples"] == 600 - 100 - 1
    e = tracking_metrics(tr, JOINTS, SIDES, t_from=0.1)
    assert e["max"][knee] == pytest.approx(0.01)
    assert e["stance_rms"][knee] == pytest.approx(0.01)  # right stance: 0.1-0.2, 0.4-0.6 s
    assert e["rms"][knee] == pytest.approx(0.01 * np.sqrt(300 / 500))
    assert e["spring_deflection_rms"][knee] == pytest.approx(0.02)
    assert e["motor_offset_cmd_rms"][knee] == 0.0


def test_switch_dataclass_order_is_time_then_side():
    t = np.arange(4) * 0.1
    c = np.array([[1, 1], [0, 0], [0, 0], [1, 1]], dtype=bool)
    assert contact_switches(t, c) == [
        Switch(0.1, 0, "liftoff"),
        Switch(0.1, 1, "liftoff"),
        Switch(t[3], 0, "touchdown"),
        Switch(t[3], 1, "touchdown"),
    ]


# --- end to end -----------------------------------------------------------------------------
def test_registered_in_the_cli():
    assert cli.COMMANDS["experiment"][0] == "wblc_hil.services.analysis.experiments"
    assert set(EXPERIMENTS) == {"contact-smoothness", "spring-compensation"}


@pytest.mark.parametrize(
    ("name", "variants", "duration"),
    [("contact-smoothness", ("soft", "hard"), 1.6), ("spring-compensation", ("on", "off"), 1.1)],
)
def test_short_experiment_writes_json_and_figure(tmp_path, name, variants, duration):
    out = tmp_path / f"{name}.json"
    path = execute(name, duration_s=duration, seed=0, out=str(out), overrides=FAST)
    assert path == out
    r = json.loads(out.read_text())
    c = r["config"]
    assert (c["scenario"], c["duration_s"], c["seed"], c["robot"]) == (
        "step-in-place",
        duration,
        0,
        "mercury",
    )
    assert c["support_release_s"] == pytest.approx(0.605)
    assert set(r["runs"]) == set(variants) == set(r["metrics"])
    for v in variants:
        run = r["runs"][v]
        assert run["fell"] is False and run["qp_failures"] == 0
        assert run["sim_time_s"] == pytest.approx(duration, abs=1e-3)
        assert r["metrics"][v]["measured_s"][0] >= c["support_release_s"]
    if name == "contact-smoothness":
        for v in variants:
            m = r["metrics"][v]
            assert m["switches"]["touchdown"] >= 1 and m["switches"]["liftoff"] >= 1
            assert set(m["switch"]["rms"]) == set(JOINTS)
            assert m["switch"]["rms_all"] > 0 and m["away"]["rms_all"] > 0
        assert r["verdict"].startswith("soft")
        assert r["ratios_soft_over_hard"]["switch"]["rms_all"] > 0
    else:
        for v in variants:
            assert set(r["metrics"][v]["rms"]) == set(JOINTS)
        assert r["metrics"]["off"]["motor_offset_cmd_rms"]["right_knee"] == 0.0
        assert r["metrics"]["on"]["motor_offset_cmd_rms"]["right_knee"] > 1e-3
        assert r["verdict"].startswith("compensation")
    png = tmp_path / f"{name}.png"
    assert r["figure"] == str(png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
