"""DynWBC: torque commands from the QP of eq. (11)-(18).

Decision variables, in this order (the paper's, section 4.1.2):

    x = [delta_qdd (nv), F_r (nf: right, left), xdd_c (nf: right, left)]

    min  F_r' W_r F_r + xdd_c' W_c xdd_c + delta_qdd' W_qdd delta_qdd             (11)
    s.t. U F_r >= 0                          friction cone per foot             (12)
         S F_r <= Fz_max                     normal bound per foot              (13)
         xdd_c = J_c qdd + Jc-dot q-dot                                         (14)
         A[:6] qdd + (b + g)[:6] = J_c[:, :6]' F_r      floating-base rows     (15)
         qdd = qdd_cmd + delta_qdd                                              (16)
         tau_min <= (A qdd + b + g - J_c' F_r)[6:] <= tau_max                  (18)

Contacts (services.wbc.contacts, one model per foot, `contacts_from_config`):
- point (`PointContact`, Mercury, DRACO): 3 rows, the world-aligned force at the contact
  point; J_c its world-aligned linear Jacobian, Jc-dot q-dot its classical acceleration at
  qdd = 0; U the friction pyramid. nf = 6 for two point feet (the paper's case).
- surface (`SurfaceContact`, actuated ankles): 6 rows, the wrench (force; moment about the
  sole centre) in the sole frame's own axes, U the contact wrench cone. The Jacobian is
  rotated, not the wrench: J_c is the sole frame's 6-D body Jacobian (pinocchio LOCAL), so
  J_c' F_r is the wrench's generalized force, the cone's rows U are constant, and xdd_c is
  the sole's spatial acceleration in its own axes, d/dt (J_c v) (`RobotModel.
  frame_motion_local`). W_r per row: `SurfaceContact.reaction_weights`; W_c on all 6 rows.
Feet are laid out in F_r, xdd_c and J_c by their `dim`, in order (`f_rows`).

W_qdd is diagonal: cfg.wbc.w_qdd on the joints' rows, cfg.wbc.w_qdd_base on the floating
base's (default w_qdd, the paper's uniform weight; DRACO lowers it so that the relaxation
eq. (15) needs is taken from the torso rather than the heavy swing leg, configs/robots/draco.yaml).

qdd_cmd comes from eq. (17) (`acceleration_command`). A carries the rotor inertia on its
diagonal (model.armature, added by crba). Both feet are always in J_c; contact changes move
only W_r, W_c and Fz_max (`FootWeights`, Table 4). U's normal row fz >= 0 and S F <= Fz_max
are one two-sided row 0 <= fz <= Fz_max (the row a ramp of Fz_max moves). At Fz_max = 0 the
cone is the point F = 0, written as `dim` independent pinned rows (`row_bounds` in
services.wbc.contacts): the paper's rows are degenerate there.

`formulation`:
- "full": the QP above, handed to the solver: nv + 2 nf variables, nf + 6 equalities, the
  cone rows and nj torque rows (Mercury: 24 variables, 12 equalities, 16 inequalities).
- "reduced": the same QP with (14) and (15) eliminated exactly. Every x satisfying them is
  x = E [z; 1] with z = [delta_qdd_joints, F_r]: delta_qdd_base from (15) (A[:6, :6] is
  invertible), xdd_c from (14), the other rows of E select z. With P = diag(p) of eq. (11),
  1/2 x'Px = 1/2 [z; 1]'(S'S)[z; 1], S = diag(sqrt p) E, so one product S'S gives the
  solver's min 1/2 z'P_z z + c_z'z; the torque rows (18) are T [z; 1] and the cone rows act
  on z directly (nj + nf variables, Mercury's 12; no equalities). E carries T as extra rows
  (zero weight), so one product E [z; 1] maps the solution back to x and tau; every
  residual is reported on the full problem. Same minimiser, since the map is onto the
  feasible set of the equalities.

`contact_model`:
- "soft" (the paper): contacts only through the weights and the bound.
- "hard": adds xdd_c = 0 for the feet in contact as equalities (switching instantly with the
  contact state), the conventional formulation the paper compares against.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Literal, Protocol

import numpy as np

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.config.control import ContactWeights
from wblc_hil.services.wbc import kernels
from wblc_hil.services.wbc.contacts import Contact, contacts_from_config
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


def check_foot_weights(w_r: Sequence[float], w_c: float, fz_max: float) -> None:
    """ValueError unless W_r, W_c are finite and > 0 and Fz_max finite and >= 0."""
    wx, wy, wz = w_r
    if not (0 < wx < math.inf and 0 < wy < math.inf and 0 < wz < math.inf) or not (
        0 < w_c < math.inf
    ):  # NaN fails every comparison
        raise ValueError(f"weights must be finite and > 0, got w_r={w_r} w_c={w_c}")
    if not 0 <= fz_max < math.inf:
        raise ValueError(f"fz_max must be finite and >= 0, got {fz_max}")


class FootWeightsLike(Protocol):
    """What DynWBC reads of a foot's weights (`FootWeights`, or the planner's own)."""

    w_r: Sequence[float]
    w_c: float
    fz_max: float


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
        check_foot_weights(self.w_r, self.w_c, self.fz_max)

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
    """Eq. (17): qdd_cmd = qdd_d + k_d (qd_d - qd) + k_p (q_d - q), q_d - q = delta_q (tangent).
    All nv-vectors (the gains per DoF)."""
    out = np.empty(v.shape[0])
    kernels.acceleration_command(qdd_des, qd_des, v, delta_q, kp, kd, out)
    return out


@dataclass
class DynWBCResult:
    tau: np.ndarray  # n_joints, tau_cmd of eq. (15)
    qdd: np.ndarray  # nv, eq. (16)
    delta_qdd: np.ndarray
    F_r: np.ndarray  # nf: per foot its force (point) or sole-frame wrench (surface)
    xdd_c: np.ndarray  # nf: per foot, eq. (14)
    ok: bool
    status: str
    iterations: int
    build_us: float
    solve_us: float
    # the residuals, or a function computing them from this result (reduced form: on demand,
    # a diagnostic the control loop does not read)
    _residuals: dict[str, float] | Callable[[], dict[str, float]] = field(repr=False)
    _x: np.ndarray | None = field(default=None, repr=False)

    @property
    def x(self) -> np.ndarray:
        """The full decision vector [delta_qdd, F_r, xdd_c]."""
        if self._x is None:
            self._x = np.concatenate((self.delta_qdd, self.F_r, self.xdd_c))
        return self._x

    @property
    def residuals(self) -> dict[str, float]:
        """Infinity norms of the full problem's equality and inequality residuals."""
        r = self._residuals
        if callable(r):
            r = self._residuals = r()
        return r


