"""Where a robot's CAN section comes from.

`RobotConfig.can` once the robot YAML has a `can:` section; until then the proposal in
configs/protocol/<robot>_can.yaml (same schema), so no number is written twice.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import ValidationError

from wblc_hil.services.config import (
    CONFIG_DIR,
    ConfigError,
    RobotConfig,
    find_config,
    format_validation_error,
    read_yaml,
)
from wblc_hil.services.config.can import CanConfig


def can_config_for(robot: RobotConfig, section=None) -> CanConfig:
    """The validated CAN section of a robot, checked against its joints and torque limits.

    `section`: a CanConfig, a dict of the section or a YAML file holding it (default: the
    robot's own)."""
    can, path = section, None
    if can is None:
        can = getattr(robot, "can", None)
    if can is None:
        path = CONFIG_DIR / "protocol" / f"{robot.name}_can.yaml"
    elif isinstance(can, (str, Path)):
        path = find_config("protocol", can, "CAN config")
    if path is not None:
        can = read_yaml(path)
    if isinstance(can, dict):
        try:
            can = CanConfig.model_validate(can.get("can", can))
        except ValidationError as e:
            raise ConfigError(format_validation_error(path or Path("<can>"), e)) from None
    limits = {j: robot.actuator_of(j).torque_limit for j in robot.joint_names}
    try:
        can.check_robot(robot.joint_names, limits)
    except ValueError as e:
        raise ConfigError(f"{robot.name}: {e}") from None
    return can


def service_can_config(
    robot: RobotConfig, override=None, single_process: bool = False, tag: str = ""
) -> CanConfig:
    """The CAN section a service opens (plant and bridge resolve it the same way).

    `override`: the `can` option of a service (see can_config_for; default: the robot's).
    In one process every `virtual` channel gets the suffix `tag` (one run's buses never
    meet another run's); across processes the `virtual` buses become loopback
    udp_multicast (`CanConfig.across_processes`).
    """
    can = can_config_for(robot, override)
    if not single_process:
        return can.across_processes()
    buses = [
        b.model_copy(update={"channel": f"{b.channel}@{tag}"}) if b.interface == "virtual" else b
        for b in can.buses
    ]
    return can.model_copy(update={"buses": buses})
