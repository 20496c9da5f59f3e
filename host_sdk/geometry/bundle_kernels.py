"""The compiled loops of the reduced bundle adjustment (numba), one pass over the observations each:

- point_steps: every group's IRLS Gauss-Newton step for its points with the cameras held;
- schur_blocks: the pieces of the reduced camera system, the group's point block eliminated by its
  Cholesky factor (the dense products over all groups are left to BLAS).

In numpy the same work builds a dozen (C, G, M, 2, 3) temporaries per pass (bundle._Reduced._linearise
and _normal, the reference these are tested against); here each group's 3M x 3M system is
accumulated in registers and solved in place. The projection is bundle.project_with_jacobian's
(OpenCV's model). ``cache=True`` keeps the machine code between runs.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["LOSS_CODES", "point_steps", "schur_blocks"]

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


@numba.njit(cache=True, inline="always")
def _observe(P, c, R, t, K, dist, u_obs, v_obs, D, jp):
    """One observation of point P by camera c: the residual (px), D = d uv / d x_cam (2, 3) and
    jp = d uv / d P = D @ R (2, 3) filled in place; also xn, yn, r2, xd, yd for the camera's own
    derivatives. bundle.project_with_jacobian's model for one point."""
    k1, k2, p1, p2, k3 = dist[c, 0], dist[c, 1], dist[c, 2], dist[c, 3], dist[c, 4]
    fx, s, fy, cx, cy = K[c, 0, 0], K[c, 0, 1], K[c, 1, 1], K[c, 0, 2], K[c, 1, 2]
    x0 = R[c, 0, 0] * P[0] + R[c, 0, 1] * P[1] + R[c, 0, 2] * P[2] + t[c, 0]
    x1 = R[c, 1, 0] * P[0] + R[c, 1, 1] * P[1] + R[c, 1, 2] * P[2] + t[c, 1]
    x2 = R[c, 2, 0] * P[0] + R[c, 2, 1] * P[1] + R[c, 2, 2] * P[2] + t[c, 2]
    iz = 1.0 / x2
    xn, yn = x0 * iz, x1 * iz
    r2 = xn * xn + yn * yn
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
    yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
    ru = fx * xd + s * yd + cx - u_obs
    rv = fy * yd + cy - v_obs
    dr = 2 * (k1 + r2 * (2 * k2 + 3 * k3 * r2))
    dxx = radial + dr * xn * xn + 2 * p1 * yn + 6 * p2 * xn
    dxy = dr * xn * yn + 2 * p1 * xn + 2 * p2 * yn
    dyy = radial + dr * yn * yn + 6 * p1 * yn + 2 * p2 * xn
    a11, a12 = fx * dxx + s * dxy, fx * dxy + s * dyy
    a21, a22 = fy * dxy, fy * dyy
    D[0, 0], D[0, 1], D[0, 2] = a11 * iz, a12 * iz, -(a11 * xn + a12 * yn) * iz
    D[1, 0], D[1, 1], D[1, 2] = a21 * iz, a22 * iz, -(a21 * xn + a22 * yn) * iz
    for row in range(2):
        for j in range(3):
            jp[row, j] = D[row, 0] * R[c, 0, j] + D[row, 1] * R[c, 1, j] + D[row, 2] * R[c, 2, j]
    return ru, rv, xn, yn, r2, xd, yd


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
    A = np.empty((n3, n3))
    b = np.empty(n3)
    D = np.empty((2, 3))
    jp = np.empty((2, 3))
    for i in range(len(groups)):
        g = groups[i]
        A[:] = 0.0
        b[:] = 0.0
        cost = 0.0
        for c in range(C):
            for m in range(M):
                if not seen[c, g, m]:
                    continue
                ru, rv, _, _, _, _, _ = _observe(X[g, m], c, R, t, K, dist, obs[c, g, m, 0], obs[c, g, m, 1], D, jp)
                zu, zv = ru * ru / fs2, rv * rv / fs2
                wu, wv = _weight(code, zu), _weight(code, zv)
                cost += fs2 * (_rho(code, zu) + _rho(code, zv))
                o = 3 * m
                for j in range(3):
                    b[o + j] += wu * ru * jp[0, j] + wv * rv * jp[1, j]
                    for k in range(3):
                        A[o + j, o + k] += wu * jp[0, j] * jp[0, k] + wv * jp[1, j] * jp[1, k]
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


