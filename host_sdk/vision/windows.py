"""Marker measurement in small square windows: the window-mode detector and the core of all detection.

``detect_in_windows(image, predicted, ...)`` searches only around K predicted positions (the
seed's 8-connected search around the estimate): per window of ``window_px`` square, the lit
pixels, the 8-connected blob holding the lit pixel nearest the prediction, its moments and
flags, all in one compiled pass over the K windows (host_sdk.vision.window_kernel.measure_kernel).

Centroids are intensity-weighted over the blob grown by one pixel, with weights ``I - background``
left signed: growing the mask moves its edge from the lit level (≈2.3 σ for a typical spot) out
to ≈3 σ, where the truncated tail no longer biases the centroid by the pixel grid, and signed
weights keep the background noise of the added ring unbiased. This module is the glue around
the kernel: blobs cut by their window measured again in a wider one, other blobs a window
held given windows of their own, duplicates dropped.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from sync.types import Detections

from .window_kernel import band_kernel, measure_kernel
from .params import CUT, REJECTED, BlobParams, VisionError, check_image

__all__ = ["Measured", "measure_blobs", "band_blobs", "detect_in_windows", "to_detections"]

_MAX_PASSES = 3  # candidate windows, then blobs they held besides their own, then once more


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


def _settings(params: BlobParams) -> tuple:
    """The kernels' settings arguments, with the types they are compiled for, worked out once per BlobParams."""
    got = _SETTINGS.get(id(params))
    if got is None or got[0] is not params:
        got = _SETTINGS[id(params)] = (params, (
            int(params.full_scale), int(params.min_area), int(params.max_area), int(params.row_step),
            float(params.min_roundness), float(params.saturated_min_roundness),
            float(params.merge_check_roundness), np.asarray(params.merge_levels, np.float64).reshape(-1)))
    return got[1]


def _measure_pass(image: np.ndarray, centres: np.ndarray, P: int, bg: float, thr: int, params: BlobParams,
                  find_extra: bool, select: bool = False, keep_rejected: bool = True) -> tuple:
    """One pass over K windows of side P centred on centres (K, 2) px: window_kernel.measure_kernel's result."""
    return measure_kernel(image, centres, P, bg, thr, *_settings(params), find_extra, select, keep_rejected)


_SETTINGS: dict[int, tuple] = {}


def measure_blobs(image: np.ndarray, centres: np.ndarray, params: BlobParams, background: float,
                  threshold: int, find_extra: bool = False, keep_rejected: bool = True) -> Measured:
    """Measures the blob nearest each of centres (K, 2) px in windows around them -> Measured.

    Blobs that reach their window's border are measured again, once, in a window of
    2 x window_px + 1 around their partial centroid (then CUT if still too big). With
    find_extra, every other blob that showed in a window gets a window of its own in a next
    pass (at most _MAX_PASSES): the full-frame search relies on this for markers closer
    together than its candidate spacing. Duplicates (two windows on one blob) are dropped,
    keeping the first. Rejected blobs are dropped unless keep_rejected. Centres with NaN or off
    the frame find nothing.
    """
    todo = np.ascontiguousarray(centres, np.float64)
    if not len(todo):
        return _empty()
    background, threshold = float(background), int(threshold)
    first = _measure_pass(image, todo, params.window_px, background, threshold, params, find_extra, True,
                          keep_rejected)
    return _complete(image, todo, first, params, background, threshold, find_extra, keep_rejected)


def band_blobs(image: np.ndarray, predicted: np.ndarray, rows: tuple[int, int], params: BlobParams,
               background: float, threshold: int) -> Measured:
    """A windowed frame: the blob nearest each prediction (T, 2) px, and every blob the candidate scan
    finds on rows (y0, y1) (y0 a multiple of row_step) outside the predictions' windows -> Measured.

    One compiled call (window_kernel.band_kernel) on the usual frame; measure_blobs' passes when a
    blob is cut by its window. Rejected blobs are dropped.
    """
    background, threshold = float(background), int(threshold)
    centres, *first = band_kernel(image, np.ascontiguousarray(predicted, np.float64), int(rows[0]), int(rows[1]),
                                  params.window_px, background, threshold, *_settings(params), False)
    return _complete(image, centres, first, params, background, threshold, False, False)


def _complete(image: np.ndarray, todo: np.ndarray, first: tuple, params: BlobParams, background: float,
              threshold: int, find_extra: bool, keep_rejected: bool) -> Measured:
    """measure_blobs from the first pass's kernel result on todo (K, 2): the wider retry and the extra passes."""
    P = params.window_px
    H, W = image.shape
    P2 = min(2 * P + 1, (min(H, W) - 1) | 1)
    simple, *res, extra = first
    if simple:  # the usual frame: one pass, nothing to redo, selected in the kernel
        return Measured(*res)
    out = []
    src = np.arange(len(todo))
    for n_pass in range(_MAX_PASSES if find_extra else 1):
        if n_pass:
            if not len(todo):
                break
            _, *res, extra = _measure_pass(image, todo, P, background, threshold, params,
                                           find_extra and n_pass + 1 < _MAX_PASSES)
        xy, size, peak, rnd, flags, win, key = res
        win = src[win]
        cut = (flags & CUT) != 0  # the kernel marks blobs that reach their window's border
        redo = np.flatnonzero(cut)
        if len(redo) and P2 > P:  # measured again in the wider window, CUT if still cut there
            _, xy2, size2, peak2, rnd2, fl2, w2, key2, _ = _measure_pass(
                image, xy[redo], P2, background, threshold, params, False)
            out.append((xy2, size2, peak2, rnd2, fl2, win[redo][w2], key2))
            keep = ~cut
            out.append((xy[keep], size[keep], peak[keep], rnd[keep], flags[keep], win[keep], key[keep]))
        else:  # a frame too small to widen the window: they stay CUT
            out.append((xy, size, peak, rnd, flags, win, key))
        if not len(extra):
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
    m = measure_blobs(image, predicted, params, background, params.threshold(background, noise),
                      keep_rejected=keep_rejected)  # rows with NaN or off the frame find nothing
    return to_detections(m, camera, seq), m.source
