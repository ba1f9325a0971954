"""Scenario schema: the shipped scenarios load; bad ones fail with the key named."""

from __future__ import annotations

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
