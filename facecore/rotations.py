"""Batched 3×3 polar decomposition and rotation log/exp maps, compiled with numba.

NumPy's batched SVD takes about 5 µs per 3×3 matrix here (0.1 s per face, 40 s for a 400-face
dataset) and SciPy's ``Rotation.from_matrix(...).as_rotvec()`` about 2 µs; these kernels take a
fraction of that, which is what keeps a model build within seconds. Tests check them against
NumPy's SVD and SciPy's ``Rotation``.
"""

from __future__ import annotations

import numba
import numpy as np

SYMMETRIC_INDEX = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
"""The 6 stored entries of a symmetric 3×3 matrix: xx, yy, zz, xy, xz, yz."""

_NEAR_PI_COSINE = -0.9
_NEWTON_STEPS = 40


@numba.njit(cache=True, inline="always")
def _det3(m):
    return (
        m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
        - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
        + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0])
    )


@numba.njit(cache=True)
def _polar_svd(f, rotation):
    u, sigma, vt = np.linalg.svd(f)
    flip = 1.0 if _det3(u @ vt) > 0 else -1.0
    for i in range(3):
        u[i, 2] *= flip
    sigma[2] *= flip
    r = u @ vt
    for i in range(3):
        for j in range(3):
            rotation[i, j] = r[i, j]


@numba.njit(cache=True)
def _polar_one(f, rotation, stretch6):
    """F = R S with det R = +1 and S symmetric (negative eigenvalue when det F < 0)."""
    scale2 = 0.0
    for i in range(3):
        for j in range(3):
            scale2 += f[i, j] * f[i, j]
    if scale2 == 0.0 or not np.isfinite(scale2):
        for i in range(3):
            for j in range(3):
                rotation[i, j] = 1.0 if i == j else 0.0
        for k in range(6):
            stretch6[k] = 0.0
        return
    converged = False
    if _det3(f) > 1e-6 * scale2 * np.sqrt(scale2):
        # Scaled Newton iteration X <- (g X + X^-T / g) / 2 (Higham); scalars only, no allocation.
        a, b, c = f[0, 0], f[0, 1], f[0, 2]
        d, e, g_ = f[1, 0], f[1, 1], f[1, 2]
        h, i_, j = f[2, 0], f[2, 1], f[2, 2]
        for _ in range(_NEWTON_STEPS):
            c00 = e * j - g_ * i_
            c01 = g_ * h - d * j
            c02 = d * i_ - e * h
            c10 = c * i_ - b * j
            c11 = a * j - c * h
            c12 = b * h - a * i_
            c20 = b * g_ - c * e
            c21 = c * d - a * g_
            c22 = a * e - b * d
            det = a * c00 + b * c01 + c * c02
            norm_x = a * a + b * b + c * c + d * d + e * e + g_ * g_ + h * h + i_ * i_ + j * j
            norm_c = (
                c00 * c00
                + c01 * c01
                + c02 * c02
                + c10 * c10
                + c11 * c11
                + c12 * c12
                + c20 * c20
                + c21 * c21
                + c22 * c22
            ) / (det * det)
            gamma = np.sqrt(np.sqrt(norm_c / norm_x))
            p = 0.5 * gamma
            q = 0.5 / (gamma * det)
            na, nb, nc = p * a + q * c00, p * b + q * c01, p * c + q * c02
            nd, ne, ng = p * d + q * c10, p * e + q * c11, p * g_ + q * c12
            nh, ni, nj = p * h + q * c20, p * i_ + q * c21, p * j + q * c22
            change = (
                (na - a) ** 2
                + (nb - b) ** 2
                + (nc - c) ** 2
                + (nd - d) ** 2
                + (ne - e) ** 2
                + (ng - g_) ** 2
                + (nh - h) ** 2
                + (ni - i_) ** 2
                + (nj - j) ** 2
            )
            a, b, c, d, e, g_, h, i_, j = na, nb, nc, nd, ne, ng, nh, ni, nj
            if change < 1e-28:
                converged = True
                break
        if converged:
            rotation[0, 0], rotation[0, 1], rotation[0, 2] = a, b, c
            rotation[1, 0], rotation[1, 1], rotation[1, 2] = d, e, g_
            rotation[2, 0], rotation[2, 1], rotation[2, 2] = h, i_, j
    if not converged:
        _polar_svd(f, rotation)
    for k in range(6):
        i, j = SYMMETRIC_INDEX[k]
        sij = rotation[0, i] * f[0, j] + rotation[1, i] * f[1, j] + rotation[2, i] * f[2, j]
        sji = rotation[0, j] * f[0, i] + rotation[1, j] * f[1, i] + rotation[2, j] * f[2, i]
        stretch6[k] = 0.5 * (sij + sji)


@numba.njit(cache=True, parallel=False)
def polar_decompose(gradients):
    """Polar decomposition of a batch of 3×3 matrices.

    Parameters
    ----------
    gradients : (T, 3, 3) float64

    Returns
    -------
    rotations : (T, 3, 3) float64
        Proper rotations (det +1). A reflection's sign is folded into the stretch.
    stretches : (T, 6) float64
        Symmetric factors as xx, yy, zz, xy, xz, yz. An all-zero matrix gives R = I, S = 0.
    """
    count = gradients.shape[0]
    rotations = np.empty((count, 3, 3))
    stretches = np.empty((count, 6))
    for t in range(count):
        _polar_one(gradients[t], rotations[t], stretches[t])
    return rotations, stretches


