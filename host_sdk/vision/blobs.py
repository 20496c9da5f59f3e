"""Full-frame marker detection: sub-pixel centroids of every bright round blob in a frame.

``detect_blobs(image)`` -> ``sync.types.Detections``. Three steps, each one compiled kernel
(host_sdk.vision.kernels):

1. Dark level and read noise from 8 rows of the frame (histogram percentiles, then the mean
   and spread of the samples near the median), not a median over the whole frame.
2. Candidates: every ``row_step``-th row scanned for lit runs (the only work that touches the
   whole frame), runs linked row to row into trees, one candidate at the middle of each tree's
   longest run (find_candidates).
3. ``host_sdk.vision.windows.measure_blobs`` around the candidates: 8-connected labelling,
   centroids, flags and rejections (params.py).
"""

from __future__ import annotations

import logging

import numpy as np

from sync.types import Detections

from .kernels import background_kernel, scan_kernel, scan_rows
from .params import (CUT, EDGE, MERGED, NOT_ROUND, REJECTED, SATURATED, SMEAR, TOO_LARGE, TOO_SMALL,  # noqa: F401
                     BlobParams, VisionError, check_image)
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
    bg, noise = background_kernel(check_image(image), _SAMPLE_ROWS)
    return float(bg), float(noise)


def find_candidates(image: np.ndarray, threshold: int, params: BlobParams,
                    rows: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W) uint8 -> (S, 2) px: one candidate near the middle of each lit blob (sometimes two).

    Lit runs on every row_step-th row are linked to the run they touch on the sampled row
    above; each tree of linked runs (a blob, or part of one) gives the middle of its longest
    run. Every lit blob at least row_step rows tall has a run, so it gets a candidate.
    rows: (y0, y1) scans only that band of rows (y0 a multiple of row_step, so the band samples
    the rows a full scan does); candidates are still in frame coordinates.
    """
    image = check_image(image)
    step = int(params.row_step)
    if rows is None:
        return scan_kernel(image, int(threshold), step)
    y0, y1 = int(rows[0]), min(int(rows[1]), image.shape[0])
    if y0 < 0 or y0 % step or y1 <= y0:
        raise VisionError(f"candidate band rows {rows} must be 0 <= y0 < y1 with y0 a multiple of "
                          f"row_step {step}")
    return scan_rows(image, int(threshold), step, y0, y1)


def detect_blobs(image: np.ndarray, params: BlobParams = BlobParams(), camera: str = "", seq: int = 0,
                 background: tuple[float, float] | None = None, keep_rejected: bool = False) -> Detections:
    """(H, W) uint8 frame -> Detections of its markers (xy (N, 2) px, pixel (0, 0) the centre of the top-left pixel).

    background: (dark level, read noise) DN if already known (else estimated from this frame).
    keep_rejected: also return the blobs that failed the size/roundness/smear tests, flagged.
    """
    image = check_image(image)
    bg, noise = background_kernel(image, _SAMPLE_ROWS) if background is None else background
    thr = params.threshold(bg, noise)
    seeds = scan_kernel(image, thr, params.row_step)
    m = measure_blobs(image, seeds, params, bg, thr, find_extra=True, keep_rejected=keep_rejected)
    if log.isEnabledFor(logging.DEBUG):
        log.debug("%s seq %d: %d candidates, %d blobs, threshold %d DN over dark %.2f", camera, seq,
                  len(seeds), len(m.xy), thr, bg)
    return to_detections(m, camera, seq)
