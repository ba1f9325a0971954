"""Mercury stepping in place unsupported in the MuJoCo plant (services.analysis.closed_loop), with
the paper's controller: walking state machine + TVR planner on the base point, WBLC, eq. (20),
the board law (eq. 19); the control model differs from the plant by cfg.plant.model_error.

The 15 s run is the CI version of the 60 s bar (no fall, drift < 0.3 m, landing
error p50 < 1 cm); the bounds below are what the 60 s run meets with margin (`python -m
wblc_hil.services.analysis.closed_loop --robot mercury --duration 60`: drift 0.048 m, at most
0.068 m; heading within 0.10 rad; landing error p50 7.1 mm, max 14 mm; no clipped step in 144)."""

import numpy as np
import pytest

from wblc_hil.services.analysis.closed_loop import ClosedLoop, run
from wblc_hil.services.config import load_robot
from wblc_hil.services.config.scenario import Scenario

CFG = load_robot("mercury")
DURATION_S = 15.0


@pytest.fixture(scope="module")
def walk():
    return run(CFG, DURATION_S)


def test_steps_in_place_unsupported_without_falling(walk):
    assert not walk.fell, walk.fall_reason
    assert walk.sim_time_s == pytest.approx(DURATION_S, abs=1e-3)
    # released at the first mid-swing decision (2.705 s), then 2.5 steps per second
    assert walk.steps >= 28
    assert walk.qp_failures == 0
    assert walk.base_drift_max_m < 0.15
    assert walk.heading_drift_max_rad < 0.3  # the stance foot does not creep in yaw
    assert walk.clipped_steps <= 3  # the step width keeps the feet off the lateral limit


def test_lands_where_the_tvr_planner_commanded(walk):
    le = walk.landing_error_m
    assert le["p50"] < 0.009
    assert le["max"] < 0.025
    free = [td for td in walk.touchdowns if not td.supported]
    assert all(td.commanded is not None for td in free)


def test_deterministic():
    a = run(CFG, 3.2)
    b = run(CFG, 3.2)
    assert [td.actual for td in a.touchdowns] == [td.actual for td in b.touchdowns]


def test_support_holds_the_base_through_bring_up():
    loop = ClosedLoop(CFG)
    while loop.plant.time < CFG.planner.phases.lift_s:
        loop.step()
    assert loop.plant.support_enabled
    g = loop.plant.ground_truth()
    height = g.base_pos[2] - g.contact_points[:, 2].mean()
    assert height == pytest.approx(CFG.wbc.body_height, abs=0.01)
    assert np.all(g.contact_forces[:, 2] > 50.0)  # the legs carry the robot


def test_scenario_pushes_and_releases():
    sc = Scenario.model_validate(
        {
            "name": "poke",
            "duration_s": 2.0,
            "support_release_s": 0.5,
            "disturbances": [
                {"kind": "impulse", "t": 1.0, "body": "body", "mass": 0.32, "speed": 9.0,
                 "direction": [0.0, 1.0, 0.0]},
            ],
            "fall": {"min_base_height_m": 0.5, "max_tilt_rad": 0.6},
        }
    )  # fmt: skip
    loop = ClosedLoop(CFG, sc)
    while loop.plant.time < 1.0 + 2 * loop.period:
        loop.step()
    assert not loop.plant.support_enabled
    assert loop.plant.ground_truth().base_lin_vel[1] > 0.05


def test_heading_joints_are_checked_and_held_joints_win():
    """wbc.heading_joints (DRACO's hip yaw, services.wbc.walking): a side or joint the robot
    lacks is refused by name; a joint also held is held, not steered (draco-balance)."""
    from wblc_hil.services.wbc.walking import WalkingController

    with pytest.raises(ValueError, match="unknown sides"):
        WalkingController(load_robot("draco", {"wbc": {"heading_joints": {"middle": "x"}}}))
    with pytest.raises(ValueError, match="no joints"):
        WalkingController(load_robot("draco", {"wbc": {"heading_joints": {"right": "hip"}}}))
    held = {"right_hip_yaw": 0.0, "left_hip_yaw": 0.0}
    ctrl = WalkingController(load_robot("draco", {"wbc": {"held_joints": held}}))
    assert ctrl._steer == {} and ctrl.wblc.joint_task.dim == 2
    steer = WalkingController(load_robot("draco"))
    assert set(steer._steer) == {"right", "left"} and steer.wblc.joint_task.dim == 2