@numba.njit(cache=True)
def _log_one(r, out):
    cosine = 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0)
    cosine = min(1.0, max(-1.0, cosine))
    vx = r[2, 1] - r[1, 2]
    vy = r[0, 2] - r[2, 0]
    vz = r[1, 0] - r[0, 1]
    sine = 0.5 * np.sqrt(vx * vx + vy * vy + vz * vz)
    angle = np.arctan2(sine, cosine)
    if cosine > _NEAR_PI_COSINE:
        factor = angle / sine if sine > 1e-10 else 1.0 + angle * angle / 6.0
        out[0] = 0.5 * vx * factor
        out[1] = 0.5 * vy * factor
        out[2] = 0.5 * vz * factor
        return
    # Near π the antisymmetric part vanishes; the axis comes from the symmetric part instead.
    one_minus = 1.0 - cosine
    k = 0
    if r[1, 1] > r[k, k]:
        k = 1
    if r[2, 2] > r[k, k]:
        k = 2
    diagonal = np.sqrt(max(0.0, (r[k, k] - cosine) / one_minus))
    for i in range(3):
        out[i] = diagonal if i == k else 0.5 * (r[i, k] + r[k, i]) / (one_minus * diagonal)
    norm = np.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
    sign = 1.0 if out[0] * vx + out[1] * vy + out[2] * vz >= 0.0 else -1.0
    for i in range(3):
        out[i] *= sign * angle / norm


@numba.njit(cache=True)
def log_rotations(rotations):
    """Axis-angle logarithm of a batch of rotations, angle in [0, π].

    Parameters
    ----------
    rotations : (T, 3, 3) float64

    Returns
    -------
    rotvecs : (T, 3) float64
    """
    count = rotations.shape[0]
    out = np.empty((count, 3))
    for t in range(count):
        _log_one(rotations[t], out[t])
    return out


_SERIES_LIMIT2 = 0.25
"""Below this squared angle Rodrigues' coefficients come from their Taylor series (error < 1e-16),
which is several times faster than sin and cos and covers almost every triangle of a face."""


@numba.njit(cache=True, inline="always")
def _rodrigues_coefficients(x):
    """sin θ / θ and (1 − cos θ) / θ² for x = θ²."""
    if x < _SERIES_LIMIT2:
        a = 1.0 + x * (
            -1.0 / 6
            + x
            * (
                1.0 / 120
                + x
                * (
                    -1.0 / 5040
                    + x
                    * (
                        1.0 / 362880
                        + x * (-1.0 / 39916800 + x * (1.0 / 6227020800 + x * (-1.0 / 1307674368000)))
                    )
                )
            )
        )
        b = 0.5 + x * (
            -1.0 / 24
            + x
            * (
                1.0 / 720
                + x
                * (
                    -1.0 / 40320
                    + x
                    * (
                        1.0 / 3628800
                        + x * (-1.0 / 479001600 + x * (1.0 / 87178291200 + x * (-1.0 / 20922789888000)))
                    )
                )
            )
        )
        return a, b
    angle = np.sqrt(x)
    return np.sin(angle) / angle, (1.0 - np.cos(angle)) / x


@numba.njit(cache=True, inline="always")
def _exp_one(wx, wy, wz, r):
    a, b = _rodrigues_coefficients(wx * wx + wy * wy + wz * wz)
    r[0, 0] = 1.0 - b * (wy * wy + wz * wz)
    r[1, 1] = 1.0 - b * (wx * wx + wz * wz)
    r[2, 2] = 1.0 - b * (wx * wx + wy * wy)
    r[0, 1] = b * wx * wy - a * wz
    r[1, 0] = b * wx * wy + a * wz
    r[0, 2] = b * wx * wz + a * wy
    r[2, 0] = b * wx * wz - a * wy
    r[1, 2] = b * wy * wz - a * wx
    r[2, 1] = b * wy * wz + a * wx


@numba.njit(cache=True)
def exp_rotations(rotvecs):
    """Rotation matrices of a batch of axis-angle vectors (Rodrigues).

    Parameters
    ----------
    rotvecs : (T, 3) float64

    Returns
    -------
    rotations : (T, 3, 3) float64
    """
    count = rotvecs.shape[0]
    out = np.empty((count, 3, 3))
    for t in range(count):
        _exp_one(rotvecs[t, 0], rotvecs[t, 1], rotvecs[t, 2], out[t])
    return out


