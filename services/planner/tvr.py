"""Time-to-velocity-reversal (TVR) footstep planner, paper section 4.3 and eq. (25)-(28).

Sign convention used everywhere in this package (per horizontal axis, state x = [x, xd]
relative to the target x_des, the LIP of eq. (21)-(24)):

    p = x + (xd / omega) coth(omega t') + kappa (x - x_des)            (eq. 26, with a target)
      = K [x - x_des, xd] + x_des,      K = [1 + kappa, coth(omega t') / omega]   (eq. 28)
    x_{k+1} = (A + B K) x_k                                            (eq. 27)

kappa > 0 steps *further* out than pure velocity reversal when the CoM is away from the
target, so the reversed motion carries it back: Table 1's kappa = 0.16 gives |eig| < 1, while
kappa = -0.16 is unstable (tests/services/planner/test_tvr.py). The authors' code writes the
same term as -kappa (x_des - x). Eq. (34) of the paper writes A_c = A - B K; with eq. (24)'s
B and eq. (29)'s p = K x that is a sign slip (A - B K has an eigenvalue near 6), so the
uncertainty analysis uses A_c = A + B K.

Stepping in place needs a lateral step width. Eq. (26) alone has no period-2 orbit of nonzero
width unless A + B K has the eigenvalue -1 (t' = T / 2, a neutral sway mode whose width
random-walks): with t' > T / 2 the sway decays until every step is held apart only by the
minimum lateral step limit, a clipping nonlinearity that turns each estimation error into a
wandering step width. An optional nominal width w (cfg.planner.step_width) adds a lateral
offset s b to eq. (26), s = +1 for a left swing and -1 for a right one; b is chosen so that
the period-2 fixed point of eq. (27) (x_{k+1} = -x_k) lands the feet at +/- w / 2 about the
target:

    b = (w / 2) / (1 - K (I + A + B K)^-1 B)          (A, B of eq. 23-24 over one step T)

The offset does not change A + B K, so the stability and uncertainty analysis of section 5
hold as they are; the sway converges to that orbit at the eigenvalue rate. w = 0 is eq. (26).

Heading frame (issue 14; DRACO turns with its hip yaw): a walking target has a planned heading
psi(t) = heading + yaw_rate (t - t0) and its velocity is in that frame (`WalkingTarget`).
Eq. (26) acts per axis of the planned heading at landing, sagittal x and lateral y (t' and kappa
differ per axis): p = R(psi) K [R(psi)' x, R(psi)' xd; R(psi)' x_des]. With psi = 0 no rotation
is computed at all, so a plan without a heading is bit-identical to the world-axes one.

Step limits (Fig. 10 caption) are applied relative to the stance foot, in its heading frame:
forward offset in step_limits.x, and the lateral distance toward the swing side in
step_limits.y = (min, max): a right swing lands min..max to the right (-y) of the left
stance foot, a left swing min..max to the left (+y). The minimum keeps the legs apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from wblc_hil.services.planner.lip import lip_matrices, lip_omega, lip_state

SIDES = ("right", "left")


def lateral_sign(swing_side: str) -> float:
    """+1 if the swing foot lands on the +y side of the stance foot (left), -1 for right."""
    if swing_side not in SIDES:
        raise ValueError(f"swing side must be one of {SIDES}, got {swing_side!r}")
    return 1.0 if swing_side == "left" else -1.0


def tvr_gain(omega: float, t_prime: float, kappa: float) -> NDArray:
    """K (1x2) of eq. (28): p = K [x, xd] with the target at the origin."""
    if t_prime <= 0:
        raise ValueError(f"t_prime must be > 0, got {t_prime}")
    return np.array([[1.0 + kappa, 1.0 / (omega * np.tanh(omega * t_prime))]])


def closed_loop_matrix(omega: float, duration: float, t_prime: float, kappa: float) -> NDArray:
    """A + B K of eq. (27) for step time T = duration."""
    a, b = lip_matrices(omega, duration)
    return a + b @ tvr_gain(omega, t_prime, kappa)


def step_width_offset(
    omega: float, duration: float, t_prime: float, kappa: float, width: float
) -> float:
    """Lateral offset b that gives eq. (27) a period-2 orbit with feet +/- width / 2 apart."""
    if width == 0.0:
        return 0.0
    a, b = lip_matrices(omega, duration)
    k = tvr_gain(omega, t_prime, kappa)
    m = np.eye(2) + a + b @ k
    if abs(np.linalg.det(m)) < 1e-9:
        # an eigenvalue of A + B K at -1: the period-2 (sway) mode is neutral, e.g. t' = T / 2
        raise ValueError(
            f"no step-width orbit: A + BK has an eigenvalue at -1 for T = {duration:.4f} s, "
            f"t' = {t_prime} (the sway mode is neutral; move t' away from T / 2)"
        )
    gain = 1.0 - float((k @ np.linalg.solve(m, b))[0, 0])
    return 0.5 * width / gain


def closed_loop_eigenvalues(omega: float, duration: float, t_prime: float, kappa: float) -> NDArray:
    """Magnitudes of the eigenvalues of A + B K (eq. 27), sorted descending."""
    ev = np.linalg.eigvals(closed_loop_matrix(omega, duration, t_prime, kappa))
    return np.sort(np.abs(ev))[::-1]


@dataclass(frozen=True)
class StepLimits:
    """Landing limits relative to the stance foot (Fig. 10 caption); see module docstring."""

    x: tuple[float, float]
    lateral: tuple[float, float]

    def __post_init__(self) -> None:
        if not self.x[0] < self.x[1]:
            raise ValueError(f"step x range must be (low < high), got {self.x}")
        if not 0 <= self.lateral[0] < self.lateral[1]:
            raise ValueError(f"lateral range must be 0 <= min < max, got {self.lateral}")

    def clip(
        self, p: ArrayLike, stance: ArrayLike, swing_side: str, heading: float = 0.0
    ) -> tuple[NDArray, tuple[bool, bool]]:
        """Project the landing point p (x, y) onto the feasible box; returns (p, clipped_xy)."""
        p, stance = np.asarray(p, dtype=float)[:2], np.asarray(stance, dtype=float)[:2]
        c, s = np.cos(heading), np.sin(heading)
        rot = np.array([[c, -s], [s, c]])  # heading frame -> world
        d = rot.T @ (p - stance)
        sign = lateral_sign(swing_side)
        fwd = float(np.clip(d[0], *self.x))
        lat = float(np.clip(sign * d[1], *self.lateral))
        clipped = (fwd != d[0], lat != sign * d[1])
        return stance + rot @ np.array([fwd, sign * lat]), clipped

    def contains(
        self,
        p: ArrayLike,
        stance: ArrayLike,
        swing_side: str,
        heading: float = 0.0,
        tol: float = 1e-12,
    ) -> bool:
        """True if p satisfies the limits (to tol)."""
        p, stance = np.asarray(p, dtype=float)[:2], np.asarray(stance, dtype=float)[:2]
        c, s = np.cos(heading), np.sin(heading)
        d = np.array([[c, s], [-s, c]]) @ (p - stance)
        lat = lateral_sign(swing_side) * d[1]
        return bool(
            self.x[0] - tol <= d[0] <= self.x[1] + tol
            and self.lateral[0] - tol <= lat <= self.lateral[1] + tol
        )


def rotation(angle: float) -> NDArray:
    """2-D rotation by `angle` (rad): heading frame -> world."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class WalkingTarget:
    """A moving target x_des(t) for the kappa term of eq. (26), with a planned heading.

    The heading psi(t) = heading + yaw_rate (t - t0) (rad, world yaw); `velocity` is in the
    heading frame (forward, left), so x_des moves along an arc when yaw_rate != 0:

        x_des(t) = position + int_t0^t R(psi(s)) velocity ds.

    With heading = yaw_rate = 0 (every Mercury scenario) this is position + velocity (t - t0),
    computed exactly as before, and the heading frame is the world frame."""

    position: tuple[float, float]
    velocity: tuple[float, float] = (0.0, 0.0)
    t0: float = 0.0
    heading: float = 0.0
    yaw_rate: float = 0.0

    @property
    def turns(self) -> bool:
        """True if the heading frame is not the world frame at some time."""
        return self.heading != 0.0 or self.yaw_rate != 0.0

    def heading_at(self, t: float) -> float:
        """Planned heading psi(t), rad."""
        if self.yaw_rate == 0.0:
            return self.heading
        return self.heading + self.yaw_rate * (t - self.t0)

    def at(self, t: float) -> NDArray:
        p, v = np.asarray(self.position, float), np.asarray(self.velocity, float)
        if self.yaw_rate == 0.0:
            if self.heading == 0.0:
                return p + v * (t - self.t0)
            return p + rotation(self.heading) @ v * (t - self.t0)
        # closed form of the integral: int R(psi0 + w s) ds = [[C, -S], [S, C]]
        w, psi0 = self.yaw_rate, self.heading
        psi = psi0 + w * (t - self.t0)
        c = (np.sin(psi) - np.sin(psi0)) / w
        s = (np.cos(psi0) - np.cos(psi)) / w
        return p + np.array([[c, -s], [s, c]]) @ v

    def velocity_at(self, t: float) -> NDArray:
        """World velocity of x_des at t: R(psi(t)) velocity."""
        v = np.asarray(self.velocity, float)
        if not self.turns:
            return v
        return rotation(self.heading_at(t)) @ v

    def to_dict(self) -> dict[str, Any]:
        d = {"position": list(self.position), "velocity": list(self.velocity), "t0": self.t0}
        if self.turns:
            d |= {"heading": self.heading, "yaw_rate": self.yaw_rate}
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> WalkingTarget:
        """Inverse of to_dict; refuses anything but 2 + 2 + 1 (+ 2) finite numbers."""
        pos = tuple(float(v) for v in d["position"])
        vel = tuple(float(v) for v in d["velocity"])
        t0 = float(d["t0"])
        heading, rate = float(d.get("heading", 0.0)), float(d.get("yaw_rate", 0.0))
        if (
            len(pos) != 2
            or len(vel) != 2
            or not np.all(np.isfinite([*pos, *vel, t0, heading, rate]))
        ):
            raise ValueError(f"a walking target needs 2 + 2 + 1 (+ 2) finite numbers, got {d}")
        return cls(pos, vel, t0, heading, rate)


