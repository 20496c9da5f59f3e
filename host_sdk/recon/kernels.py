"""Compiled (numba) kernels of reconstruction: undistortion, projection, many-point triangulation.

One call handles every point of a frame (or of a whole take): the per-point work is a few
3x3 solves, far too small to pay for a numpy dispatch each. Cameras come packed as arrays
(``CameraPack``): K (C, 3, 3), dist (C, 5) k1 k2 p1 p2 k3, R (C, 3, 3), t (C, 3), size (C, 2).

Triangulation per point: the linear least-squares solve on undistorted normalised coordinates,
Gauss-Newton refinement of the reprojection error (px at each camera's focal length), then the
residuals in distorted pixels against the full model. While a contributing camera's residual
exceeds max_px and more than min_views cameras remain, the camera whose removal leaves the
smallest worst residual is dropped (leave-one-out over the contributing cameras).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["undistort_kernel", "project_kernel", "triangulate_kernel", "JIT"]

JIT = dict(cache=True, nogil=True, error_model="numpy")
_NEWTON = 4        # Newton steps of the inverse distortion: quadratic convergence, 1e-12 well before
_GN = 2            # Gauss-Newton steps after the linear solve


# Branch-free, so that LLVM vectorises across points: NaN in gives NaN out, no test needed.
# fastmath without nnan/ninf, which would let the compiler assume NaN away.
_FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}


@numba.njit(fastmath=_FAST, **JIT)
def _undistort_run(u, v, xout, yout, fx, fy, cx, cy, skew, k1, k2, p1, p2, k3):
    """One camera's pixels (u, v) -> undistorted normalised (xout, yout): the same constants for
    the whole loop and no branch in it, so that it runs on the vector units."""
    for i in range(u.shape[0]):
        yd = (v[i] - cy) / fy
        xd = (u[i] - cx - skew * yd) / fx
        rd2 = xd * xd + yd * yd
        inv = 1.0 / (1.0 + rd2 * (k1 + rd2 * (k2 + rd2 * k3)))  # one fixed-point step: a start near the root
        x, y = xd * inv, yd * inv
        for _ in range(_NEWTON):
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
            fxr = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
            fyr = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
            a = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
            b = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y  # = d fy / d x
            e = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
            inv_det = 1.0 / (a * e - b * b)
            x -= (e * fxr - b * fyr) * inv_det
            y -= (a * fyr - b * fxr) * inv_det
        xout[i] = x
        yout[i] = y


@numba.njit(**JIT)
def _undistort_cam(u, v, xout, yout, K, dist, c):
    _undistort_run(u, v, xout, yout, K[c, 0, 0], K[c, 1, 1], K[c, 0, 2], K[c, 1, 2], K[c, 0, 1], dist[c, 0],
                   dist[c, 1], dist[c, 2], dist[c, 3], dist[c, 4])


_CHUNK = 512  # points per parallel task; below _PARALLEL points one thread is quicker than waking others
_PARALLEL = 8192


@numba.njit(**JIT)
def _undistort_serial(uv, start, K, dist):
    """(D, 2) pixels, rows start[c]..start[c+1]-1 of camera c -> (D, 2) normalised."""
    u, v = np.ascontiguousarray(uv[:, 0]), np.ascontiguousarray(uv[:, 1])
    x, y = np.empty_like(u), np.empty_like(v)
    for c in range(start.shape[0] - 1):
        a, b = start[c], start[c + 1]
        _undistort_cam(u[a:b], v[a:b], x[a:b], y[a:b], K, dist, c)
    out = np.empty_like(uv)
    out[:, 0] = x
    out[:, 1] = y
    return out


@numba.njit(parallel=True, **JIT)
def _undistort_parallel(uv, start, K, dist):
    u, v = np.ascontiguousarray(uv[:, 0]), np.ascontiguousarray(uv[:, 1])
    x, y = np.empty_like(u), np.empty_like(v)
    C = start.shape[0] - 1
    n_chunks = np.empty(C + 1, np.int64)  # chunk offsets, camera by camera
    n_chunks[0] = 0
    for c in range(C):
        n_chunks[c + 1] = n_chunks[c] + (start[c + 1] - start[c] + _CHUNK - 1) // _CHUNK
    for k in numba.prange(n_chunks[C]):
        c = np.searchsorted(n_chunks, k, side="right") - 1
        a = start[c] + (k - n_chunks[c]) * _CHUNK
        b = min(start[c + 1], a + _CHUNK)
        _undistort_cam(u[a:b], v[a:b], x[a:b], y[a:b], K, dist, c)
    out = np.empty_like(uv)
    out[:, 0] = x
    out[:, 1] = y
    return out


def undistort_kernel(uv, start, K, dist):
    """(D, 2) distorted pixels, camera c's rows start[c]..start[c+1]-1 -> (D, 2) undistorted
    normalised (NaN kept). Newton's method on the forward model, from one fixed-point step."""
    return (_undistort_parallel if len(uv) >= _PARALLEL else _undistort_serial)(uv, start, K, dist)


