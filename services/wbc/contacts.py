"""Contact models of DynWBC: the friction constraint U F >= 0 (eq. 12) and normal row S (eq. 13).

- `PointContact`: a 3-D point force (passive-ankle feet: Mercury, DRACO), friction pyramid.
- `SurfaceContact`: a rectangular foot with a 6-D wrench (humanoids), contact wrench cone (CWC)
  in closed form after Caron, Pham and Nakamura, "Stability of surface contacts for humanoid
  robots" (RSS 2015): the set of wrenches produced by four corner forces in friction pyramids.

Both express forces in the contact frame, z along the surface normal. For a flat floor and a
world-aligned frame (what the passive-ankle point contacts use) that frame is the world. The
surface contact's frame is the sole's (body.leg.foot.surface): the foot's axes, on the sole.

`contacts_from_config` picks the model per foot; DynWBC lays the feet's rows out by `dim`.

Row bounds (`row_bounds`): lo <= U F <= hi. With Fz_max > 0 that is U F >= 0 and the normal
row capped at Fz_max. With Fz_max = 0 (a swing foot, Table 4) the cone collapses to F = 0, and
written as U F >= 0, fz <= 0 it is degenerate: all rows of U are active at one point and
linearly dependent (6 rows on 3 unknowns for the pyramid). Dual active-set solvers then fail
(quadprog declares "constraints are inconsistent" on a feasible QP: a roundoff-sized violation
of a dependent row leaves no dual step). So F = 0 is written as `dim` linearly independent
rows pinned to [0, 0] (`pinned_rows`); the other rows are redundant there and get the finite
slack bound [-1, inf) (both infinite would make piqp drop the row with a warning each tick).
Same feasible set, same minimiser.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from wblc_hil.services.config import RobotConfig

_REDUNDANT_LO = -1.0  # lower bound of the rows implied by F = 0 (their value there is 0)


class _Cone:
    """Shared row-bound logic of the contact models (U, normal_row, pinned_rows set by each)."""

    dim: int
    U: np.ndarray
    normal_row: int
    pinned_rows: tuple[int, ...]

    def _init_bounds(self) -> None:
        m = self.U.shape[0]
        pinned = list(self.pinned_rows)
        if len(pinned) != self.dim or np.linalg.matrix_rank(self.U[pinned]) != self.dim:
            raise RuntimeError("pinned rows must be dim linearly independent rows of U")
        self._lo_open, self._hi_open = np.zeros(m), np.full(m, np.inf)
        self._lo_zero, self._hi_zero = np.full(m, _REDUNDANT_LO), np.full(m, np.inf)
        self._lo_zero[pinned] = 0.0
        self._hi_zero[pinned] = 0.0

    def row_bounds(
        self, fz_max: float, lo: np.ndarray, hi: np.ndarray, inf: float = np.inf
    ) -> None:
        """Write the bounds of U's rows (eq. 12-13 for this Fz_max) into `lo`, `hi` (views).
        `inf`: the value that stands for "no bound" (a QP backend's own infinity)."""
        if fz_max > 0.0:
            lo[:] = self._lo_open
            hi[:] = self._hi_open
            hi[self.normal_row] = fz_max
        else:
            lo[:] = self._lo_zero
            hi[:] = self._hi_zero
        if inf != np.inf:
            np.minimum(hi, inf, out=hi)


class PointContact(_Cone):
    """3-D point contact: F = (fx, fy, fz). U (5 x 3) and S (1 x 3), U F >= 0, S F <= Fz_max.

    Rows of U: fz >= 0 and the four pyramid faces mu fz -/+ fx >= 0, mu fz -/+ fy >= 0.
    (Bouyarmane et al. 2018, the paper's reference for eq. 12.)
    """

    dim = 3

    def __init__(self, mu: float):
        if not mu > 0:
            raise ValueError(f"friction coefficient must be > 0, got {mu}")
        self.mu = float(mu)
        self.U = np.array(
            [
                [0.0, 0.0, 1.0],
                [1.0, 0.0, mu],
                [-1.0, 0.0, mu],
                [0.0, 1.0, mu],
                [0.0, -1.0, mu],
            ]
        )
        self.S = np.array([[0.0, 0.0, 1.0]])
        self.normal_row = 0  # U's row equal to S: one two-sided row 0 <= fz <= Fz_max in the QP
        self.pinned_rows = (0, 1, 3)  # fz, fx + mu fz, fy + mu fz: F = 0 when Fz_max = 0
        self._init_bounds()

    @staticmethod
    def reaction_weights(w_r: Sequence[float]) -> tuple[float, ...]:
        """W_r of eq. (11) per row of F: Table 4's (x, y, z) as they are."""
        return tuple(w_r)


class SurfaceContact(_Cone):
    """Rectangular surface contact: wrench w = (fx, fy, fz, tx, ty, tz) about the rectangle's
    centre, in its frame. Half-length `X` along x, half-width `Y` along y.

    U (17 x 6), U w >= 0, the CWC of Caron et al. (2015), eq. (15)-(16) there:
      fz >= 0;  |fx| <= mu fz,  |fy| <= mu fz;  |tx| <= Y fz,  |ty| <= X fz;
      tz_min <= tz <= tz_max with
      tz_min = -mu (X + Y) fz + |Y fx - mu tx| + |X fy - mu ty|,
      tz_max =  mu (X + Y) fz - |Y fx + mu tx| - |X fy + mu ty|,
    each absolute value expanded into its two sign cases (8 rows for tz).
    """

    dim = 6

    def __init__(self, mu: float, half_length: float, half_width: float):
        if not (mu > 0 and half_length > 0 and half_width > 0):
            raise ValueError(
                f"need mu, half_length, half_width > 0, got {mu}, {half_length}, {half_width}"
            )
        self.mu, self.X, self.Y = float(mu), float(half_length), float(half_width)
        m, X, Y = self.mu, self.X, self.Y
        rows = [
            [0, 0, 1, 0, 0, 0],
            [-1, 0, m, 0, 0, 0],
            [1, 0, m, 0, 0, 0],
            [0, -1, m, 0, 0, 0],
            [0, 1, m, 0, 0, 0],
            [0, 0, Y, -1, 0, 0],
            [0, 0, Y, 1, 0, 0],
            [0, 0, X, 0, -1, 0],
            [0, 0, X, 0, 1, 0],
        ]
        # tz <= tz_max: mu(X+Y) fz - s1 (Y fx + mu tx) - s2 (X fy + mu ty) - tz >= 0, s1, s2 = +/-1
        # tz >= tz_min: mu(X+Y) fz - s1 (Y fx - mu tx) - s2 (X fy - mu ty) + tz >= 0
        for s1 in (1.0, -1.0):
            for s2 in (1.0, -1.0):
                rows.append([-s1 * Y, -s2 * X, m * (X + Y), -s1 * m, -s2 * m, -1.0])
                rows.append([-s1 * Y, -s2 * X, m * (X + Y), s1 * m, s2 * m, 1.0])
        self.U = np.array(rows, dtype=float)
        self.S = np.array([[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])
        self.normal_row = 0
        self.pinned_rows = (0, 1, 3, 5, 7, 9)  # fz, fx, fy, tx, ty, tz rows: w = 0
        self._init_bounds()

    @staticmethod
    def reaction_weights(w_r: Sequence[float]) -> tuple[float, ...]:
        """W_r of eq. (11) per row of w: Table 4's (x, y, z) on the force, and on the moment
        (tx, ty, tz) the tangential ones (w_x, w_y, (w_x + w_y) / 2).

        Table 4 weighs forces only. A moment about the sole centre is what shifts the CoP
        (tx, ty) or twists the foot (tz), tangential effects like shear, so it is kept as
        small as shear; the normal force's light weight would let the QP rock the foot
        freely. At Fz_max = 0 the cone pins w = 0 whatever the weights."""
        wx, wy, wz = w_r
        return (wx, wy, wz, wx, wy, 0.5 * (wx + wy))

    def corners(self) -> np.ndarray:
        """The rectangle's vertices in its frame (4 x 3), for the generator form of the cone."""
        X, Y = self.X, self.Y
        return np.array([[X, Y, 0], [X, -Y, 0], [-X, -Y, 0], [-X, Y, 0]], dtype=float)

    def corner_wrench_map(self) -> np.ndarray:
        """6 x 12 map from the four corner forces (stacked) to the wrench about the centre."""
        W = np.zeros((6, 12))
        for i, p in enumerate(self.corners()):
            W[:3, 3 * i : 3 * i + 3] = np.eye(3)
            W[3:, 3 * i : 3 * i + 3] = np.array(
                [[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]]
            )
        return W


Contact = PointContact | SurfaceContact


def contacts_from_config(cfg: RobotConfig) -> list[Contact]:
    """One contact model per foot (cfg.sides order), friction `wbc.mu`: a `SurfaceContact` of
    the sole's size with `body.leg.foot.surface`, else a `PointContact` (eq. 12)."""
    sole, mu = cfg.body.leg.foot.surface, cfg.wbc.mu
    if sole is None:
        return [PointContact(mu) for _ in cfg.sides]
    return [SurfaceContact(mu, sole.half_length, sole.half_width) for _ in cfg.sides]
