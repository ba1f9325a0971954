"""DynWBC: torque commands from the QP of eq. (11)-(18).

Decision variables, in this order (the paper's, section 4.1.2):

    x = [delta_qdd (nv), F_r (6: right xyz, left xyz), xdd_c (6: right xyz, left xyz)]

    min  F_r' W_r F_r + xdd_c' W_c xdd_c + delta_qdd' W_qdd delta_qdd             (11)
    s.t. U F_r >= 0                          friction pyramid per foot          (12)
         S F_r <= Fz_max                     normal bound per foot              (13)
         xdd_c = J_c qdd + Jc-dot q-dot                                         (14)
         A[:6] qdd + (b + g)[:6] = J_c[:, :6]' F_r      floating-base rows     (15)
         qdd = qdd_cmd + delta_qdd                                              (16)
         tau_min <= (A qdd + b + g - J_c' F_r)[6:] <= tau_max                  (18)

qdd_cmd comes from eq. (17) (`acceleration_command`). A carries the rotor inertia on its
diagonal (model.armature, added by crba). Both feet are always in J_c; contact changes move
only W_r, W_c and Fz_max (`FootWeights`, Table 4). U's normal row fz >= 0 and S F <= Fz_max
are one two-sided row 0 <= fz <= Fz_max. At Fz_max = 0 the cone is the point F = 0, written as
three independent pinned rows (`PointContact.row_bounds`): the paper's rows are degenerate there.

`formulation`:
- "full": the QP above, 24 variables, 12 equalities, 16 inequalities, handed to the solver.
- "reduced": the same QP with (14) and (15) eliminated exactly. Every x satisfying them is
  x = M z + m with z = [delta_qdd_joints, F_r]: delta_qdd_base from (15) (A[:6, :6] is
  invertible), xdd_c from (14). The solver gets min 1/2 z'(M'PM)z + (M'Pm)'z s.t. G M z in
  [l - Gm, u - Gm] (12 variables, no equalities); x is mapped back and every residual is
  reported on the full problem. Same minimiser, since the map is onto the feasible set of the
  equalities.

`contact_model`:
- "soft" (the paper): contacts only through the weights and the bound.
- "hard": adds xdd_c = 0 for the feet in contact as equalities (switching instantly with the
  contact state), the conventional formulation the paper compares against.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.linalg.lapack import dposv

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.config.control import ContactWeights
from wblc_hil.services.wbc.contacts import PointContact
from wblc_hil.services.wbc.qp import (
    DenseQP,
    QPResult,
    QPSolver,
    kkt_residuals,
    make_solver,
    primal_residuals,
)

Formulation = Literal["full", "reduced"]
ContactModel = Literal["soft", "hard"]


@dataclass(slots=True)
class FootWeights:
    """One foot's block of eq. (11) and (13): W_r (x, y, z), W_c, Fz_max. Runtime, per tick."""

    w_r: tuple[float, float, float]
    w_c: float
    fz_max: float

    @classmethod
    def from_config(cls, c: ContactWeights) -> FootWeights:
        return cls(tuple(c.w_r), c.w_c, c.fz_max)

    def check(self) -> None:
        wx, wy, wz = self.w_r
        if not (0 < wx < math.inf and 0 < wy < math.inf and 0 < wz < math.inf) or not (
            0 < self.w_c < math.inf
        ):  # NaN fails every comparison
            raise ValueError(f"weights must be finite and > 0, got w_r={self.w_r} w_c={self.w_c}")
        if not 0 <= self.fz_max < math.inf:
            raise ValueError(f"fz_max must be finite and >= 0, got {self.fz_max}")

    @staticmethod
    def blend(a: FootWeights, b: FootWeights, s: float) -> FootWeights:
        """(1 - s) a + s b, s in [0, 1]: the ramps of Table 4 / section 6.2."""
        s = min(max(float(s), 0.0), 1.0)
        return FootWeights(
            tuple((1 - s) * x + s * y for x, y in zip(a.w_r, b.w_r, strict=True)),
            (1 - s) * a.w_c + s * b.w_c,
            (1 - s) * a.fz_max + s * b.fz_max,
        )