class _Problem:
    """One contact key's QPs (the paper's and the reduced one), its solver, and views into
    the QP arrays that the per-tick fill writes (cut once, not every tick)."""

    def __init__(self, full: DenseQP, reduced: DenseQP | None, solver: QPSolver, dyn: DynWBC):
        self.full, self.reduced, self.solver = full, reduced, solver
        tau = dyn._tau_rows
        self.fz: dict[int, list[float | None]] = {id(full): [None] * dyn.n_feet}
        if reduced is not None:
            self.fz[id(reduced)] = [None] * dyn.n_feet
            self.G_tau, self.l_tau, self.u_tau = reduced.G[tau], reduced.l[tau], reduced.u[tau]


class DynWBC:
    """QP of eq. (11)-(18) for point- or surface-contact feet, all always in J_c.

    The model terms live in buffers of its own, [A; J_c] and [b + g; Jc-dot q-dot] stacked
    (one product gives A qdd and J_c qdd): a caller may fill them in place (`model_buffers`,
    as the WBLC does); `solve` copies any other arrays it is given into them.

    `contacts`: one contact model per foot (cfg.sides order); None: `contacts_from_config`.
    """

    def __init__(
        self,
        cfg: RobotConfig,
        *,
        solver: str | QPSolver | None = None,
        formulation: Formulation = "reduced",
        contact_model: ContactModel = "soft",
        contacts: Sequence[Contact] | None = None,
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
        self.contacts: list[Contact] = (
            contacts_from_config(cfg) if contacts is None else list(contacts)
        )
        if len(self.contacts) != self.n_feet:
            raise ValueError(f"need {self.n_feet} contact models, got {len(self.contacts)}")
        # per foot: its rows of F_r (= of xdd_c and J_c) and its rows of the cone block of G
        self.f_rows: list[slice] = []
        self._cone_rows: list[slice] = []
        nf = n_cone = 0
        for c in self.contacts:
            self.f_rows.append(slice(nf, nf + c.dim))
            self._cone_rows.append(slice(n_cone, n_cone + c.U.shape[0]))
            nf, n_cone = nf + c.dim, n_cone + c.U.shape[0]
        self.nf, self.n_cone = nf, n_cone  # n_cone: all feet's cone rows
        self.n = self.nv + 2 * self.nf
        self.w_qdd = w.w_qdd
        lo = np.array([cfg.actuator_of(j).torque_limit[0] for j in cfg.joint_names])
        hi = np.array([cfg.actuator_of(j).torque_limit[1] for j in cfg.joint_names])
        self.tau_min = np.maximum(lo, -w.qp_torque_limit)
        self.tau_max = np.minimum(hi, w.qp_torque_limit)
        self._tol, self._max_iter = w.qp_tolerance, w.qp_max_iter
        self._solver_spec = solver if solver is not None else w.solver
        self._problems: dict[tuple[bool, ...], _Problem] = {}
        # index ranges of x
        nv, nf, nj = self.nv, self.nf, self.nj
        self.i_dq = slice(0, nv)
        self.i_F = slice(nv, nv + nf)
        self.i_xc = slice(nv + nf, nv + 2 * nf)
        self.nz = nz = nj + nf
        self._tau_rows = slice(self.n_cone, None)
        # model terms: [A; J_c] and [b + g; Jc-dot q-dot]
        self._AJ = np.zeros((nv + nf, nv))
        self._hj = np.zeros(nv + nf)
        self._A, self._Jc = self._AJ[:nv], self._AJ[nv:]
        self._h, self._jd = self._hj[:nv], self._hj[nv:]
        # cost (11) as 1/2 x' diag(p) x: p = 2 [W_qdd, W_r, W_c] in x's order (set per foot)
        self._p = np.full(self.n, 2.0 * self.w_qdd)
        if w.w_qdd_base is not None:  # the floating base's rows of W_qdd (cfg.wbc.w_qdd_base)
            self._p[:6] = 2.0 * w.w_qdd_base
        self._feet: list[tuple[float, ...]] = []  # (W_r, W_c, Fz_max) per foot, last seen
        # reduced form: [delta_qdd; F_r; tau; xdd_c] = E [z; 1]. The joint rows of delta_qdd
        # and the F_r rows select z (constant); per tick: the base rows (15), the torque rows
        # (18) and the xdd_c rows (14), the last two adjacent, as [A[6:]; J_c] gives them
        E = self._E = np.zeros((nv + nf + nj + nf, nz + 1))
        E[6:nv, :nj] = np.eye(nj)
        E[nv : nv + nf, nj:nz] = np.eye(nf)
        r_tau = slice(nv + nf, nv + nf + nj)
        r_xc = slice(nv + nf + nj, None)
        self._E_xc, self._xc_off = E[r_xc], E[r_xc, nz]
        # sqrt of the cost weights per row of E (the torque rows carry none)
        self._sqrt_w = np.zeros(E.shape[0])
        self._set_sqrt_w()
        self._y_views = (slice(0, nv), slice(nv, nv + nf), r_tau, r_xc)
        self._inputs: tuple | None = None
        self._full_ready = False
        self._last_key: tuple[bool, ...] = ()
        self._hard_rows = np.zeros(0, dtype=int)

    def _set_sqrt_w(self) -> None:
        nv, nf, w = self.nv, self.nf, self._sqrt_w
        np.sqrt(self._p[: nv + nf], out=w[: nv + nf])  # delta_qdd, F_r rows
        np.sqrt(self._p[nv + nf :], out=w[nv + nf + self.nj :])  # xdd_c rows

    @property
    def solver_name(self) -> str:
        s = self._solver_spec
        return s if isinstance(s, str) else s.name

    def model_buffers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, b + g, J_c, Jc-dot q-dot): the arrays `solve` reads, to be filled in place."""
        return self._A, self._h, self._Jc, self._jd

    def _problem(self, stance: tuple[bool, ...]) -> _Problem:
        key = stance if self.contact_model == "hard" else ()
        pr = self._problems.get(key)
        if pr is None:
            spec = self._solver_spec
            solver = make_solver(spec, self._tol, self._max_iter) if isinstance(spec, str) else spec
            order, inf = solver.order, solver.infinity
            nv, nf, nj = self.nv, self.nf, self.nj
            hard = key or (False,) * self.n_feet  # key: () for soft contacts
            n_hard = sum(c.dim for c, on in zip(self.contacts, hard, strict=True) if on)
            full = DenseQP(self.n, nf + 6 + n_hard, self.n_cone + nj, order=order, inf=inf)
            # constant structure: eq. (14) identity on xdd_c, U on F_r, hard rows select xdd_c
            full.A[:nf, self.i_xc] = np.eye(nf)
            for c, r, f in zip(self.contacts, self._cone_rows, self.f_rows, strict=True):
                full.G[r, nv + f.start : nv + f.stop] = c.U
            row = nf + 6
            for c, f, on in zip(self.contacts, self.f_rows, hard, strict=True):
                if on:
                    full.A[row : row + c.dim, nv + nf + f.start : nv + nf + f.stop] = np.eye(c.dim)
                    row += c.dim
            reduced = None
            if self.formulation == "reduced":
                reduced = DenseQP(self.nz, n_hard, full.n_in, order=order, inf=inf)
                # U acts on F_r = z[nj:] directly: constant rows
                for c, r, f in zip(self.contacts, self._cone_rows, self.f_rows, strict=True):
                    reduced.G[r, nj + f.start : nj + f.stop] = c.U
            pr = self._problems[key] = _Problem(full, reduced, solver, self)
        if key != self._last_key:
            self._last_key = key
            on = key or (False,) * self.n_feet
            rows = [range(f.start, f.stop) for f, c in zip(self.f_rows, on, strict=True) if c]
            self._hard_rows = np.array([i for r in rows for i in r], dtype=int)
        return pr

    def _set_weights(self, feet: Sequence[FootWeightsLike]) -> None:
        """W_r, W_c of eq. (11) into p, validated; only when a foot's values changed (the
        weights are constant but for the few ticks of a ramp)."""
        if len(feet) != self.n_feet:
            raise ValueError(f"need {self.n_feet} FootWeights (right, left), got {len(feet)}")
        vals = [(*f.w_r, f.w_c, f.fz_max) for f in feet]
        if vals == self._feet:
            return
        p, nv, nf = self._p, self.nv, self.nf
        for c, f, (wx, wy, wz, wc, fz) in zip(self.contacts, self.f_rows, vals, strict=True):
            check_foot_weights((wx, wy, wz), wc, fz)
            p[nv + f.start : nv + f.stop] = [2.0 * w for w in c.reaction_weights((wx, wy, wz))]
            p[nv + nf + f.start : nv + nf + f.stop] = 2.0 * wc
        self._set_sqrt_w()
        self._feet = vals

    def solve(
        self,
        qdd_cmd: np.ndarray,
        A: np.ndarray,
        h: np.ndarray,
        Jc: np.ndarray,
        Jc_dot_qdot: np.ndarray,
        feet: Sequence[FootWeightsLike],
        contact: Sequence[bool] = (True, True),
        *,
        kkt: bool = False,
    ) -> DynWBCResult:
        """One QP. A: mass matrix (nv x nv), h = b + g, Jc (nf x nv), Jc_dot_qdot (nf): per
        foot its rows `f_rows` (point: world-aligned, surface: the sole frame's axes).

        `feet`: per foot, anything with `w_r`, `w_c`, `fz_max` (`FootWeights`, the planner's).
        `contact` is used only by the hard-contact variant. Residuals of the full problem:
        equality and inequality always; with `kkt=True` also stationarity and
        complementarity (multipliers lifted to the full problem; costs ~100 us, for tests).
        """
        clock = time.perf_counter
        t0 = clock()
        self._set_weights(feet)
        for mine, given in ((self._A, A), (self._h, h), (self._Jc, Jc), (self._jd, Jc_dot_qdot)):
            if given is not mine:
                np.copyto(mine, given)
        A, h, Jc, Jc_dot_qdot = self._A, self._h, self._Jc, self._jd
        if not kernels.all_finite(qdd_cmd, h):
            raise ValueError("DynWBC: non-finite acceleration command or dynamics")
        hard = self.contact_model == "hard"
        pr = self._problem(tuple(bool(c) for c in contact) if hard else ())
        full, reduced, solver = pr.full, pr.reduced, pr.solver
        self._inputs = (qdd_cmd, feet)
        if reduced is None:
            # [A qdd_cmd + h; Jc qdd_cmd + Jc-dot q-dot]: eq. (15)'s and (14)'s terms at delta = 0
            AJq = self._AJ @ qdd_cmd
            AJq += self._hj
            self._fill_full(pr, qdd_cmd, AJq)
            self._full_ready = True
            t1 = clock()
            res = solver.solve(full)
            t2 = clock()
            x = res.x
            residuals: dict | Callable = self.kkt(x, res) if kkt else primal_residuals(full, x)
            qdd = qdd_cmd + x[self.i_dq]
            tau = A[6:] @ qdd
            tau += h[6:]
            tau -= Jc[:, 6:].T @ x[self.i_F]
            dq, F, xc = x[self.i_dq], x[self.i_F], x[self.i_xc]
        else:
            self._full_ready = False
            self._fill_reduced(pr, qdd_cmd)
            t1 = clock()
            res = solver.solve(reduced)
            t2 = clock()
            y = np.empty(self._E.shape[0])  # [delta_qdd; F_r; tau; xdd_c] = E [z; 1]
            qdd = np.empty(self.nv)
            kernels.reduced_solution(self._E, res.x, qdd_cmd, y, qdd)
            i_dq, i_F, i_tau, i_xc = self._y_views
            dq, F, tau, xc = y[i_dq], y[i_F], y[i_tau], y[i_xc]
            x = None
            if kkt:
                residuals = self.kkt(np.concatenate((dq, F, xc)), res)
            else:
                # (14)-(15) hold by construction of x; the rest from x, tau and this tick's
                # bounds, when asked for
                residuals = partial(
                    self._reduced_residuals, F, tau, xc, self._feet, self._hard_rows
                )
        result = DynWBCResult(
            tau=tau,
            qdd=qdd,
            delta_qdd=dq,
            F_r=F,
            xdd_c=xc,
            ok=res.ok and math.isfinite(sum(tau.tolist())),
            status=res.status,
            iterations=res.iterations,
            build_us=(t1 - t0) * 1e6,
            solve_us=(t2 - t1) * 1e6,
            _residuals=residuals,
            _x=x,
        )
        self.last_result = res
        self._last = result
        return result

    @property
    def last_x(self) -> np.ndarray:
        """x of the last `solve`."""
        return self._last.x

    def _reduced_residuals(
        self,
        F: np.ndarray,
        tau: np.ndarray,
        xdd_c: np.ndarray,
        feet: list[tuple[float, ...]],
        hard_rows: np.ndarray,
    ) -> dict[str, float]:
        """`primal_residuals` of the full problem at a reduced solve's x, tau: (12)-(13) per
        foot with the bounds of its Fz_max, (18), and the hard-contact rows xdd_c = 0."""
        viol = 0.0
        for c, rows, f in zip(self.contacts, self.f_rows, feet, strict=True):
            lo, hi = np.empty(c.U.shape[0]), np.empty(c.U.shape[0])
            c.row_bounds(f[-1], lo, hi)
            uf = c.U @ F[rows]
            viol = max(viol, float(np.max(lo - uf)), float(np.max(uf - hi)))
        viol = max(viol, float(np.max(self.tau_min - tau)), float(np.max(tau - self.tau_max)))
        xc = xdd_c[hard_rows]
        return {"equality": float(np.abs(xc).max()) if xc.size else 0.0, "inequality": viol}

    def _fill_full(self, pr: _Problem, qdd_cmd: np.ndarray, AJq: np.ndarray) -> None:
        """The paper's QP, eq. (11)-(18), into `pr.full` (constant blocks set in `_problem`)."""
        i_dq, i_F, full = self.i_dq, self.i_F, pr.full
        A, Jc, nv, nf = self._A, self._Jc, self.nv, self.nf
        np.fill_diagonal(full.P, self._p)
        # (14): -Jc delta_qdd + xdd_c = Jc qdd_cmd + Jc-dot q-dot
        full.A[:nf, i_dq] = -Jc
        full.b[:nf] = AJq[nv:]
        # (15) floating-base rows: A[:6] delta_qdd - Jc[:, :6]' F = -(A[:6] qdd_cmd + h[:6])
        full.A[nf : nf + 6, i_dq] = A[:6]
        full.A[nf : nf + 6, i_F] = -Jc[:, :6].T
        full.b[nf : nf + 6] = -AJq[:6]
        self._cone_bounds(pr, full, self._inputs[1])  # (12)-(13)
        # (18): tau = A[6:] qdd_cmd + h[6:] + A[6:] delta_qdd - Jc[:, 6:]' F
        r = self._tau_rows
        full.G[r, i_dq] = A[6:]
        full.G[r, i_F] = -Jc[:, 6:].T
        full.l[r] = self.tau_min - AJq[6:nv]
        full.u[r] = self.tau_max - AJq[6:nv]

    def _cone_bounds(self, pr: _Problem, qp: DenseQP, feet: Sequence[FootWeightsLike]) -> None:
        """(12)-(13): U F >= 0 with fz <= Fz_max per foot; F = 0 by independent rows if
        Fz_max = 0 (see services.wbc.contacts: the collapsed cone is degenerate otherwise)."""
        last = pr.fz[id(qp)]
        for k, f in enumerate(feet):
            if f.fz_max != last[k]:  # rewrite only on change (weights ramp a few ticks)
                r = self._cone_rows[k]
                self.contacts[k].row_bounds(f.fz_max, qp.l[r], qp.u[r], qp.inf)
                last[k] = f.fz_max

    def _fill_reduced(self, pr: _Problem, qdd_cmd: np.ndarray) -> None:
        """The same QP in z = [delta_qdd_joints, F_r] after eliminating (14) and (15).

        E: [delta_qdd; F_r; tau; xdd_c] = E [z; 1] on the equalities' solution set; its
        base rows of delta_qdd solve (15), its torque rows are (18), its xdd_c rows (14).
        """
        nz, red = self.nz, pr.reduced
        # (15) base rows: A_bb dqdd_b = -A_bj dqdd_j + Jc_b' F - (A qdd_cmd + h)_b, by Cholesky
        # (A_bb, the base inertia block, is symmetric positive definite); (18) and (14) at
        # delta_qdd = E_dq [z; 1]; (11): 1/2 x' diag(p) x = 1/2 [z; 1]' S'S [z; 1] with
        # S = diag(sqrt p) E, so P_z = S_z'S_z, c_z = S_z' s_1; (18) torque rows
        # tau_min <= T [z; 1] <= tau_max. One compiled call (services.wbc.kernels).
        ok = kernels.reduced_qp(
            self._AJ, self._hj, qdd_cmd, self._E, self._sqrt_w, self.nj, red.P, red.c,
            pr.G_tau, pr.l_tau, pr.u_tau, self.tau_min, self.tau_max,
        )  # fmt: skip
        if not ok:
            raise np.linalg.LinAlgError("base inertia block not positive definite")
        self._cone_bounds(pr, red, self._inputs[1])  # (12)-(13)
        if red.n_eq:  # hard contact: xdd_c = 0 rows of the feet in contact
            rows = self._hard_rows
            red.A[:] = self._E_xc[rows, :nz]
            red.b[:] = -self._xc_off[rows]

    def full_problem(self) -> DenseQP:
        """The paper's QP (eq. 11-18) of the last `solve`, built if the reduced form was used.

        Valid until the next `solve` (it reads the model buffers that call used)."""
        if self._inputs is None:
            raise RuntimeError("no QP solved yet")
        pr = self._problems[self._last_key]
        if not self._full_ready:
            qdd_cmd = self._inputs[0]
            AJq = self._AJ @ qdd_cmd + self._hj
            self._fill_full(pr, qdd_cmd, AJq)
            self._full_ready = True
        return pr.full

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
