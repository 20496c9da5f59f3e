"""The compiled search of correspondence: epipolar pairs, their support in the other views, greedy choice.

Detections of every camera are flattened: uv (D, 2) px, xn (D, 2) undistorted normalised, cam
(D,) camera index, start (C + 1,) offsets of each camera's rows; free (D,) marks those not yet
taken by a point. Cameras as in host_sdk.recon.kernels (K, dist, R, t; size (C, 2) px;
max_r2 (C,) the usable field).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .kernels import JIT, project_one, point_residuals, solve_point

__all__ = ["new_points_kernel", "nearest_kernel", "consensus_kernel"]


@numba.njit(**JIT)
def _in_view(X, K, dist, R, t, size, max_r2, c, margin):
    """World point X inside camera c's image and lens field (in front of it)."""
    zc = R[c, 2, 0] * X[0] + R[c, 2, 1] * X[1] + R[c, 2, 2] * X[2] + t[c, 2]
    if not zc > 1e-6:
        return False
    x = (R[c, 0, 0] * X[0] + R[c, 0, 1] * X[1] + R[c, 0, 2] * X[2] + t[c, 0]) / zc
    y = (R[c, 1, 0] * X[0] + R[c, 1, 1] * X[1] + R[c, 1, 2] * X[2] + t[c, 1]) / zc
    if x * x + y * y >= max_r2[c]:
        return False
    u, v = project_one(X[0], X[1], X[2], K, dist, R, t, c)
    return (u >= -0.5 + margin) and (u <= size[c, 0] - 0.5 - margin) and (v >= -0.5 + margin) \
        and (v <= size[c, 1] - 0.5 - margin)


@numba.njit(**JIT)
def _nearest_free(uv, start, free, c, u, v, g2):
    """The free detection of camera c nearest (u, v) within squared gate g2: (index or -1, squared distance)."""
    best, found = g2, -1
    for d in range(start[c], start[c + 1]):
        if not free[d]:
            continue
        e = (uv[d, 0] - u) ** 2 + (uv[d, 1] - v) ** 2
        if e < best:
            best, found = e, d
    return found, best


@numba.njit(**JIT)
def nearest_kernel(pred, uv, start, free, gate_px):
    """(C, T, 2) predicted pixels -> (C, T) index of the nearest free detection of that camera
    within gate_px (-1 none) and (C, T) its distance px; each detection goes to its nearest
    prediction only (mutual nearest), so that two tracks never share one."""
    C, T = pred.shape[0], pred.shape[1]
    idx = np.full((C, T), -1, np.int64)
    dist = np.full((C, T), np.inf)
    g2 = gate_px * gate_px
    for c in range(C):
        for k in range(T):
            u, v = pred[c, k, 0], pred[c, k, 1]
            if not (math.isfinite(u) and math.isfinite(v)):
                continue
            idx[c, k], best = _nearest_free(uv, start, free, c, u, v, g2)
            if idx[c, k] >= 0:
                dist[c, k] = math.sqrt(best)
        # a detection claimed by two predictions stays with the nearer one
        for k in range(T):
            d = idx[c, k]
            if d < 0:
                continue
            for j in range(k + 1, T):
                if idx[c, j] == d:
                    if dist[c, j] < dist[c, k]:
                        idx[c, k] = -1
                        dist[c, k] = np.inf
                        break
                    idx[c, j] = -1
                    dist[c, j] = np.inf
    return idx, dist