def acceleration_command(
    qdd_des: np.ndarray,
    qd_des: np.ndarray,
    v: np.ndarray,
    delta_q: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
) -> np.ndarray:
    """Eq. (17): qdd_cmd = qdd_d + k_d (qd_d - qd) + k_p (q_d - q), q_d - q = delta_q (tangent)."""
    return qdd_des + kd * (qd_des - v) + kp * delta_q


@dataclass
class DynWBCResult:
    tau: np.ndarray  # n_joints, tau_cmd of eq. (15)
    qdd: np.ndarray  # nv, eq. (16)
    delta_qdd: np.ndarray
    F_r: np.ndarray  # 6
    xdd_c: np.ndarray  # 6
    x: np.ndarray  # full decision vector
    ok: bool
    status: str
    iterations: int
    build_us: float
    solve_us: float
    residuals: dict[str, float]


class DynWBC:
    """QP of eq. (11)-(18) for point-contact (passive-ankle) feet, both always in J_c."""

    def __init__(
        self,
        cfg: RobotConfig,
        *,
        solver: str | QPSolver | None = None,
        formulation: Formulation = "reduced",
        contact_model: ContactModel = "soft",
    ):
        if formulation not in ("full", "reduced"):
            raise ValueError(f"formulation must be 'full' or 'reduced', got {formulation!r}")
        if contact_model not in ("soft", "hard"):
            raise ValueError(f"contact_model must be 'soft' or 'hard', got {contact_model!r}")
        w = cfg.wbc
        self.formulation = formulation
        self.contact_model = contact_model
        self.n_feet = len(cfg.sides)
        self.nj = len(cfg.joint_names)
        self.nv = 6 + self.nj
        self.nf = 3 * self.n_feet
        self.n = self.nv + 2 * self.nf
        self.contact = PointContact(w.mu)
        self.n_cone = self.contact.U.shape[0]
        self.w_qdd = w.w_qdd
        lo = np.array([cfg.actuator_of(j).torque_limit[0] for j in cfg.joint_names])
        hi = np.array([cfg.actuator_of(j).torque_limit[1] for j in cfg.joint_names])
        self.tau_min = np.maximum(lo, -w.qp_torque_limit)
        self.tau_max = np.minimum(hi, w.qp_torque_limit)
        self._tol, self._max_iter = w.qp_tolerance, w.qp_max_iter
        self._solver_spec = solver if solver is not None else w.solver
        self._problems: dict[tuple[bool, ...], tuple[DenseQP, DenseQP | None, QPSolver]] = {}
        # index ranges
        nv, nf = self.nv, self.nf
        self.i_dq = slice(0, nv)
        self.i_F = slice(nv, nv + nf)
        self.i_xc = slice(nv + nf, nv + 2 * nf)
        self.nz = self.nj + nf
        self._tau_rows = slice(self.n_feet * self.n_cone, None)
        # reduced form: [delta_qdd; xdd_c] = K z + k0, joint rows of delta_qdd are z's own
        self._K = np.zeros((nv + nf, self.nz))
        self._K[6:nv, : self.nj] = np.eye(self.nj)
        self._k0 = np.zeros(nv + nf)
        self._kw = np.full(nv + nf, 2.0 * self.w_qdd)
        self._rhs = np.zeros((6, self.nj + nf + 1))
        self._p = np.full(self.n, 2.0 * self.w_qdd)
        self._G_tau = np.zeros((self.nj, self.nz))
        self._tau_off = np.zeros(self.nj)
        self._inputs: tuple | None = None
        self._full_ready = False
        self._last_key: tuple[bool, ...] = ()
        self._hard_rows = np.zeros(0, dtype=int)
        self._last_fz: dict[int, list[float | None]] = {}  # per DenseQP: Fz_max last written

    @property
    def solver_name(self) -> str:
        s = self._solver_spec
        return s if isinstance(s, str) else s.name

    def _problem(self, stance: tuple[bool, ...]) -> tuple[DenseQP, DenseQP | None, QPSolver]:
        key = stance if self.contact_model == "hard" else ()
        if key not in self._problems:
            n_hard = 3 * sum(key)
            full = DenseQP(self.n, 12 + n_hard, self.n_feet * self.n_cone + self.nj)
            # constant structure: eq. (14) identity on xdd_c, U on F_r, hard rows select xdd_c
            full.A[:6, self.i_xc] = np.eye(self.nf)
            for k in range(self.n_feet):
                r = slice(k * self.n_cone, (k + 1) * self.n_cone)
                full.G[r, self.nv + 3 * k : self.nv + 3 * k + 3] = self.contact.U
            row = 12
            for k, on in enumerate(key):
                if on:
                    full.A[row : row + 3, self.nv + self.nf + 3 * k :][:, :3] = np.eye(3)
                    row += 3
            reduced = None
            if self.formulation == "reduced":
                reduced = DenseQP(self.nz, n_hard, full.n_in)
                for k in range(self.n_feet):  # U acts on F_r = z[nj:] directly: constant rows
                    r = slice(k * self.n_cone, (k + 1) * self.n_cone)
                    reduced.G[r, self.nj + 3 * k : self.nj + 3 * k + 3] = self.contact.U
            spec = self._solver_spec
            solver = make_solver(spec, self._tol, self._max_iter) if isinstance(spec, str) else spec
            self._problems[key] = (full, reduced, solver)
        if key != self._last_key:
            self._last_key = key
            self._hard_rows = np.array(
                [3 * k + i for k, on in enumerate(key) if on for i in range(3)], dtype=int
            )
        return self._problems[key]

    def solve(
        self,
        qdd_cmd: np.ndarray,
        A: np.ndarray,
        h: np.ndarray,
        Jc: np.ndarray,
        Jc_dot_qdot: np.ndarray,
        feet: Sequence[FootWeights],
        contact: Sequence[bool] = (True, True),
        *,
        kkt: bool = False,
    ) -> DynWBCResult:
        """One QP. A: mass matrix (nv x nv), h = b + g, Jc (6 x nv), Jc_dot_qdot (6).

        `contact` is used only by the hard-contact variant. Residuals of the full problem:
        equality and inequality always; with `kkt=True` also stationarity and
        complementarity (multipliers lifted to the full problem; costs ~100 us, for tests).
        """
        clock = time.perf_counter
        t0 = clock()
        if len(feet) != self.n_feet:
            raise ValueError(f"need {self.n_feet} FootWeights (right, left), got {len(feet)}")
        for f in feet:
            f.check()
        if not math.isfinite(qdd_cmd.sum() + h.sum()):
            raise ValueError("DynWBC: non-finite acceleration command or dynamics")
        hard = self.contact_model == "hard"
        full, reduced, solver = self._problem(tuple(bool(c) for c in contact) if hard else ())
        self._inputs = (qdd_cmd, A, h, Jc, Jc_dot_qdot, feet)
        # cost (11): 1/2 x'Px with P = 2 W, so the objective equals eq. (11)
        p, nv, nf = self._p, self.nv, self.nf
        for k, f in enumerate(feet):
            p[nv + 3 * k : nv + 3 * k + 3] = f.w_r
            p[nv + nf + 3 * k : nv + nf + 3 * k + 3] = f.w_c
        p[nv:] *= 2.0
        Aq = A @ qdd_cmd
        Aq += h
        if reduced is None:
            self._fill_full(full, qdd_cmd, A, Aq, Jc, Jc_dot_qdot, feet)
            self._full_ready = True
            t1 = clock()
            res = solver.solve(full)
            t2 = clock()
            x = res.x
            residuals = self.kkt(x, res) if kkt else primal_residuals(full, x)
            qdd = qdd_cmd + x[self.i_dq]
            tau = A[6:] @ qdd
            tau += h[6:]
            tau -= Jc[:, 6:].T @ x[self.i_F]
        else:
            self._full_ready = False
            self._fill_reduced(reduced, qdd_cmd, A, Aq, Jc, Jc_dot_qdot, feet)
            t1 = clock()
            res = solver.solve(reduced)
            t2 = clock()
            z = res.x
            x = self._lift_x(z)
            qdd = qdd_cmd + x[self.i_dq]
            # the torque rows of (18) are rows of G: tau = G_tau z + offset, no second product
            gz = reduced.G @ z
            tau = gz[self._tau_rows]
            tau += self._tau_off
            if kkt:
                residuals = self.kkt(x, res)
            else:
                # G rows are the full problem's rows; (14)-(15) hold by construction of x
                residuals = primal_residuals(reduced, z, gz)
        self.last_x, self.last_result = x, res
        ok = res.ok and math.isfinite(tau.sum())
        return DynWBCResult(
            tau=tau,
            qdd=qdd,
            delta_qdd=x[self.i_dq],
            F_r=x[self.i_F],
            xdd_c=x[self.i_xc],
            x=x,
            ok=ok,
            status=res.status,
            iterations=res.iterations,
            build_us=(t1 - t0) * 1e6,
            solve_us=(t2 - t1) * 1e6,
            residuals=residuals,
        )

    def _fill_full(self, full, qdd_cmd, A, Aq, Jc, Jc_dot_qdot, feet) -> None:
        """The paper's QP, eq. (11)-(18), into `full` (constant blocks set in `_problem`)."""
        i_dq, i_F = self.i_dq, self.i_F
        full.P.T.reshape(-1)[:: self.n + 1] = self._p  # diagonal of P (F-ordered view)
        # (14): -Jc delta_qdd + xdd_c = Jc qdd_cmd + Jc-dot q-dot
        full.A[:6, i_dq] = -Jc
        full.b[:6] = Jc @ qdd_cmd + Jc_dot_qdot
        # (15) floating-base rows: A[:6] delta_qdd - Jc[:, :6]' F = -(A[:6] qdd_cmd + h[:6])
        full.A[6:12, i_dq] = A[:6]
        full.A[6:12, i_F] = -Jc[:, :6].T
        full.b[6:12] = -Aq[:6]
        self._cone_bounds(full, feet)  # (12)-(13)
        # (18): tau = A[6:] qdd_cmd + h[6:] + A[6:] delta_qdd - Jc[:, 6:]' F
        r = self._tau_rows
        full.G[r, i_dq] = A[6:]
        full.G[r, i_F] = -Jc[:, 6:].T
        full.l[r] = self.tau_min - Aq[6:]
        full.u[r] = self.tau_max - Aq[6:]

    def _cone_bounds(self, qp: DenseQP, feet: Sequence[FootWeights]) -> None:
        """(12)-(13): U F >= 0 with fz <= Fz_max per foot; F = 0 by independent rows if
        Fz_max = 0 (see services.wbc.contacts: the collapsed cone is degenerate otherwise)."""
        nc, last = self.n_cone, self._last_fz.setdefault(id(qp), [None] * self.n_feet)
        for k, f in enumerate(feet):
            if f.fz_max != last[k]:  # rewrite only on change (weights ramp a few ticks)
                self.contact.row_bounds(
                    f.fz_max, qp.l[k * nc : (k + 1) * nc], qp.u[k * nc : (k + 1) * nc]
                )
                last[k] = f.fz_max

    def _fill_reduced(self, red, qdd_cmd, A, Aq, Jc, Jc_dot_qdot, feet) -> None:
        """The same QP in z = [delta_qdd_joints, F_r] after eliminating (14) and (15).

        K (nv + 6 x nz), k0: [delta_qdd; xdd_c] = K z + k0 on the equalities' solution set;
        the base rows of delta_qdd solve (15), the xdd_c rows are (14).
        """
        nj, nv, nf = self.nj, self.nv, self.nf
        K, k0, rhs = self._K, self._k0, self._rhs
        np.negative(A[:6, 6:], out=rhs[:, :nj])
        rhs[:, nj : nj + nf] = Jc[:, :6].T
        np.negative(Aq[:6], out=rhs[:, -1])
        # A[:6, :6] (base inertia block) is symmetric positive definite: Cholesky solve
        _, X, info = dposv(A[:6, :6], rhs)
        if info != 0:
            raise np.linalg.LinAlgError(f"base inertia block not positive definite (info {info})")
        K[:6] = X[:, :-1]
        k0[:6] = X[:, -1]
        Kq, kq = K[:nv], k0[:nv]
        np.matmul(Jc, Kq, out=K[nv:])
        k0[nv:] = Jc @ (kq + qdd_cmd)
        k0[nv:] += Jc_dot_qdot
        kw = self._kw
        kw[nv:] = self._p[nv + nf :]  # W_c rows; W_qdd rows are constant
        Kw = K.T * kw
        np.matmul(Kw, K, out=red.P)
        red.P.T.reshape(-1)[nj * (self.nz + 1) :: self.nz + 1] += self._p[nv : nv + nf]
        np.matmul(Kw, k0, out=red.c)
        # (18) torque rows: A[6:] (K_dq z + k0_dq) - Jc[:, 6:]' F + Aq[6:]
        G_t = self._G_tau
        np.matmul(A[6:], Kq, out=G_t)
        G_t[:, nj:] -= Jc[:, 6:].T
        red.G[self._tau_rows] = G_t
        off = self._tau_off
        np.matmul(A[6:], kq, out=off)
        off += Aq[6:]
        np.subtract(self.tau_min, off, out=red.l[self._tau_rows])
        np.subtract(self.tau_max, off, out=red.u[self._tau_rows])
        self._cone_bounds(red, feet)  # (12)-(13)
        if red.n_eq:  # hard contact: xdd_c = 0 rows of the feet in contact
            rows = self._hard_rows
            red.A[:] = K[nv + rows]
            red.b[:] = -k0[nv + rows]

    def _lift_x(self, z: np.ndarray) -> np.ndarray:
        """Full decision vector x = [delta_qdd, F_r, xdd_c] from the reduced z."""
        nv = self.nv
        dq_xc = self._K @ z + self._k0
        return np.concatenate([dq_xc[:nv], z[self.nj :], dq_xc[nv:]])

    def full_problem(self) -> DenseQP:
        """The paper's QP (eq. 11-18) of the last `solve`, built if the reduced form was used.

        Valid until the next `solve` (it reads the arrays that call was given)."""
        if self._inputs is None:
            raise RuntimeError("no QP solved yet")
        full = self._problems[self._last_key][0]
        if not self._full_ready:
            qdd_cmd, A, h, Jc, Jc_dot_qdot, feet = self._inputs
            self._fill_full(full, qdd_cmd, A, A @ qdd_cmd + h, Jc, Jc_dot_qdot, feet)
            self._full_ready = True
        return full

    def kkt(self, x: np.ndarray, res: QPResult) -> dict[str, float]:
        """KKT residuals of the last full problem at x, with the solver's multipliers.

        Reduced formulation: G rows are the full problem's rows, so their multipliers carry
        over; the eliminated equalities' multipliers follow from stationarity (least squares)
        and any mismatch left shows up in the stationarity residual."""
        full = self.full_problem()
        if self.formulation == "full":
            return kkt_residuals(full, res)
        g = full.P @ x + full.c + full.G.T @ res.z
        y = -np.linalg.lstsq(full.A.T, g, rcond=None)[0]
        lifted = QPResult(x, y, res.z, np.zeros(full.n), res.ok, res.status, res.iterations, 0.0)
        return kkt_residuals(full, lifted)
