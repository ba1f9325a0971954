"""3-vector and rotation math on Python floats, for the estimator's 1.5 kHz tick.

Why not numpy: on 3-vectors and 3x3 matrices numpy's per-call overhead (~1 us for `a + b`,
~2 us for `R @ R`, ~3 us for `np.isfinite(a).all()` on this machine) is many times the
arithmetic; the same operations on floats cost tens of ns each. A rotation is a flat
row-major 9-tuple (r00, r01, r02, r10, ..., r22), a vector a 3-tuple (or list).
"""

from __future__ import annotations

import math

import numpy as np


def mat_vec(R, v) -> tuple[float, float, float]:
    """R v."""
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = R
    x, y, z = v
    return (r0 * x + r1 * y + r2 * z, r3 * x + r4 * y + r5 * z, r6 * x + r7 * y + r8 * z)


def mat_t_vec(R, v) -> tuple[float, float, float]:
    """R^T v."""
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = R
    x, y, z = v
    return (r0 * x + r3 * y + r6 * z, r1 * x + r4 * y + r7 * z, r2 * x + r5 * y + r8 * z)


def mat_mul(A, B) -> tuple[float, ...]:
    """A B of two row-major 3x3."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = A
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = B
    return (
        a0 * b0 + a1 * b3 + a2 * b6,
        a0 * b1 + a1 * b4 + a2 * b7,
        a0 * b2 + a1 * b5 + a2 * b8,
        a3 * b0 + a4 * b3 + a5 * b6,
        a3 * b1 + a4 * b4 + a5 * b7,
        a3 * b2 + a4 * b5 + a5 * b8,
        a6 * b0 + a7 * b3 + a8 * b6,
        a6 * b1 + a7 * b4 + a8 * b7,
        a6 * b2 + a7 * b5 + a8 * b8,
    )


def exp3(wx: float, wy: float, wz: float) -> tuple[float, ...]:
    """exp([w]x) (Rodrigues): I + a [w]x + b [w]x^2, a = sin t / t, b = (1 - cos t) / t^2,
    t = |w|; b written as 2 sin^2(t/2) / t^2 (no cancellation at the ~1e-3 rad of one tick),
    Taylor series below 1e-4 rad where sin t / t itself loses digits."""
    t2 = wx * wx + wy * wy + wz * wz
    if t2 < 1e-8:
        a = 1.0 - t2 / 6.0
        b = 0.5 - t2 / 24.0
    else:
        t = math.sqrt(t2)
        h = math.sin(0.5 * t)
        a = math.sin(t) / t
        b = 2.0 * h * h / t2
    xy, xz, yz = b * wx * wy, b * wx * wz, b * wy * wz
    xx, yy, zz = b * wx * wx, b * wy * wy, b * wz * wz
    ax, ay, az = a * wx, a * wy, a * wz
    return (
        1.0 - yy - zz,
        xy - az,
        xz + ay,
        xy + az,
        1.0 - xx - zz,
        yz - ax,
        xz - ay,
        yz + ax,
        1.0 - xx - yy,
    )


def quat_xyzw(R) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation with w >= 0: Eigen's (pinocchio's)
    matrix-to-quaternion (Shepperd: the largest of w, x, y, z is taken from the diagonal)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = R
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0)
        w = 0.5 * s
        s = 0.5 / s
        x, y, z = (m21 - m12) * s, (m02 - m20) * s, (m10 - m01) * s
    elif m00 >= m11 and m00 >= m22:
        s = math.sqrt(m00 - m11 - m22 + 1.0)
        x = 0.5 * s
        s = 0.5 / s
        w, y, z = (m21 - m12) * s, (m10 + m01) * s, (m20 + m02) * s
    elif m11 >= m22:
        s = math.sqrt(m11 - m22 - m00 + 1.0)
        y = 0.5 * s
        s = 0.5 / s
        w, z, x = (m02 - m20) * s, (m21 + m12) * s, (m01 + m10) * s
    else:
        s = math.sqrt(m22 - m00 - m11 + 1.0)
        z = 0.5 * s
        s = 0.5 / s
        w, x, y = (m10 - m01) * s, (m02 + m20) * s, (m12 + m21) * s
    return (-x, -y, -z, -w) if w < 0.0 else (x, y, z, w)


def all_finite(values) -> bool:
    """Every value finite (a NaN or inf anywhere makes the sum non-finite)."""
    return math.isfinite(sum(values))


def within(values, bound: float) -> bool:
    """Every entry of a 3-vector in [-bound, bound] (unrolled: a generator costs ~1 us)."""
    x, y, z = values
    return -bound <= x <= bound and -bound <= y <= bound and -bound <= z <= bound


def lever_arm_free(f, w, w_prev, dt: float, r) -> tuple[float, float, float]:
    """Specific force at the base origin from the IMU's at r (base frame):
    f - alpha x r - w x (w x r), with alpha = (w - w_prev) / dt."""
    fx, fy, fz = f
    wx, wy, wz = w
    px, py, pz = w_prev
    rx, ry, rz = r
    ax, ay, az = (wx - px) / dt, (wy - py) / dt, (wz - pz) / dt
    wr = wx * rx + wy * ry + wz * rz
    ww = wx * wx + wy * wy + wz * wz
    return (
        fx - (ay * rz - az * ry) - (wx * wr - rx * ww),
        fy - (az * rx - ax * rz) - (wy * wr - ry * ww),
        fz - (ax * ry - ay * rx) - (wz * wr - rz * ww),
    )


def rot9(R: np.ndarray) -> tuple[float, ...]:
    """A (3, 3) rotation as a row-major 9-tuple of floats."""
    return tuple(np.asarray(R, dtype=float).ravel().tolist())


def led_minus_body(R, body: list, world: list, ok: list) -> list:
    """Per LED p_led - R b_led (the base position each LED implies), None where not ok."""
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = R
    out = []
    for (bx, by, bz), w, k in zip(body, world, ok, strict=True):
        out.append(
            (
                w[0] - (r0 * bx + r1 * by + r2 * bz),
                w[1] - (r3 * bx + r4 * by + r5 * bz),
                w[2] - (r6 * bx + r7 * by + r8 * bz),
            )
            if k
            else None
        )
    return out


def kabsch(body: list, world: list) -> tuple[float, ...] | None:
    """Least-squares rotation M with world_i ~ M body_i (both point sets centred), as
    orientation.triad_rotation, on floats: the orthogonal polar factor of H^T, H = sum_i
    b_i w_i^T (Kabsch's V U^T for H = U S V^T). Three points span a plane, so H has rank 2:
    its null directions are the planes' normals, and H + s n_b n_w^T (n = the normalised cross
    product of the triangle's edges, which a rotation carries onto each other) has the same
    polar factor with full rank. None where the SVD path is needed (a reflection, a nearly
    collinear or degenerate set, no convergence): the caller takes it."""
    H = [0.0] * 9
    for (bx, by, bz), (wx, wy, wz) in zip(body, world, strict=True):
        H[0] += bx * wx
        H[1] += bx * wy
        H[2] += bx * wz
        H[3] += by * wx
        H[4] += by * wy
        H[5] += by * wz
        H[6] += bz * wx
        H[7] += bz * wy
        H[8] += bz * wz
    if len(body) == 3:
        nb, nw = _normal(body), _normal(world)
        if nb is None or nw is None:
            return None
        s = math.sqrt(sum(h * h for h in H) / 2.0)
        for r in range(3):
            for c in range(3):
                H[3 * r + c] += s * nb[r] * nw[c]
    return polar_rotation(H)


def _normal(pts) -> tuple[float, float, float] | None:
    (ax, ay, az), (bx, by, bz), (cx, cy, cz) = pts
    ux, uy, uz, vx, vy, vz = bx - ax, by - ay, bz - az, cx - ax, cy - ay, cz - az
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    n = math.sqrt(nx * nx + ny * ny + nz * nz)
    return None if n == 0.0 else (nx / n, ny / n, nz / n)


def polar_rotation(H) -> tuple[float, ...] | None:
    """The rotation M maximising tr(M H) (M = V U^T for H = U S V^T) as the orthogonal polar
    factor of H^T, by Newton's iteration with Frobenius scaling (Higham 1986):
    X <- (g X + (g X)^-T) / 2, quadratic, ~6 steps to machine precision (unrolled on floats).
    None when H is not well inside det > 0 (a reflection, or rank-deficient), or without
    convergence in 30 steps."""
    a, d, g, b, e, h, c, f, i = H  # X = H^T, row-major
    for k in range(30):
        A, B, C = e * i - f * h, f * g - d * i, d * h - e * g  # cofactors: X^-T = cof / det
        det = a * A + b * B + c * C
        n2 = a * a + b * b + c * c + d * d + e * e + f * f + g * g + h * h + i * i
        if k == 0 and not det > 1e-6 * n2 * math.sqrt(n2):
            return None
        D, E, F = c * h - b * i, a * i - c * g, b * g - a * h
        G, H_, I_ = b * f - c * e, c * d - a * f, a * e - b * d
        if k < 8:
            cof2 = A * A + B * B + C * C + D * D + E * E + F * F + G * G + H_ * H_ + I_ * I_
            sc = (cof2 / (det * det * n2)) ** 0.25
        else:
            sc = 1.0
        p, q = 0.5 * sc, 0.5 / (sc * det)
        na, nb, nc = p * a + q * A, p * b + q * B, p * c + q * C
        nd, ne, nf = p * d + q * D, p * e + q * E, p * f + q * F
        ng, nh, ni = p * g + q * G, p * h + q * H_, p * i + q * I_
        step = ((na - a) ** 2 + (nb - b) ** 2 + (nc - c) ** 2 + (nd - d) ** 2 + (ne - e) ** 2
                + (nf - f) ** 2 + (ng - g) ** 2 + (nh - h) ** 2 + (ni - i) ** 2)  # fmt: skip
        a, b, c, d, e, f, g, h, i = na, nb, nc, nd, ne, nf, ng, nh, ni
        if step < 1e-22:  # the next step's error is ~ this one's square: below rounding
            return polar_step(a, b, c, d, e, f, g, h, i)
    return None


def polar_step(a, b, c, d, e, f, g, h, i) -> tuple[float, ...]:
    """One unscaled Newton step (X + X^-T) / 2 of `polar_rotation`."""
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g
    q = 0.5 / (a * A + b * B + c * C)
    return (
        0.5 * a + q * A, 0.5 * b + q * B, 0.5 * c + q * C,
        0.5 * d + q * (c * h - b * i), 0.5 * e + q * (a * i - c * g), 0.5 * f + q * (b * g - a * h),
        0.5 * g + q * (b * f - c * e), 0.5 * h + q * (c * d - a * f), 0.5 * i + q * (a * e - b * d),
    )  # fmt: skip


def log3(R) -> tuple[float, float, float]:
    """log of a rotation as a rotation vector (through its quaternion: accurate for small
    angles, where acos of the trace loses digits)."""
    x, y, z, w = quat_xyzw(R)
    s = math.sqrt(x * x + y * y + z * z)
    k = 2.0 * math.atan2(s, w) / s if s > 1e-12 else 2.0 / w
    return (k * x, k * y, k * z)
