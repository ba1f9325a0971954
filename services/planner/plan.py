"""The plan the planner publishes and the wblc samples every tick (section 6.1, Fig. 6).

Plain data: `Plan.to_dict()` holds only numbers, strings, lists and None, and
`Plan.from_dict()` rebuilds the swing trajectory, the weight schedule and the body-height
profile, so a subscriber samples exactly the planner's curves.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from wblc_hil.services.planner.schedule import ContactSchedule
from wblc_hil.services.planner.swing import SwingTrajectory, min_jerk, touchdown_blend_weight
from wblc_hil.services.planner.tvr import WalkingTarget


class Phase(str, Enum):
    """Bring-up, then the walking cycle of Fig. 6 / Table 2."""

    LIFT = "lift"  # body lift to the standing height (bring-up)
    HOLD = "hold"  # standing before the first step (bring-up)
    DOUBLE_STANCE = "double_stance"
    LIFTOFF = "liftoff_transition"  # contact transition: the next swing foot unloads
    SWING = "swing"
    TOUCHDOWN = "touchdown_transition"  # contact transition: the landed foot loads


@dataclass(frozen=True)
class BodyHeightProfile:
    """Base height above the stance foot: minimum-jerk from z0 (t0) to z1 (t1), then z1."""

    z0: float
    z1: float
    t0: float
    t1: float

    def at(self, t: float) -> tuple[float, float, float]:
        """(height, rate, acceleration) at t."""
        span = self.t1 - self.t0
        if span <= 0 or t >= self.t1:
            return self.z1, 0.0, 0.0
        s0, s1, s2 = min_jerk((t - self.t0) / span)
        d = self.z1 - self.z0
        return self.z0 + d * s0, d * s1 / span, d * s2 / span**2

    def to_dict(self) -> dict[str, Any]:
        return {"z0": self.z0, "z1": self.z1, "t0": self.t0, "t1": self.t1}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BodyHeightProfile:
        return cls(float(d["z0"]), float(d["z1"]), float(d["t0"]), float(d["t1"]))


@dataclass(frozen=True)
class HeadingProfile:
    """Planned heading psi(t) = yaw + yaw_rate (t - t0), rad (the walking target's,
    services.planner.tvr.WalkingTarget): what the wblc turns the body and the feet to."""

    yaw: float
    yaw_rate: float
    t0: float

    def at(self, t: float) -> tuple[float, float]:
        """(heading, rate) at t."""
        return self.yaw + self.yaw_rate * (t - self.t0), self.yaw_rate

    @classmethod
    def of(cls, target: WalkingTarget | None) -> HeadingProfile | None:
        """The target's heading; None if it never leaves the world frame (heading 0)."""
        if target is None or not target.turns:
            return None
        return cls(float(target.heading), float(target.yaw_rate), float(target.t0))

    def to_dict(self) -> dict[str, Any]:
        return {"yaw": self.yaw, "yaw_rate": self.yaw_rate, "t0": self.t0}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> HeadingProfile:
        vals = (float(d["yaw"]), float(d["yaw_rate"]), float(d["t0"]))
        if not np.all(np.isfinite(vals)):
            raise ValueError(f"heading profile must be finite, got {d}")
        return cls(*vals)


@dataclass(frozen=True)
class TouchdownBlend:
    """Section 6.1: blend the swing leg's end-of-swing joint command into KinWBC's."""

    side: str
    t0: float
    duration: float

    def weight(self, t: float) -> float:
        """Weight of the frozen end-of-swing command (1 -> 0 over the transition)."""
        return touchdown_blend_weight(t, self.t0, self.duration)

    def to_dict(self) -> dict[str, Any]:
        return {"side": self.side, "t0": self.t0, "duration": self.duration}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TouchdownBlend:
        return cls(str(d["side"]), float(d["t0"]), float(d["duration"]))


@dataclass(frozen=True)
class Plan:
    """One phase's plan. end_time is the planned end; a swing may end earlier (contact) or
    later (descending until contact). Sides are "right"/"left"; vectors are world frame."""

    seq: int
    phase: Phase
    start_time: float
    end_time: float | None
    swing_side: str | None
    schedule: ContactSchedule
    body_height: BodyHeightProfile
    swing: SwingTrajectory | None = None
    footstep: tuple[float, float, float] | None = None  # TVR landing point (after mid-swing)
    touchdown_blend: TouchdownBlend | None = None
    # x_des(t) of eq. (26) in force when the plan was published (the planner service fills it,
    # so a log shows the path against its reference, Fig. 9b); None: not published
    reference: WalkingTarget | None = None
    # the planned heading in force (None: the world frame, heading 0)
    heading: HeadingProfile | None = None

    @property
    def stance_side(self) -> str | None:
        """The single stance foot in a swing-related phase, None when both feet support."""
        if self.swing_side is None:
            return None
        return "left" if self.swing_side == "right" else "right"

    def to_dict(self) -> dict[str, Any]:
        return {
            "seq": self.seq,
            "phase": self.phase.value,
            "start_time": self.start_time,
            "end_time": self.end_time,
            "swing_side": self.swing_side,
            "schedule": self.schedule.to_dict(),
            "body_height": self.body_height.to_dict(),
            "swing": None if self.swing is None else self.swing.to_dict(),
            "footstep": None if self.footstep is None else list(self.footstep),
            "touchdown_blend": None
            if self.touchdown_blend is None
            else self.touchdown_blend.to_dict(),
            "reference": None if self.reference is None else self.reference.to_dict(),
            "heading": None if self.heading is None else self.heading.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Plan:
        side = d.get("swing_side")
        if side not in (None, "right", "left"):
            raise ValueError(f"plan swing_side must be right, left or None, got {side!r}")
        fs = d.get("footstep")
        if fs is not None:
            fs = tuple(float(v) for v in fs)
            if len(fs) != 3 or not np.all(np.isfinite(fs)):
                raise ValueError(f"plan footstep must be 3 finite numbers, got {d['footstep']}")
        end = d.get("end_time")
        return cls(
            seq=int(d["seq"]),
            phase=Phase(d["phase"]),
            start_time=float(d["start_time"]),
            end_time=None if end is None else float(end),
            swing_side=side,
            schedule=ContactSchedule.from_dict(d["schedule"]),
            body_height=BodyHeightProfile.from_dict(d["body_height"]),
            swing=None if d.get("swing") is None else SwingTrajectory.from_dict(d["swing"]),
            footstep=fs,
            touchdown_blend=None
            if d.get("touchdown_blend") is None
            else TouchdownBlend.from_dict(d["touchdown_blend"]),
            reference=None
            if d.get("reference") is None
            else WalkingTarget.from_dict(d["reference"]),
            heading=None if d.get("heading") is None else HeadingProfile.from_dict(d["heading"]),
        )
