"""Validated robot configuration: load `configs/robots/<name>.yaml` or any robot YAML file.

`load_robot` raises `ConfigError` naming the file, the key and the rule for any unknown key,
wrong type or impossible value; nothing invalid gets past it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import Field, ValidationError, model_validator

from wblc_hil.services.config.base import Strict
from wblc_hil.services.config.control import Planner, Wbc
from wblc_hil.services.config.estimator import Estimator
from wblc_hil.services.config.files import CONFIG_DIR as CONFIG_DIR
from wblc_hil.services.config.files import (
    ConfigError,
    find_config,
    format_validation_error,
    read_yaml,
    shipped,
)
from wblc_hil.services.config.robot import Plant, RobotBody
from wblc_hil.services.config.sensors import Sensors

ROBOTS_DIR = shipped("robots")


class RobotConfig(Strict):
    """Everything about one robot: body, plant, sensors, controller and planner."""

    name: str = Field(pattern=r"^[a-z][a-z0-9_-]*$")
    seed: int = Field(default=0, ge=0)
    body: RobotBody
    plant: Plant
    sensors: Sensors
    wbc: Wbc
    planner: Planner
    estimator: Estimator = Estimator()

    @model_validator(mode="after")
    def _timing(self) -> RobotConfig:
        period = 1.0 / self.wbc.rate_hz
        ratio = period / self.plant.timestep_s
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError(
                f"plant.timestep_s {self.plant.timestep_s:g} does not divide the control period "
                f"1/wbc.rate_hz = {period:g} s (ratio {ratio:.6g} is not a whole number)"
            )
        if self.plant.solref[0] < 2 * self.plant.timestep_s:
            raise ValueError(
                f"plant.solref time constant {self.plant.solref[0]:g} s must be >= 2 x "
                f"plant.timestep_s ({2 * self.plant.timestep_s:g} s) for stable contacts"
            )
        for key in self.plant.initial_joints:
            if key not in self.joint_names:
                raise ValueError(
                    f"plant.initial_joints: unknown joint '{key}' ({self.joint_names})"
                )
        for key in self.plant.model_error.joint_offsets:
            if key not in self.joint_names:
                raise ValueError(
                    f"plant.model_error.joint_offsets: unknown joint '{key}' ({self.joint_names})"
                )
        if not (self.estimator.mocap.position_noise or self.sensors.mocap.position_noise):
            raise ValueError(
                "estimator.mocap.position_noise must be set (> 0) when "
                "sensors.mocap.position_noise is 0: the filter needs a nonzero LED noise"
            )
        return self

    @property
    def substeps(self) -> int:
        """Plant steps per control tick."""
        return round(1.0 / self.wbc.rate_hz / self.plant.timestep_s)

    @property
    def sides(self) -> tuple[str, str]:
        """Leg order everywhere (joints, contacts, weights): right first, as paper Table 4."""
        return ("right", "left")

    @property
    def joint_names(self) -> list[str]:
        """Actuated joints in control order: right leg then left, root to tip, then the
        upper body's limbs (body.limbs) as listed."""
        legs = [f"{s}_{link.joint.name}" for s in self.sides for link in self.body.actuated_links]
        return legs + [link.joint.name for link in self.body.limb_links]

    @property
    def passive_joint_names(self) -> list[str]:
        return [
            f"{s}_{link.joint.name}"
            for s in self.sides
            for link in self.body.leg.links
            if link.joint.actuator is None
        ]

    def actuator_of(self, joint_name: str):
        """The `Actuator` config driving a (sided) joint name."""
        for s in self.sides:
            for link in self.body.actuated_links:
                if f"{s}_{link.joint.name}" == joint_name:
                    return self.body.actuators[link.joint.actuator]
        for link in self.body.limb_links:
            if link.joint.name == joint_name:
                return self.body.actuators[link.joint.actuator]
        raise KeyError(joint_name)


def resolve_robot_path(robot: str | Path) -> Path:
    """`--robot` takes a name from configs/robots/ or a path to a robot YAML file."""
    return find_config("robots", robot)


def load_robot(robot: str | Path, overrides: dict[str, Any] | None = None) -> RobotConfig:
    """Load and validate a robot config by name or path; `overrides` deep-merge on top."""
    path = resolve_robot_path(robot)
    data = read_yaml(path)
    if overrides:
        data = deep_merge(data, overrides)
    try:
        return RobotConfig.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_validation_error(path, e)) from None


def deep_merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    """Recursive dict merge; `top` wins; lists and scalars are replaced whole."""
    out = dict(base)
    for k, v in top.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = v
    return out
