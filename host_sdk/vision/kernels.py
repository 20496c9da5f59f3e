"""The compiled per-pixel passes of marker detection (numba): background, candidate scan, window measurement.

Each kernel is one call per frame (or per pass of windows) that loops over pixels in compiled
code and returns arrays; the Python around them (blobs.py, windows.py) is per-frame glue.
``nogil=True``: the grab threads of several cameras detect concurrently. ``cache=True``: the
machine code is kept next to this file (or in numba's user cache) so that a new process loads
it instead of compiling it.

Coordinates: x = column, y = row, pixel (0, 0) the centre of the top-left pixel. Window
conventions (kept from the array version these kernels replace, and pinned by the tests):
a window of side P has its origin clamped inside the frame; its row 0 is never lit (it was
the blank row between stacked windows), so a window holds P - 1 usable rows.
"""

from __future__ import annotations

import numba
import numpy as np

from .params import EDGE, MERGED, NOT_ROUND, REJECTED, SATURATED, SMEAR, TOO_LARGE, TOO_SMALL

__all__ = ["background_kernel", "scan_kernel", "measure_kernel", "warm_up"]

_JIT = dict(cache=True, nogil=True, error_model="numpy")
_BLOCK = 64  # pixels per block of the scan's vectorised "anything lit here?" test


