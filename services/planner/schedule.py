"""Per-foot DynWBC weights and normal-force bound as a continuous function of time (Table 4).

Each foot's (W_r, W_c, Fz_max) of eq. (11) and (13) ramps from its value at the start of a
phase to the phase's target over the phase. W_r and W_c ramp linearly (Table 4's arrows,
section 6.2). Fz_max ramps linearly (paper text) or by the (1 - cos)/2 blend of the authors'
code (cfg.planner.fz_max_blend, default "cosine"): the cosine blend also makes dFz_max/dt
continuous at both ends, so the QP's force bound has no kink when a transition starts or ends.
Every ramp starts from the previous schedule's value at the switch time, so the schedule is
continuous across phase boundaries even when a swing ends early.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

BLENDS = ("linear", "cosine")


@dataclass(frozen=True)
class FootWeights:
    """One foot's block of eq. (11)/(13): W_r (x, y, z), W_c, Fz_max."""

    w_r: tuple[float, float, float]
    w_c: float
    fz_max: float

    @classmethod
    def from_config(cls, c) -> FootWeights:
        """From a services.config.control.ContactWeights (cfg.wbc.stance / cfg.wbc.swing)."""
        return cls(tuple(float(v) for v in c.w_r), float(c.w_c), float(c.fz_max))

    def to_dict(self) -> dict[str, Any]:
        return {"w_r": list(self.w_r), "w_c": self.w_c, "fz_max": self.fz_max}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FootWeights:
        w_r = tuple(float(v) for v in d["w_r"])
        if len(w_r) != 3:
            raise ValueError(f"w_r needs 3 values, got {d['w_r']}")
        return cls(w_r, float(d["w_c"]), float(d["fz_max"]))


def blend_fraction(s: float, kind: str) -> float:
    """Ramp shape on s in [0, 1] (clamped): s, or (1 - cos(pi s)) / 2."""
    s = min(max(s, 0.0), 1.0)
    if kind == "linear":
        return s
    if kind == "cosine":
        return 0.5 * (1.0 - np.cos(np.pi * s))
    raise ValueError(f"blend must be one of {BLENDS}, got {kind!r}")


@dataclass(frozen=True)
class FootRamp:
    """start -> end between t0 and t1 (constant before t0 and after t1)."""

    start: FootWeights
    end: FootWeights
    t0: float
    t1: float
    fz_blend: str = "cosine"

    def __post_init__(self) -> None:
        if self.t1 < self.t0:
            raise ValueError(f"ramp ends before it starts: t0={self.t0}, t1={self.t1}")
        if self.fz_blend not in BLENDS:
            raise ValueError(f"fz_blend must be one of {BLENDS}, got {self.fz_blend!r}")

    def at(self, t: float) -> FootWeights:
        if self.t1 <= self.t0:
            return self.end if t >= self.t1 else self.start
        s = (t - self.t0) / (self.t1 - self.t0)
        lin, fz = blend_fraction(s, "linear"), blend_fraction(s, self.fz_blend)
        a, b = self.start, self.end
        return FootWeights(
            tuple(x + lin * (y - x) for x, y in zip(a.w_r, b.w_r, strict=True)),
            a.w_c + lin * (b.w_c - a.w_c),
            a.fz_max + fz * (b.fz_max - a.fz_max),
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "start": self.start.to_dict(),
            "end": self.end.to_dict(),
            "t0": self.t0,
            "t1": self.t1,
            "fz_blend": self.fz_blend,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FootRamp:
        return cls(
            FootWeights.from_dict(d["start"]),
            FootWeights.from_dict(d["end"]),
            float(d["t0"]),
            float(d["t1"]),
            str(d["fz_blend"]),
        )


@dataclass(frozen=True)
class ContactSchedule:
    """Both feet's ramps, in cfg.sides order (right, left), as in Table 4."""

    ramps: tuple[FootRamp, FootRamp]

    @classmethod
    def constant(cls, weights: tuple[FootWeights, FootWeights], t: float) -> ContactSchedule:
        return cls(tuple(FootRamp(w, w, t, t) for w in weights))

    @classmethod
    def ramp_from(
        cls,
        previous: ContactSchedule | None,
        t0: float,
        t1: float,
        targets: tuple[FootWeights, FootWeights],
        fz_blend: str,
    ) -> ContactSchedule:
        """Ramp each foot from previous.at(t0) (or straight to its target) to targets."""
        starts = targets if previous is None else previous.at(t0)
        return cls(
            tuple(FootRamp(s, e, t0, t1, fz_blend) for s, e in zip(starts, targets, strict=True))
        )

    def at(self, t: float) -> tuple[FootWeights, FootWeights]:
        return (self.ramps[0].at(t), self.ramps[1].at(t))

    def arrays(self, t: float) -> tuple[NDArray, NDArray, NDArray]:
        """(W_r (6,), W_c (2,), Fz_max (2,)) at t: right x, y, z then left, as Table 4."""
        w = self.at(t)
        return (
            np.array([*w[0].w_r, *w[1].w_r]),
            np.array([w[0].w_c, w[1].w_c]),
            np.array([w[0].fz_max, w[1].fz_max]),
        )

    def to_dict(self) -> dict[str, Any]:
        return {"ramps": [r.to_dict() for r in self.ramps]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ContactSchedule:
        ramps = tuple(FootRamp.from_dict(r) for r in d["ramps"])
        if len(ramps) != 2:
            raise ValueError(f"a contact schedule has 2 feet, got {len(ramps)}")
        return cls(ramps)