@numba.njit(**JIT)
def project_one(X0, X1, X2, K, d, R, t, c):
    """World point -> camera c's distorted pixel; NaN behind it."""
    zc = R[c, 2, 0] * X0 + R[c, 2, 1] * X1 + R[c, 2, 2] * X2 + t[c, 2]
    if not zc > 1e-6:
        return np.nan, np.nan
    x = (R[c, 0, 0] * X0 + R[c, 0, 1] * X1 + R[c, 0, 2] * X2 + t[c, 0]) / zc
    y = (R[c, 1, 0] * X0 + R[c, 1, 1] * X1 + R[c, 1, 2] * X2 + t[c, 1]) / zc
    k1, k2, p1, p2, k3 = d[c, 0], d[c, 1], d[c, 2], d[c, 3], d[c, 4]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return K[c, 0, 0] * xd + K[c, 0, 1] * yd + K[c, 0, 2], K[c, 1, 1] * yd + K[c, 1, 2]


@numba.njit(**JIT)
def project_kernel(X, K, dist, R, t, max_r2):
    """(N, 3) world points -> (C, N, 2) distorted pixels; NaN behind a camera or past max_r2 (C,)
    (the squared normalised radius of the lens's usable field)."""
    C = K.shape[0]
    n = X.shape[0]
    out = np.full((C, n, 2), np.nan)
    for c in range(C):
        for i in range(n):
            zc = R[c, 2, 0] * X[i, 0] + R[c, 2, 1] * X[i, 1] + R[c, 2, 2] * X[i, 2] + t[c, 2]
            if not zc > 1e-6:
                continue
            xc = (R[c, 0, 0] * X[i, 0] + R[c, 0, 1] * X[i, 1] + R[c, 0, 2] * X[i, 2] + t[c, 0]) / zc
            yc = (R[c, 1, 0] * X[i, 0] + R[c, 1, 1] * X[i, 1] + R[c, 1, 2] * X[i, 2] + t[c, 1]) / zc
            if xc * xc + yc * yc >= max_r2[c]:
                continue
            out[c, i, 0], out[c, i, 1] = project_one(X[i, 0], X[i, 1], X[i, 2], K, dist, R, t, c)
    return out


@numba.njit(**JIT)
def _solve3(a00, a01, a02, a11, a12, a22, b0, b1, b2):
    """Symmetric 3x3 solve by cofactors; (nan, nan, nan) when singular."""
    c00 = a11 * a22 - a12 * a12
    c01 = a12 * a02 - a01 * a22
    c02 = a01 * a12 - a11 * a02
    det = a00 * c00 + a01 * c01 + a02 * c02
    if abs(det) < 1e-300:
        return np.nan, np.nan, np.nan
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    return ((c00 * b0 + c01 * b1 + c02 * b2) / det, (c01 * b0 + c11 * b1 + c12 * b2) / det,
            (c02 * b0 + c12 * b1 + c22 * b2) / det)