@numba.njit(cache=True)
def schur_blocks(X, R, dR, t, K, dist, aspect, cam_cols, n, obs, seen, pairs, dists, weight, code,
                 f_scale):  # pragma: no cover
    """The reduced camera system's pieces at points X (G, M, 3) for the cameras given (as point_steps,
    plus dR (C, 3, 3, 3) d R / d rvec_k as [k, i, j], aspect (C,) fy / fx, cam_cols (C, 11) each
    camera's parameter columns (rvec 3, t 3, then f cx cy k1 k2; -1 where not a parameter), n columns).

    -> Mc (n, n) and bc (n,): J_c' W J_c and J_c' W r over the observations; Y (G, 3M, n) = L^-1 B and
    gy (G, 3M) = L^-1 g_p, with A = L L' each group's IRLS point block, B = J_p' W J_c, g_p = J_p' W r;
    S (G, 3M, n) = -A^-1 B, d points / d cameras. The Schur complement is then Mc - Y'Y and the
    reduced gradient bc - Y' gy."""
    C, G, M = R.shape[0], X.shape[0], X.shape[1]
    n3 = 3 * M
    Mc = np.zeros((n, n))
    bc = np.zeros(n)
    Y = np.zeros((G, n3, n))
    gy = np.zeros((G, n3))
    S = np.zeros((G, n3, n))
    fs2 = f_scale * f_scale
    jr = np.zeros((2, 11))
    D = np.empty((2, 3))
    jp = np.empty((2, 3))
    A = np.empty((n3, n3))
    gp = np.empty(n3)
    B = np.zeros((n3, n))
    used = np.zeros(n, np.bool_)
    cols = np.empty(n, np.int64)
    for g in range(G):
        A[:] = 0.0
        gp[:] = 0.0
        n_used = 0
        for c in range(C):
            fx, s, fy = K[c, 0, 0], K[c, 0, 1], K[c, 1, 1]
            for m in range(M):
                if not seen[c, g, m]:
                    continue
                P = X[g, m]
                ru, rv, xn, yn, r2, xd, yd = _observe(P, c, R, t, K, dist, obs[c, g, m, 0], obs[c, g, m, 1], D, jp)
                wu, wv = _weight(code, ru * ru / fs2), _weight(code, rv * rv / fs2)
                o = 3 * m
                for j in range(3):
                    gp[o + j] += wu * ru * jp[0, j] + wv * rv * jp[1, j]
                    for k in range(3):
                        A[o + j, o + k] += wu * jp[0, j] * jp[0, k] + wv * jp[1, j] * jp[1, k]
                # the camera's Jacobian row pair, in the order of cam_cols
                for k in range(3):           # rvec: D @ (dR_k @ P)
                    v0 = dR[c, k, 0, 0] * P[0] + dR[c, k, 0, 1] * P[1] + dR[c, k, 0, 2] * P[2]
                    v1 = dR[c, k, 1, 0] * P[0] + dR[c, k, 1, 1] * P[1] + dR[c, k, 1, 2] * P[2]
                    v2 = dR[c, k, 2, 0] * P[0] + dR[c, k, 2, 1] * P[1] + dR[c, k, 2, 2] * P[2]
                    jr[0, k] = D[0, 0] * v0 + D[0, 1] * v1 + D[0, 2] * v2
                    jr[1, k] = D[1, 0] * v0 + D[1, 1] * v1 + D[1, 2] * v2
                for k in range(3):           # t
                    jr[0, 3 + k], jr[1, 3 + k] = D[0, k], D[1, k]
                jr[0, 6], jr[1, 6] = xd, aspect[c] * yd                      # f, fy = aspect f
                jr[0, 7], jr[1, 7] = 1.0, 0.0                                # cx
                jr[0, 8], jr[1, 8] = 0.0, 1.0                                # cy
                jr[0, 9], jr[1, 9] = (fx * xn + s * yn) * r2, fy * yn * r2       # k1
                jr[0, 10], jr[1, 10] = (fx * xn + s * yn) * r2 * r2, fy * yn * r2 * r2   # k2
                for p in range(11):
                    cp = cam_cols[c, p]
                    if cp < 0:
                        continue
                    if not used[cp]:
                        used[cp] = True
                        cols[n_used] = cp
                        n_used += 1
                    bc[cp] += wu * ru * jr[0, p] + wv * rv * jr[1, p]
                    for q in range(11):
                        cq = cam_cols[c, q]
                        if cq >= 0:
                            Mc[cp, cq] += wu * jr[0, p] * jr[0, q] + wv * jr[1, p] * jr[1, q]
                    for j in range(3):
                        B[o + j, cp] += wu * jp[0, j] * jr[0, p] + wv * jp[1, j] * jr[1, p]
        for p in range(pairs.shape[0]):
            a, e = pairs[p, 0], pairs[p, 1]
            d = X[g, a] - X[g, e]
            nrm = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            rd = weight * (nrm - dists[p])
            u = weight * d / (nrm if nrm > 0 else 1.0)
            wd = _weight(code, rd * rd / fs2)
            for j in range(3):
                gp[3 * a + j] += wd * rd * u[j]
                gp[3 * e + j] -= wd * rd * u[j]
                for k in range(3):
                    q = wd * u[j] * u[k]
                    A[3 * a + j, 3 * a + k] += q
                    A[3 * e + j, 3 * e + k] += q
                    A[3 * a + j, 3 * e + k] -= q
                    A[3 * e + j, 3 * a + k] -= q
        for j in range(n3):
            A[j, j] += 1e-12
        L = np.linalg.cholesky(A)
        # forward substitution L y = rhs for gp and each used column of B, then back L' s = y for S
        for i in range(n3):
            acc = gp[i]
            for k in range(i):
                acc -= L[i, k] * gy[g, k]
            gy[g, i] = acc / L[i, i]
        for ci in range(n_used):
            cc = cols[ci]
            for i in range(n3):
                acc = B[i, cc]
                for k in range(i):
                    acc -= L[i, k] * Y[g, k, cc]
                Y[g, i, cc] = acc / L[i, i]
            for i in range(n3 - 1, -1, -1):
                acc = Y[g, i, cc]
                for k in range(i + 1, n3):
                    acc -= L[k, i] * S[g, k, cc]
                S[g, i, cc] = acc / L[i, i]
            for i in range(n3):
                S[g, i, cc] = -S[g, i, cc]
                B[i, cc] = 0.0                   # ready for the next group
            used[cc] = False
    return Mc, bc, Y, gy, S
