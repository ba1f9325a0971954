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


def can_tag(svc) -> str:
    """A tag unique to the process and bus of a service: in-process `virtual` channels get it
    as a suffix, so the emulated buses of two stacks in one process (tests) never meet."""
    return str(id(getattr(svc.bus, "hub", None) or getattr(svc.bus, "session", svc.bus)))


def service_can_config(
    robot: RobotConfig,
    override=None,
    in_process: bool = False,
    tag: str = "",
    udp_base_port: int | None = None,
) -> CanConfig:
    """The CAN section a service opens (plant and bridge resolve it the same way).

    `override`: the `can` option of a service (see can_config_for; default: the robot's).
    `in_process`: the boards and the bridge run in this one process (single-process mode, or a
    deployment process hosting both): every `virtual` channel gets the suffix `tag` (one
    run's buses never meet another run's). Across processes the `virtual` buses become
    loopback udp_multicast (`CanConfig.across_processes`), bus i on `udp_base_port` + i
    (default: the CAN config's own base port). Real interfaces are never remapped.
    """
    can = can_config_for(robot, override)
    if not in_process:
        return can.across_processes(udp_base_port)
    buses = [
        b.model_copy(update={"channel": f"{b.channel}@{tag}"}) if b.interface == "virtual" else b
        for b in can.buses
    ]
    return can.model_copy(update={"buses": buses})