@numba.njit(**JIT)
def new_points_kernel(uv, xn, start, free, K, dist, R, t, size, max_r2, epipolar_px, gate_px, max_px,
                      min_views, margin_px):
    """Points among the free detections -> (det (C, P) index per camera or -1, ghosts rejected).

    Every pair of free detections of two cameras within epipolar_px of each other's epipolar
    line is a hypothesis; it is triangulated, projected into the other cameras, and joined by the
    nearest free detection within gate_px of each; then triangulated from all its views with
    leave-one-out rejection at max_px. Hypotheses are taken best first (most views, then the
    smallest worst residual), each only while all its detections are still free. A hypothesis
    needs min_views views (>= 3: consistent over three views); one that only two cameras agree on
    is a ghost when a third camera should see it (the point is inside that camera's image), and
    is accepted as a two-view point only when no other camera could have seen it.
    """
    C = K.shape[0]
    D = uv.shape[0]
    # pass 1: epipolar candidate pairs
    cap = 1024
    pa = np.empty(cap, np.int64)
    pb = np.empty(cap, np.int64)
    n = 0
    for a in range(C):
        for b in range(a + 1, C):
            # E maps a's normalised rays to b's epipolar lines: R_ab = R_b R_a^T, t_ab = t_b - R_ab t_a
            Rab = R[b] @ R[a].T
            tab = t[b] - Rab @ t[a]
            tx = np.array([[0.0, -tab[2], tab[1]], [tab[2], 0.0, -tab[0]], [-tab[1], tab[0], 0.0]])
            E = tx @ Rab
            f = K[b, 0, 0]
            for i in range(start[a], start[a + 1]):
                if not free[i]:
                    continue
                l0 = E[0, 0] * xn[i, 0] + E[0, 1] * xn[i, 1] + E[0, 2]
                l1 = E[1, 0] * xn[i, 0] + E[1, 1] * xn[i, 1] + E[1, 2]
                l2 = E[2, 0] * xn[i, 0] + E[2, 1] * xn[i, 1] + E[2, 2]
                ln = math.sqrt(l0 * l0 + l1 * l1)
                if not ln > 0:
                    continue
                for j in range(start[b], start[b + 1]):
                    if not free[j]:
                        continue
                    e = abs(l0 * xn[j, 0] + l1 * xn[j, 1] + l2) / ln * f
                    if e <= epipolar_px:
                        if n == cap:
                            cap *= 2
                            pa2 = np.empty(cap, np.int64)
                            pb2 = np.empty(cap, np.int64)
                            pa2[:n] = pa[:n]
                            pb2[:n] = pb[:n]
                            pa, pb = pa2, pb2
                        pa[n] = i
                        pb[n] = j
                        n += 1
    # pass 2: each pair's support in the other views
    hdet = np.full((n, C), -1, np.int64)
    hviews = np.zeros(n, np.int64)
    hworst = np.full(n, np.inf)
    hghost = np.zeros(n, np.bool_)
    cam = np.empty(D, np.int64)
    for c in range(C):
        for d in range(start[c], start[c + 1]):
            cam[d] = c
    hu = np.full((C, 1, 2), np.nan)
    hx = np.full((C, 1, 2), np.nan)
    use = np.zeros(C, np.bool_)
    X = np.empty(3)
    res = np.empty(C)
    g2 = gate_px * gate_px
    for h in range(n):
        i, j = pa[h], pb[h]
        a, b = cam[i], cam[j]
        use[:] = False
        hu[:] = np.nan
        hx[:] = np.nan
        for d, c in ((i, a), (j, b)):
            use[c] = True
            hu[c, 0, 0], hu[c, 0, 1] = uv[d, 0], uv[d, 1]
            hx[c, 0, 0], hx[c, 0, 1] = xn[d, 0], xn[d, 1]
        if not solve_point(hx, 0, use, K, R, t, X):
            continue
        if point_residuals(hu, 0, use, X, K, dist, R, t, res) > max_px:
            continue  # behind a camera, or the rays miss each other
        hdet[h, a] = i
        hdet[h, b] = j
        for c in range(C):
            if c == a or c == b:
                continue
            u, v = project_one(X[0], X[1], X[2], K, dist, R, t, c)
            if not (math.isfinite(u) and math.isfinite(v)):
                continue
            hdet[h, c], _ = _nearest_free(uv, start, free, c, u, v, g2)
        # all views together, dropping the worst while one is over max_px
        use[:] = False
        nv = 0
        for c in range(C):
            d = hdet[h, c]
            if d >= 0:
                use[c] = True
                nv += 1
                hu[c, 0, 0], hu[c, 0, 1] = uv[d, 0], uv[d, 1]
                hx[c, 0, 0], hx[c, 0, 1] = xn[d, 0], xn[d, 1]
        solve_point(hx, 0, use, K, R, t, X)
        worst = point_residuals(hu, 0, use, X, K, dist, R, t, res)
        while worst > max_px and nv > 2:
            drop = -1
            wr = -1.0
            for c in range(C):
                if use[c] and res[c] > wr and c != a and c != b:
                    wr = res[c]
                    drop = c
            if drop < 0:
                break
            use[drop] = False
            hdet[h, drop] = -1
            nv -= 1
            solve_point(hx, 0, use, K, R, t, X)
            worst = point_residuals(hu, 0, use, X, K, dist, R, t, res)
        if worst > max_px:
            hdet[h, :] = -1
            continue
        hviews[h] = nv
        hworst[h] = worst
        if nv == 2:
            for c in range(C):
                if not use[c] and _in_view(X, K, dist, R, t, size, max_r2, c, margin_px):
                    hghost[h] = True
                    break
    # pass 3: greedy choice, most views first
    order = np.argsort(-hviews.astype(np.float64) * 1e6 + np.minimum(hworst, 1e5))
    avail = free.copy()
    out = np.full((C, n), -1, np.int64)
    m = 0
    ghosts = 0
    for h in order:
        nv = hviews[h]
        if nv < 2:
            break
        ok = True
        for c in range(C):
            d = hdet[h, c]
            if d >= 0 and not avail[d]:
                ok = False
                break
        if not ok:
            continue
        if nv < min_views:
            if nv != 2 or hghost[h]:
                ghosts += nv == 2
                continue
            # two views, and no other camera could have seen it: a real point, not a ghost
        for c in range(C):
            d = hdet[h, c]
            if d >= 0:
                avail[d] = False
                out[c, m] = d
        m += 1
    return out[:, :m], ghosts


