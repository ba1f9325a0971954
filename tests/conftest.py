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


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The whole-stack modules (marked `slow`) first, the rest in their order after them: under
    `-n 2 --dist loadfile` (pyproject's addopts) the short tests then fill both workers' tail,
    instead of one long module running alone at the end."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)  # stable
