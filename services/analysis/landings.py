"""Touchdowns paired with the TVR footsteps commanded for them (the landing error), and the
step segments of Fig. 10."""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import pairwise

SWING = 5  # wblc_hil.Phase.PHASE_SWING


@dataclass(frozen=True)
class Landing:
    """A touchdown paired with the footstep the TVR commanded for it (eq. 26)."""

    t: float  # touchdown time
    side: int  # 0 right, 1 left (cfg.sides order)
    actual: tuple[float, float]  # contact point at touchdown, world x-y
    commanded: tuple[float, float]  # TVR landing point of that swing (the latest decision)
    decided_t: float  # when that decision was first published
    stance: tuple[float, float]  # the other foot at touchdown

    @property
    def error(self) -> float:
        return math.hypot(self.actual[0] - self.commanded[0], self.actual[1] - self.commanded[1])


class LandingTracker:
    """Touchdowns and landing errors (also the `up` summary's, services.launch.up.summarize):
    a touchdown is a contact rising edge (every foot starts in contact) and is paired with the
    latest footstep target of a swing plan of its side, which it consumes."""

    def __init__(self, n_sides: int = 2) -> None:
        self.n = n_sides
        self.pending: dict[int, tuple[float, float, float]] = {}  # side -> (x, y, decided t)
        self.in_contact = [True] * n_sides
        self.touchdowns: list[tuple[float, int, float, float]] = []
        self.landings: list[Landing] = []
        self.decisions: list[tuple[float, int, float, float]] = []  # (t, side, x, y)

    def plan(self, t: float, m) -> None:
        side = m.swing_side - 1  # SIDE_RIGHT = 1 -> index 0
        if m.phase == SWING and 0 <= side < self.n and m.HasField("footstep_target"):
            xy = (m.footstep_target.x, m.footstep_target.y)
            old = self.pending.get(side)
            if old is None or old[:2] != xy:
                self.pending[side] = (*xy, t)
                self.decisions.append((t, side, *xy))

    def contacts(self, t: float, touching: list[bool], feet: list[tuple[float, float]]) -> None:
        for i, on in enumerate(touching[: self.n]):
            if on and not self.in_contact[i]:
                x, y = feet[i]
                self.touchdowns.append((t, i, x, y))
                if i in self.pending:
                    cx, cy, td = self.pending.pop(i)
                    stance = feet[1 - i] if self.n == 2 else (math.nan, math.nan)
                    self.landings.append(Landing(t, i, (x, y), (cx, cy), td, tuple(stance)))
            self.in_contact[i] = on


@dataclass(frozen=True)
class StepSegment:
    """Step k of Fig. 10: from the previous touchdown to this landing, on its stance foot."""

    t0: float
    t1: float
    landing: Landing


def step_segments(landings: list[Landing]) -> list[StepSegment]:
    ls = sorted(landings, key=lambda x: x.t)
    return [StepSegment(a.t, b.t, b) for a, b in pairwise(ls)]
