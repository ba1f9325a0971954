"""Scenario schema: the shipped scenarios load; bad ones fail with the key named."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wblc_hil.services.config import ConfigError, load_robot
from wblc_hil.services.config.scenario import load_scenario


@pytest.mark.parametrize("name", ["stand", "step-in-place"])
def test_shipped_scenarios_load(name):
    sc = load_scenario(name)
    assert sc.name == name and sc.duration_s > 0
    assert sc.target_at(0.0) is not None


def test_duration_override_and_targets_over_time(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text(
        "name: s\nduration_s: 5\nfall: {min_base_height_m: 0.5, max_tilt_rad: 0.6}\n"
        "targets:\n  - {t: 0, mode: velocity, velocity: [0.1, 0]}\n"
        "  - {t: 2, mode: position, position: [1, 0]}\n  - {t: 4, mode: stop}\n"
        "disturbances:\n"
        "  - {kind: impulse, t: 1, body: body, mass: 0.5, speed: 4, direction: [0, 1, 0]}\n"
        "  - {kind: force, t: 3, duration_s: 0.1, body: body, force: [0, 30, 0]}\n"
        "sensors: {mocap: {occlusion_rate: 0.2}}\nterrain: {kind: flat, friction: 0.8}\nseed: 7\n"
    )
    sc = load_scenario(p, duration_s=4.5)
    assert sc.duration_s == 4.5
    assert sc.target_at(1.9).mode == "velocity" and sc.target_at(2.0).mode == "position"
    assert sc.target_at(10).mode == "stop"
    assert [d.kind for d in sc.disturbances] == ["impulse", "force"]
    cfg = load_robot("mercury", overrides=sc.robot_overrides())
    assert cfg.seed == 7 and cfg.sensors.mocap.occlusion_rate == 0.2
    assert cfg.plant.terrain.friction == 0.8


@pytest.mark.parametrize(
    "body, needle",
    [
        ("targets: [{t: 0, mode: velocity}]", "needs 'velocity'"),
        ("targets: [{t: 2, mode: stop}, {t: 1, mode: stop}]", "sorted"),
        (
            "disturbances: [{kind: impulse, t: 1, body: b, mass: 1, speed: 1, "
            "direction: [0, 0, 0]}]",
            "nonzero",
        ),
        (
            "disturbances: [{kind: force, t: 99, duration_s: 1, body: b, force: [1, 0, 0]}]",
            "after the end",
        ),
        ("bogus: 1", "unknown key"),
    ],
)
def test_bad_scenarios(tmp_path, body, needle):
    p = tmp_path / "bad.yaml"
    p.write_text(
        f"name: bad\nduration_s: 5\nfall: {{min_base_height_m: 0.5, max_tilt_rad: 0.6}}\n{body}\n"
    )
    with pytest.raises(ConfigError, match=needle):
        load_scenario(p)


def test_unknown_scenario_name():
    with pytest.raises(ConfigError, match="unknown scenario"):
        load_scenario("no-such-scenario")


# --- disturbance bodies and points against the robot ------------------------------------------

HEAD = "name: {name}\nduration_s: 5\nfall: {{min_base_height_m: 0.5, max_tilt_rad: 0.6}}\n"


def _disturbed(tmp_path, body: str, point=(0.0, 0.13, 0.22), name: str = "hit") -> Path:
    """A scenario with a push on `body` at 1 s and a ball on `body` at `point` at 2 s."""
    p = tmp_path / f"{name}.yaml"
    p.write_text(
        HEAD.format(name=name)
        + "disturbances:\n"
        + f"  - {{kind: force, t: 1, duration_s: 0.1, body: {body}, force: [1, 0, 0]}}\n"
        + f"  - {{kind: impulse, t: 2, body: {body}, point: {list(point)}, mass: 0.32, "
        + "speed: 9, direction: [0, -1, 0]}\n"
    )
    return p


@pytest.mark.parametrize("robot", ["mercury", "draco"])
def test_the_validators_bodies_are_the_plants(robot):
    """One list (services.robot.description.robot_bodies) for the validator and the plant: the
    plant MJCF's bodies are exactly these, the world and one motor rotor per actuated joint."""
    from wblc_hil.firmware_sim.plant import Plant
    from wblc_hil.services.robot.description import robot_bodies

    cfg = load_robot(robot)
    plant = Plant(cfg)
    m = plant.model
    names = {m.body(i).name for i in range(m.nbody)}
    rotors = {n for n in names if n.endswith("_rotor")}
    assert len(rotors) == len(cfg.joint_names)
    assert set(robot_bodies(cfg)) == names - {"world"} - rotors == set(plant.bodies)
    assert next(iter(robot_bodies(cfg))) == cfg.body.base.name
    with pytest.raises(KeyError, match=r"plant has no body 'nope' \(bodies: "):
        plant.apply_impulse("nope", np.array([1.0, 0.0, 0.0]))


