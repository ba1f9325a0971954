"""The base filter's Kalman predict and update, hand-written for its fixed structure (paper 6.3).

State per world axis s = [p, v, f_0, ..., f_{m-1}] (base position, velocity, stance-foot contact
points); the three axes share F, B, Q, H and R, so one covariance P (n x n, n = 2 + m) serves
all three and the mean is an (n, 3) array, one column per axis (services.estimator.base).

- predict: F = I + dt e_p e_v^T, B u = [dt^2/2 u, dt u, 0...], Q the white-acceleration
  blocks qa [dt^3/3, dt^2/2; dt^2/2, dt] on (p, v) and q_slip dt on each foot;
- update: every measurement of the filter has H = e_a - e_b (a foot: f_i - p) or H = e_a
  (an LED: p), with isotropic noise. Independent measurements are fused one after another
  with scalar gains, which gives the batch Kalman update exactly (in exact arithmetic; the
  test suite checks it against filterpy's batch update to 1e-12). One row costs ~20 scalar
  operations per covariance entry pair; filterpy's general matrix update cost 40-60 us.

Everything works on Python lists of floats, in place: x is a list of n [x, y, z] lists, P a
list of n lists of n floats, kept exactly symmetric (each update writes both halves from one
value). Why not numpy: on 4 x 4 and 4 x 3 arrays its per-call overhead is the whole cost.
"""

from __future__ import annotations


def model(dt: float, q_accel: float, q_slip: float) -> tuple[float, ...]:
    """The coefficients of F, B and Q for a step dt (module docstring), for `predict`."""
    return (dt, 0.5 * dt * dt, q_accel * dt**3 / 3, q_accel * dt**2 / 2, q_accel * dt, q_slip * dt)


def predict(x: list, P: list, coeffs: tuple[float, ...], u) -> None:
    """x <- F x + B u, P <- F P F^T + Q (module docstring; `coeffs` from `model`); rows 0 and
    1 are p and v."""
    dt, h, q00, q01, q11, qf = coeffs
    ux, uy, uz = u
    p, v = x[0], x[1]
    vx, vy, vz = v
    x[0] = [p[0] + dt * vx + h * ux, p[1] + dt * vy + h * uy, p[2] + dt * vz + h * uz]
    x[1] = [vx + dt * ux, vy + dt * uy, vz + dt * uz]
    P0, P1 = P[0], P[1]
    p01, p11 = P0[1], P1[1]
    p00 = P0[0] + dt * (2.0 * p01 + dt * p11) + q00
    for m in range(2, len(P)):
        c = P0[m] + dt * P1[m]
        P0[m] = c
        P[m][0] = c
        P[m][m] += qf
    c = p01 + dt * p11 + q01
    P0[1] = c
    P1[0] = c
    P0[0] = p00
    P1[1] = p11 + q11


def innovation(x: list, P: list, a: int, b: int, z, r: float):
    """(y, s, ph) of one 3-axis measurement z of x[a] - x[b] (b < 0: of x[a]) with variance r
    per axis: innovation y (3 floats), its variance s (the same on every axis) and P h^T."""
    Pa = P[a]
    xa = x[a]
    if b < 0:
        ph = Pa[:]
        s = Pa[a] + r
        y = (z[0] - xa[0], z[1] - xa[1], z[2] - xa[2])
    else:
        Pb = P[b]
        ph = [pa - pb for pa, pb in zip(Pa, Pb, strict=True)]
        s = ph[a] - ph[b] + r
        xb = x[b]
        y = (z[0] - xa[0] + xb[0], z[1] - xa[1] + xb[1], z[2] - xa[2] + xb[2])
    return y, s, ph


def update(x: list, P: list, a: int, b: int, z, r: float) -> None:
    """Fuse one measurement (see `innovation`): x += k y^T, P -= k k^T s with k = P h^T / s."""
    (y0, y1, y2), s, ph = innovation(x, P, a, b, z, r)
    inv = 1.0 / s
    n = len(P)
    k = [c * inv for c in ph]
    for m in range(n):
        km = k[m]
        xm = x[m]
        xm[0] += km * y0
        xm[1] += km * y1
        xm[2] += km * y2
        Pm = P[m]
        for j in range(m, n):
            c = Pm[j] - km * ph[j]
            Pm[j] = c
            P[j][m] = c


def clone(x: list, P: list, k: int, src: int, offset, var: float) -> None:
    """Re-initialise state k as state src + offset with extra variance var per axis: the new
    state is fully correlated with src (exact cross-covariance), so cloning adds no
    information. A touchdown: foot = base + R p_foot^base (paper 6.3's stance-foot anchor)."""
    xs = x[src]
    x[k] = [xs[0] + offset[0], xs[1] + offset[1], xs[2] + offset[2]]
    Ps, Pk = P[src], P[k]
    for m in range(len(P)):
        if m != k:
            c = Ps[m]
            Pk[m] = c
            P[m][k] = c
    Pk[k] = Ps[src] + var


