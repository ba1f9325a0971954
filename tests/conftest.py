"""Shared fixtures: configs are loaded once per session (they are frozen)."""

from __future__ import annotations

import pytest

from wblc_hil.services.config import RobotConfig, load_robot


@pytest.fixture(scope="session")
def mercury() -> RobotConfig:
    return load_robot("mercury")


@pytest.fixture(scope="session")
def draco() -> RobotConfig:
    return load_robot("draco")
