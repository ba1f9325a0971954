"""Config validation: each class of bad value gives its own specific error naming the
file, the key and the rule."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from wblc_hil.services.config import ROBOTS_DIR, ConfigError, load_robot
from wblc_hil.services.robot.urdf import urdf_available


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


def _shipped(p: Path):
    """A shipped robot; one read from a URDF package skips without that package."""
    urdf = (yaml.safe_load(p.read_text())["body"].get("urdf") or {}).get("package")
    skip = urdf is not None and not urdf_available(urdf)
    return pytest.param(p.stem, marks=pytest.mark.skipif(skip, reason=f"{urdf} not installed"))


@pytest.mark.parametrize("name", [_shipped(p) for p in sorted(ROBOTS_DIR.glob("*.yaml"))])
def test_shipped_configs_load(name: str) -> None:
    assert load_robot(name).name == name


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


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ({"planner": {"kappa": [-0.16, 0.16]}}, r"kappa -0.16 \(x\): the TVR loop is not stable"),
        ({"planner": {"t_prime": [0.01, 0.3]}}, r"t_prime 0.01 .* max \|eig\(A \+ BK\)\| = 50.9"),
        ({"planner": {"kappa": [0.0, 0.16]}}, r"kappa 0.0 \(x\).*= 1.000 >= 1"),
    ],
)
def test_an_unstable_tvr_loop_is_a_config_error(override, match):
    """Eq. 27: t' and kappa are accepted only if the footstep loop contracts (|eig| < 1)."""
    with pytest.raises(ConfigError, match=match):
        load_robot("mercury", override)


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ({"body": {"base": {"mocap_leds": [[0, 0, 0], [0.1, 0, 0]]}}}, "at least 3 items"),
        (
            {"body": {"base": {"mocap_leds": [[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]]}}},
            "the LEDs are collinear",
        ),
        ({"sensors": {"mocap": {"position_noise": 0.0}}}, "needs a nonzero LED noise"),
    ],
)
def test_an_estimator_that_could_not_run_is_a_config_error(override, match):
    """Fewer than 3 or collinear LEDs give no orientation; zero LED noise, a singular filter."""
    with pytest.raises(ConfigError, match=match):
        load_robot("mercury", override)


def test_zero_sensor_noise_is_fine_with_an_estimator_noise():
    cfg = load_robot(
        "mercury",
        {
            "sensors": {"mocap": {"position_noise": 0.0}},
            "estimator": {"mocap": {"position_noise": 0.005}},
        },
    )
    assert cfg.sensors.mocap.position_noise == 0.0


ARM = {
    "name": "arm",
    "mount": [0.0, 0.15, 0.2],
    "links": [
        {
            "name": "upper_arm",
            "joint": {"name": "shoulder", "axis": [0, 1, 0], "pos": [0, 0, 0],
                      "range": [-1.0, 1.0], "actuator": "knee"},
            "inertial": {"mass": 1.0, "com": [0.0, 0.0, -0.1], "inertia": [0.01, 0.01, 0.002]},
            "sites": {"hand": [0.0, 0.0, -0.3]},
        }
    ],
}  # fmt: skip


def test_limbs_add_unmirrored_joints_after_the_legs() -> None:
    """body.limbs (an upper body) on a hand-written robot: its joints follow the legs in
    control order, unsided, in both models; a limb must hang from the base or an earlier
    limb link, and a frame task must name an existing frame."""
    from wblc_hil.services.robot.model import RobotModel

    cfg = load_robot("mercury", {"body": {"limbs": [ARM]}})
    assert cfg.joint_names[-1] == "shoulder" and len(cfg.joint_names) == 7
    assert cfg.actuator_of("shoulder") is cfg.body.actuators["knee"]
    r = RobotModel(cfg)
    assert r.nv == 6 + 7 and r.model.existFrame("hand")
    sided = {
        **ARM,
        "links": [
            {**ARM["links"][0], "joint": {**ARM["links"][0]["joint"], "name": "left_shoulder"}}
        ],
    }
    with pytest.raises(ConfigError, match="may not begin with a side"):
        load_robot("mercury", {"body": {"limbs": [sided]}})
    bad = dict(ARM, parent="no_such_link")
    with pytest.raises(ConfigError, match="no earlier limb link"):
        load_robot("mercury", {"body": {"limbs": [bad]}})
    task = {"name": "t", "frame": "hand", "kind": "orientation", "target": [0, 0, 0],
            "motion": {"amplitude": [0.1, 0, 0], "period_s": 1.0}}  # fmt: skip
    with pytest.raises(ConfigError, match="takes no motion"):
        load_robot("mercury", {"body": {"limbs": [ARM]}, "wbc": {"tasks": [task]}})