def update_rows(x: list, P: list, rows) -> None:
    """Fuse the measurements rows = [(a, b, z, r), ...] one after another (see `update`). Two
    feet (n = 4, both shipped robots) runs unrolled on local floats: P's 10 distinct entries
    and x's 12 are read once and written once for the whole tick (~4x faster than `update`)."""
    if len(P) != 4:
        for a, b, z, r in rows:
            update(x, P, a, b, z, r)
        return
    if not rows:
        return
    (p00, p01, p02, p03), (_, p11, p12, p13), (_, _, p22, p23), (_, _, _, p33) = P
    (x0, y0, z0), (x1, y1, z1), (x2, y2, z2), (x3, y3, z3) = x
    for a, b, z, r in rows:
        if b < 0:  # a == 0: an LED measurement of p
            h0, h1, h2, h3 = p00, p01, p02, p03
            s = p00 + r
            ex, ey, ez = z[0] - x0, z[1] - y0, z[2] - z0
        elif a == 2:  # foot 0 - p
            h0, h1, h2, h3 = p02 - p00, p12 - p01, p22 - p02, p23 - p03
            s = h2 - h0 + r
            ex, ey, ez = z[0] - x2 + x0, z[1] - y2 + y0, z[2] - z2 + z0
        else:  # foot 1 - p
            h0, h1, h2, h3 = p03 - p00, p13 - p01, p23 - p02, p33 - p03
            s = h3 - h0 + r
            ex, ey, ez = z[0] - x3 + x0, z[1] - y3 + y0, z[2] - z3 + z0
        inv = 1.0 / s
        k0, k1, k2, k3 = h0 * inv, h1 * inv, h2 * inv, h3 * inv
        x0, y0, z0 = x0 + k0 * ex, y0 + k0 * ey, z0 + k0 * ez
        x1, y1, z1 = x1 + k1 * ex, y1 + k1 * ey, z1 + k1 * ez
        x2, y2, z2 = x2 + k2 * ex, y2 + k2 * ey, z2 + k2 * ez
        x3, y3, z3 = x3 + k3 * ex, y3 + k3 * ey, z3 + k3 * ez
        p00, p01, p02, p03 = p00 - k0 * h0, p01 - k0 * h1, p02 - k0 * h2, p03 - k0 * h3
        p11, p12, p13 = p11 - k1 * h1, p12 - k1 * h2, p13 - k1 * h3
        p22, p23, p33 = p22 - k2 * h2, p23 - k2 * h3, p33 - k3 * h3
    P[0][:] = (p00, p01, p02, p03)
    P[1][:] = (p01, p11, p12, p13)
    P[2][:] = (p02, p12, p22, p23)
    P[3][:] = (p03, p13, p23, p33)
    x[0], x[1], x[2], x[3] = [x0, y0, z0], [x1, y1, z1], [x2, y2, z2], [x3, y3, z3]


def d2_difference(x: list, P: list, a: int, b: int, z, r: float) -> float:
    """Mahalanobis d^2 = |y|^2 / s of a measurement z of x[a] - x[b] (b < 0: of x[a]) with
    variance r per axis, against the current state: the innovation gate's statistic."""
    xa, Pa = x[a], P[a]
    if b < 0:
        ex, ey, ez = z[0] - xa[0], z[1] - xa[1], z[2] - xa[2]
        s = Pa[a] + r
    else:
        xb = x[b]
        ex, ey, ez = z[0] - xa[0] + xb[0], z[1] - xa[1] + xb[1], z[2] - xa[2] + xb[2]
        s = Pa[a] - 2.0 * Pa[b] + P[b][b] + r
    return (ex * ex + ey * ey + ez * ez) / s


def reset(x: list, P: list, k: int, value, var: float) -> None:
    """Set state k to `value` with variance var per axis, uncorrelated with the rest (a reset
    from an independent fix; P stays positive semi-definite: a principal block of it is kept)."""
    x[k] = [float(value[0]), float(value[1]), float(value[2])]
    for m in range(len(P)):
        P[k][m] = 0.0
        P[m][k] = 0.0
    P[k][k] = var


def inflate(P: list, k: int, var: float) -> None:
    """Raise state k's variance to at least var, correlations kept (adding to the diagonal
    keeps P positive semi-definite)."""
    if P[k][k] < var:
        P[k][k] = var
