"""Contact detection (paper 6.1: Mercury's limit switches on the passive ankles end a swing
early; DRACO on hardware detects touchdown from the ankle joint velocity).

Contacts are reported per side in `cfg.sides` order.
"""

from __future__ import annotations

import numpy as np

from services.config import RobotConfig
from services.config.estimator import Estimator


class ContactDetector:
    """Debounced contact switches: a switch must read closed `close_s` before contact is
    reported, and open `open_s` before lift-off is."""

    def __init__(self, n: int, close_s: float, open_s: float, initial: bool = True):
        if close_s < 0 or open_s < 0:
            raise ValueError(f"debounce times must be >= 0, got close {close_s}, open {open_s}")
        self.n, self.close_s, self.open_s = n, close_s, open_s
        self.state = np.full(n, initial, dtype=bool)
        self._since = np.full(n, np.nan)  # time the raw reading started to disagree
        self.rejected = 0

    @classmethod
    def from_config(cls, cfg: RobotConfig, params: Estimator | None = None) -> ContactDetector:
        params = params or cfg.estimator
        return cls(
            len(cfg.sides), cfg.sensors.contact_switch.debounce_s, params.contact.release_debounce_s
        )

    def update(self, t: float, closed) -> np.ndarray:
        """Feed the raw switch readings at time t; returns the debounced contact states."""
        raw = np.asarray(closed)
        if raw.shape != (self.n,):
            raise ValueError(f"switches: expected shape ({self.n},), got {raw.shape}")
        if raw.dtype != bool:
            if not np.all(np.isin(raw, (0, 1))):
                self.rejected += 1  # not a switch reading: keep the last states
                return self.state.copy()
            raw = raw.astype(bool)
        for i in range(self.n):
            if raw[i] == self.state[i]:
                self._since[i] = np.nan
                continue
            if np.isnan(self._since[i]):
                self._since[i] = t
            hold = self.close_s if raw[i] else self.open_s
            if t - self._since[i] >= hold:
                self.state[i] = raw[i]
                self._since[i] = np.nan
        return self.state.copy()


class AnkleVelocityContactDetector:
    """Touchdown from the ankle joint rate (DRACO hardware): after a swing starts (`arm`) and a
    blind time has passed, |ankle rate| >= threshold for `debounce_s` latches contact, which
    holds until the next `arm` (the planner's swing start)."""

    def __init__(
        self, n: int, threshold: float, blind_s: float, debounce_s: float, initial: bool = True
    ):
        if threshold <= 0:
            raise ValueError(f"ankle_velocity_threshold must be > 0, got {threshold}")
        self.n, self.threshold, self.blind_s, self.debounce_s = n, threshold, blind_s, debounce_s
        self.state = np.full(n, initial, dtype=bool)
        self._armed_t = np.full(n, np.nan)
        self._above = np.full(n, np.nan)
        self.rejected = 0

    @classmethod
    def from_config(
        cls, cfg: RobotConfig, params: Estimator | None = None
    ) -> AnkleVelocityContactDetector:
        c = (params or cfg.estimator).contact
        return cls(len(cfg.sides), c.ankle_velocity_threshold, c.ankle_blind_s, c.ankle_debounce_s)

    def arm(self, side: int, t: float) -> None:
        """A swing started on `side`: contact is off until the next impact."""
        self.state[side] = False
        self._armed_t[side] = t
        self._above[side] = np.nan

    def update(self, t: float, ankle_velocity) -> np.ndarray:
        qd = np.asarray(ankle_velocity, dtype=float)
        if qd.shape != (self.n,):
            raise ValueError(f"ankle_velocity: expected shape ({self.n},), got {qd.shape}")
        for i in range(self.n):
            if self.state[i] or t - self._armed_t[i] < self.blind_s:
                continue
            if not np.isfinite(qd[i]):
                self.rejected += 1
                continue
            if abs(qd[i]) < self.threshold:
                self._above[i] = np.nan
                continue
            if np.isnan(self._above[i]):
                self._above[i] = t
            if t - self._above[i] >= self.debounce_s:
                self.state[i] = True
        return self.state.copy()