@dataclass(frozen=True)
class Footstep:
    """One TVR decision: the landing point and what it was computed from."""

    position: NDArray  # (2,) landing point after the step limits, world x-y
    unclipped: NDArray  # (2,) eq. (26) with the step-width offset, before the limits
    clipped: tuple[bool, bool]
    landing_time: float
    predicted_com: NDArray  # (2,) CoM position at landing_time (LIP prediction)
    predicted_vel: NDArray  # (2,) CoM velocity at landing_time
    target: NDArray  # (2,) x_des at landing_time


class TVRPlanner:
    """Footstep from the CoM state at mid-swing: LIP prediction to landing, eq. (26), limits."""

    def __init__(
        self,
        height: float,
        gravity: float,
        t_prime: tuple[float, float],
        kappa: tuple[float, float],
        limits: StepLimits,
        step_width: float = 0.0,
        step_time: float | None = None,
    ) -> None:
        """step_width: nominal lateral distance of the feet stepping in place (module doc);
        step_time: the step period T it is computed for (needed if step_width > 0)."""
        self.height = height
        self.omega = lip_omega(gravity, height)
        self.t_prime = np.asarray(t_prime, dtype=float)
        self.kappa = np.asarray(kappa, dtype=float)
        if self.t_prime.shape != (2,) or self.kappa.shape != (2,):
            raise ValueError("t_prime and kappa need one value per axis (x, y)")
        if np.any(self.t_prime <= 0):
            raise ValueError(f"t_prime must be > 0, got {t_prime}")
        self.limits = limits
        # k_d = coth(omega t') / omega per axis, eq. (26)
        self.k_d = 1.0 / (self.omega * np.tanh(self.omega * self.t_prime))
        if step_width < 0:
            raise ValueError(f"step width must be >= 0, got {step_width}")
        if step_width > 0 and (step_time is None or step_time <= 0):
            raise ValueError("a step width needs the step time T > 0")
        self.lateral_offset = (
            step_width_offset(
                self.omega, step_time, float(self.t_prime[1]), float(self.kappa[1]), step_width
            )
            if step_width > 0
            else 0.0
        )

    @classmethod
    def from_config(cls, planner_cfg) -> TVRPlanner:
        """From cfg.planner (services.config.control.Planner)."""
        lim = planner_cfg.step_limits
        return cls(
            planner_cfg.height,
            planner_cfg.gravity,
            planner_cfg.t_prime,
            planner_cfg.kappa,
            StepLimits(x=tuple(lim.x), lateral=tuple(lim.y)),
            step_width=planner_cfg.step_width,
            step_time=planner_cfg.step_time_s,
        )

    def raw_footstep(self, com: ArrayLike, vel: ArrayLike, target: ArrayLike) -> NDArray:
        """Eq. (26) with a target: p = x + xd coth(w t') / w + kappa (x - x_des), per axis."""
        com, vel, target = (np.asarray(a, dtype=float)[:2] for a in (com, vel, target))
        return com + self.k_d * vel + self.kappa * (com - target)

    def predict(
        self, com: ArrayLike, vel: ArrayLike, stance: ArrayLike, horizon: float
    ) -> tuple[NDArray, NDArray]:
        """CoM x-y state after `horizon` seconds on the stance foot (exact LIP, eq. 21)."""
        if horizon < 0:
            raise ValueError(f"prediction horizon must be >= 0, got {horizon}")
        com, vel, stance = (np.asarray(a, dtype=float)[:2] for a in (com, vel, stance))
        return lip_state(com, vel, stance, self.omega, horizon)

    def plan(
        self,
        time: float,
        com: ArrayLike,
        vel: ArrayLike,
        stance: ArrayLike,
        swing_side: str,
        horizon: float,
        target: WalkingTarget,
        heading: float = 0.0,
    ) -> Footstep:
        """Predict the CoM to landing (time + horizon), apply eq. (26) in the target's planned
        heading frame at landing, then the step-width offset and the step limits in the
        measured heading frame (`heading`: the legs' geometry)."""
        for name, a in (("com", com), ("vel", vel), ("stance", stance)):
            if not np.all(np.isfinite(np.asarray(a, dtype=float)[:2])):
                raise ValueError(f"TVR input {name} is not finite: {a}")
        xc, vc = self.predict(com, vel, stance, horizon)
        t_land = time + horizon
        x_des = target.at(t_land)
        psi = target.heading_at(t_land)
        if psi == 0.0:  # the heading frame is the world frame (no rotation: bit-identical)
            raw = self.raw_footstep(xc, vc, x_des)
        else:
            # eq. (26) per axis of the planned heading frame (sagittal x, lateral y): rotate
            # the LIP state and the target in, apply the gains, rotate the point back
            rot = rotation(psi)
            raw = rot @ self.raw_footstep(rot.T @ xc, rot.T @ vc, rot.T @ x_des)
        if self.lateral_offset:
            c, s = np.cos(heading), np.sin(heading)
            raw = raw + lateral_sign(swing_side) * self.lateral_offset * np.array([-s, c])
        p, clipped = self.limits.clip(raw, stance, swing_side, heading)
        return Footstep(p, raw, clipped, t_land, xc, vc, x_des)

    def closed_loop(self, duration: float, axis: int = 0) -> NDArray:
        """A + B K (eq. 27) of one axis for step time T = duration."""
        return closed_loop_matrix(
            self.omega, duration, float(self.t_prime[axis]), float(self.kappa[axis])
        )

    def eigenvalues(self, duration: float, axis: int = 0) -> NDArray:
        """|eig(A + B K)| of one axis, sorted descending."""
        return closed_loop_eigenvalues(
            self.omega, duration, float(self.t_prime[axis]), float(self.kappa[axis])
        )
