"""The bring-up support release: one default, the planner's first mid-swing TVR decision, for
the plain closed loop (services.analysis.closed_loop) and the distributed stack (Scenario)."""

import numpy as np
import pytest

from wblc_hil.services.config import load_robot
from wblc_hil.services.config.scenario import Scenario, first_decision_time
from wblc_hil.services.planner.state_machine import PlannerInput, WalkingStateMachine

CFG = load_robot("mercury")
FALL = {"min_base_height_m": 0.5, "max_tilt_rad": 0.6}


def test_first_decision_time_is_when_the_planner_picks_its_first_footstep():
    sm = WalkingStateMachine(CFG)
    dt = 1.0 / CFG.wbc.rate_hz
    feet = np.array([[0.0, -0.11, 0.0], [0.0, 0.11, 0.0]])
    com = np.array([0.0, 0.0, 0.9])
    t_decision = None
    for k in range(round(3.0 / dt)):
        t = k * dt
        sm.update(PlannerInput.make(t, (True, True), com, np.zeros(3), feet))
        if sm.footsteps:
            t_decision = t
            break
    t0 = first_decision_time(CFG)
    assert t0 == pytest.approx(2.705)  # lift 2.0 + hold 0.5 + 0.01 + 0.03 + 0.33 / 2
    assert t0 <= t_decision < t0 + dt


def test_scenario_default_release_is_the_first_decision():
    sc = Scenario.model_validate({"name": "s", "duration_s": 5.0, "fall": FALL})
    assert sc.support_release_time(CFG) == first_decision_time(CFG)
    sc = Scenario.model_validate(
        {"name": "s", "duration_s": 5.0, "fall": FALL, "support_release_s": 1.0}
    )
    assert sc.support_release_time(CFG) == 1.0
