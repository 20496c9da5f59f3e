"""The demo's figures against the simulation's truth: 3D error of the labelled markers, its floor,
and the ghost markers among the reconstructed points.

The floor is the error of triangulating the very centroids the detector found with the true
cameras and the true correspondences (each camera's detection nearest a marker's true image,
both ways, within 1 px), by the chain's own triangulation (host_sdk.recon's
``triangulate_consistent`` at the chain's outlier threshold): what reconstruction would reach
with a perfect calibration and perfect matching. The chain is judged against it sample by
sample: both RMS figures are taken over the same marker samples (those both measured), raw
triangulations on both sides (no filled sample, no smoothing).

Triangulating every true view without rejection would not be a floor: a centroid merged with a
neighbouring spot still lies within 1 px of its marker's image, and the chain, which drops it,
beats such a floor on exactly those samples.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from host_sdk.markers import Markers3D

__all__ = ["marker_errors", "floor_errors", "compare", "count_ghosts", "MATCH_PX", "GROSS_M"]

MATCH_PX = 1.0  # a detection further than this from a marker's true image is not that marker's
# A point further than this from its marker's truth is a gross error (a wrong match or merged
# blobs), counted apart, not averaged into the RMS; a point this far from every marker is a ghost.
GROSS_M = 0.010


def _columns(markers: Markers3D, truth: dict) -> tuple[list[int], list[int]]:
    """-> (columns of markers that name a scene marker, their index in the truth's markers)."""
    any_view = next(iter(truth.values()))[0]
    index = {lab: i for i, lab in enumerate(any_view.labels)}
    cols = [k for k, lab in enumerate(markers.labels) if lab in index]
    return cols, [index[markers.labels[k]] for k in cols]


def marker_errors(markers: Markers3D, truth: dict) -> np.ndarray:
    """Markers3D (F, M) + {strobe seq: [ViewTruth per camera]} -> (F, L) m distance of each labelled
    sample from its marker's true position (L: the columns that name a scene marker); NaN where
    unseen or without truth."""
    cols, idx = _columns(markers, truth)
    err = np.full((markers.n_frames, len(cols)), np.nan)
    for row in range(markers.n_frames):
        views = truth.get(markers.first_frame + row)
        if views is not None:
            err[row] = np.linalg.norm(markers.xyz[row, cols] - views[0].xyz[idx], axis=1)
    return err


def _matched(xy: np.ndarray, view, keep: np.ndarray) -> np.ndarray:
    """detections (N, 2) px + ViewTruth -> (M, 2) px: each kept marker's detection, NaN where none."""
    out = np.full((len(view.xy), 2), np.nan)
    if not len(xy):
        return out
    d = np.linalg.norm(view.xy[:, None] - xy[None], axis=2)
    d = np.where(np.isfinite(d), d, np.inf)
    j = d.argmin(axis=1)
    mutual = d.argmin(axis=0)[j] == np.arange(len(view.xy))
    good = keep & view.visible & ~view.occluded & (d[np.arange(len(view.xy)), j] < MATCH_PX) & mutual
    out[good] = xy[j[good]]
    return out


def floor_errors(take_path: str | Path, true_cameras: list, truth: dict, markers: Markers3D,
                 max_px: float | None = None) -> np.ndarray:
    """A take's detections + the true cameras + the truth -> (F, L) m error of each marker sample
    seen by two cameras or more, triangulated with the true cameras and correspondences, laid out
    as marker_errors(markers, truth) (NaN: not seen by two cameras, or no consistent views).

    max_px: the chain's outlier threshold (default CorrespondParams' own), so that the floor
    triangulates as the chain does; 0 keeps every view."""
    from host_sdk.io.take import Take
    from host_sdk.recon import CameraPack
    from host_sdk.recon.correspondence import CorrespondParams, triangulate_consistent

    max_px = CorrespondParams().max_px if max_px is None else max_px

    cols, idx = _columns(markers, truth)
    keep = np.zeros(len(next(iter(truth.values()))[0].labels), bool)
    keep[idx] = True
    names = [c.name for c in true_cameras]
    take = Take.open(take_path)
    obs, X, rows = [], [], []
    for fs in take.framesets(images=False):
        views = truth.get(fs.strobe.seq)
        row = fs.strobe.seq - markers.first_frame
        if views is None or not fs.detections or not 0 <= row < markers.n_frames:
            continue
        per_cam = []
        for c, n in enumerate(names):
            det = fs.detections.get(n)
            xy = np.zeros((0, 2)) if det is None else np.asarray(det.xy, float).reshape(-1, 2)
            per_cam.append(_matched(xy, views[c], keep)[idx])
        obs.append(np.stack(per_cam))
        X.append(views[0].xyz[idx])
        rows.append(row)
    err = np.full((markers.n_frames, len(cols)), np.nan)
    if not obs:
        return err
    O = np.concatenate(obs, axis=1)  # (C, R * L, 2)
    tri = triangulate_consistent(O, CameraPack.from_cameras(true_cameras), max_px=max_px)
    err[rows] = np.linalg.norm(tri.points - np.concatenate(X), axis=1).reshape(len(rows), len(cols))
    return err


def _rms(e: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(e * e))) if e.size else None


