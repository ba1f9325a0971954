"""Config validation: each class of bad value gives its own specific error naming the
file, the key and the rule."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from services.config import ROBOTS_DIR, ConfigError, load_robot


def _write(tmp_path: Path, mutate) -> Path:
    data = yaml.safe_load((ROBOTS_DIR / "mercury.yaml").read_text())
    mutate(data)
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def _err(tmp_path: Path, mutate) -> str:
    p = _write(tmp_path, mutate)
    with pytest.raises(ConfigError) as e:
        load_robot(p)
    assert str(p) in str(e.value)
    return str(e.value)


def test_shipped_configs_load() -> None:
    for p in ROBOTS_DIR.glob("*.yaml"):
        assert load_robot(p.stem).name == p.stem


def test_unknown_key(tmp_path: Path) -> None:
    msg = _err(tmp_path, lambda d: d["wbc"].__setitem__("kp_bdy", 1.0))
    assert "wbc.kp_bdy: unknown key" in msg


def test_wrong_type(tmp_path: Path) -> None:
    msg = _err(tmp_path, lambda d: d["wbc"].__setitem__("rate_hz", "fast"))
    assert "wbc.rate_hz" in msg and "valid number" in msg


def test_negative_mass(tmp_path: Path) -> None:
    msg = _err(tmp_path, lambda d: d["body"]["base"]["inertial"].__setitem__("mass", -9.0))
    assert "body.base.inertial.mass" in msg and "greater than 0" in msg


def test_nonpositive_spring(tmp_path: Path) -> None:
    msg = _err(
        tmp_path, lambda d: d["body"]["actuators"]["knee"].__setitem__("spring_stiffness", 0)
    )
    assert "body.actuators.knee.spring_stiffness" in msg and "greater than 0" in msg


def test_inverted_limits(tmp_path: Path) -> None:
    def inv(d):
        d["body"]["leg"]["links"][2]["joint"]["range"] = [2.0, 0.0]

    msg = _err(tmp_path, inv)
    assert "body.leg.links.2.joint.range" in msg and "inverted" in msg


def test_inverted_torque_limits(tmp_path: Path) -> None:
    msg = _err(
        tmp_path, lambda d: d["body"]["actuators"]["hip"].__setitem__("torque_limit", [100, -100])
    )
    assert "body.actuators.hip.torque_limit" in msg and "inverted" in msg


def test_timestep_must_divide_control_period(tmp_path: Path) -> None:
    msg = _err(tmp_path, lambda d: d["plant"].__setitem__("timestep_s", 0.0004))
    assert "does not divide the control period" in msg


def test_contact_time_constant_vs_timestep(tmp_path: Path) -> None:
    msg = _err(tmp_path, lambda d: d["plant"].__setitem__("solref", [0.001, 1.0]))
    assert "solref" in msg and ">= 2 x" in msg


def test_unknown_actuator_reference(tmp_path: Path) -> None:
    def bad(d):
        d["body"]["leg"]["links"][0]["joint"]["actuator"] = "abductor"

    msg = _err(tmp_path, bad)
    assert "'abductor' is not a key of actuators" in msg


def test_non_unit_axis(tmp_path: Path) -> None:
    def bad(d):
        d["body"]["leg"]["links"][0]["joint"]["axis"] = [1, 1, 0]

    assert "unit vector" in _err(tmp_path, bad)


def test_inertia_triangle(tmp_path: Path) -> None:
    msg = _err(
        tmp_path, lambda d: d["body"]["base"]["inertial"].__setitem__("inertia", [1, 0.1, 0.1])
    )
    assert "triangle inequality" in msg


def test_step_limits_and_t_prime(tmp_path: Path) -> None:
    msg = _err(tmp_path, lambda d: d["planner"].__setitem__("t_prime", [0.2, 5.0]))
    assert "t_prime 5.0 must lie in" in msg


def test_duplicate_key(tmp_path: Path) -> None:
    p = tmp_path / "dup.yaml"
    p.write_text((ROBOTS_DIR / "mercury.yaml").read_text() + "\nseed: 3\n")
    with pytest.raises(ConfigError, match="duplicate key 'seed'"):
        load_robot(p)


def test_unknown_robot_name() -> None:
    with pytest.raises(ConfigError, match=r"unknown robot 'atlas'.*mercury"):
        load_robot("atlas")


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_robot(tmp_path / "nope.yaml")


def test_step_width_needs_a_sway_orbit():
    """t'_y = T / 2 makes the sway mode neutral: no step-width offset exists (clear error)."""
    with pytest.raises(ConfigError, match="no step-width orbit"):
        load_robot("mercury", {"planner": {"t_prime": [0.3, 0.2]}})  # T = 0.40 s
