"""The compiled per-frame passes of Tracker2D (numba): predict + gate, and update + bookkeeping.

A frame of ~40 tracks is a few hundred flops; as numpy calls (1-2 µs each) it cost ~0.1 ms, so
each pass is one call that loops over tracks in compiled code. The algebra is kalman2d's, per
track and per axis on scalars: x and y are two independent (position, velocity) filters sharing
one 2x2 covariance (p_pp, p_pv, p_vv), and the arithmetic follows kalman2d.predict/update term
by term (the tests hold the two to 1e-12). ``nogil=True``: cameras track in their own threads;
``cache=True``: a new process loads the machine code instead of compiling it.

Shapes: X (T, 4) [x, y, vx, vy] px, px/s; P (T, 3); z (N, 2) px, NaN rows never match.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["JIT", "gate_kernel", "cost_kernel", "finish_kernel", "warm_up"]

JIT = dict(cache=True, nogil=True, error_model="numpy")


@numba.njit(**JIT)
def _gated(x, y, s, zx, zy, search2, gate2):
    """|z - ẑ|² px² when z is inside both the search range and the Mahalanobis gate, else -1."""
    dx = zx - x
    if not (dx * dx <= search2):  # cheap prefilter on one axis; also drops NaN
        return -1.0
    dy = zy - y
    nu2 = dx * dx + dy * dy
    if nu2 <= search2 and nu2 <= gate2 * s:
        return nu2
    return -1.0


@numba.njit(**JIT)
def gate_kernel(X, P, z, dt, accel2, r2, search2, gate2):
    """One frame ahead and the gated candidates -> (Xp (T, 4), Pp (T, 3), S (T,), det (T,), n_conflict).

    det[i] is the one detection of track i when neither has a rival inside the gates, -1 when the
    track has no candidate, -2 when it competes (n_conflict such tracks, for the assignment).
    """
    T, N = X.shape[0], z.shape[0]
    g0, g1 = 0.5 * dt * dt, dt
    q0, q1, q2 = accel2 * (g0 * g0), accel2 * (g0 * g1), accel2 * (g1 * g1)
    a10, a20 = 2 * dt, dt * dt
    Xp = np.empty((T, 4))
    Pp = np.empty((T, 3))
    S = np.empty(T)
    det = np.full(T, -1, np.int64)
    first = np.full(T, -1, np.int64)
    count = np.zeros(T, np.int64)
    users = np.zeros(N, np.int64)
    for i in range(T):
        x = X[i, 0] + dt * X[i, 2]
        y = X[i, 1] + dt * X[i, 3]
        pp, pv, vv = P[i, 0], P[i, 1], P[i, 2]
        Xp[i, 0], Xp[i, 1], Xp[i, 2], Xp[i, 3] = x, y, X[i, 2], X[i, 3]
        npp = pp + a10 * pv + a20 * vv + q0
        Pp[i, 0], Pp[i, 1], Pp[i, 2] = npp, pv + dt * vv + q1, vv + q2
        s = npp + r2
        S[i] = s
        for j in range(N):
            if _gated(x, y, s, z[j, 0], z[j, 1], search2, gate2) >= 0:
                if count[i] == 0:
                    first[i] = j
                count[i] += 1
                users[j] += 1
    n_conflict = 0
    for i in range(T):
        if count[i] == 1 and users[first[i]] == 1:
            det[i] = first[i]
        elif count[i] > 0:
            det[i] = -2
            n_conflict += 1
    return Xp, Pp, S, det, n_conflict


@numba.njit(**JIT)
def cost_kernel(Xp, S, z, rows, search2, gate2, forbidden):
    """Competing tracks rows (R,) -> (cols (C,) their candidate detections, (R, C) costs |z - ẑ|²/S,
    forbidden outside the gates)."""
    R, N = rows.shape[0], z.shape[0]
    full = np.full((R, N), forbidden)
    used = np.zeros(N, np.bool_)
    for a in range(R):
        i = rows[a]
        for j in range(N):
            d = _gated(Xp[i, 0], Xp[i, 1], S[i], z[j, 0], z[j, 1], search2, gate2)
            if d >= 0:
                full[a, j] = d / S[i]
                used[j] = True
    cols = np.flatnonzero(used)
    return cols, full[:, cols]


@numba.njit(**JIT)
def finish_kernel(ids, Xp, Pp, S, missed, det, z, r2, init_vv, max_missed, merge2, next_id):
    """Updates the matched tracks, then occlusion, death, merges and births.

    -> (ids, X, P, missed, detection) of the tracks that go on followed by the newborn, and
    (born ids, died ids). Xp and Pp are updated in place (they are this frame's own arrays).
    """
    T, N = Xp.shape[0], z.shape[0]
    taken = np.zeros(N, np.bool_)
    n_hit = 0
    for i in range(T):
        j = det[i]
        if j < 0:
            continue
        n_hit += 1
        taken[j] = True
        pp, pv, vv, s = Pp[i, 0], Pp[i, 1], Pp[i, 2], S[i]
        k_p, k_v = pp / s, pv / s
        nx, ny = z[j, 0] - Xp[i, 0], z[j, 1] - Xp[i, 1]
        Xp[i, 0] += k_p * nx
        Xp[i, 1] += k_p * ny
        Xp[i, 2] += k_v * nx
        Xp[i, 3] += k_v * ny
        Pp[i, 0], Pp[i, 1], Pp[i, 2] = pp - k_p * pp, pv - k_p * pv, vv - k_v * pv
    alive = np.empty(T, np.bool_)
    n_alive = 0
    for i in range(T):
        if det[i] >= 0:
            alive[i] = True
        else:
            ok = missed[i] + 1 <= max_missed
            if ok and n_hit:  # a coasting track on top of an observed one is that marker twice
                for k in range(T):
                    if det[k] >= 0:
                        dx, dy = Xp[i, 0] - Xp[k, 0], Xp[i, 1] - Xp[k, 1]
                        if dx * dx + dy * dy < merge2:
                            ok = False
                            break
            alive[i] = ok
        n_alive += alive[i]
    n_new = 0
    for j in range(N):
        if not taken[j] and np.isfinite(z[j, 0]) and np.isfinite(z[j, 1]):
            n_new += 1
    M = n_alive + n_new
    ids_n = np.empty(M, np.int64)
    X_n = np.empty((M, 4))
    P_n = np.empty((M, 3))
    missed_n = np.empty(M, np.int64)
    detection = np.empty(M, np.int64)
    died = np.empty(T - n_alive, np.int64)
    a, d = 0, 0
    for i in range(T):
        if alive[i]:
            ids_n[a] = ids[i]
            X_n[a] = Xp[i]
            P_n[a] = Pp[i]
            missed_n[a] = 0 if det[i] >= 0 else missed[i] + 1
            detection[a] = det[i]
            a += 1
        else:
            died[d] = ids[i]
            d += 1
    born = np.arange(next_id, next_id + n_new)
    for j in range(N):
        if not taken[j] and np.isfinite(z[j, 0]) and np.isfinite(z[j, 1]):
            ids_n[a] = next_id
            next_id += 1
            X_n[a, 0], X_n[a, 1], X_n[a, 2], X_n[a, 3] = z[j, 0], z[j, 1], 0.0, 0.0
            P_n[a, 0], P_n[a, 1], P_n[a, 2] = r2, 0.0, init_vv
            missed_n[a] = 0
            detection[a] = j
            a += 1
    return ids_n, X_n, P_n, missed_n, detection, born, died


_warm = False


def warm_up() -> None:
    """Compiles (or loads from the cache) the kernels for the types Tracker2D passes; once per process."""
    global _warm
    if _warm:
        return
    X, P, z = np.zeros((2, 4)), np.ones((2, 3)), np.array([[0.0, 0.0], [0.5, 0.0], [9.0, 9.0]])
    Xp, Pp, S, det, _ = gate_kernel(X, P, z, 0.01, 1.0, 0.01, 100.0, 36.0)
    cost_kernel(Xp, S, z, np.flatnonzero(det == -2), 100.0, 36.0, 1e9)
    finish_kernel(np.arange(2), Xp, Pp, S, np.zeros(2, np.int64), np.array([0, -1]), z, 0.01, 1.0, 8, 1.0, 2)
    _warm = True
