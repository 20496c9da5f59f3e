"""Full-frame marker detection: sub-pixel centroids of every bright round blob in a frame.

``detect_blobs(image)`` -> ``sync.types.Detections``. Three steps, each a few OpenCV/numpy calls:

1. Dark level and read noise from 8 rows of the frame (histogram percentiles, then the mean
   and spread of the samples near the median), not a median over the whole frame.
2. Candidates: ``cv2.threshold`` and ``cv2.findNonZero`` over every ``row_step``-th row (the only
   work that touches the whole frame), lit runs linked row to row into trees, one candidate at
   the middle of each tree's longest run (find_candidates).
3. ``host_sdk.vision.windows.measure_blobs`` around the candidates: 8-connected labelling,
   centroids, flags and rejections (params.py).
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

from sync.types import Detections

from .params import (CUT, EDGE, MERGED, NOT_ROUND, REJECTED, SATURATED, SMEAR, TOO_LARGE, TOO_SMALL,  # noqa: F401
                     BlobParams, check_image)
from .windows import measure_blobs, to_detections

# The flag bits live in params.py and are named here too, where sync.types.Detections points.
__all__ = ["estimate_background", "find_candidates", "detect_blobs", "MERGED", "SATURATED", "EDGE", "CUT",
           "TOO_SMALL", "TOO_LARGE", "NOT_ROUND", "SMEAR", "REJECTED"]

log = logging.getLogger(__name__)

_SAMPLE_ROWS = 8


def estimate_background(image: np.ndarray) -> tuple[float, float]:
    """(H, W) uint8 -> (dark level DN, read noise DN) from 8 rows spread over the frame.

    Whole rows, because reading a row is a few cache lines while a scattered sample costs a
    memory access per pixel. Robust to markers and glare covering up to about a third of the
    frame: a histogram of the sample gives its median and the spread down to the 16th
    percentile (the dark side only: markers and glare are all bright); the level and noise are
    the mean and standard deviation of the samples within 4 spreads of the median (a mean, so
    that the level is not rounded to whole DN).
    """
    H = image.shape[0]
    rows = image[H // 16::max(H // _SAMPLE_ROWS, 1)][:_SAMPLE_ROWS]
    h = np.bincount(rows.reshape(-1), minlength=256).astype(np.float64)
    cdf = np.cumsum(h)
    p16, med = np.searchsorted(cdf, cdf[-1] * np.array([0.16, 0.5]))
    r = int(np.ceil(4 * max(med - p16, 0.5))) + 1
    lo, hi = max(med - r, 0), min(med + r + 1, 256)
    v, n = _LEVELS[lo:hi], h[lo:hi]
    mean = float(n @ v / n.sum())
    return mean, float(np.sqrt(max(n @ (v * v) / n.sum() - mean * mean, 0.0)))


_LEVELS = np.arange(256, dtype=np.float64)


def find_candidates(image: np.ndarray, threshold: int, params: BlobParams) -> np.ndarray:
    """(H, W) uint8 -> (S, 2) px: one candidate near the middle of each lit blob (sometimes two).

    Lit runs on every row_step-th row are linked to the run they touch on the sampled row
    above; each tree of linked runs (a blob, or part of one) gives the middle of its longest
    run. Every lit blob at least row_step rows tall has a run, so it gets a candidate.
    """
    rs = params.row_step
    pts = cv2.findNonZero(cv2.threshold(image[::rs], threshold, 255, cv2.THRESH_BINARY)[1])
    if pts is None:
        return np.zeros((0, 2))
    pts = pts.reshape(-1, 2)  # raster order
    x, y = pts[:, 0], pts[:, 1]
    W2 = image.shape[1] + 2
    flat = y * W2 + x
    head = np.empty(len(flat), bool)
    head[0] = True
    np.not_equal(np.diff(flat), 1, out=head[1:])
    start = np.flatnonzero(head)
    end = np.empty_like(start)
    end[:-1] = start[1:] - 1
    end[-1] = len(flat) - 1
    ry, key, x0, x1 = y[start], flat[start], x[start], x[end]
    # Parent: the last run on the sampled row above starting at or before x1 + 1 (runs on a
    # row are disjoint and sorted, so it is the only one that can touch [x0 - 1, x1 + 1]).
    up = np.searchsorted(key, key - W2 + (x1 - x0) + 1, side="right") - 1
    upc = np.maximum(up, 0)
    parent = np.where((up >= 0) & (ry[upc] == ry - 1) & (x1[upc] >= x0 - 1), upc, np.arange(len(ry)))
    while True:  # pointer jumping to each tree's root: log2(tree height) rounds
        nxt = parent[parent]
        if np.array_equal(nxt, parent):
            break
        parent = nxt
    order = np.lexsort((x0 - x1, parent))
    ps = parent[order]
    first = np.empty(len(ps), bool)
    first[0] = True
    np.not_equal(ps[1:], ps[:-1], out=first[1:])
    best = order[first]
    return np.stack([0.5 * (x0[best] + x1[best]), ry[best] * rs], axis=1).astype(float)


def detect_blobs(image: np.ndarray, params: BlobParams = BlobParams(), camera: str = "", seq: int = 0,
                 background: tuple[float, float] | None = None, keep_rejected: bool = False) -> Detections:
    """(H, W) uint8 frame -> Detections of its markers (xy (N, 2) px, pixel (0, 0) the centre of the top-left pixel).

    background: (dark level, read noise) DN if already known (else estimated from this frame).
    keep_rejected: also return the blobs that failed the size/roundness/smear tests, flagged.
    """
    image = check_image(image)
    bg, noise = estimate_background(image) if background is None else background
    thr = params.threshold(bg, noise)
    seeds = find_candidates(image, thr, params)
    m = measure_blobs(image, seeds, params, bg, thr, find_extra=True, keep_rejected=keep_rejected)
    if log.isEnabledFor(logging.DEBUG):
        log.debug("%s seq %d: %d candidates, %d blobs, threshold %d DN over dark %.2f", camera, seq,
                  len(seeds), len(m.xy), thr, bg)
    return to_detections(m, camera, seq)
