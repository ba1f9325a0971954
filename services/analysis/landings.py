"""Touchdowns paired with the TVR footsteps commanded for them (the landing error), and the
step segments of Fig. 10."""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import pairwise

SWING = 5  # wblc_hil.Phase.PHASE_SWING

# A touchdown is a contact closing after the foot was at least this long in the air; a shorter
# opening is a bounce of the same landing. On Mercury's line foot a landing bounces on its
# contacts for a few ms to tens of ms (ball-impact, 16 s: 244 contact rising edges for 33
# touchdowns, most of the extra openings under 50 ms), while a swing keeps the foot in the air
# for 0.2-0.33 s. The same definition as an independent reading of the logs (truth contact
# force above 5 N after >= 50 ms in the air).
MIN_AIR_S = 0.05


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
    """Touchdowns and landing errors (also the `up` summary's, services.launch.summary.summarize,
    and the steps the scenario checks count, services.analysis.checks): a touchdown is a
    contact rising edge after at least `min_air_s` (MIN_AIR_S) with the contact open (every
    foot starts in contact); a shorter opening is a bounce, counted in `bounces` and nothing
    else. A touchdown is paired with the latest footstep target of a swing plan of its side,
    which it consumes: one landing per swing."""

    def __init__(self, n_sides: int = 2, min_air_s: float = MIN_AIR_S) -> None:
        self.n = n_sides
        self.min_air_s = min_air_s
        self.pending: dict[int, tuple[float, float, float]] = {}  # side -> (x, y, decided t)
        self.in_contact = [True] * n_sides
        self.off_since: list[float] = [0.0] * n_sides  # when each foot's contact last opened
        self.bounces = 0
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
            was = self.in_contact[i]
            self.in_contact[i] = on
            if was and not on:
                self.off_since[i] = t
            if not on or was:
                continue
            if t - self.off_since[i] < self.min_air_s - 1e-9:  # 1 ns: times from integer ns
                self.bounces += 1
                continue
            x, y = feet[i]
            self.touchdowns.append((t, i, x, y))
            if i in self.pending:
                cx, cy, td = self.pending.pop(i)
                stance = feet[1 - i] if self.n == 2 else (math.nan, math.nan)
                self.landings.append(Landing(t, i, (x, y), (cx, cy), td, tuple(stance)))


@dataclass(frozen=True)
class StepSegment:
    """Step k of Fig. 10: from the previous touchdown to this landing, on its stance foot."""

    t0: float
    t1: float
    landing: Landing


def step_segments(landings: list[Landing]) -> list[StepSegment]:
    ls = sorted(landings, key=lambda x: x.t)
    return [StepSegment(a.t, b.t, b) for a, b in pairwise(ls)]