def compare(err: np.ndarray, floor: np.ndarray, filled: np.ndarray, lframe_floor: np.ndarray | None = None) -> dict:
    """(F, L) m errors of the chain and of the floor, (F, L) filled flags -> the demo's figures (mm).

    marker_rms_mm and marker_rms_floor_mm are over the same samples: measured by the chain (not
    filled), within GROSS_M of the truth, and measured by the floor; the others are counts.
    lframe_floor: the floor's views triangulated with the true cameras put in the world by the
    L-frame they see (what a perfect wand calibration reaches through the ground plane), over the
    same samples as marker_rms_lframe_floor_mm."""
    measured = np.isfinite(err) & ~filled
    gross = measured & (err > GROSS_M)
    both = measured & ~gross & np.isfinite(floor)
    ours = err[measured & ~gross]
    extra = {} if lframe_floor is None else dict(marker_rms_lframe_floor_mm=_rms(1e3 * lframe_floor[both]))
    return extra | dict(marker_rms_mm=_rms(1e3 * err[both]), marker_rms_floor_mm=_rms(1e3 * floor[both]),
                marker_rms_ratio=float(np.sqrt(np.mean(err[both] ** 2) / np.mean(floor[both] ** 2)))
                if both.any() else None,
                compared_samples=int(both.sum()), marker_samples=int(measured.sum()),
                floor_samples=int(np.isfinite(floor).sum()), marker_gross_errors=int(gross.sum()),
                marker_rms_all_mm=_rms(1e3 * err[measured]), marker_rms_uncompared_mm=_rms(
                    1e3 * err[measured & ~gross & ~np.isfinite(floor)]),
                filled_samples=int((filled & np.isfinite(err)).sum()),
                marker_median_mm=float(np.median(1e3 * ours)) if ours.size else None)


def count_ghosts(frames: list[tuple[int, np.ndarray]], truth: dict) -> int:
    """[(strobe seq, (P, 3) m reconstructed points)] + the truth -> how many points are no marker:
    left over when each frame's points are matched one to one to its true markers within GROSS_M
    (a point far from every marker, or a second point on one marker)."""
    ghosts = 0
    for seq, P in frames:
        views = truth.get(seq)
        if views is None or not len(P):
            continue
        T = views[0].xyz[np.isfinite(views[0].xyz).all(axis=1)]
        if not len(T):
            ghosts += len(P)
            continue
        D = np.linalg.norm(P[:, None] - T[None], axis=2)
        r, c = linear_sum_assignment(np.where(D <= GROSS_M, D, 1e3))
        ghosts += len(P) - int((D[r, c] <= GROSS_M).sum())
    return ghosts
