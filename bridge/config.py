"""Where a robot's CAN section comes from.

`RobotConfig.can` once the robot YAML has a `can:` section; until then the proposal in
configs/protocol/<robot>_can.yaml (same schema), so no number is written twice.
"""

from __future__ import annotations

from pydantic import ValidationError

from services.config import CONFIG_DIR, ConfigError, RobotConfig, format_validation_error, read_yaml
from services.config.can import CanConfig


def can_config_for(robot: RobotConfig) -> CanConfig:
    """The validated CAN section of a robot, checked against its joints and torque limits."""
    can = getattr(robot, "can", None)
    if can is None:
        path = CONFIG_DIR / "protocol" / f"{robot.name}_can.yaml"
        data = read_yaml(path)
        try:
            can = CanConfig.model_validate(data.get("can", data))
        except ValidationError as e:
            raise ConfigError(format_validation_error(path, e)) from None
    limits = {j: robot.actuator_of(j).torque_limit for j in robot.joint_names}
    try:
        can.check_robot(robot.joint_names, limits)
    except ValueError as e:
        raise ConfigError(f"{robot.name}: {e}") from None
    return can
