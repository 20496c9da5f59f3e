"""Compiled (numba) per-point loops of multi-view geometry: the projection of one point, the
homogeneous DLT of many points, and their widest ray angle.

numpy's batched SVD of each point's (2C, 4) system and the angle over every camera pair as
(C, N) temporaries cost more than the bundle adjustment they start; here each point's 4x4
normal matrix is built in registers and its smallest eigenvector found by inverse iteration.
Cameras come packed as arrays: K (C, 3, 3), dist (C, 5) k1 k2 p1 p2 k3, R (C, 3, 3), t (C, 3).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["project_one", "distort_px", "dlt_points", "widest_ray_angles", "widest_angle"]

JIT = dict(cache=True, nogil=True, error_model="numpy")
_INVERSE_STEPS = 3  # each shrinks the error by (lambda_1 + eps) / lambda_2, far below 1e-6 for any real baseline


@numba.njit(**JIT)
def project_one(X0, X1, X2, K, d, R, t, c):
    """World point -> camera c's distorted pixel (OpenCV's model); NaN behind it. Branch-free,
    so that a loop of it over points runs on the vector units."""
    zc = R[c, 2, 0] * X0 + R[c, 2, 1] * X1 + R[c, 2, 2] * X2 + t[c, 2]
    iz = 1.0 / zc if zc > 1e-6 else np.nan
    x = (R[c, 0, 0] * X0 + R[c, 0, 1] * X1 + R[c, 0, 2] * X2 + t[c, 0]) * iz
    y = (R[c, 1, 0] * X0 + R[c, 1, 1] * X1 + R[c, 1, 2] * X2 + t[c, 1]) * iz
    return distort_px(x, y, K[c, 0, 0], K[c, 1, 1], K[c, 0, 2], K[c, 1, 2], K[c, 0, 1], d[c, 0], d[c, 1], d[c, 2],
                      d[c, 3], d[c, 4])


@numba.njit(**JIT)
def distort_px(x, y, fx, fy, cx, cy, skew, k1, k2, p1, p2, k3):
    """Normalised (x, y) -> distorted pixel (u, v), one camera's constants as scalars: a caller
    looping over points hoists them out of the loop, so the loop touches no camera array."""
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return fx * xd + skew * yd + cx, fy * yd + cy


@numba.njit(**JIT)
def _solve4_spd(M, b, out):
    """(4, 4) symmetric positive definite M, (4,) b -> out = M^-1 b by Cholesky; False if not SPD."""
    L = np.zeros((4, 4))
    for i in range(4):
        for j in range(i + 1):
            s = M[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if not s > 0.0:
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    for i in range(4):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]
    for i in range(3, -1, -1):
        s = out[i]
        for k in range(i + 1, 4):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]
    return True


@numba.njit(**JIT)
def dlt_points(xn, R, t, min_views):
    """(C, N, 2) undistorted normalised observations (NaN unobserved) -> (N, 3) points, NaN with
    fewer than min_views views: the unit vector X (homogeneous) minimising |A X| over the rows
    x (R2, t2) - (R0, t0) and y (R2, t2) - (R1, t1) of every view, as the SVD of A gives it."""
    C, N = xn.shape[0], xn.shape[1]
    out = np.full((N, 3), np.nan)
    M = np.empty((4, 4))
    a = np.empty(4)
    v = np.empty(4)
    w = np.empty(4)
    for i in range(N):
        M[:] = 0.0
        n = 0
        for c in range(C):
            x, y = xn[c, i, 0], xn[c, i, 1]
            if not (math.isfinite(x) and math.isfinite(y)):
                continue
            n += 1
            for k in range(2):
                p = x if k == 0 else y
                for j in range(3):
                    a[j] = p * R[c, 2, j] - R[c, k, j]
                a[3] = p * t[c, 2] - t[c, k]
                for r in range(4):
                    for s in range(r, 4):
                        M[r, s] += a[r] * a[s]
        if n < min_views:
            continue
        trace = 0.0
        for r in range(4):
            for s in range(r):
                M[r, s] = M[s, r]
            trace += M[r, r]
        # a shift of 1e-13 of the trace keeps the Cholesky factor real without moving the eigenvectors
        for r in range(4):
            M[r, r] += 1e-13 * trace
        v[:] = 0.5
        for _ in range(_INVERSE_STEPS):
            if not _solve4_spd(M, v, w):
                break
            norm = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2] + w[3] * w[3])
            for r in range(4):
                v[r] = w[r] / norm
        out[i, 0], out[i, 1], out[i, 2] = v[0] / v[3], v[1] / v[3], v[2] / v[3]
    return out


@numba.njit(**JIT)
def widest_ray_angles(xn, R):
    """(C, N, 2) normalised observations -> (N,) largest angle (degrees) between two observing
    rays (0 with fewer than two)."""
    C, N = xn.shape[0], xn.shape[1]
    out = np.zeros(N)
    rays = np.empty((C, 3))
    seen = np.empty(C, np.bool_)
    for i in range(N):
        for c in range(C):
            x, y = xn[c, i, 0], xn[c, i, 1]
            seen[c] = math.isfinite(x) and math.isfinite(y)
            if not seen[c]:
                continue
            inv_n = 1.0 / math.sqrt(x * x + y * y + 1.0)
            for j in range(3):  # R^T [x, y, 1], unit: the ray in world axes
                rays[c, j] = (R[c, 0, j] * x + R[c, 1, j] * y + R[c, 2, j]) * inv_n
        out[i] = widest_angle(rays, seen)
    return out


@numba.njit(**JIT)
def widest_angle(rays, seen):
    """(C, 3) unit rays, (C,) bool -> the largest angle (degrees) between two seen rays, 0 with fewer."""
    best = 1.0
    for p in range(rays.shape[0]):
        if not seen[p]:
            continue
        for q in range(p + 1, rays.shape[0]):
            if seen[q]:
                best = min(best, rays[p, 0] * rays[q, 0] + rays[p, 1] * rays[q, 1] + rays[p, 2] * rays[q, 2])
    return math.degrees(math.acos(min(1.0, max(-1.0, best))))