@numba.njit(cache=True, inline="always")
def _rotated_stretch(wx, wy, wz, sxx, syy, szz, sxy, sxz, syz):
    """exp(ω) · S as nine numbers, row by row (S symmetric: xx, yy, zz, xy, xz, yz)."""
    a, b = _rodrigues_coefficients(wx * wx + wy * wy + wz * wz)
    r00 = 1.0 - b * (wy * wy + wz * wz)
    r11 = 1.0 - b * (wx * wx + wz * wz)
    r22 = 1.0 - b * (wx * wx + wy * wy)
    r01, r10 = b * wx * wy - a * wz, b * wx * wy + a * wz
    r02, r20 = b * wx * wz + a * wy, b * wx * wz - a * wy
    r12, r21 = b * wy * wz - a * wx, b * wy * wz + a * wx
    return (
        r00 * sxx + r01 * sxy + r02 * sxz,
        r00 * sxy + r01 * syy + r02 * syz,
        r00 * sxz + r01 * syz + r02 * szz,
        r10 * sxx + r11 * sxy + r12 * sxz,
        r10 * sxy + r11 * syy + r12 * syz,
        r10 * sxz + r11 * syz + r12 * szz,
        r20 * sxx + r21 * sxy + r22 * sxz,
        r20 * sxy + r21 * syy + r22 * syz,
        r20 * sxz + r21 * syz + r22 * szz,
    )


@numba.njit(cache=True, fastmath=True)
def compose_gradients(rotvecs, stretches, out):
    """F = exp(ω) · S for every triangle, written into ``out``.

    The per-update kernel: scalars only, so it runs at a few nanoseconds per triangle.

    Parameters
    ----------
    rotvecs : (T, 3) float64
    stretches : (T, 6) float64
        Symmetric factors as xx, yy, zz, xy, xz, yz.
    out : (T, 3, 3) float64
    """
    for t in range(rotvecs.shape[0]):
        m = _rotated_stretch(
            rotvecs[t, 0],
            rotvecs[t, 1],
            rotvecs[t, 2],
            stretches[t, 0],
            stretches[t, 1],
            stretches[t, 2],
            stretches[t, 3],
            stretches[t, 4],
            stretches[t, 5],
        )
        for i in range(3):
            for j in range(3):
                out[t, i, j] = m[3 * i + j]
    return out


def symmetric_to_matrix(stretches: np.ndarray) -> np.ndarray:
    """Expand (T, 6) symmetric entries into (T, 3, 3) matrices."""
    out = np.empty(stretches.shape[:-1] + (3, 3))
    for k, (i, j) in enumerate(SYMMETRIC_INDEX):
        out[..., i, j] = stretches[..., k]
        out[..., j, i] = stretches[..., k]
    return out


@numba.njit(cache=True, inline="always")
def _scaled_gradient(s, wx, wy, wz, sxx, syy, szz, sxy, sxz, syz):
    """exp(s ω) · (I + s (S − I)) as nine numbers, row by row."""
    return _rotated_stretch(
        s * wx,
        s * wy,
        s * wz,
        1.0 + s * (sxx - 1.0),
        1.0 + s * (syy - 1.0),
        1.0 + s * (szz - 1.0),
        s * sxy,
        s * sxz,
        s * syz,
    )


@numba.njit(cache=True, fastmath=True)
def imprint_gradients(t, share, rotvecs, stretches, gains, base, change, full_base, full_change, out):
    """The imprint's per-update kernel, written into ``out`` (T, 3, 3).

    Per triangle, with a = min(1, (1 − t) · gain): the human's deformation from the average face
    (ω, S) scaled by a, exp(a ω) · (I + a (S − I)), applied on top of the artistic gradient moved
    by share · a · change toward its humanised form. Where a has reached 1 (the inner face, soon
    after t leaves 1) the product is read from the two precomputed products at a = 1:
    full_base + share · full_change.

    Parameters
    ----------
    t : float
    share : float
        The humanising share at t (``imprint.humanise_share``).
    rotvecs : (T, 3) float64
    stretches : (T, 6) float64
        Symmetric factors as xx, yy, zz, xy, xz, yz.
    gains : (T,) float64
    base, change : (T, 3, 3) float64
        The artistic gradient F_c and the whole way to its humanised form, F_c° − F_c.
    full_base, full_change : (T, 3, 3) float64
        The human's deformation at a = 1 times ``base`` and times ``change``.
    out : (T, 3, 3) float64
    """
    rest = 1.0 - t
    for k in range(rotvecs.shape[0]):
        a = rest * gains[k]
        if a >= 1.0:
            for i in range(3):
                for j in range(3):
                    out[k, i, j] = full_base[k, i, j] + share * full_change[k, i, j]
            continue
        h = _scaled_gradient(
            a,
            rotvecs[k, 0],
            rotvecs[k, 1],
            rotvecs[k, 2],
            stretches[k, 0],
            stretches[k, 1],
            stretches[k, 2],
            stretches[k, 3],
            stretches[k, 4],
            stretches[k, 5],
        )
        b = share * a
        for i in range(3):
            h0, h1, h2 = h[3 * i], h[3 * i + 1], h[3 * i + 2]
            for j in range(3):
                out[k, i, j] = (
                    h0 * (base[k, 0, j] + b * change[k, 0, j])
                    + h1 * (base[k, 1, j] + b * change[k, 1, j])
                    + h2 * (base[k, 2, j] + b * change[k, 2, j])
                )
    return out
