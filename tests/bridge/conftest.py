"""Fixtures of the CAN tests: Mercury's CAN section and deployments built from it."""

from __future__ import annotations

import pytest

from wblc_hil.bridge.config import can_config_for
from wblc_hil.services.config import RobotConfig
from wblc_hil.services.config.can import CanConfig


@pytest.fixture(scope="session")
def mercury_can(mercury: RobotConfig) -> CanConfig:
    return can_config_for(mercury)


def with_buses(can: CanConfig, buses: list[dict], assign: dict[str, str]) -> CanConfig:
    """The same boards and ranges on other buses (`assign`: joint -> bus name)."""
    data = can.model_dump()
    data["buses"] = buses
    for b in data["boards"]:
        b["bus"] = assign[b["joint"]]
    return CanConfig.model_validate(data)
