"""What the disturbance check scores: the impulse the plant measures a disturbance delivered
(firmware_sim.plant.delivered_impulse), against an independent measure where physics gives one,
and through the whole stack into the summary."""

from __future__ import annotations

import json
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from wblc_hil.firmware_sim.plant import ForceWindow, Plant, delivered_impulse
from wblc_hil.services.config import load_robot


def _momentum(plant: Plant) -> np.ndarray:
    """Total linear momentum from MuJoCo's subtree velocities (independent of M)."""
    mujoco.mj_forward(plant.model, plant.data)
    mujoco.mj_subtreeVel(plant.model, plant.data)
    b = plant.base_body
    return plant.model.body_subtreemass[b] * plant.data.subtree_linvel[b].copy()


def _step_counting(plant: Plant, window: ForceWindow, seconds: float) -> int:
    """Step the plant; return how many steps began inside the window (counted here)."""
    n = 0
    for _ in range(round(seconds / plant.dt)):
        n += window.start <= plant.time < window.start + window.duration
        plant.step()
    return n


@pytest.mark.parametrize("robot", ["mercury", "draco"])
def test_impulse_and_push_in_free_flight_match_the_momentum(robot):
    """Zero gravity, far above the floor, motors off: the momentum changes only by what we
    apply, so MuJoCo's subtree momentum is an independent measure."""
    cfg = load_robot(robot)
    plant = Plant(cfg)
    plant.reset(clearance=5.0)
    plant.model.opt.gravity[:] = 0.0
    plant.set_motor_torque(np.zeros(len(plant.joint_names)))
    w = ForceWindow(cfg.body.base.name, np.array([20.0, -10.0, 5.0]), plant.time + 0.01, 0.1)
    plant.add_force(w)
    p0 = _momentum(plant)
    n = _step_counting(plant, w, 0.3)
    assert abs(n - 0.1 / plant.dt) <= 1
    np.testing.assert_allclose(w.delivered, w.force * n * plant.dt, rtol=1e-9)
    # MuJoCo's own momentum, from the configuration after the steps: equal to discretisation
    np.testing.assert_allclose(_momentum(plant) - p0, w.delivered, rtol=1e-3, atol=1e-4)
    p1 = _momentum(plant)
    got = plant.apply_impulse(cfg.body.base.name, np.array([0.3, 2.88, -0.1]), np.ones(3) * 0.1)
    np.testing.assert_allclose(got, [0.3, 2.88, -0.1], atol=1e-9)
    np.testing.assert_allclose(_momentum(plant) - p1, got, atol=1e-9)


def test_push_on_a_supported_robot_standing_on_the_floor():
    """Gravity, both feet on the floor, the bring-up support holding the base: the robot's
    momentum barely changes (floor and support take the push), yet the measure gives exactly
    the push's force times the steps it acted in, the contact, gravity and support impulses
    taken out."""
    cfg = load_robot("mercury")
    plant = Plant(cfg)
    plant.set_support(True)
    z = np.zeros(len(plant.joint_names))
    plant.set_motor_command(plant.motor_position(), z, z + 200.0, z + 5.0, z)
    for _ in range(600):
        plant.step()
    w1 = ForceWindow("body", np.array([15.0, 0.0, 0.0]), plant.time + 0.01, 0.2, np.ones(3) * 0.2)
    w2 = ForceWindow("left_thigh", np.array([0.0, -8.0, 3.0]), plant.time + 0.1, 0.05)
    plant.add_force(w1)
    plant.add_force(w2)  # overlapping windows: each gets its share
    p0 = _momentum(plant)
    n1 = _step_counting(plant, w1, 0.4)
    n2 = round(0.05 / plant.dt)
    np.testing.assert_allclose(w1.delivered, w1.force * n1 * plant.dt, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(w2.delivered, w2.force * plant.dt * n2, rtol=2 / n2, atol=1e-9)
    assert np.linalg.norm(_momentum(plant) - p0) < 0.2 * np.linalg.norm(w1.delivered)


def test_the_measure_refuses_an_integrator_it_is_not_exact_for():
    cfg = load_robot("mercury", {"plant": {"integrator": "RK4"}})
    plant = Plant(cfg)
    d = plant.data
    with pytest.raises(ValueError, match="needs Euler or implicitfast, not mjINT_RK4"):
        delivered_impulse(plant.model, d, d.qvel.copy(), plant.dt, plant._root_v)
    w = ForceWindow("body", np.array([1.0, 0.0, 0.0]), 0.0, 0.01)
    plant.add_force(w)
    plant.step(30)
    assert np.isnan(w.delivered).all()  # not measured: the check fails it, saying so
    got = plant.apply_impulse("body", np.array([0.0, 1.0, 0.0]))  # a jump: any integrator
    np.testing.assert_allclose(got, [0.0, 1.0, 0.0], atol=1e-9)


def test_the_stack_reports_each_disturbance_as_applied(tmp_path):
    """The whole single-process stack, 1.2 s under the bring-up support: a ball at 0.3 s and
    a push over [0.5, 0.7) s; the summary lists both with the impulse the plant delivered."""
    sc = tmp_path / "hits.yaml"
    sc.write_text(
        "name: hits\nduration_s: 1.2\nfall: {min_base_height_m: 0.5, max_tilt_rad: 0.6}\n"
        "disturbances:\n"
        "  - {kind: impulse, t: 0.3, body: body, point: [0, 0.13, 0.22], mass: 0.32, "
        "speed: 9, direction: [0, -1, 0]}\n"
        "  - {kind: force, t: 0.5, duration_s: 0.2, body: left_shank, point: [0, 0, -0.2], "
        "force: [0, 10, 0]}\n"
    )
    out = tmp_path / "s.json"
    p = subprocess.run(
        [sys.executable, "-m", "wblc_hil.services.cli", "up", "--single-process", "--robot",
         "mercury", "--scenario", str(sc), "--log", str(tmp_path / "run.mcap"), "--summary",
         str(out), "--quiet"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    s = json.loads(out.read_text())
    ball, push = s["disturbances"]
    assert ball["body"] == "body" and ball["applied_t"] == pytest.approx(0.3, abs=1e-3)
    np.testing.assert_allclose(ball["delivered_impulse_Ns"], [0.0, -2.88, 0.0], atol=1e-9)
    assert push["body"] == "left_shank" and push["applied_t"] == pytest.approx(0.5, abs=1e-3)
    np.testing.assert_allclose(push["delivered_impulse_Ns"], [0.0, 2.0, 0.0], atol=10 / 1500)
    assert s["checks"]["disturbances"]["ok"] and s["checks"]["plant_errors"]["ok"]
    assert s["checks_ok"], s["checks"]
