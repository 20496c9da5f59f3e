"""The compiled inner loop of the reduced bundle adjustment (numba): every group's IRLS Gauss-Newton step
for its points with the cameras held, in one pass over the observations.

In numpy the same step builds a dozen (C, G, M, 2, 3) temporaries per iteration (bundle._Reduced.
_linearise and _normal, still used for the camera Jacobian); here each group's 3M x 3M system is
accumulated in registers and solved in place. The projection is bundle.project_with_jacobian's
(OpenCV's model), tested against it. ``cache=True`` keeps the machine code between runs.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["LOSS_CODES", "point_steps"]

LOSS_CODES = {"linear": 0, "soft_l1": 1, "huber": 2, "cauchy": 3}


@numba.njit(cache=True, inline="always")
def _weight(code: int, z: float) -> float:
    """rho'(z), z = (r / f_scale)^2: bundle._loss_weight for one residual."""
    if code == 1:
        return 1.0 / np.sqrt(1.0 + z)
    if code == 2:
        return 1.0 if z <= 1.0 else 1.0 / np.sqrt(z)
    if code == 3:
        return 1.0 / (1.0 + z)
    return 1.0


@numba.njit(cache=True, inline="always")
def _rho(code: int, z: float) -> float:
    """rho(z): bundle._rho for one residual."""
    if code == 1:
        return 2.0 * (np.sqrt(1.0 + z) - 1.0)
    if code == 2:
        return z if z <= 1.0 else 2.0 * np.sqrt(z) - 1.0
    if code == 3:
        return np.log1p(z)
    return z


@numba.njit(cache=True)
def point_steps(X, groups, R, t, K, dist, obs, seen, pairs, dists, weight, code, f_scale):  # pragma: no cover
    """X (G, M, 3) points; groups (n,) the groups to step; per camera R (C, 3, 3), t (C, 3), K (C, 3, 3),
    dist (C, 5); obs (C, G, M, 2) px, seen (C, G, M); pairs (P, 2), dists (P,) m, their weight px/m;
    code (LOSS_CODES), f_scale px -> (steps (n, M, 3) m, costs (n,): each group's sum f_scale^2 rho(z)
    at X, reprojection and distance terms, before the step)."""
    C, M = R.shape[0], X.shape[1]
    n3 = 3 * M
    steps = np.zeros((len(groups), M, 3))
    costs = np.zeros(len(groups))
    fs2 = f_scale * f_scale
    for i in range(len(groups)):
        g = groups[i]
        A = np.zeros((n3, n3))
        b = np.zeros(n3)
        cost = 0.0
        for c in range(C):
            k1, k2, p1, p2, k3 = dist[c, 0], dist[c, 1], dist[c, 2], dist[c, 3], dist[c, 4]
            fx, s, fy, cx, cy = K[c, 0, 0], K[c, 0, 1], K[c, 1, 1], K[c, 0, 2], K[c, 1, 2]
            for m in range(M):
                if not seen[c, g, m]:
                    continue
                P = X[g, m]
                x0 = R[c, 0, 0] * P[0] + R[c, 0, 1] * P[1] + R[c, 0, 2] * P[2] + t[c, 0]
                x1 = R[c, 1, 0] * P[0] + R[c, 1, 1] * P[1] + R[c, 1, 2] * P[2] + t[c, 1]
                x2 = R[c, 2, 0] * P[0] + R[c, 2, 1] * P[1] + R[c, 2, 2] * P[2] + t[c, 2]
                iz = 1.0 / x2
                xn, yn = x0 * iz, x1 * iz
                r2 = xn * xn + yn * yn
                radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
                xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
                yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
                ru = fx * xd + s * yd + cx - obs[c, g, m, 0]
                rv = fy * yd + cy - obs[c, g, m, 1]
                dr = 2 * (k1 + r2 * (2 * k2 + 3 * k3 * r2))
                dxx = radial + dr * xn * xn + 2 * p1 * yn + 6 * p2 * xn
                dxy = dr * xn * yn + 2 * p1 * xn + 2 * p2 * yn
                dyy = radial + dr * yn * yn + 6 * p1 * yn + 2 * p2 * xn
                a11, a12 = fx * dxx + s * dxy, fx * dxy + s * dyy
                a21, a22 = fy * dxy, fy * dyy
                # d uv / d xc (2 x 3), then d uv / d X = D @ R
                d00, d01, d02 = a11 * iz, a12 * iz, -(a11 * xn + a12 * yn) * iz
                d10, d11, d12 = a21 * iz, a22 * iz, -(a21 * xn + a22 * yn) * iz
                ju = np.empty(3)
                jv = np.empty(3)
                for j in range(3):
                    ju[j] = d00 * R[c, 0, j] + d01 * R[c, 1, j] + d02 * R[c, 2, j]
                    jv[j] = d10 * R[c, 0, j] + d11 * R[c, 1, j] + d12 * R[c, 2, j]
                zu, zv = ru * ru / fs2, rv * rv / fs2
                wu, wv = _weight(code, zu), _weight(code, zv)
                cost += fs2 * (_rho(code, zu) + _rho(code, zv))
                o = 3 * m
                for j in range(3):
                    b[o + j] += wu * ru * ju[j] + wv * rv * jv[j]
                    for k in range(3):
                        A[o + j, o + k] += wu * ju[j] * ju[k] + wv * jv[j] * jv[k]
        for p in range(pairs.shape[0]):
            a, e = pairs[p, 0], pairs[p, 1]
            d = X[g, a] - X[g, e]
            nrm = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            rd = weight * (nrm - dists[p])
            u = weight * d / (nrm if nrm > 0 else 1.0)
            zd = rd * rd / fs2
            wd = _weight(code, zd)
            cost += fs2 * _rho(code, zd)
            for j in range(3):
                b[3 * a + j] += wd * rd * u[j]
                b[3 * e + j] -= wd * rd * u[j]
                for k in range(3):
                    q = wd * u[j] * u[k]
                    A[3 * a + j, 3 * a + k] += q
                    A[3 * e + j, 3 * e + k] += q
                    A[3 * a + j, 3 * e + k] -= q
                    A[3 * e + j, 3 * a + k] -= q
        for j in range(n3):
            A[j, j] += 1e-12
        step = np.linalg.solve(A, -b)
        for m in range(M):
            for j in range(3):
                steps[i, m, j] = step[3 * m + j]
        costs[i] = cost
    return steps, costs
