"""Full-frame marker detection: sub-pixel centroids of every bright round blob in a frame.

``detect_blobs(image)`` -> ``sync.types.Detections``. Three steps, each a few OpenCV/numpy calls:

1. Dark level and read noise from a fixed sparse sample of the frame (about a thousand pixels:
   histogram percentiles, then the mean and spread of the samples near the median), not a median
   over the whole frame.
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

from .params import BlobParams, check_image
from .windows import measure_blobs, to_detections

__all__ = ["estimate_background", "find_candidates", "detect_blobs"]

log = logging.getLogger(__name__)

_SAMPLE_STEP = 997  # prime, so the sample walks across columns rather than down a few of them


def estimate_background(image: np.ndarray) -> tuple[float, float]:
    """(H, W) uint8 -> (dark level DN, read noise DN) from a sparse sample of about H·W/997 pixels.

    Robust to markers and glare covering up to about a third of the frame: a histogram of the
    sample gives its median and the spread down to the 16th percentile; the level and noise are the mean
    and standard deviation of the samples within 4 spreads of the median (a mean, so that the
    level is not rounded to whole DN).
    """
    h = np.bincount(image.reshape(-1)[::_SAMPLE_STEP], minlength=256).astype(np.float64)
    cdf = np.cumsum(h)
    p16, med = np.searchsorted(cdf, cdf[-1] * np.array([0.16, 0.5]))
    r = int(np.ceil(4 * max(med - p16, 0.5))) + 1  # the dark side only: markers and glare are all bright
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
    start = np.flatnonzero(np.r_[True, (np.diff(x) != 1) | (np.diff(y) != 0)])
    end = np.r_[start[1:], len(x)] - 1
    ry, x0, x1 = y[start], x[start], x[end]
    # Parent: the last run on the sampled row above starting at or before x1 + 1 (runs on a
    # row are disjoint and sorted, so it is the only one that can touch [x0 - 1, x1 + 1]).
    W2 = image.shape[1] + 2
    key = ry * W2 + x0
    up = np.searchsorted(key, (ry - 1) * W2 + x1 + 1, side="right") - 1
    upc = np.maximum(up, 0)
    parent = np.where((up >= 0) & (ry[upc] == ry - 1) & (x1[upc] >= x0 - 1), upc, np.arange(len(ry)))
    while True:  # pointer jumping to each tree's root: log2(tree height) rounds
        nxt = parent[parent]
        if np.array_equal(nxt, parent):
            break
        parent = nxt
    order = np.lexsort((x0 - x1, parent))
    best = order[np.r_[True, parent[order][1:] != parent[order][:-1]]]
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
    m = measure_blobs(image, seeds, params, bg, thr, find_extra=True)
    if log.isEnabledFor(logging.DEBUG):
        log.debug("%s seq %d: %d candidates, %d blobs, threshold %d DN over dark %.2f", camera, seq,
                  len(seeds), len(m.xy), thr, bg)
    return to_detections(m, camera, seq, keep_rejected)
