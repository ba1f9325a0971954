"""Contact detection (paper 6.1: Mercury's limit switches on the passive ankles end a swing
early; DRACO on hardware detects touchdown from the ankle joint velocity).

Mercury's switch sits at the front of its line foot, so a foot that lands heel-first on the edge
of a step carries the robot's weight with the switch open. `LegForceEstimator` gives the normal
force the leg's series-elastic torques imply, and a force above a threshold also counts as
contact (estimator.contact.force_threshold_n).

Contacts are reported per side in `cfg.sides` order.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.config.estimator import Estimator
from wblc_hil.services.estimator.scalar import all_finite, mat_t_vec, quat_xyzw
from wblc_hil.services.robot.model import RobotModel


class ContactDetector:
    """Debounced contact switches: a switch must read closed `close_s` before contact is
    reported, and open `open_s` before lift-off is."""

    def __init__(self, n: int, close_s: float, open_s: float, initial: bool = True):
        if close_s < 0 or open_s < 0:
            raise ValueError(f"debounce times must be >= 0, got close {close_s}, open {open_s}")
        self.n, self.close_s, self.open_s = n, close_s, open_s
        self._state = [bool(initial)] * n
        self._since: list[float | None] = [None] * n  # time the raw reading started to disagree
        self.rejected = 0

    @property
    def state(self) -> np.ndarray:
        """The debounced contact states (a copy)."""
        return np.array(self._state, dtype=bool)

    @classmethod
    def from_config(cls, cfg: RobotConfig, params: Estimator | None = None) -> ContactDetector:
        params = params or cfg.estimator
        return cls(
            len(cfg.sides), cfg.sensors.contact_switch.debounce_s, params.contact.release_debounce_s
        )

    def update(self, t: float, closed, loaded=None) -> np.ndarray:
        """Feed the raw switch readings at time t (and, optionally, per side whether the leg
        carries load, LegForceEstimator: closed or loaded counts as closed); returns the
        debounced contact states."""
        return np.array(self.update_list(t, closed, loaded), dtype=bool)

    def update_list(self, t: float, closed, loaded=None) -> list[bool]:
        """`update`, the states as a list (the estimator's tick: no array round trip)."""
        return self.update_reading(t, self.reading(closed), loaded)

    def reading(self, closed) -> list[bool] | None:
        """The raw switch readings as a list of bools; None if they are not switch readings
        (counted in `rejected`). Raises ValueError on a wrong shape."""
        raw = np.asarray(closed)
        if raw.shape != (self.n,):
            raise ValueError(f"switches: expected shape ({self.n},), got {raw.shape}")
        if raw.dtype.kind != "b":  # (`dtype != bool` builds a dtype per call: 1-2 us)
            if not np.all(np.isin(raw, (0, 1))):
                self.rejected += 1
                return None
            raw = raw.astype(bool)
        return raw.tolist()

    def update_reading(self, t: float, reading: list[bool] | None, loaded=None) -> list[bool]:
        """`update_list` on readings already a list of n bools (`reading`; None: no valid
        reading, the last states kept)."""
        if reading is None:
            return self._state[:]
        if loaded is not None:
            reading = [r or bool(f) for r, f in zip(reading, loaded, strict=True)]
        state, since = self._state, self._since
        if reading == state and since.count(None) == self.n:
            return state[:]  # the usual tick: nothing changes, nothing pending
        for i, r in enumerate(reading):
            if r == state[i]:
                since[i] = None
                continue
            if since[i] is None:
                since[i] = t
            hold = self.close_s if r else self.open_s
            if t - since[i] >= hold:
                state[i] = r
                since[i] = None
        return state[:]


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


class LegForceEstimator:
    """Contact force at each foot from the leg's measured joint torques, quasi-static.

    The leg's rows of M v' + h = S^T tau + J_c^T F (tau: the SEA spring torques, link side)
    without the inertial terms give J_leg^T F = g_leg - tau_leg, with g the generalized gravity
    at the estimated base orientation. Solved in the least-squares sense per leg (Mercury's
    3-joint legs: exactly). The swing leg's own dynamics leave tens of N of error (Mercury:
    p99 ~35 N in swing against hundreds of N of stance load), so this is a contact test, not a
    force sensor.
    """

    def __init__(self, robot: RobotModel):
        self.model = robot.model
        self.data = self.model.createData()  # own data: never clobbers the controller's
        self.frames = list(robot.contact_frames)
        self._q = pin.neutral(self.model)
        self._qi = robot.q_index
        names = robot.joint_names
        self.legs = [
            np.array([i for i, n in enumerate(names) if n.startswith(f"{s}_")])
            for s in robot.cfg.sides
        ]
        self._vi = [robot.v_index[leg] for leg in self.legs]
        # Per leg, for the tick: (contact frame, its joints (indices into the joint vector),
        # (joint, velocity column) pairs, the velocity columns as a slice when contiguous (a
        # view: 0.3 us; fancy indexing costs 2 us), square (3 joints: solve, else lstsq)).
        self._legs = [
            (f, tuple(leg.tolist()), tuple(zip(leg.tolist(), vi.tolist(), strict=True)),
             _as_slice(vi) or vi, len(leg) == 3)
            for f, leg, vi in zip(self.frames, self.legs, self._vi, strict=True)
        ]  # fmt: skip
        self._q_tail = self._qi.tolist() == list(range(7, self.model.nq))
        # `normal_forces` applies: 3-joint legs, the joints right after the base quaternion
        self.unrolled = self._q_tail and all(len(leg) == 3 for leg in self.legs)
        self._feet: list | None = None

    def forces(
        self, rotation: np.ndarray, joint_position: np.ndarray, joint_torque: np.ndarray
    ) -> np.ndarray:
        """(n_sides, 3) force of the ground on each foot, world-aligned; a leg with a
        non-finite joint reading gets NaN."""
        qj = np.asarray(joint_position, dtype=float)
        tau = np.asarray(joint_torque, dtype=float)
        n = len(self._qi)
        if qj.shape != (n,) or tau.shape != (n,):
            raise ValueError(
                f"expected {n} joint positions and torques, got {qj.shape}, {tau.shape}"
            )
        R = np.asarray(rotation, dtype=float)
        if not np.isfinite(R).all():
            return np.full((len(self.frames), 3), np.nan)
        return np.array(self.forces_lists(tuple(R.ravel().tolist()), qj.tolist(), tau.tolist()))

    def forces_lists(
        self, R9, qj: list, tau: list, feet: bool = False, quat: tuple | None = None
    ) -> list[list[float]]:
        """`forces` on lists: R9 a finite row-major rotation, qj and tau per joint. `feet`: also
        keep the contact points in the base frame from this pass, for `foot_in_base` (every
        joint finite; else None). `quat`: R9's quaternion xyzw if known (else computed).

        A non-finite joint is set to 0 for the pass: each leg's rows of g and J depend on that
        leg's own chain only (a tree), so the other leg's force and foot are unaffected."""
        nan = math.nan
        q = self._q
        q_ok = all_finite(qj)
        qv = qj if q_ok else [v if math.isfinite(v) else 0.0 for v in qj]
        if quat is None:
            quat = quat_xyzw(R9)
        if self._q_tail:  # the joints right after the base quaternion: one assignment
            q[3:] = (*quat, *qv)
        else:
            q[3:7] = quat
            q[self._qi] = qv
        m, d = self.model, self.data
        g = pin.computeGeneralizedGravity(m, d, q).tolist()
        pin.computeJointJacobians(m, d, q)  # (getFrameJacobian places its frame from these)
        all_ok = q_ok and all_finite(tau)
        out = []
        for f, leg, pairs, cols, square in self._legs:
            if not (all_ok or all(math.isfinite(qj[j]) and math.isfinite(tau[j]) for j in leg)):
                out.append([nan, nan, nan])
                continue
            J = pin.getFrameJacobian(m, d, f, pin.LOCAL_WORLD_ALIGNED)[:3, cols]
            rhs = [g[c] - tau[j] for j, c in pairs]
            # a 3-joint leg (Mercury) is square: solve; longer legs (DRACO): least squares
            if square:
                out.append(_solve3_transposed(J.tolist(), rhs))
            else:
                out.append(np.linalg.lstsq(J.T, np.array(rhs), rcond=None)[0].tolist())
        self._feet = None
        if feet and q_ok:
            # the base at the origin: a frame's placement is R p_foot^base. updateFramePlacement
            # returns the placement getFrameJacobian set (1.0 us; data.oMf[f] copies: 1.4)
            self._feet = [
                list(mat_t_vec(R9, pin.updateFramePlacement(m, d, f).translation.tolist()))
                for f in self.frames
            ]
        return out

    def normal_forces(self, R9, quat: tuple, qj: list, tau: list) -> list[float]:
        """`forces_lists(R9, qj, tau, feet=True, quat=quat)`'s normal forces (z), the same
        floats, on the usual tick (every joint and torque finite; legs of 3 joints right after
        the base quaternion in q: `unrolled`): no per-leg checks, only the z row of the solve."""
        q = self._q
        q[3:] = (*quat, *qj)
        m, d = self.model, self.data
        g = pin.computeGeneralizedGravity(m, d, q).tolist()
        pin.computeJointJacobians(m, d, q)
        fz, feet = [], []
        for f, _, ((j0, c0), (j1, c1), (j2, c2)), cols, _ in self._legs:
            J = pin.getFrameJacobian(m, d, f, pin.LOCAL_WORLD_ALIGNED)[:3, cols].tolist()
            fz.append(_normal_force3(J, g[c0] - tau[j0], g[c1] - tau[j1], g[c2] - tau[j2]))
            p = pin.updateFramePlacement(m, d, f).translation.tolist()  # R p_foot^base
            feet.append(list(mat_t_vec(R9, p)))
        self._feet = feet
        return fz

    def foot_in_base(self) -> list[list[float]] | None:
        """Contact points in the base frame from the last `forces_lists(..., feet=True)`; None
        if a joint was not finite."""
        return self._feet


def _as_slice(idx: np.ndarray) -> slice | None:
    """idx as a slice if it is a contiguous increasing run, else None."""
    a = idx.tolist()
    if a and a == list(range(a[0], a[0] + len(a))):
        return slice(a[0], a[0] + len(a))
    return None


def _solve3_transposed(J: list, b: list) -> list[float]:
    """F with J^T F = b for a 3x3 J (rows: force axes, columns: joints), by cofactors
    (Cramer's rule): ~40 flops on floats, 1-2 us where np.linalg.solve costs 8. A leg at a
    singular posture (det 0) raises like numpy's solve."""
    (a, b_, c), (d, e, f), (g, h, i) = J  # J^T = [[a, d, g], [b_, e, h], [c, f, i]]
    # cofactors C_rc of J^T (A, B, C the first row's ...); F = C^T b / det
    A, B, C = e * i - f * h, -(b_ * i - c * h), b_ * f - c * e
    det = a * A + d * B + g * C
    if det == 0.0:
        raise np.linalg.LinAlgError("Singular matrix")
    D, E, F = -(d * i - f * g), a * i - c * g, -(a * f - c * d)
    G, H, I_ = d * h - e * g, -(a * h - b_ * g), a * e - b_ * d
    u, v, w = b
    inv = 1.0 / det
    return [(A * u + D * v + G * w) * inv, (B * u + E * v + H * w) * inv,
            (C * u + F * v + I_ * w) * inv]  # fmt: skip


def _normal_force3(J: list, u: float, v: float, w: float) -> float:
    """`_solve3_transposed(J, [u, v, w])[2]`, the same operations: det and the last row."""
    (a, b_, c), (d, e, f), (g, h, i) = J
    C = b_ * f - c * e
    det = a * (e * i - f * h) + d * -(b_ * i - c * h) + g * C
    if det == 0.0:
        raise np.linalg.LinAlgError("Singular matrix")
    return (C * u + -(a * f - c * d) * v + (a * e - b_ * d) * w) * (1.0 / det)


class LegLoadContact:
    """estimator.contact.force_threshold_n: per side, the leg's SEA torques have implied a
    normal force above the threshold for the hold time (LegForceEstimator + LoadDetector).
    One object for the estimator pipeline and the truth-state closed loop."""

    def __init__(self, robot: RobotModel, threshold_n: float, hold_s: float):
        self.estimator = LegForceEstimator(robot)
        self.detector = LoadDetector(len(robot.cfg.sides), threshold_n, hold_s)

    @classmethod
    def from_config(
        cls, cfg: RobotConfig, robot: RobotModel, params: Estimator | None = None
    ) -> LegLoadContact | None:
        """None when the config asks for switches only."""
        c = (params or cfg.estimator).contact
        return (
            None if c.force_threshold_n is None else cls(robot, c.force_threshold_n, c.force_hold_s)
        )

    def update(
        self, t: float, rotation: np.ndarray, joint_position: np.ndarray, joint_torque: np.ndarray
    ) -> np.ndarray:
        """Loaded flags at time t (NaN torques or joints: not loaded, and the hold restarts)."""
        fz = self.estimator.forces(rotation, joint_position, joint_torque)[:, 2]
        return self.detector.update(t, fz)

    def update_lists(
        self, t: float, R9, qj: list, tau: list, quat: tuple | None = None, finite: bool = False
    ) -> list[bool]:
        """`update` on lists (the estimator's tick), R9 a finite row-major rotation (`quat`: its
        quaternion xyzw, if known; `finite`: qj and tau are); the feet of the same pinocchio
        pass are then in `estimator.foot_in_base()`."""
        est = self.estimator
        if finite and quat is not None and est.unrolled:
            return self.detector.update_list(t, est.normal_forces(R9, quat, qj, tau))
        forces = est.forces_lists(R9, qj, tau, feet=True, quat=quat)
        return self.detector.update_list(t, [f[2] for f in forces])


class LoadDetector:
    """Per side: the leg has carried more than `threshold_n` of normal force (LegForceEstimator)
    for `hold_s` without a break. The hold is what keeps a swing leg out: its own oscillation
    through the series-elastic joints reads as up to ~130 N for up to ~9 ms (Mercury stepping
    in place), while a landed foot carries its load for the whole stance."""

    def __init__(self, n: int, threshold_n: float, hold_s: float):
        if threshold_n <= 0 or hold_s < 0:
            raise ValueError(f"need threshold > 0 and hold >= 0, got {threshold_n}, {hold_s}")
        self.threshold, self.hold = float(threshold_n), float(hold_s)
        self._since: list[float | None] = [None] * n  # start of the current run above

    def update(self, t: float, normal_force) -> np.ndarray:
        """Feed the per-side normal forces at time t (NaN: no reading, breaks a run)."""
        return np.array(
            self.update_list(t, np.asarray(normal_force, dtype=float).tolist()), dtype=bool
        )

    def update_list(self, t: float, normal_force: list) -> list[bool]:
        """`update` on a list of floats (NaN compares false: below the threshold)."""
        out, since, thr, hold = [], self._since, self.threshold, self.hold - 1e-12
        for i, f in enumerate(normal_force):
            if not f > thr:
                since[i] = None
                out.append(False)
                continue
            if since[i] is None:
                since[i] = t
            out.append(t - since[i] >= hold)
        return out
