"""The demo's figures against the simulation's truth: 3D error of the labelled markers, and its floor.

The floor is the error of triangulating the very centroids the detector found with the true
cameras and the true correspondences (each camera's detection nearest a marker's true image,
both ways, within 1 px): what reconstruction would reach with a perfect calibration and
perfect matching, so the chain's own error is judged against it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from host_sdk.markers import Markers3D

__all__ = ["marker_errors", "floor_errors", "MATCH_PX"]

MATCH_PX = 1.0  # a detection further than this from a marker's true image is not that marker's


def marker_errors(markers: Markers3D, truth: dict) -> np.ndarray:
    """Markers3D (F, M) + {strobe seq: [ViewTruth per camera]} -> (F, L) m distance of each labelled
    sample from its marker's true position (L: the columns that name a scene marker); NaN where
    unseen or without truth."""
    any_view = next(iter(truth.values()))[0]
    index = {lab: i for i, lab in enumerate(any_view.labels)}
    cols = [k for k, lab in enumerate(markers.labels) if lab in index]
    err = np.full((markers.n_frames, len(cols)), np.nan)
    for row in range(markers.n_frames):
        views = truth.get(markers.first_frame + row)
        if views is None:
            continue
        X = views[0].xyz[[index[markers.labels[k]] for k in cols]]
        err[row] = np.linalg.norm(markers.xyz[row, cols] - X, axis=1)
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


def floor_errors(take_path: str | Path, true_cameras: list, truth: dict, labels: list[str] | None = None) -> np.ndarray:
    """A take's detections + the true cameras + the truth -> (N,) m error of every marker sample
    seen by two cameras or more, triangulated with the true cameras and correspondences.

    labels: the scene markers to count (default: every one the truth names)."""
    from host_sdk.io.take import Take
    from host_sdk.recon import CameraPack, triangulate_many

    take = Take.open(take_path)
    names = [c.name for c in true_cameras]
    obs, X = [], []
    for fs in take.framesets(images=False):
        views = truth.get(fs.strobe.seq)
        if views is None or not fs.detections:
            continue
        keep = np.ones(len(views[0].labels), bool) if labels is None else np.isin(views[0].labels, labels)
        per_cam = []
        for c, n in enumerate(names):
            det = fs.detections.get(n)
            xy = np.zeros((0, 2)) if det is None else np.asarray(det.xy, float).reshape(-1, 2)
            per_cam.append(_matched(xy, views[c], keep))
        obs.append(np.stack(per_cam)[:, keep])
        X.append(views[0].xyz[keep])
    if not obs:
        return np.zeros(0)
    O = np.concatenate(obs, axis=1)  # (C, N, 2)
    tri = triangulate_many(O, CameraPack.from_cameras(true_cameras), max_px=0.0, warn=False)
    e = np.linalg.norm(tri.points - np.concatenate(X), axis=1)
    return e[np.isfinite(e)]