@numba.njit(**JIT)
def solve_point(xn, i, use, K, R, t, X):
    """Linear solve + Gauss-Newton for point i over the cameras in use (bool (C,)); writes X (3,);
    False if singular."""
    C = use.shape[0]
    a00 = a01 = a02 = a11 = a12 = a22 = b0 = b1 = b2 = 0.0
    for c in range(C):
        if not use[c]:
            continue
        for k in range(2):
            x = xn[c, i, k]
            # (x R2 - Rk) X = -(x t2 - tk), weighted by the focal length so cameras count in px
            w = K[c, 0, 0] if k == 0 else K[c, 1, 1]
            r0 = w * (x * R[c, 2, 0] - R[c, k, 0])
            r1 = w * (x * R[c, 2, 1] - R[c, k, 1])
            r2 = w * (x * R[c, 2, 2] - R[c, k, 2])
            rhs = -w * (x * t[c, 2] - t[c, k])
            a00 += r0 * r0
            a01 += r0 * r1
            a02 += r0 * r2
            a11 += r1 * r1
            a12 += r1 * r2
            a22 += r2 * r2
            b0 += r0 * rhs
            b1 += r1 * rhs
            b2 += r2 * rhs
    X0, X1, X2 = _solve3(a00, a01, a02, a11, a12, a22, b0, b1, b2)
    if not math.isfinite(X0):
        return False
    for _ in range(_GN):
        a00 = a01 = a02 = a11 = a12 = a22 = b0 = b1 = b2 = 0.0
        for c in range(C):
            if not use[c]:
                continue
            xc = R[c, 0, 0] * X0 + R[c, 0, 1] * X1 + R[c, 0, 2] * X2 + t[c, 0]
            yc = R[c, 1, 0] * X0 + R[c, 1, 1] * X1 + R[c, 1, 2] * X2 + t[c, 1]
            zc = R[c, 2, 0] * X0 + R[c, 2, 1] * X1 + R[c, 2, 2] * X2 + t[c, 2]
            if not zc > 1e-9:
                continue
            for k in range(2):
                w = K[c, 0, 0] if k == 0 else K[c, 1, 1]
                p = (xc if k == 0 else yc) / zc
                r = w * (p - xn[c, i, k])
                s = w / zc
                r0 = s * (R[c, k, 0] - p * R[c, 2, 0])
                r1 = s * (R[c, k, 1] - p * R[c, 2, 1])
                r2 = s * (R[c, k, 2] - p * R[c, 2, 2])
                a00 += r0 * r0
                a01 += r0 * r1
                a02 += r0 * r2
                a11 += r1 * r1
                a12 += r1 * r2
                a22 += r2 * r2
                b0 -= r0 * r
                b1 -= r1 * r
                b2 -= r2 * r
        d0, d1, d2 = _solve3(a00, a01, a02, a11, a12, a22, b0, b1, b2)
        if not math.isfinite(d0):
            break
        X0 += d0
        X1 += d1
        X2 += d2
        if abs(d0) + abs(d1) + abs(d2) < 1e-7:  # 0.1 um: the next step is far below it
            break
    X[0], X[1], X[2] = X0, X1, X2
    return True


@numba.njit(**JIT)
def point_residuals(uv, i, use, X, K, dist, R, t, res):
    """Distorted-pixel residual of X per camera in use into res (C,); returns the largest."""
    worst = 0.0
    for c in range(use.shape[0]):
        res[c] = np.nan
        if not use[c]:
            continue
        u, v = project_one(X[0], X[1], X[2], K, dist, R, t, c)
        e = math.sqrt((u - uv[c, i, 0]) ** 2 + (v - uv[c, i, 1]) ** 2)
        if not math.isfinite(e):
            e = 1e9  # behind the camera: the worst there is
        res[c] = e
        worst = max(worst, e)
    return worst


