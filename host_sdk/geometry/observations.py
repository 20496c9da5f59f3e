"""From a recorded take to the observation arrays calibration works on.

    blobs = blobs_from_take(Take.open("wand.take"))        # (C, F, M, 2) px, NaN-padded
    labelled = label_wand_blobs(blobs, wand, cameras)       # host_sdk.geometry.wand
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from host_sdk.vision.params import EDGE, MERGED, REJECTED

from .errors import CalibrationError

__all__ = ["MAX_WAND_BLOBS", "blobs_from_take"]

MAX_WAND_BLOBS = 12  # the wand (or L-frame) among reflections; more in one image is too cluttered
PROGRESS_EVERY = 100  # framesets between progress reports while a take is read


def blobs_from_take(take, max_blobs: int = MAX_WAND_BLOBS,
                    progress: Callable[[str, int, int], None] | None = None) -> np.ndarray:
    """A Take's detections -> (C, F, max_blobs, 2) NaN-padded blob centroids in pixels, one row per frameset.

    Cameras in the take's order. A camera's frame with more usable blobs than max_blobs (too
    cluttered to search), or with a merged or edge-cut blob (its centroid is off), is left empty.
    progress(what, done, total), if given, is told every PROGRESS_EVERY framesets read (a long
    take takes a while to read) and at the last.
    """
    cams = list(take.cameras)
    rows = []
    total = len(take)
    for i, fs in enumerate(take.framesets(images=False)):
        if progress is not None and ((i + 1) % PROGRESS_EVERY == 0 or i + 1 == total):
            progress("reading the take", i + 1, total)
        row = np.full((len(cams), max_blobs, 2), np.nan)
        for name, det in fs.detections.items():
            flags = np.asarray(det.flags, int).reshape(-1)
            keep = (flags & REJECTED) == 0
            xy = np.asarray(det.xy, float).reshape(-1, 2)[keep]
            if len(xy) <= max_blobs and not np.any(flags[keep] & (MERGED | EDGE)):
                row[cams.index(name), :len(xy)] = xy
        rows.append(row)
    if not rows:
        raise CalibrationError(f"{take.path}: the take has no framesets; record the wand or L-frame first")
    return np.stack(rows, axis=1)
