"""The base estimator's input frame and output state (paper 6.3; services.estimator.base)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

_I3 = np.eye(3)


@dataclass(frozen=True)
class MocapFrame:
    """One MoCap frame: world LED positions (n_leds, 3) and which LEDs were seen.

    An occluded LED's position is meaningless (zero, stale or NaN) and is never used.
    """

    t: float
    positions: np.ndarray
    visible: np.ndarray


@dataclass(slots=True)
class BaseState:
    """Estimated base state at time t (world frame unless stated)."""

    t: float
    position: np.ndarray  # (3,) base origin
    velocity: np.ndarray  # (3,) world
    quat_xyzw: np.ndarray  # (4,) base orientation
    rotation: np.ndarray  # (3, 3) base -> world
    angular_velocity: np.ndarray  # (3,) in the BASE frame (gyro)
    covariance_axis: np.ndarray  # (2, 2) of [p, v] along each world axis (all three equal)
    contacts: tuple[bool, ...]  # per side, cfg.sides order
    stance_foot: str | None  # side in contact longest; None if no contact
    foot_positions: np.ndarray  # (n_sides, 3) estimated contact points (valid in stance)
    base_point_position: np.ndarray  # (3,) paper 6.3's CoM stand-in
    base_point_velocity: np.ndarray  # (3,)
    mocap_leds_used: int = 0  # LEDs of the latest MoCap frame used (0: none within max_age_s)
    mocap_t: float = -math.inf  # time of the latest frame with at least one LED used

    @property
    def covariance(self) -> np.ndarray:
        """(6, 6) covariance of [position; velocity] (axes independent, equal per axis)."""
        return (self.covariance_axis[:, None, :, None] * _I3[None, :, None, :]).reshape(6, 6)

    @property
    def angular_velocity_world(self) -> np.ndarray:
        return self.rotation @ self.angular_velocity


class StateValues(NamedTuple):
    """A BaseState's numbers as tuples of floats (BaseEstimator.state_values): for a consumer
    that wants floats (the service's message), without numpy."""

    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float]
    angular_velocity_world: tuple[float, float, float]
    covariance_axis: tuple[float, float, float, float]  # row-major 2x2: pp, pv, vp, vv
    base_point_position: tuple[float, float, float]
    base_point_velocity: tuple[float, float, float]
    contacts: tuple[bool, ...]
    stance_foot: str | None
    mocap_leds_used: int
    mocap_t: float