def test_a_disturbance_on_a_body_the_robot_lacks_is_refused_at_load(tmp_path):
    sc = load_scenario(_disturbed(tmp_path, "torso"))
    with pytest.raises(ConfigError) as e:
        sc.check_robot("mercury")
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith("scenario hit: disturbances[0].body: robot mercury has no body 'torso'")
    assert "(its bodies: body, right_abduct, right_thigh, right_shank, right_foot, " in msg
    # DRACO's base is `torso`: the same scenario is fine there, and Mercury's `body` is not
    sc.check_robot("draco")
    with pytest.raises(ConfigError, match=r"robot draco has no body 'body' \(its bodies: torso, "):
        load_scenario(_disturbed(tmp_path, "body", name="copied")).check_robot("draco")
    load_scenario(_disturbed(tmp_path, "body", name="copied")).check_robot("mercury")
    for name in ("ball-impact", "push"):  # the shipped ones hold
        load_scenario(name).check_robot("mercury")


@pytest.mark.parametrize(
    "body, point, ok",
    [
        ("body", (0.0, 0.13, 0.22), True),  # the side of Mercury's body box (paper Fig. 10)
        ("body", (0.0, 0.17, 0.22), True),  # 4 cm off the box: padding
        ("body", (0.0, 0.19, 0.22), False),  # 6 cm off
        ("body", (0.0, 0.0, 2.0), False),  # a typo: 1.6 m above the box
        ("left_shank", (0.0, 0.0, -0.2), True),  # on the shank capsule
        ("left_abduct", (0.0, 0.0, -0.02), True),  # no geometry: on its bone to the hip joint
        ("left_abduct", (0.3, 0.0, 0.0), False),
    ],
)
def test_a_disturbance_point_must_be_on_or_near_its_body(tmp_path, body, point, ok):
    sc = load_scenario(_disturbed(tmp_path, body, point))
    if ok:
        sc.check_robot("mercury")
        return
    with pytest.raises(ConfigError) as e:
        sc.check_robot("mercury")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("scenario hit: disturbances[1].point ")
    assert f"from body '{body}' of robot mercury (at most 0.05 m" in msg


def test_a_force_window_must_close_before_the_end(tmp_path):
    p = tmp_path / "late.yaml"
    p.write_text(
        HEAD.format(name="late")
        + "disturbances: [{kind: force, t: 4.8, duration_s: 0.5, body: body, force: [1, 0, 0]}]\n"
    )
    with pytest.raises(ConfigError, match=r"closes at 5\.3 s, not before the end"):
        load_scenario(p)


