"""A small dense-QP interface with interchangeable backends (daqp, the default of
`cfg.wbc.solver`; piqp, quadprog, proxsuite).

Problem (all backends):

    min_x 1/2 x'Px + c'x   s.t.   A x = b,   l <= G x <= u,   xl <= x <= xu

Entries of l, u, xl, xu at +/- `DenseQP.inf` or beyond (np.inf, or the backend's own
infinity: daqp's 1e30, so that its bounds need no conversion per tick) mean "no bound";
xl, xu are read only if `DenseQP.bounds`.
Multipliers are returned in one convention, whatever the backend, so the KKT conditions read

    P x + c + A'y + G'z + zb = 0,   z_i >= 0 where row i is at its upper bound,
                                    z_i <= 0 where it is at its lower bound, 0 if inactive,

and `kkt_residuals` checks them independently of the solver.

`DenseQP` is allocated once, in the memory order its backend reads without a copy
(`QPSolver.order`: Fortran for piqp's Eigen, C for daqp), and refilled in place every tick.
Solvers set up once and `update` when the dimensions are unchanged.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

SOLVERS = ("piqp", "daqp", "quadprog", "proxsuite")


class QPError(RuntimeError):
    """The QP could not be solved (status other than optimal)."""


@dataclass
class DenseQP:
    """Preallocated QP data. Fill the arrays in place; shapes never change."""

    n: int
    n_eq: int
    n_in: int
    bounds: bool = False  # whether xl, xu are used; fixed, as the backends' structure is
    order: str = "F"  # of the matrices: the backend's (`QPSolver.order`)
    inf: float = np.inf  # "no bound": the backend's (`QPSolver.infinity`)
    P: np.ndarray = field(init=False)
    c: np.ndarray = field(init=False)
    A: np.ndarray = field(init=False)
    b: np.ndarray = field(init=False)
    G: np.ndarray = field(init=False)
    l: np.ndarray = field(init=False)  # noqa: E741 - the standard name
    u: np.ndarray = field(init=False)
    xl: np.ndarray = field(init=False)
    xu: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        if self.order not in ("C", "F"):
            raise ValueError(f"order must be 'C' or 'F', got {self.order!r}")
        self.P = np.zeros((self.n, self.n), order=self.order)
        self.c = np.zeros(self.n)
        self.A = np.zeros((self.n_eq, self.n), order=self.order)
        self.b = np.zeros(self.n_eq)
        self.G = np.zeros((self.n_in, self.n), order=self.order)
        self.l = np.full(self.n_in, -self.inf)
        self.u = np.full(self.n_in, self.inf)
        self.xl = np.full(self.n, -self.inf)
        self.xu = np.full(self.n, self.inf)

    @property
    def has_bounds(self) -> bool:
        return self.bounds


@dataclass
class QPResult:
    x: np.ndarray
    y: np.ndarray  # equality multipliers
    z: np.ndarray  # G-row multipliers (+ upper, - lower)
    zb: np.ndarray  # bound multipliers (+ upper, - lower)
    ok: bool
    status: str
    iterations: int
    solve_time_us: float  # wall time of the backend call, measured here


def primal_residuals(qp: DenseQP, x: np.ndarray, gx: np.ndarray | None = None) -> dict[str, float]:
    """Infinity norms of the equality residual and of the inequality/bound violation.

    `gx`: G x if the caller has it already."""
    if gx is None:
        gx = qp.G @ x
    viol = 0.0
    if qp.n_in:
        d = gx - qp.u
        np.maximum(d, qp.l - gx, out=d)  # per row: how far outside [l, u]
        viol = max(viol, float(np.maximum.reduce(d)))
    if qp.has_bounds:
        viol = max(viol, (qp.xl - x).max(initial=0.0), (x - qp.xu).max(initial=0.0))
    eq = float(np.abs(qp.A @ x - qp.b).max()) if qp.n_eq else 0.0
    return {"equality": eq, "inequality": float(viol)}


def kkt_residuals(qp: DenseQP, r: QPResult) -> dict[str, float]:
    """Infinity-norm KKT residuals of a solution, computed from the QP data alone."""
    x = r.x
    stat = qp.P @ x + qp.c + qp.A.T @ r.y + qp.G.T @ r.z + r.zb
    gx = qp.G @ x
    eq = qp.A @ x - qp.b
    viol = np.concatenate(
        [
            np.maximum(qp.l - gx, 0),
            np.maximum(gx - qp.u, 0),
            np.maximum(qp.xl - x, 0),
            np.maximum(x - qp.xu, 0),
        ]
    )
    # complementarity: multiplier x gap per side (infinite sides carry zero multipliers)
    zp, zm = np.maximum(r.z, 0), np.maximum(-r.z, 0)
    bp, bm = np.maximum(r.zb, 0), np.maximum(-r.zb, 0)

    def comp(mult, gap):
        gap = np.where(np.isfinite(gap), gap, 0.0)
        return np.abs(mult * gap).max(initial=0.0)

    return {
        "stationarity": float(np.abs(stat).max(initial=0.0)),
        "equality": float(np.abs(eq).max(initial=0.0)),
        "inequality": float(viol.max(initial=0.0)),
        "complementarity": float(
            max(comp(zp, qp.u - gx), comp(zm, gx - qp.l), comp(bp, qp.xu - x), comp(bm, x - qp.xl))
        ),
    }


class QPSolver:
    """Backend interface: `solve(qp)` returns a `QPResult` in the convention above."""

    name = ""
    order = "F"  # memory order of the matrices the backend reads without a copy
    infinity = np.inf  # the bound value the backend reads as "no bound"

    def __init__(self, tolerance: float = 1e-8, max_iter: int = 200):
        self.tolerance = tolerance
        self.max_iter = max_iter

    def solve(self, qp: DenseQP) -> QPResult:
        raise NotImplementedError


class PiqpSolver(QPSolver):
    """piqp 0.7 DenseSolver (proximal interior point). Setup once, `update` afterwards."""

    name = "piqp"

    def __init__(self, tolerance: float = 1e-8, max_iter: int = 200):
        super().__init__(tolerance, max_iter)
        import piqp

        self._piqp = piqp
        self._solver = None
        self._shape: tuple[int, int, int, bool] | None = None
        self._status: dict = {}  # status enum -> name (str() of a pybind enum costs ~1 us)

    def _new(self):
        s = self._piqp.DenseSolver()
        s.settings.eps_abs = self.tolerance
        s.settings.eps_rel = 0.0
        # the duality gap too, absolute: its default relative test (1e-9 of an objective of
        # ~1e5) stopped with complementarity 3e-4 and forces off by 1e-3 relative
        s.settings.eps_duality_gap_abs = self.tolerance
        s.settings.eps_duality_gap_rel = 0.0
        s.settings.max_iter = self.max_iter
        s.settings.verbose = False
        s.settings.compute_timings = False
        # the data change little from tick to tick: keep the Ruiz scaling of the setup
        # (same solution to the tolerance, ~10% less per solve; see services.bench.wblc)
        s.settings.preconditioner_reuse_on_update = True
        return s

    def solve(self, qp: DenseQP) -> QPResult:
        shape = (qp.n, qp.n_eq, qp.n_in, qp.bounds)
        A, b = (qp.A, qp.b) if qp.n_eq else (None, None)
        xl, xu = (qp.xl, qp.xu) if qp.bounds else (None, None)
        t0 = time.perf_counter()
        s = self._solver
        if s is None or shape != self._shape:
            s = self._solver = self._new()
            s.setup(qp.P, qp.c, A, b, qp.G, qp.l, qp.u, xl, xu)
            self._shape = shape
        else:
            s.update(qp.P, qp.c, A, b, qp.G, qp.l, qp.u, xl, xu)
        status = s.solve()
        dt = (time.perf_counter() - t0) * 1e6
        res = s.result
        name = self._status.get(status)
        if name is None:
            name = self._status[status] = str(status).split(".")[-1]
        return QPResult(
            x=res.x.copy(),
            y=res.y.copy() if qp.n_eq else np.zeros(0),
            z=res.z_u - res.z_l,
            zb=res.z_bu - res.z_bl if qp.bounds else np.zeros(qp.n),
            ok=status == self._piqp.PIQP_SOLVED,
            status=name,
            iterations=res.info.iter,
            solve_time_us=dt,
        )


class DaqpSolver(QPSolver):
    """daqp (dual active set), cold-started every call. Equalities as sense-5 rows; bounds as
    its simple bounds. With neither (DynWBC's reduced QP) G, P go in as they are (C order)."""

    name = "daqp"
    order = "C"
    infinity = 1e30  # daqp's own: bounds at or beyond it are absent

    def __init__(self, tolerance: float = 1e-8, max_iter: int = 200):
        super().__init__(tolerance, max_iter)
        import daqp

        self._daqp = daqp
        self._buf: dict | None = None
        self._status: dict[int, str] = {}
        self._zeros = {0: np.zeros(0)}  # read-only zero vectors by size (`_solve_rows`)
        self._zeros[0].flags.writeable = False
        self._settings = {
            "primal_tol": self.tolerance,
            "dual_tol": self.tolerance,
            "iter_limit": max(self.max_iter, 1000),
        }

    def _buffers(self, qp: DenseQP, nb: int) -> dict:
        m = qp.n_eq + qp.n_in
        key = (qp.n, qp.n_eq, qp.n_in, nb)
        if self._buf is None or self._buf["key"] != key:
            sense = np.zeros(nb + m, dtype=np.int32)
            sense[nb : nb + qp.n_eq] = 5
            # y, zb without equalities, bounds (read-only, shared by every result)
            self._no_bounds, self._no_eq = np.zeros(qp.n), np.zeros(0)
            self._no_bounds.flags.writeable = self._no_eq.flags.writeable = False
            self._buf = {
                "key": key,
                "A": np.zeros((m, qp.n)),
                "bu": np.zeros(nb + m),
                "bl": np.zeros(nb + m),
                "sense": sense,
                "work": sense.copy(),  # daqp writes the final active set into `sense`
            }
        return self._buf

    def solve(self, qp: DenseQP) -> QPResult:
        if qp.n_eq == 0 and not qp.bounds and qp.inf == self.infinity:
            return self._solve_rows(qp)
        nb = qp.n if qp.has_bounds else 0
        B = self._buffers(qp, nb)
        bu, bl = B["bu"], B["bl"]
        # daqp's own "infinity" is 1e30; it treats larger bounds as absent.
        if nb == 0 and qp.n_eq == 0:
            A = qp.G if qp.G.flags.c_contiguous else np.ascontiguousarray(qp.G)
            np.clip(qp.u, -1e30, 1e30, out=bu)
            np.clip(qp.l, -1e30, 1e30, out=bl)
        else:
            A = B["A"]
            A[: qp.n_eq] = qp.A
            A[qp.n_eq :] = qp.G
            if nb:
                bu[:nb], bl[:nb] = qp.xu, qp.xl
            bu[nb : nb + qp.n_eq] = qp.b
            bl[nb : nb + qp.n_eq] = qp.b
            bu[nb + qp.n_eq :] = qp.u
            bl[nb + qp.n_eq :] = qp.l
            np.clip(bu, -1e30, 1e30, out=bu)
            np.clip(bl, -1e30, 1e30, out=bl)
        P = qp.P if qp.P.flags.c_contiguous else np.ascontiguousarray(qp.P)
        sense = B["work"]
        np.copyto(sense, B["sense"])
        t0 = time.perf_counter()
        x, _, flag, info = self._daqp.solve(P, qp.c, A, bu, bl, sense, **self._settings)
        dt = (time.perf_counter() - t0) * 1e6
        lam = info["lam"]  # a new array every call: views of it stay valid
        status = self._status.get(flag)
        if status is None:
            status = self._status[flag] = f"exitflag {flag}"
        if nb == 0 and qp.n_eq == 0:
            y, z, zb = self._no_eq, lam, self._no_bounds
        else:
            y, z = lam[nb : nb + qp.n_eq], lam[nb + qp.n_eq :]
            zb = lam[:nb] if nb else self._no_bounds
        return QPResult(x, y, z, zb, flag == 1, status, int(info["iterations"]), dt)

    def _solve_rows(self, qp: DenseQP) -> QPResult:
        """`solve` for inequality rows only, written for daqp (its infinity, C order):
        DynWBC's reduced QP, every tick. The arrays go in as they are, no buffers."""
        P, G = qp.P, qp.G
        if not (P.flags.c_contiguous and G.flags.c_contiguous):
            P, G = np.ascontiguousarray(P), np.ascontiguousarray(G)
        sense = np.zeros(qp.n_in, dtype=np.int32)  # all soft-free inequalities, none active
        t0 = time.perf_counter()
        x, _, flag, info = self._daqp.solve(P, qp.c, G, qp.u, qp.l, sense, **self._settings)
        dt = (time.perf_counter() - t0) * 1e6
        status = self._status.get(flag)
        if status is None:
            status = self._status[flag] = f"exitflag {flag}"
        zb = self._zeros.get(qp.n)
        if zb is None:  # y and zb without equalities and bounds: read-only, shared
            zb = self._zeros[qp.n] = np.zeros(qp.n)
            zb.flags.writeable = False
        lam = info["lam"]  # a new array every call: the result may keep it
        return QPResult(x, self._zeros[0], lam, zb, flag == 1, status, int(info["iterations"]), dt)


class QuadprogSolver(QPSolver):
    """quadprog (Goldfarb-Idnani dual active set). Exact at convergence: no tolerance to set."""

    name = "quadprog"
    order = "C"

    def __init__(self, tolerance: float = 1e-8, max_iter: int = 200):
        super().__init__(tolerance, max_iter)
        import quadprog

        self._qp = quadprog

    def solve(self, qp: DenseQP) -> QPResult:
        # C'x >= b form: equalities first, then -G x >= -u, G x >= l, bounds the same way.
        # Two-sided rows with l == u (and bounds with xl == xu) go in as equalities: as a pair
        # of opposite inequalities they are linearly dependent when active, and quadprog's
        # Goldfarb-Idnani step then reports a feasible problem as inconsistent.
        fu, fl = np.isfinite(qp.u), np.isfinite(qp.l)
        bu, bl = np.isfinite(qp.xu), np.isfinite(qp.xl)
        fe, be = fu & fl & (qp.u == qp.l), bu & bl & (qp.xu == qp.xl)
        fu, fl, bu, bl = fu & ~fe, fl & ~fe, bu & ~be, bl & ~be
        eye = np.eye(qp.n)
        C = np.vstack([qp.A, qp.G[fe], eye[be], -qp.G[fu], qp.G[fl], -eye[bu], eye[bl]]).T
        rhs = np.concatenate(
            [qp.b, qp.l[fe], qp.xl[be], -qp.u[fu], qp.l[fl], -qp.xu[bu], qp.xl[bl]]
        )
        n_fe, n_be = int(fe.sum()), int(be.sum())
        meq = qp.n_eq + n_fe + n_be
        t0 = time.perf_counter()
        try:
            x, _, _, iters, lam, _ = self._qp.solve_qp(
                np.ascontiguousarray(qp.P), -qp.c, C, rhs, meq
            )
            ok, status = True, "solved"
        except ValueError as e:  # quadprog raises on infeasible / non-PD problems
            dt = (time.perf_counter() - t0) * 1e6
            z0 = np.zeros
            return QPResult(z0(qp.n), z0(qp.n_eq), z0(qp.n_in), z0(qp.n), False, str(e), 0, dt)
        dt = (time.perf_counter() - t0) * 1e6
        # KKT of quadprog: P x + c - C lam = 0, lam >= 0 on inequalities, free on equalities.
        k = qp.n_eq
        y = -lam[:k]
        z = np.zeros(qp.n_in)
        zb = np.zeros(qp.n)
        for mult, mask, sign in (
            (z, fe, -1.0),
            (zb, be, -1.0),
            (z, fu, 1.0),
            (z, fl, -1.0),
            (zb, bu, 1.0),
            (zb, bl, -1.0),
        ):
            m = int(mask.sum())
            mult[mask] += sign * lam[k : k + m]
            k += m
        return QPResult(np.asarray(x), y, z, zb, ok, status, int(iters[0]), dt)


class ProxsuiteSolver(QPSolver):
    """proxsuite ProxQP dense (augmented Lagrangian), warm-started from the previous tick."""

    name = "proxsuite"
    order = "C"

    def __init__(self, tolerance: float = 1e-8, max_iter: int = 200):
        super().__init__(tolerance, max_iter)
        import proxsuite

        self._px = proxsuite.proxqp
        self._solver = None
        self._shape: tuple[int, int, int] | None = None

    def solve(self, qp: DenseQP) -> QPResult:
        shape = (qp.n, qp.n_eq, qp.n_in)
        # proxsuite wants finite bounds; 1e20 is its customary "infinity".
        lo, hi = np.maximum(qp.l, -1e20), np.minimum(qp.u, 1e20)
        xl, xu = np.maximum(qp.xl, -1e20), np.minimum(qp.xu, 1e20)
        P, A, G = (np.ascontiguousarray(M) for M in (qp.P, qp.A, qp.G))
        t0 = time.perf_counter()
        if self._solver is None or shape != self._shape:
            s = self._px.dense.QP(qp.n, qp.n_eq, qp.n_in, True)
            s.settings.eps_abs = self.tolerance
            s.settings.eps_rel = 0.0
            s.settings.max_iter = max(self.max_iter, 1000)
            s.settings.verbose = False
            s.settings.initial_guess = self._px.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            s.init(P, qp.c, A, qp.b, G, lo, hi, xl, xu)
            self._solver, self._shape = s, shape
        else:
            self._solver.update(P, qp.c, A, qp.b, G, lo, hi, xl, xu)
        self._solver.solve()
        dt = (time.perf_counter() - t0) * 1e6
        r = self._solver.results
        z = np.asarray(r.z)
        ok = r.info.status == self._px.QPSolverOutput.PROXQP_SOLVED
        return QPResult(
            x=np.asarray(r.x).copy(),
            y=np.asarray(r.y).copy(),
            z=z[: qp.n_in].copy(),
            zb=z[qp.n_in :].copy(),
            ok=bool(ok),
            status=str(r.info.status).split(".")[-1],
            iterations=int(r.info.iter),
            solve_time_us=dt,
        )


_BACKENDS: dict[str, type[QPSolver]] = {
    "piqp": PiqpSolver,
    "daqp": DaqpSolver,
    "quadprog": QuadprogSolver,
    "proxsuite": ProxsuiteSolver,
}


def make_solver(name: str, tolerance: float = 1e-8, max_iter: int = 200) -> QPSolver:
    """A backend by name (one of `SOLVERS`)."""
    try:
        cls = _BACKENDS[name]
    except KeyError:
        raise ValueError(f"unknown QP solver '{name}', expected one of {SOLVERS}") from None
    return cls(tolerance, max_iter)