@numba.njit(**JIT)
def _triangulate_range(lo, hi, uv, xn, K, dist, R, t, min_views, max_px, points, residuals, used, ray_m, angle):
    C = uv.shape[0]
    use = np.empty(C, np.bool_)
    trial = np.empty(C, np.bool_)
    X = np.empty(3)
    Xt = np.empty(3)
    res = np.empty(C)
    rt = np.empty(C)
    rays = np.empty((C, 3))
    for i in range(lo, hi):
        n = 0
        for c in range(C):
            use[c] = math.isfinite(xn[c, i, 0]) and math.isfinite(xn[c, i, 1])
            n += use[c]
        if n < min_views:
            continue
        if not solve_point(xn, i, use, K, R, t, X):
            continue
        worst = point_residuals(uv, i, use, X, K, dist, R, t, res)
        while max_px > 0 and worst > max_px and n > min_views:
            best = np.inf
            drop = -1
            for c in range(C):
                if not use[c]:
                    continue
                for j in range(C):
                    trial[j] = use[j]
                trial[c] = False
                if not solve_point(xn, i, trial, K, R, t, Xt):
                    continue
                w = point_residuals(uv, i, trial, Xt, K, dist, R, t, rt)
                if w < best:
                    best = w
                    drop = c
            if drop < 0:
                break
            use[drop] = False
            n -= 1
            solve_point(xn, i, use, K, R, t, X)
            worst = point_residuals(uv, i, use, X, K, dist, R, t, res)
        if max_px > 0 and worst > max_px:
            continue
        points[i, 0], points[i, 1], points[i, 2] = X[0], X[1], X[2]
        # distance from each used ray, and each ray in world axes (R^T [x, y, 1], unit)
        s = 0.0
        for a in range(C):
            if not use[a]:
                continue
            residuals[a, i] = res[a]
            used[a, i] = True
            dx, dy = xn[a, i, 0], xn[a, i, 1]
            dn = math.sqrt(dx * dx + dy * dy + 1.0)
            xc = R[a, 0, 0] * X[0] + R[a, 0, 1] * X[1] + R[a, 0, 2] * X[2] + t[a, 0]
            yc = R[a, 1, 0] * X[0] + R[a, 1, 1] * X[1] + R[a, 1, 2] * X[2] + t[a, 1]
            zc = R[a, 2, 0] * X[0] + R[a, 2, 1] * X[1] + R[a, 2, 2] * X[2] + t[a, 2]
            # |X_c x ray| / |ray|: the distance from the ray, without the cancellation of |X_c|^2 - along^2
            cx, cy, cz = yc - zc * dy, zc * dx - xc, xc * dy - yc * dx
            s += (cx * cx + cy * cy + cz * cz) / (dn * dn)
            for j in range(3):
                rays[a, j] = (R[a, 0, j] * dx + R[a, 1, j] * dy + R[a, 2, j]) / dn
        best_cos = 1.0
        for a in range(C):
            if not use[a]:
                continue
            for b in range(a + 1, C):
                if use[b]:
                    best_cos = min(best_cos, rays[a, 0] * rays[b, 0] + rays[a, 1] * rays[b, 1] + rays[a, 2] * rays[b, 2])
        ray_m[i] = math.sqrt(max(s, 0.0) / n)
        angle[i] = math.degrees(math.acos(min(1.0, max(-1.0, best_cos))))


@numba.njit(**JIT)
def _alloc(C, N):
    return (np.full((N, 3), np.nan), np.full((C, N), np.nan), np.zeros((C, N), np.bool_), np.full(N, np.nan),
            np.full(N, np.nan))


@numba.njit(**JIT)
def _triangulate_serial(uv, xn, K, dist, R, t, min_views, max_px):
    points, residuals, used, ray_m, angle = _alloc(uv.shape[0], uv.shape[1])
    _triangulate_range(0, uv.shape[1], uv, xn, K, dist, R, t, min_views, max_px, points, residuals, used, ray_m,
                       angle)
    return points, residuals, used, ray_m, angle


@numba.njit(parallel=True, **JIT)
def _triangulate_parallel(uv, xn, K, dist, R, t, min_views, max_px):
    C, N = uv.shape[0], uv.shape[1]
    points, residuals, used, ray_m, angle = _alloc(C, N)
    for k in numba.prange((N + _CHUNK - 1) // _CHUNK):  # scratch arrays once per task, not per point
        _triangulate_range(k * _CHUNK, min(N, (k + 1) * _CHUNK), uv, xn, K, dist, R, t, min_views, max_px,
                           points, residuals, used, ray_m, angle)
    return points, residuals, used, ray_m, angle


def triangulate_kernel(uv, xn, K, dist, R, t, min_views, max_px):
    """(C, N, 2) distorted pixels and their undistorted normalised coordinates (NaN unobserved)
    -> points (N, 3) m, residuals (C, N) px (NaN where unused), used (C, N) bool, ray_m (N,) RMS
    distance of the point from its rays (m), angle (N,) largest angle between two used rays (deg).

    A point needs min_views cameras; with max_px > 0 cameras are dropped one at a time (leave one
    out) while one exceeds max_px px and more than min_views remain; a point still over is NaN.
    """
    fn = _triangulate_parallel if uv.shape[1] >= _PARALLEL else _triangulate_serial
    return fn(uv, xn, K, dist, R, t, min_views, max_px)
