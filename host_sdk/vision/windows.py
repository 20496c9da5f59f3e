"""Marker measurement in small square windows: the window-mode detector and the core of all detection.

``detect_in_windows(image, predicted, ...)`` searches only around K predicted positions (the
seed's 8-connected search around the estimate): it cuts K windows of ``window_px`` square in
one strided gather, thresholds them, labels 8-connected lit pixels in all windows at once (the
windows are stacked into one tall mosaic, a blank row between neighbours, so one
``cv2.connectedComponents`` call labels them all) and keeps, per window, the blob with the lit
pixel nearest the prediction.

Centroids are intensity-weighted over the blob grown by one pixel, with weights ``I - background``
left signed: growing the mask moves its edge from the lit level (≈2.3 σ for a typical spot) out
to ≈3 σ, where the truncated tail no longer biases the centroid by the pixel grid, and signed
weights keep the background noise of the added ring unbiased. All moments are one matrix
product over the stacked windows, ``(K, P²) @ (P², 6)`` against the columns
[1, x, y, x², y², xy], and the blob's area and border pixels another. No Python runs per pixel
or per marker; the only loops are over the two merge-check levels and the passes.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import cv2
import numpy as np

from sync.types import Detections

from .params import (CUT, EDGE, MERGED, NOT_ROUND, REJECTED, SATURATED, SMEAR, TOO_LARGE, TOO_SMALL,
                     BlobParams, VisionError, check_image)

__all__ = ["Measured", "measure_blobs", "detect_in_windows", "to_detections"]

_MAX_PASSES = 3  # candidate windows, then blobs they held besides their own, then once more
_TABLES: dict[int, tuple[np.ndarray, ...]] = {}


def _tables(P: int) -> tuple[np.ndarray, ...]:
    """Per window side P, over the P² pixels of a window in raster order (x = column, y = row):

    VW (P², 6) float32 columns [1, x, y, x², y², xy]: ``w @ VW`` is every moment of w at once.
    VM (P², 5 + P) float32 columns [1, x == 0, x == P-1, y == 1, y == P-1, y == 0 .. P-1]: the
    blob's area, its pixels on each window side (row 0 is the blank row) and per row.
    PRI (P, P) float32: highest at the centre pixel, falling with the distance from it (the
    nearest lit pixel is the argmax of lit x PRI; float, as numpy's argmax is fastest on it);
    D1 (P, P) int32 table (i - j)².
    """
    got = _TABLES.get(P)
    if got is None:
        y, x = np.divmod(np.arange(P * P), P)
        VW = np.stack([np.ones(P * P), x, y, x * x, y * y, x * y], axis=1).astype(np.float32)
        VM = np.concatenate([np.stack([np.ones(P * P), x == 0, x == P - 1, y == 1, y == P - 1], axis=1),
                             y[:, None] == np.arange(P)[None, :]], axis=1).astype(np.float32)
        i = np.arange(P)
        D1 = ((i[:, None] - i[None, :]) ** 2).astype(np.int32)
        d2 = D1[P // 2][:, None] + D1[P // 2][None, :]
        got = (VW, VM, (2.0 * P * P - d2).astype(np.float32), D1)
        _TABLES[P] = got
    return got


class Measured(NamedTuple):
    """Per-blob results, one row per blob found (all (N,) unless said).

    xy (N, 2) px; size px; peak DN above background; roundness minor/major axis ratio;
    flags uint8; source: index of the window (prediction or candidate) it came from;
    key: the flat frame index of the blob's first pixel in raster order (its identity).
    """

    xy: np.ndarray
    size: np.ndarray
    peak: np.ndarray
    roundness: np.ndarray
    flags: np.ndarray
    source: np.ndarray
    key: np.ndarray


def _empty() -> Measured:
    z = np.zeros(0)
    return Measured(np.zeros((0, 2)), np.zeros(0, np.int64), z, z, np.zeros(0, np.uint8),
                    np.zeros(0, np.intp), np.zeros(0, np.int64))


@functools.lru_cache(maxsize=16)
def _offsets(P: int, W: int) -> np.ndarray:
    """(P²,) int64: flat frame offset of each window pixel from the window's origin."""
    y, x = np.divmod(np.arange(P * P, dtype=np.int64), P)
    return y * W + x


def _gather(image: np.ndarray, o: np.ndarray, P: int) -> np.ndarray:
    """(H, W) uint8, origins (K, 2) x, y -> (K, P, P) copies of the windows (one strided fancy index)."""
    H, W = image.shape
    s0, s1 = image.strides
    view = np.ndarray((H - P + 1, W - P + 1, P, P), np.uint8, image, 0, (s0, s1, s0, s1))
    return view[o[:, 1], o[:, 0]]


def _split_peaks(g: np.ndarray, m: np.ndarray, peak_dn: np.ndarray, bg: float, P: int,
                 levels: tuple) -> np.ndarray:
    """(J, P, P) windows, blob masks, (J,) peaks -> (J,) bool: the blob splits into ≥ 2 parts at some level."""
    J = len(g)
    merged = np.zeros(J, bool)
    for f in levels:
        b = ((g > (bg + f * peak_dn)[:, None, None]) & m).view(np.uint8)
        b[:, 0, :] = 0
        _, _, stats, _ = cv2.connectedComponentsWithStats(b.reshape(J * P, P), connectivity=8)
        part = stats[1:, cv2.CC_STAT_AREA] >= 2  # a single noisy pixel is not a second peak
        merged |= np.bincount(stats[1:, cv2.CC_STAT_TOP][part] // P, minlength=J) >= 2
    return merged


def _measure_pass(image: np.ndarray, centres: np.ndarray, P: int, bg: float, thr: int,
                  params: BlobParams, find_extra: bool):
    """One pass over K windows of side P centred on centres (K, 2) px.

    Returns (arrays per window: found, xy, size, peak, roundness, flags, key, cut) and, when
    find_extra, the positions (E, 2) of one pixel of each other blob the windows held.
    """
    K = len(centres)
    H, W = image.shape
    VW, VM, PRI, D1 = _tables(P)
    c = (centres + 0.5).astype(np.intp)  # centres > -0.5: truncation rounds
    o = np.minimum(np.maximum(c - P // 2, 0), (W - P, H - P))  # (K, 2) window origins x, y
    g = _gather(image, o, P)  # (K, P, P)
    b = cv2.threshold(g.reshape(K * P, P), thr, 1, cv2.THRESH_BINARY)[1]
    b3 = b.reshape(K, P, P)
    b3[:, 0, :] = 0  # the blank row between stacked windows
    n_lab, lab = cv2.connectedComponents(b, connectivity=8, ltype=cv2.CV_32S)
    lab3 = lab.reshape(K, P, P)

    # The seed's search: the blob holding the lit pixel nearest the prediction's pixel (the
    # window's centre, except where the window was pushed inside the frame).
    lc = c - o
    labf = lab.reshape(K, -1)
    nearest = (b3 * PRI).reshape(K, -1).argmax(axis=1)  # all unlit: pixel 0, on the blank row
    if (lc != P // 2).any():  # windows pushed inside the frame: their prediction is off-centre
        shifted = np.flatnonzero((lc != P // 2).any(axis=1))
        d2 = D1[lc[shifted, 1]][:, :, None] + D1[lc[shifted, 0]][:, None, :]
        nearest[shifted] = np.where(b3[shifted], d2, 1 << 20).reshape(len(shifted), -1).argmin(axis=1)
    chosen = labf[np.arange(K), nearest]
    chosen[chosen == 0] = -1  # nothing lit in the window
    m = labf == chosen[:, None]  # (K, P²)

    # Grow by one pixel (3x3, separable) for the centroid's weights. Shifting the flat stack
    # wraps only pixels on a window's border (blobs that are cut or on the frame's edge, which
    # are measured again or flagged); the wrap into the next window lands on its blank row 0.
    mf = m.reshape(-1)
    mg = mf.copy()
    mg[1:] |= mf[:-1]
    mg[:-1] |= mf[1:]
    mg2 = mg.copy()
    mg2[P:] |= mg[:-P]
    mg2[:-P] |= mg[P:]
    mg2.reshape(K, P, P)[:, 0, :] = False
    w = g.reshape(K, -1).astype(np.float32)
    w -= np.float32(bg)
    w *= mg2.reshape(K, -1)
    M = (w @ VW).astype(np.float64)  # (K, 6): sums of w [1, x, y, x², y², xy]
    S = m.astype(np.float32) @ VM  # (K, 5 + P): area, left, right, top, bottom, pixels per row
    found = (chosen > 0) & (M[:, 0] > 0)
    C = M / np.where(found, M[:, 0], 1.0)[:, None]
    vxx, vyy, vxy = (C[:, 3:6] - C[:, [1, 2, 1]] * C[:, [1, 2, 2]]).T  # second moments about the centroid
    half_tr = 0.5 * (vxx + vyy)
    disc = np.hypot(0.5 * (vxx - vyy), vxy)
    lam1 = np.maximum(half_tr + disc, 1e-12)
    roundness = np.sqrt(np.maximum(half_tr - disc, 0) / lam1)  # minor / major axis

    size = S[:, 0].astype(np.int64)
    height = (S[:, 5:] > 0).sum(axis=1)
    peak = w.max(axis=1).astype(np.float64)  # the brightest pixel is lit, so inside the blob
    first = m.argmax(axis=1)  # raster-first pixel: the blob's identity across windows
    key = o[:, 1].astype(np.int64) * W + o[:, 0] + _offsets(P, W)[first]
    touch = S[:, 1:5] > 0  # left, right, top, bottom
    at = o[:, [0, 0, 1, 1]] == (0, W - P, 0, H - P)
    cut = (touch > at).any(axis=1)
    edge = (touch & at).any(axis=1)
    sat = peak > params.full_scale - bg - 0.5
    flags = np.zeros(K, np.uint8)
    flags[edge] = EDGE
    flags[sat] |= SATURATED
    flags[(size < params.min_area) | (height < params.row_step)] |= TOO_SMALL
    flags[size > params.max_area] |= TOO_LARGE
    flags[sat & (roundness < params.saturated_min_roundness)] |= SMEAR
    odd = found & ~sat & ~cut & (roundness < params.merge_check_roundness) & (size >= params.min_area)
    if odd.any():
        check = np.flatnonzero(odd)
        two = _split_peaks(g[check], m[check].reshape(-1, P, P), peak[check], bg, P, params.merge_levels)
        flags[check[two]] |= MERGED
    # A pair is not round, and neither is a spot cut by the frame's edge; both are kept, flagged.
    flags[(roundness < params.min_roundness) & ~edge & (flags & MERGED == 0)] |= NOT_ROUND
    xy = C[:, 1:3] + o

    extra = None
    if find_extra and n_lab - 1 > np.count_nonzero(chosen > 0):
        # Some window held more than one blob. Labels run in raster order and windows are
        # stacked, so window k owns a contiguous range of labels.
        top_label = np.maximum.accumulate(labf.max(axis=1))
        busy = np.flatnonzero(np.diff(top_label, prepend=0) > 1)
        sub = lab3[busy]
        labels, first_at = np.unique(sub, return_index=True)
        keep = (labels > 0) & ~np.isin(labels, chosen[busy])
        j, yy, xx = np.unravel_index(first_at[keep], sub.shape)
        extra = (o[busy][j] + np.stack([xx, yy], axis=1)).astype(float)
    return (found, xy, size, peak, roundness, flags, key, cut), extra


def measure_blobs(image: np.ndarray, centres: np.ndarray, params: BlobParams, background: float,
                  threshold: int, find_extra: bool = False, keep_rejected: bool = True) -> Measured:
    """Measures the blob nearest each of centres (K, 2) px in windows around them -> Measured.

    Blobs that reach their window's border are measured again, once, in a window of
    2 x window_px + 1 around their partial centroid (then CUT if still too big). With
    find_extra, every other blob that showed in a window gets a window of its own in a next
    pass (at most _MAX_PASSES): the full-frame search relies on this for markers closer
    together than its candidate spacing. Duplicates (two windows on one blob) are dropped,
    keeping the first. Rejected blobs are dropped unless keep_rejected.
    """
    P = params.window_px
    H, W = image.shape
    P2 = min(2 * P + 1, (min(H, W) - 1) | 1)
    todo, src = np.asarray(centres, float), np.arange(len(centres))
    if not len(todo):
        return _empty()
    res, extra = _measure_pass(image, todo, P, background, threshold, params, find_extra)
    found, cut = res[0], res[7]
    if extra is None and not (found & cut).any():  # the usual frame: one pass, nothing to redo
        flags = res[5]
        sel = np.flatnonzero(found if keep_rejected else found & ((flags & REJECTED) == 0))
        key = res[6][sel]
        if len(key) > 1:
            _, first = np.unique(key, return_index=True)
            if len(first) < len(sel):
                sel = sel[np.sort(first)]
        return Measured(res[1][sel], res[2][sel], res[3][sel], res[4][sel], flags[sel], sel, res[6][sel])
    out = []
    for n_pass in range(_MAX_PASSES if find_extra else 1):
        if n_pass:
            if not len(todo):
                break
            res, extra = _measure_pass(image, todo, P, background, threshold, params,
                                       find_extra and n_pass + 1 < _MAX_PASSES)
        found, xy, size, peak, rnd, flags, key, cut = res
        redo = np.flatnonzero(found & cut)
        if len(redo) and P2 > P:
            (f2, xy2, size2, peak2, rnd2, fl2, key2, cut2), _ = _measure_pass(
                image, xy[redo], P2, background, threshold, params, False)
            fl2 = fl2 | np.where(cut2, CUT, 0).astype(np.uint8)
            found = found.copy()
            found[redo] = False
            out.append((xy2[f2], size2[f2], peak2[f2], rnd2[f2], fl2[f2], src[redo][f2], key2[f2]))
        else:  # a frame too small to widen the window
            flags = flags | np.where(cut, CUT, 0).astype(np.uint8)
        out.append((xy[found], size[found], peak[found], rnd[found], flags[found], src[found], key[found]))
        if extra is None or not len(extra):
            break
        seen = np.concatenate([o[6] for o in out])
        extra = extra[~np.isin(extra[:, 1].astype(np.int64) * W + extra[:, 0].astype(np.int64), seen)]
        todo, src = extra, np.full(len(extra), -1)
    cols = [np.concatenate(c) for c in zip(*out)]
    _, first = np.unique(cols[6], return_index=True)
    first.sort()
    cols = [c[first] for c in cols]
    cut = np.flatnonzero(cols[4] & CUT)
    if len(cut) > 1:  # pieces of one long blob seen from several windows: its first piece stands for it
        d = np.abs(cols[0][cut, None, :] - cols[0][None, cut, :]).max(axis=2)
        dup = np.any(np.tril(d < P2, -1), axis=1)
        cols = [np.delete(c, cut[dup], axis=0) for c in cols]
    if not keep_rejected:
        ok = (cols[4] & REJECTED) == 0
        cols = [c[ok] for c in cols]
    return Measured(*cols)


def to_detections(m: Measured, camera: str, seq: int) -> Detections:
    """Measured -> sync.types.Detections."""
    return Detections(camera, seq, m.xy, m.size, m.peak, m.roundness, m.flags)


def detect_in_windows(image: np.ndarray, predicted: np.ndarray, background: float, noise: float,
                      params: BlobParams = BlobParams(), camera: str = "", seq: int = 0,
                      keep_rejected: bool = False) -> tuple[Detections, np.ndarray]:
    """Window mode: the blob nearest each prediction, searched in a window_px square around it.

    image (H, W) uint8; predicted (K, 2) px (rows with NaN or off the frame are skipped);
    background, noise: the frame's dark level and its read noise in DN (from a full-frame run,
    host_sdk.vision.blobs.estimate_background). Returns (Detections with N ≤ K rows,
    source (N,) index into predicted of the window each detection came from).
    """
    image = check_image(image)
    predicted = np.asarray(predicted, float)
    if predicted.ndim != 2 or predicted.shape[1] != 2:
        raise VisionError(f"predicted positions must be (K, 2) px, got shape {predicted.shape}")
    H, W = image.shape
    inside = np.all((predicted > -0.5) & (predicted < (W - 0.5, H - 0.5)), axis=1)  # NaN compares False
    ok = None if inside.all() else np.flatnonzero(inside)
    m = measure_blobs(image, predicted if ok is None else predicted[ok], params, background,
                      params.threshold(background, noise), keep_rejected=keep_rejected)
    return to_detections(m, camera, seq), m.source if ok is None else ok[m.source]
