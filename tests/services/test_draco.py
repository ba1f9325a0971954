"""DRACO (configs/robots/draco.yaml) in the plain closed loop (services.analysis.closed_loop).

Paper section 7.3, Fig. 13: DRACO steps in place unsupported with Mercury's WBLC and TVR,
hip yaw held by a WBLC joint task, soft ankles (scenario draco-balance). A short run: the
robot is released at the first TVR decision (~2.7 s) and must keep stepping.
"""

import numpy as np
import pytest

from wblc_hil.services.analysis import closed_loop
from wblc_hil.services.config import load_robot
from wblc_hil.services.config.scenario import Scenario, load_scenario
from wblc_hil.services.planner.tvr import closed_loop_eigenvalues

SIM_S = 8.0


@pytest.fixture(scope="module")
def balance():
    sc = load_scenario("draco-balance", SIM_S)
    cfg = load_robot("draco", sc.robot_overrides())
    return closed_loop.run(cfg, SIM_S, sc)


def test_draco_balance_scenario_config():
    sc = load_scenario("draco-balance", SIM_S)
    cfg = load_robot("draco", sc.robot_overrides())
    assert cfg.wbc.body_yaw is False
    assert dict(cfg.wbc.held_joints) == {"right_hip_yaw": 0.0, "left_hip_yaw": 0.0}
    # the paper's planner values (section 7.3)
    assert tuple(cfg.planner.t_prime) == (0.21, 0.2)
    assert tuple(cfg.planner.kappa) == (0.08, 0.13)
    # ... with a step period at which both axes' TVR modes decay (eq. 27)
    w = np.sqrt(cfg.planner.gravity / cfg.planner.height)
    T = cfg.planner.step_time_s
    for axis in (0, 1):
        eig = closed_loop_eigenvalues(w, T, cfg.planner.t_prime[axis], cfg.planner.kappa[axis])
        assert eig.max() < 0.95


def test_draco_swing_config():
    """The swing shaped for DRACO's heavy legs (configs/robots/draco.yaml planner.swing, wbc):
    aimed at the lift-off TVR point, low and slow, tilt-compensated foot velocity."""
    sc = load_scenario("draco-balance", SIM_S)
    cfg = load_robot("draco", sc.robot_overrides())
    assert cfg.planner.swing.default_target == "tvr"
    assert cfg.wbc.swing_tilt_velocity == 0.25
    # Mercury keeps the paper's swing
    merc = load_robot("mercury")
    assert merc.planner.swing.default_target == "base"
    assert merc.wbc.swing_tilt_velocity == 0.0


def test_draco_steps_in_place_without_falling(balance):
    res = balance
    assert not res.fell, res.fall_reason
    assert res.sim_time_s == pytest.approx(SIM_S, abs=2e-3)
    # released at ~2.7 s, a step every ~0.36 s: ~15 free steps in 8 s
    assert res.steps >= 14
    # lands where TVR asked (8 s, seed 0: p50 1.7 cm, max 3.7 cm; before the swing changes of
    # draco.yaml p50 5.9 cm, max 12.8 cm)
    assert res.landing_error_m["p50"] < 0.02
    assert res.landing_error_m["max"] < 0.06
    assert res.heading_drift_max_rad < 0.1  # 0.02 rad
    assert res.base_drift_max_m < 0.15  # 0.10 m
    assert res.qp_failures == 0


def test_draco_swings_end_on_the_contact_switch(balance):
    """The switch sphere sits where the front capsule touches the floor (both segment ends);
    at the capsule axis it never fired and no swing ended on contact."""
    res = balance
    early = [td for td in res.touchdowns if td.early]
    assert early, "no swing ever ended on its contact switch"


TURN_S = 8.0
TURN_RATE = 0.3  # rad/s from 3 s to 6 s: 0.9 rad


@pytest.fixture(scope="module")
def turn():
    """DRACO turns in place (issue 14): released at ~2.7 s, a yaw-rate target from 3 s to 6 s,
    then the heading held; the hip yaw joints turn the body and the feet (wbc.heading_joints)."""
    sc = Scenario.model_validate(
        {
            "name": "draco-turn-short",
            "robot_name": "draco",
            "duration_s": TURN_S,
            "targets": [
                {"t": 0.0, "mode": "velocity", "velocity": [0.0, 0.0]},
                {"t": 3.0, "mode": "velocity", "velocity": [0.0, 0.0], "yaw_rate": TURN_RATE},
                {"t": 6.0, "mode": "velocity", "velocity": [0.0, 0.0]},
            ],
            "fall": {"min_base_height_m": 0.6, "max_tilt_rad": 0.6},
        }
    )
    cfg = load_robot("draco", sc.robot_overrides())
    return closed_loop.run(cfg, TURN_S, sc, trace=True)


def test_draco_walking_config():
    cfg = load_robot("draco")
    assert dict(cfg.wbc.heading_joints) == {"right": "right_hip_yaw", "left": "left_hip_yaw"}
    assert cfg.wbc.w_qdd_base == 10.0 and cfg.wbc.w_qdd == 100.0
    assert load_robot("mercury").wbc.w_qdd_base is None  # Mercury keeps the uniform W_qdd


def test_draco_turns_in_place_to_the_planned_heading(turn):
    res = turn
    assert not res.fell, res.fall_reason
    yaw = np.array(res.trace["rpy"])[:, 2]
    t = np.array(res.trace["t"])
    # 8 s, seed 0: final heading 0.895 rad (0.005 off), at most 0.033 rad off the plan, 15
    # steps, landing p50 0.88 cm / max 1.7 cm, drift at most 0.14 m (2026-12-18); 0.2015 m
    # on the install of 2026-12-25, the code of 2026-12-18 alike (landing p50 0.81 cm)
    assert yaw[-1] == pytest.approx(3.0 * TURN_RATE, abs=0.05)
    assert abs(res.heading_error_final_rad) < 0.05
    assert res.heading_error_max_rad < 0.1
    # it turned while stepping: half-way through the turn the heading is half-way
    assert yaw[np.searchsorted(t, 4.5)] == pytest.approx(1.5 * TURN_RATE, abs=0.1)
    assert res.steps >= 14
    assert res.landing_error_m["p50"] < 0.015
    assert res.base_drift_max_m < 0.25