def _up(tmp_path, scenario: Path, *extra: str) -> subprocess.CompletedProcess:
    log = tmp_path / "run.mcap"
    return subprocess.run(
        [sys.executable, "-m", "wblc_hil.services.cli", "up", "--robot", "mercury",
         "--scenario", str(scenario), "--log", str(log), "--summary", str(tmp_path / "s.json"),
         *extra],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip


@pytest.mark.parametrize("single", [True, False], ids=["single-process", "multi-process"])
def test_up_refuses_a_bad_body_before_starting_anything(tmp_path, single):
    """`wblc-hil up` checks the bodies with the scenario, before any process (or, in one
    process, any service) starts: exit 2, one line naming the scenario, the key and the
    robot's bodies; no log, no per-service log dir, no summary, no child."""
    sc = _disturbed(tmp_path, "torso")
    p = _up(tmp_path, sc, *(["--single-process"] if single else []))
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 2 and lines[0] == "wblc-hil: config error:", p.stderr
    assert lines[1].startswith("scenario hit: disturbances[0].body: robot mercury has no body")
    assert "(its bodies: body, right_abduct" in lines[1]
    assert not (tmp_path / "run.mcap").exists() and not (tmp_path / "run.mcap.d").exists()
    assert not (tmp_path / "s.json").exists()
    assert "started" not in p.stderr  # the launcher's line for each child it spawns (no --quiet)


def test_the_plant_alone_refuses_a_bad_body_at_setup(tmp_path):
    """`wblc-hil run plant` (the robot process started on its own, as on another host): the
    plant checks the scenario's bodies against the robot it builds, in its setup, so a bad one
    stops it before its first tick (exit EXIT_SETUP_FAILED) instead of failing that tick."""
    from tests.services.runtime.test_transport import free_port_deployment
    from wblc_hil.services.runtime.service import EXIT_SETUP_FAILED

    p = subprocess.run(
        [sys.executable, "-m", "wblc_hil.services.cli", "run", "plant", "--robot", "mercury",
         "--scenario", str(_disturbed(tmp_path, "torso")), "--log", str(tmp_path / "p.mcap"),
         "--deployment", str(free_port_deployment(tmp_path, security=False))],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert p.returncode == EXIT_SETUP_FAILED, p.stderr[-2000:]
    assert "plant: setup failed: scenario hit: disturbances[0].body: robot mercury has no body" in (
        p.stderr
    )


def _targets_file(tmp_path, targets: str):
    p = tmp_path / "turn.yaml"
    p.write_text(
        "name: turn\nduration_s: 30\nfall: {min_base_height_m: 0.5, max_tilt_rad: 0.6}\n"
        f"targets: {targets}\n"
    )
    return p


def test_yaw_rate_targets_turn_the_heading_frame(tmp_path):
    """A yaw rate turns the heading; the next target continues from where it got to, and its
    velocity is in that turned frame (issue 14: forward after a 90-degree turn is world +y)."""
    from wblc_hil.services.planner.service import planned_heading, walking_target

    sc = load_scenario(
        _targets_file(
            tmp_path,
            "[{t: 0, mode: velocity, velocity: [0, 0], yaw_rate: 0.15707963267948966},"
            " {t: 10, mode: velocity, velocity: [0.1, 0.0]}]",
        )
    )
    assert sc.targets[0].yaw_rate == pytest.approx(np.pi / 20) and sc.targets[1].yaw_rate is None
    turn = walking_target(sc.targets[0], 0.0, np.zeros(2))
    assert turn.heading_at(10.0) == pytest.approx(np.pi / 2)
    walk = walking_target(sc.targets[1], 10.0, np.array([0.2, 0.3]), planned_heading(turn, 10.0))
    assert walk.yaw_rate == 0.0 and walk.heading == pytest.approx(np.pi / 2)
    np.testing.assert_allclose(walk.at(20.0), [0.2, 1.3], atol=1e-12)
    # no yaw rate anywhere: the heading frame is the world frame
    straight = walking_target(sc.targets[1], 10.0, np.zeros(2), planned_heading(None, 10.0))
    assert not straight.turns


@pytest.mark.parametrize(
    "target, needle",
    [
        ("{t: 0, mode: position, position: [1, 0], yaw_rate: 0.1}", "for mode velocity only"),
        ("{t: 0, mode: stop, yaw_rate: 0.1}", "for mode velocity only"),
        ("{t: 0, mode: velocity, velocity: [0, 0], yaw_rate: 90}", "radians per second"),
        ("{t: 0, mode: velocity, velocity: [0, 0], yaw_rate: .nan}", "finite number"),
        ("{t: 0, mode: velocity, velocity: [0, 0], yaw_rate: fast}", "valid number"),
        ("{t: 0, mode: velocity, velocity: [.inf, 0]}", "finite"),
    ],
)
def test_bad_yaw_rate_targets_are_refused_with_a_clear_error(tmp_path, target, needle):
    with pytest.raises(ConfigError, match=needle):
        load_scenario(_targets_file(tmp_path, f"[{target}]"))
