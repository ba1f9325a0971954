"""Swing foot trajectory and touchdown joint-command blend, paper section 6.1.

From lift-off the foot follows a C4 quintic interpolating B-spline (scipy BSpline; the
authors used a cubic B-spline with the same boundary data) through a via point at swing
height to a default location: below the base at lift-off, +/- default_lateral from it, and
landing_depth below the stance foot, arriving with z-velocity end_velocity_z and
z-acceleration end_acceleration_z (x-y at rest). At mid-swing the TVR landing point arrives
and a minimum-jerk x-y offset (zero position, velocity, acceleration at the re-plan time; the
full offset at rest at the planned end) is added, so the re-planned trajectory is continuous
in position, velocity and acceleration. After the planned end the foot descends at
descend_speed until contact (the state machine ends the swing). That last switch keeps the
position continuous but steps the z-velocity from end_velocity_z to -descend_speed, as in the
authors' code.

A trajectory is rebuilt from plain data (`to_dict`/`from_dict`), so the wblc service can
sample the same curve every tick from a published plan.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import BSpline, PPoly, make_interp_spline

from wblc_hil.services.planner.tvr import lateral_sign


def min_jerk(s: float) -> tuple[float, float, float]:
    """10 s^3 - 15 s^4 + 6 s^5 and its first two derivatives in s, s clamped to [0, 1]."""
    if s <= 0.0:
        return 0.0, 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0, 0.0
    return (
        s**3 * (10 - 15 * s + 6 * s * s),
        30 * s * s * (1 - s) ** 2,
        60 * s * (1 - s) * (1 - 2 * s),
    )


def touchdown_blend_weight(t: float, t0: float, duration: float) -> float:
    """Weight of the swing leg's end-of-swing joint command during the touchdown transition.

    Section 6.1: q_cmd = w q_swing_end + (1 - w) q_KinWBC, with w falling linearly from 1 at
    touchdown (t0) to 0 at the end of the transition.
    """
    if duration <= 0:
        return 0.0 if t >= t0 else 1.0
    return float(min(max(1.0 - (t - t0) / duration, 0.0), 1.0))


@dataclass(frozen=True)
class SwingParams:
    """Plain data that defines one swing trajectory (all world frame)."""

    start: tuple[float, float, float]  # foot position at lift-off
    target: tuple[float, float, float]  # default landing location
    apex_z: float  # via-point height (absolute z) at mid-swing
    t0: float
    duration: float
    end_velocity_z: float
    end_acceleration_z: float
    descend_speed: float
    # TVR re-plans (time, dx, dy): each adds a min-jerk x-y offset from its time to the end
    replans: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        if self.duration <= 0:
            raise ValueError(f"swing duration must be > 0, got {self.duration}")
        if self.descend_speed <= 0:
            raise ValueError(f"descend speed must be > 0, got {self.descend_speed}")
        vals = (*self.start, *self.target, self.apex_z, *(v for r in self.replans for v in r))
        if not np.all(np.isfinite(vals)):
            raise ValueError(f"swing trajectory data is not finite: {self}")
        last = self.t0
        for r in self.replans:
            if len(r) != 3:
                raise ValueError(f"a swing re-plan is (time, dx, dy), got {r}")
            if not (last <= r[0] < self.t0 + self.duration):
                raise ValueError(
                    f"re-plan time {r[0]} outside [{last}, {self.t0 + self.duration}) "
                    "(the swing, after the previous re-plan)"
                )
            last = r[0]

    @property
    def replan_time(self) -> float | None:
        """The first (mid-swing) re-plan time, None before it."""
        return self.replans[0][0] if self.replans else None

    @property
    def replan_offset(self) -> tuple[float, float]:
        """Landing point - default target, x-y: the sum of the re-plan offsets."""
        return (sum(r[1] for r in self.replans), sum(r[2] for r in self.replans))


class SwingTrajectory:
    """Position, velocity and acceleration of the swing foot at any time."""

    def __init__(self, params: SwingParams) -> None:
        self.params = p = params
        t = np.array([0.0, 0.5 * p.duration, p.duration])
        start, target = np.asarray(p.start), np.asarray(p.target)
        via = 0.5 * (start + target)
        via[2] = p.apex_z
        v1 = np.array([0.0, 0.0, p.end_velocity_z])
        a1 = np.array([0.0, 0.0, p.end_acceleration_z])
        zero = np.zeros(3)
        self._spline = make_interp_spline(
            t,
            np.vstack([start, via, target]),
            k=5,
            bc_type=([(1, zero), (2, zero)], [(1, v1), (2, a1)]),
        )
        self._end = target + np.array([*p.replan_offset, 0.0])
        # the same spline as piecewise polynomials in Python floats, for `sample`: scipy's
        # evaluation costs ~10 us a call, 30 us a tick for (x, x', x''), for 3 x 6 numbers
        sp = self._spline
        pps = [PPoly.from_spline(BSpline(sp.t, sp.c[:, d], sp.k)) for d in range(3)]  # per axis
        x = pps[0].x.tolist()
        derivs = [[pp.derivative(nu).c for nu in (0, 1, 2)] for pp in pps]
        # the pieces of nonzero length (the knots repeat at the ends): (start, per derivative
        # order 0-2 the coefficient rows (x, y, z), highest power first)
        self._pieces = [
            (
                x[i],
                [
                    list(zip(*[d[nu][:, i].tolist() for d in derivs], strict=True))
                    for nu in range(3)
                ],
            )
            for i in range(len(x) - 1)
            if x[i + 1] > x[i]
        ]

    @classmethod
    def default(
        cls,
        start: ArrayLike,
        stance: ArrayLike,
        base: ArrayLike,
        swing_side: str,
        t0: float,
        duration: float,
        swing_cfg,
        heading: float = 0.0,
    ) -> SwingTrajectory:
        """Lift-off trajectory to the default location (cfg.planner.swing)."""
        stance, base = np.asarray(stance, dtype=float), np.asarray(base, dtype=float)
        lat = lateral_sign(swing_side) * swing_cfg.default_lateral
        ground = float(stance[2])
        target = (
            float(base[0] - np.sin(heading) * lat),
            float(base[1] + np.cos(heading) * lat),
            ground - swing_cfg.landing_depth,
        )
        start = tuple(float(v) for v in np.asarray(start, dtype=float)[:3])
        return cls(
            SwingParams(
                start=start,
                target=target,
                apex_z=ground + swing_cfg.height,
                t0=float(t0),
                duration=float(duration),
                end_velocity_z=swing_cfg.end_velocity_z,
                end_acceleration_z=swing_cfg.end_acceleration_z,
                descend_speed=swing_cfg.descend_speed,
            )
        )

    def aimed(self, target_xy: ArrayLike) -> SwingTrajectory:
        """The same lift-off trajectory with its default x-y target moved to target_xy (before
        any re-plan; cfg.planner.swing.default_target 'tvr')."""
        if self.params.replans:
            raise ValueError("aim a swing before its re-plans")
        xy = np.asarray(target_xy, dtype=float)[:2]
        target = (float(xy[0]), float(xy[1]), self.params.target[2])
        return SwingTrajectory(replace(self.params, target=target))

    def replanned(self, time: float, landing_xy: ArrayLike) -> SwingTrajectory:
        """A re-plan: a min-jerk x-y offset from `time` to the end moves the landing point to
        landing_xy. Offsets add, and each is zero with zero velocity and acceleration at its
        start, so any number of re-plans keeps the trajectory C2."""
        xy = np.asarray(landing_xy, dtype=float)[:2]
        off = xy - self._end[:2]
        replans = (*self.params.replans, (float(time), float(off[0]), float(off[1])))
        return SwingTrajectory(replace(self.params, replans=replans))

    @property
    def end_time(self) -> float:
        return self.params.t0 + self.params.duration

    @property
    def landing_point(self) -> NDArray:
        """Planned position at the end of the swing time."""
        return self._end.copy()

    def sample(self, t: float) -> tuple[NDArray, NDArray, NDArray]:
        """(position, velocity, acceleration) at time t."""
        p = self.params
        if t <= p.t0:
            return np.asarray(p.start, dtype=float), np.zeros(3), np.zeros(3)
        if t >= self.end_time:
            dz = -p.descend_speed * (t - self.end_time)
            return (
                self._end + np.array([0.0, 0.0, dz]),
                np.array([0.0, 0.0, -p.descend_speed]),
                np.zeros(3),
            )
        tau = t - p.t0
        pos, vel, acc = (np.array(x) for x in self._eval(tau))
        for t_r, dx, dy in p.replans:
            if t <= t_r:
                break
            span = self.end_time - t_r
            s0, s1, s2 = min_jerk((t - t_r) / span)
            off = np.array([dx, dy, 0.0])
            pos, vel, acc = pos + s0 * off, vel + s1 / span * off, acc + s2 / span**2 * off
        return pos, vel, acc

    def _eval(self, tau: float) -> list[list[float]]:
        """(x, x', x'') of the spline at tau (0 <= tau <= duration), Horner on its piece."""
        pieces = self._pieces
        k = 0
        while k < len(pieces) - 1 and tau >= pieces[k + 1][0]:
            k += 1
        start, orders = pieces[k]
        dt = tau - start
        out = []
        for coeffs in orders:
            x, y, z = coeffs[0]
            for cx, cy, cz in coeffs[1:]:
                x, y, z = x * dt + cx, y * dt + cy, z * dt + cz
            out.append([x, y, z])
        return out

    def to_dict(self) -> dict[str, Any]:
        p = self.params
        return {
            "start": list(p.start),
            "target": list(p.target),
            "apex_z": p.apex_z,
            "t0": p.t0,
            "duration": p.duration,
            "end_velocity_z": p.end_velocity_z,
            "end_acceleration_z": p.end_acceleration_z,
            "descend_speed": p.descend_speed,
            "replans": [list(r) for r in p.replans],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SwingTrajectory:
        def vec(key: str, n: int) -> tuple[float, ...]:
            v = tuple(float(x) for x in d[key])
            if len(v) != n:
                raise ValueError(f"swing '{key}' needs {n} values, got {d[key]}")
            return v

        replans = []
        for r in d.get("replans", ()):
            if len(r) != 3:
                raise ValueError(f"swing 'replans' entries need (time, dx, dy), got {r}")
            replans.append(tuple(float(x) for x in r))
        return cls(
            SwingParams(
                start=vec("start", 3),
                target=vec("target", 3),
                apex_z=float(d["apex_z"]),
                t0=float(d["t0"]),
                duration=float(d["duration"]),
                end_velocity_z=float(d["end_velocity_z"]),
                end_acceleration_z=float(d["end_acceleration_z"]),
                descend_speed=float(d["descend_speed"]),
                replans=tuple(replans),
            )
        )