@numba.njit(**_JIT)
def background_kernel(image, n_rows):
    """(H, W) uint8 -> (dark level, read noise) DN from n_rows rows spread over the frame.

    See blobs.estimate_background: histogram of the rows, median and the spread down to the
    16th percentile, then the mean and standard deviation of the samples within 4 spreads.
    """
    H, W = image.shape
    step = max(H // n_rows, 1)
    hist = np.zeros(256, np.int64)
    n = 0
    for y in range(H // 16, H, step):
        if n == n_rows:
            break
        row = image[y]
        for x in range(W):
            hist[row[x]] += 1
        n += 1
    total = n * W
    c = 0
    p16 = -1
    med = -1
    for v in range(256):
        c += hist[v]
        if p16 < 0 and c >= 0.16 * total:
            p16 = v
        if med < 0 and c >= 0.5 * total:
            med = v
            break
    r = int(np.ceil(4.0 * max(med - p16, 0.5))) + 1
    lo = max(med - r, 0)
    hi = min(med + r + 1, 256)
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    for v in range(lo, hi):
        s0 += hist[v]
        s1 += hist[v] * v
        s2 += hist[v] * v * v
    mean = s1 / s0
    return mean, np.sqrt(max(s2 / s0 - mean * mean, 0.0))


@numba.njit(**_JIT)
def scan_kernel(image, threshold, row_step):
    """(H, W) uint8 -> (S, 2) float px: one candidate at the middle of the longest run of each tree.

    Lit runs (pixels > threshold) on every row_step-th row; each run links to the last run on
    the sampled row above that starts at or before its end + 1, if the two touch (8-connected):
    runs on a row are disjoint and sorted, so that is the only one that can. A tree of linked
    runs is a blob or part of one; its candidate is the middle of its longest run (the first
    in raster order among equals). Candidates come in raster order of their trees' top runs.

    Dark stretches are skipped 64 pixels at a time with a SIMD-within-a-register test on
    8-byte words ("any byte > threshold"), which holds for thresholds up to 127; brighter
    thresholds and widths that are not a multiple of 8 take the byte loop everywhere.
    """
    H, W = image.shape
    words = image.reshape(-1).view(np.uint64) if W % 8 == 0 else np.zeros(0, np.uint64)
    swar = W % 8 == 0 and threshold <= 127
    add = np.uint64(0x0101010101010101) * np.uint64(127 - min(max(threshold, 0), 127))
    hi = np.uint64(0x8080808080808080)
    cap = 4096
    x0 = np.empty(cap, np.int64)
    x1 = np.empty(cap, np.int64)
    ry = np.empty(cap, np.int64)
    root = np.empty(cap, np.int64)
    n = 0
    prev0 = 0
    prev1 = 0  # runs of the previous sampled row: [prev0, prev1)
    thr = np.uint8(min(max(threshold, 0), 255))
    WW = W // 8
    for y in range(0, H, row_step):
        if n + W // 2 + 1 > cap:
            cap = 2 * cap + W
            x0 = _grow(x0, cap)
            x1 = _grow(x1, cap)
            ry = _grow(ry, cap)
            root = _grow(root, cap)
        row = image[y]
        start = n
        in_run = False
        a = 0
        for xb in range(0, W, _BLOCK):
            xe = min(xb + _BLOCK, W)
            if swar:
                acc = np.uint64(0)
                w0 = y * WW + xb // 8
                for t in range(w0, w0 + (xe - xb) // 8):
                    v = words[t]
                    acc |= (v + add) | v
                if not acc & hi:
                    if in_run:
                        x0[n] = a
                        x1[n] = xb - 1
                        n += 1
                        in_run = False
                    continue
            for x in range(xb, xe):
                lit = row[x] > thr
                if lit and not in_run:
                    a = x
                    in_run = True
                elif not lit and in_run:
                    x0[n] = a
                    x1[n] = x - 1
                    n += 1
                    in_run = False
        if in_run:
            x0[n] = a
            x1[n] = W - 1
            n += 1
        j = prev0
        for i in range(start, n):
            ry[i] = y
            root[i] = i
            while j + 1 < prev1 and x0[j + 1] <= x1[i] + 1:
                j += 1
            if j < prev1 and x0[j] <= x1[i] + 1 and x1[j] >= x0[i] - 1:
                root[i] = root[j]
        prev0 = start
        prev1 = n
    best = np.full(n, -1, np.int64)
    n_trees = 0
    for i in range(n):
        r = root[i]
        if r == i:
            n_trees += 1
        b = best[r]
        if b < 0 or x1[i] - x0[i] > x1[b] - x0[b]:
            best[r] = i
    out = np.empty((n_trees, 2))
    k = 0
    for i in range(n):
        if root[i] == i:
            b = best[i]
            out[k, 0] = 0.5 * (x0[b] + x1[b])
            out[k, 1] = ry[b]
            k += 1
    return out


@numba.njit(**_JIT)
def _grow(a, cap):
    b = np.empty(cap, a.dtype)
    b[:len(a)] = a
    return b


# Window rows as bit masks: bit j of a row is column j (P <= 63 columns, so int64 with the sign
# bit clear; BlobParams caps window_px so that the widened window fits).

@numba.njit(**_JIT)
def _popcount(x):
    x = x - ((x >> 1) & 0x5555555555555555)
    x = (x & 0x3333333333333333) + ((x >> 2) & 0x3333333333333333)
    x = (x + (x >> 4)) & 0x0F0F0F0F0F0F0F0F
    return (x * 0x0101010101010101) >> 56


@numba.njit(**_JIT)
def _spread(x, full):
    return (x | (x << 1) | (x >> 1)) & full


@numba.njit(**_JIT)
def _component(L, i0, seed, full, C):
    """C (R,) <- the 8-connected component of the set bits of L (R,) that holds bit seed of row i0; -> pixels."""
    R = len(L)
    C[:] = 0
    s = 1 << seed
    while True:  # along the run
        t = _spread(s, full) & L[i0]
        if t == s:
            break
        s = t
    C[i0] = s
    changed = True
    while changed:  # down and up sweeps until nothing grows
        changed = False
        for i in range(1, R):
            s = C[i] | (_spread(C[i - 1], full) & L[i])
            if s != C[i]:
                while True:
                    t = _spread(s, full) & L[i]
                    if t == s:
                        break
                    s = t
                C[i] = s
                changed = True
        for i in range(R - 2, -1, -1):
            s = C[i] | (_spread(C[i + 1], full) & L[i])
            if s != C[i]:
                while True:
                    t = _spread(s, full) & L[i]
                    if t == s:
                        break
                    s = t
                C[i] = s
                changed = True
    n = 0
    for i in range(R):
        n += _popcount(C[i])
    return n


@numba.njit(**_JIT)
def _first_bit(L):
    """(row, column) of the first set bit of L (R,) in raster order, or (-1, -1)."""
    for i in range(len(L)):
        if L[i]:
            return i, _popcount((L[i] & -L[i]) - 1)
    return -1, -1


@numba.njit(**_JIT)
def measure_kernel(image, centres, P, bg, threshold, full_scale, min_area, max_area, row_step, min_round,
                   sat_min_round, merge_round, levels, find_extra, select, keep_rejected):
    """Measures the blob nearest each centre in a P x P window around it (P <= 63).

    image (H, W) uint8; centres (K, 2) px (rows with NaN or off the frame find nothing).
    Returns (simple, xy (N, 2) px, size (N,) px, peak (N,) DN above bg, roundness (N,),
    flags (N,) uint8, source (N,) window index, key (N,) flat frame index of the blob's first
    pixel in raster order, cut (N,) bool: reaches the window's border where the frame goes on,
    extra (E, 2) px: the first pixel of each other blob a window held, E = 0 unless find_extra).

    The rows are the windows that found a blob, in window order. simple: no extra blobs and no
    cut one; then, if select, only the first window of each blob is returned, and only blobs
    without REJECTED flags unless keep_rejected (what a one-pass detection returns).

    The blob is the 8-connected set of lit pixels (> threshold) holding the lit pixel nearest
    the centre's pixel (first in raster order among equals). Its centroid and second moments
    are weighted by I - bg, signed, over the blob grown by one pixel (3 x 3).
    """
    H, W = image.shape
    K = centres.shape[0]
    half = P // 2
    full = ~((-1) << P)
    found = np.zeros(K, np.bool_)
    xy = np.empty((K, 2))
    size = np.zeros(K, np.int64)
    peak = np.zeros(K)
    rnd = np.zeros(K)
    flags = np.zeros(K, np.uint8)
    key = np.full(K, -1, np.int64)
    cut = np.zeros(K, np.bool_)
    q = (P + 1) // 2
    extra = np.empty((K * q * q if find_extra else 0, 2))
    n_extra = 0
    any_cut = False
    L = np.zeros(P, np.int64)  # lit pixels per window row; row 0 stays dark (see the module doc)
    C = np.zeros(P, np.int64)
    D = np.zeros(P, np.int64)
    thr = np.uint8(min(max(threshold, 0), 255))
    for k in range(K):
        fx = centres[k, 0] + 0.5
        fy = centres[k, 1] + 0.5
        if not (fx > 0.0 and fy > 0.0 and fx < W and fy < H):  # NaN compares False
            continue
        cx = int(fx)
        cy = int(fy)
        ox = min(max(cx - half, 0), W - P)
        oy = min(max(cy - half, 0), H - P)
        lx = cx - ox
        ly = cy - oy
        bi = -1
        bj = -1
        bd = 1 << 30
        for i in range(1, P):
            row = image[oy + i, ox:ox + P]
            b = 0
            for j in range(P):
                b |= np.int64(row[j] > thr) << j
            L[i] = b
            di = (i - ly) * (i - ly)
            if b and di < bd:  # the nearest lit pixel of this row, left before right
                for dj in range(P):
                    if di + dj * dj >= bd:
                        break
                    if lx - dj >= 0 and (b >> (lx - dj)) & 1:
                        bd, bi, bj = di + dj * dj, i, lx - dj
                        break
                    if lx + dj < P and (b >> (lx + dj)) & 1:
                        bd, bi, bj = di + dj * dj, i, lx + dj
                        break
        if bi < 0:
            continue
        n = _component(L, bi, bj, full, C)
        if find_extra:  # every other blob in the window: its first pixel in raster order
            for i in range(P):
                L[i] &= ~C[i]
            while True:
                i, j = _first_bit(L)
                if i < 0:
                    break
                extra[n_extra, 0] = ox + j
                extra[n_extra, 1] = oy + i
                n_extra += 1
                _component(L, i, j, full, D)
                for r in range(P):
                    L[r] &= ~D[r]
        rows = 0
        top_i = -1
        for i in range(1, P):
            if C[i]:
                rows += 1
                if top_i < 0:
                    top_i = i
        top_j = _popcount((C[top_i] & -C[top_i]) - 1)
        t_left = False
        t_right = False
        s0 = 0.0
        sx = 0.0
        sy = 0.0
        sxx = 0.0
        syy = 0.0
        sxy = 0.0
        pk = 0.0
        for i in range(1, P):
            c = C[i]
            t_left |= (c & 1) != 0
            t_right |= (c >> (P - 1)) != 0
            g = c | C[i - 1] | (C[i + 1] if i + 1 < P else 0)
            if g == 0:
                continue
            g = _spread(g, full)
            row = image[oy + i, ox:ox + P]
            r0 = 0.0
            r1 = 0.0
            r2 = 0.0
            for j in range(P):
                if (g >> j) & 1:
                    w = row[j] - bg
                    r0 += w
                    r1 += w * j
                    r2 += w * j * j
                    pk = max(pk, w)
            s0 += r0
            sx += r1
            sxx += r2
            sy += r0 * i
            syy += r0 * i * i
            sxy += r1 * i
        if not s0 > 0:
            continue
        found[k] = True
        mx = sx / s0
        my = sy / s0
        vxx = sxx / s0 - mx * mx
        vyy = syy / s0 - my * my
        vxy = sxy / s0 - mx * my
        half_tr = 0.5 * (vxx + vyy)
        disc = np.hypot(0.5 * (vxx - vyy), vxy)
        roundness = np.sqrt(max(half_tr - disc, 0.0) / max(half_tr + disc, 1e-12))
        xy[k, 0] = mx + ox
        xy[k, 1] = my + oy
        size[k] = n
        peak[k] = pk
        rnd[k] = roundness
        key[k] = (oy + top_i) * W + ox + top_j
        t_top = C[1] != 0
        t_bottom = C[P - 1] != 0
        at_l = ox == 0
        at_r = ox == W - P
        at_t = oy == 0
        at_b = oy == H - P
        is_cut = (t_left and not at_l) or (t_right and not at_r) or (t_top and not at_t) or (t_bottom and not at_b)
        edge = (t_left and at_l) or (t_right and at_r) or (t_top and at_t) or (t_bottom and at_b)
        cut[k] = is_cut
        any_cut |= is_cut
        sat = pk > full_scale - bg - 0.5
        f = 0
        if edge:
            f |= EDGE
        if sat:
            f |= SATURATED
        if n < min_area or rows < row_step:
            f |= TOO_SMALL
        if n > max_area:
            f |= TOO_LARGE
        if sat and roundness < sat_min_round:
            f |= SMEAR
        if not sat and not is_cut and roundness < merge_round and n >= min_area:
            if _two_peaks(image, C, ox, oy, bg, pk, levels, full, L, D):
                f |= MERGED
        if roundness < min_round and not edge and not f & MERGED:
            f |= NOT_ROUND
        flags[k] = f
    simple = n_extra == 0 and not any_cut
    keep = found.copy()
    if simple and select:
        for k in range(K):
            if keep[k] and not keep_rejected and flags[k] & REJECTED:
                keep[k] = False
            if keep[k]:
                for kk in range(k):
                    if keep[kk] and key[kk] == key[k]:
                        keep[k] = False
                        break
    idx = np.flatnonzero(keep)
    return (simple, xy[idx], size[idx], peak[idx], rnd[idx], flags[idx], idx, key[idx], cut[idx],
            extra[:n_extra])


@numba.njit(**_JIT)
def _two_peaks(image, C, ox, oy, bg, pk, levels, full, B, D):
    """The blob C (P,) splits into two or more parts of >= 2 pixels above bg + f x pk for some f.

    B, D (P,): scratch rows.
    """
    P = len(C)
    for f in levels:
        level = bg + f * pk
        for i in range(P):
            c = C[i]
            b = 0
            if c:
                row = image[oy + i, ox:ox + P]
                for j in range(P):
                    if (c >> j) & 1 and row[j] > level:
                        b |= 1 << j
            B[i] = b
        parts = 0
        while True:
            i, j = _first_bit(B)
            if i < 0:
                break
            if _component(B, i, j, full, D) >= 2:  # one noisy pixel is not a second peak
                parts += 1
            for r in range(P):
                B[r] &= ~D[r]
        if parts >= 2:
            return True
    return False


def warm_up() -> None:
    """Compiles (or loads from the cache) every kernel for the argument types detection uses."""
    img = np.zeros((32, 32), np.uint8)
    img[10:14, 10:14] = 200
    img[20:23, 20:24] = 100
    background_kernel(img, 8)
    scan_kernel(img, 20, 3)
    levels = np.array([0.55, 0.8])
    for extra in (False, True):
        measure_kernel(img, np.array([[11.5, 11.5]]), 15, 1.0, 20, 255, 5, 400, 3, 0.5, 0.75, 0.9, levels, extra,
                       True, False)