@numba.njit(**JIT)
def consensus_kernel(uv, xn, K, dist, R, t, min_views, max_px):
    """(C, N, 2) px and their undistorted normalised coordinates (NaN unseen) -> (C, N) bool: for
    each point the largest set of its views that one 3D point fits within max_px, ties to the
    smaller sum of squared residuals; no view at all when fewer than min_views agree.

    Every pair of the point's views is a hypothesis: its point, the views that reproject within
    max_px of it, refitted on them (dropping the worst while one is over). Dropping views one at a
    time from all of them cannot do this: two views pulled off together (a spot merged with its
    neighbour's in two cameras) bend the point towards themselves, so that the good views show the
    larger residuals and go first, down to a pair that agrees with itself and is wrong.
    """
    C, N = uv.shape[0], uv.shape[1]
    out = np.zeros((C, N), np.bool_)
    have = np.empty(C, np.bool_)
    use = np.empty(C, np.bool_)
    X = np.empty(3)
    res = np.empty(C)
    for i in range(N):
        for c in range(C):
            have[c] = math.isfinite(xn[c, i, 0]) and math.isfinite(xn[c, i, 1]) and math.isfinite(uv[c, i, 0]) \
                and math.isfinite(uv[c, i, 1])
        best_n, best_ss = 0, np.inf
        for a in range(C):
            if not have[a]:
                continue
            for b in range(a + 1, C):
                if not have[b]:
                    continue
                use[:] = False
                use[a] = True
                use[b] = True
                if not solve_point(xn, i, use, K, R, t, X):
                    continue
                for c in range(C):
                    use[c] = have[c]
                point_residuals(uv, i, use, X, K, dist, R, t, res)
                if not (res[a] <= max_px and res[b] <= max_px):
                    continue  # the pair's own rays miss each other
                n = 0
                for c in range(C):
                    use[c] = have[c] and res[c] <= max_px
                    n += use[c]
                if n < best_n:
                    continue
                solve_point(xn, i, use, K, R, t, X)
                worst = point_residuals(uv, i, use, X, K, dist, R, t, res)
                while worst > max_px and n > 2:
                    drop, wr = -1, -1.0
                    for c in range(C):
                        if use[c] and res[c] > wr:
                            drop, wr = c, res[c]
                    use[drop] = False
                    n -= 1
                    solve_point(xn, i, use, K, R, t, X)
                    worst = point_residuals(uv, i, use, X, K, dist, R, t, res)
                if worst > max_px or n < best_n:
                    continue
                ss = 0.0
                for c in range(C):
                    if use[c]:
                        ss += res[c] * res[c]
                if n > best_n or ss < best_ss:
                    best_n, best_ss = n, ss
                    for c in range(C):
                        out[c, i] = use[c]
        if best_n < min_views:
            out[:, i] = False
    return out
