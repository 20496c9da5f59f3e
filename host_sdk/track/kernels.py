"""The compiled per-frame passes of Tracker2D (numba): predict + gate, and update + bookkeeping.

A frame of ~40 tracks is a few hundred flops; as numpy calls (1-2 µs each) it cost ~0.1 ms, so
each pass is one call that loops over tracks in compiled code. The algebra is kalman2d's, per
track and per axis on scalars: x and y are two independent (position, velocity) filters sharing
one 2x2 covariance (p_pp, p_pv, p_vv), and the arithmetic follows kalman2d.predict/update term
by term (the tests hold the two to 1e-12). ``nogil=True``: cameras track in their own threads;
``cache=True``: a new process loads the machine code instead of compiling it.

A tracker's state is packed, one array per kind (each array a kernel returns costs ~0.4 µs to
hand to Python): F (7, T) rows x, y, vx, vy px and px/s, p_pp, p_pv, p_vv; I rows id, misses
in a row (and the detection index, on the way out). z (N, 2) px, NaN rows never match.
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
def gate_kernel(F, z, dt, accel2, r2, search2, gate2):
    """One frame ahead and the gated candidates -> (Fp (8, T), det (T,), n_conflict).

    F (7, T): rows x, y, vx, vy, p_pp, p_pv, p_vv; Fp the same predicted, and row 7 the
    innovation variance S. det[i] is the one detection of track i when neither has a rival
    inside the gates, -1 when the track has no candidate, -2 when it competes (n_conflict such
    tracks, for the assignment).
    """
    T, N = F.shape[1], z.shape[0]
    g0, g1 = 0.5 * dt * dt, dt
    q0, q1, q2 = accel2 * (g0 * g0), accel2 * (g0 * g1), accel2 * (g1 * g1)
    a10, a20 = 2 * dt, dt * dt
    Fp = np.empty((8, T))
    det = np.full(T, -1, np.int64)
    first = np.full(T, -1, np.int64)
    count = np.zeros(T, np.int64)
    users = np.zeros(N, np.int64)
    for i in range(T):
        x = F[0, i] + dt * F[2, i]
        y = F[1, i] + dt * F[3, i]
        pp, pv, vv = F[4, i], F[5, i], F[6, i]
        npp = pp + a10 * pv + a20 * vv + q0
        s = npp + r2
        Fp[0, i], Fp[1, i], Fp[2, i], Fp[3, i] = x, y, F[2, i], F[3, i]
        Fp[4, i], Fp[5, i], Fp[6, i], Fp[7, i] = npp, pv + dt * vv + q1, vv + q2, s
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
    return Fp, det, n_conflict


@numba.njit(**JIT)
def cost_kernel(Fp, z, rows, search2, gate2, forbidden):
    """Competing tracks rows (R,) of Fp (8, T) -> (cols (C,) their candidate detections,
    (R, C) costs |z - ẑ|²/S, forbidden outside the gates)."""
    R, N = rows.shape[0], z.shape[0]
    full = np.full((R, N), forbidden)
    used = np.zeros(N, np.bool_)
    for a in range(R):
        i = rows[a]
        for j in range(N):
            d = _gated(Fp[0, i], Fp[1, i], Fp[7, i], z[j, 0], z[j, 1], search2, gate2)
            if d >= 0:
                full[a, j] = d / Fp[7, i]
                used[j] = True
    cols = np.flatnonzero(used)
    return cols, full[:, cols]


@numba.njit(**JIT)
def finish_kernel(Fp, I, det, z, r2, init_vv, max_missed, merge2, next_id):
    """Updates the matched tracks, then occlusion, death, merges and births.

    Fp (8, T) from gate_kernel (updated in place: it is this frame's own array), I (2, T) rows
    id, misses in a row; det (T,) -> (F (7, M), I (3, M) rows id, misses, detection index or -1,
    of the tracks that go on followed by the newborn; died (D,) ids).
    """
    T, N = Fp.shape[1], z.shape[0]
    taken = np.zeros(N, np.bool_)
    n_hit = 0
    for i in range(T):
        j = det[i]
        if j < 0:
            continue
        n_hit += 1
        taken[j] = True
        pp, pv, vv, s = Fp[4, i], Fp[5, i], Fp[6, i], Fp[7, i]
        k_p, k_v = pp / s, pv / s
        nx, ny = z[j, 0] - Fp[0, i], z[j, 1] - Fp[1, i]
        Fp[0, i] += k_p * nx
        Fp[1, i] += k_p * ny
        Fp[2, i] += k_v * nx
        Fp[3, i] += k_v * ny
        Fp[4, i], Fp[5, i], Fp[6, i] = pp - k_p * pp, pv - k_p * pv, vv - k_v * pv
    alive = np.empty(T, np.bool_)
    n_alive = 0
    for i in range(T):
        if det[i] >= 0:
            alive[i] = True
        else:
            ok = I[1, i] + 1 <= max_missed
            if ok and n_hit:  # a coasting track on top of an observed one is that marker twice
                for k in range(T):
                    if det[k] >= 0:
                        dx, dy = Fp[0, i] - Fp[0, k], Fp[1, i] - Fp[1, k]
                        if dx * dx + dy * dy < merge2:
                            ok = False
                            break
            alive[i] = ok
        n_alive += alive[i]
    fresh = np.zeros(N, np.bool_)
    n_new = 0
    for j in range(N):
        if not taken[j] and np.isfinite(z[j, 0]) and np.isfinite(z[j, 1]):
            fresh[j] = True
            n_new += 1
    M = n_alive + n_new
    F_n = np.empty((7, M))
    I_n = np.empty((3, M), np.int64)
    died = np.empty(T - n_alive, np.int64)
    a, d = 0, 0
    for i in range(T):
        if alive[i]:
            for r in range(7):
                F_n[r, a] = Fp[r, i]
            I_n[0, a] = I[0, i]
            I_n[1, a] = 0 if det[i] >= 0 else I[1, i] + 1
            I_n[2, a] = det[i]
            a += 1
        else:
            died[d] = I[0, i]
            d += 1
    for j in range(N):
        if fresh[j]:
            F_n[0, a], F_n[1, a], F_n[2, a], F_n[3, a] = z[j, 0], z[j, 1], 0.0, 0.0
            F_n[4, a], F_n[5, a], F_n[6, a] = r2, 0.0, init_vv
            I_n[0, a], I_n[1, a], I_n[2, a] = next_id, 0, j
            next_id += 1
            a += 1
    return F_n, I_n, died


_warm = False


def warm_up() -> None:
    """Compiles (or loads from the cache) the kernels for the types Tracker2D passes; once per process."""
    global _warm
    if _warm:
        return
    F, z = np.ones((7, 2)), np.array([[0.0, 0.0], [0.5, 0.0], [9.0, 9.0]])
    Fp, det, _ = gate_kernel(F, z, 0.01, 1.0, 0.01, 100.0, 36.0)
    cost_kernel(Fp, z, np.flatnonzero(det == -2), 100.0, 36.0, 1e9)
    finish_kernel(Fp, np.zeros((2, 2), np.int64), np.array([0, -1]), z, 0.01, 1.0, 8, 1.0, 2)
    _warm = True
