"""Correspondence: which 2D centroids of which cameras are one marker, and where it is in 3D.

    frame = correspond(centroids, pack, predicted=tracker.predicted())
    frame.points (P, 3) m, frame.detection (C, P) index into each camera's centroids (-1: not used)

Two passes over one frame's unlabelled centroids (per camera (N_c, 2) px):

1. Seeded: the previous frame's 3D tracks, predicted to this frame and projected into every
   camera, take their nearest centroid within ``seed_gate_px`` (each centroid to one track);
   each track's views are triangulated with leave-one-out rejection, and kept when the point
   lands within ``seed_gate_m`` of the prediction. A tracked marker may rest on two views.
2. New: the centroids left over are paired across cameras by epipolar distance, each pair
   gathers the other cameras' centroids its point projects near, and the best-supported
   clusters are taken first (``host_sdk.recon.correspond_kernel``). A new point needs
   ``min_views`` (3) consistent views; one only two cameras agree on where a third camera
   should see it is a ghost and is rejected (counted in ``ghosts``).

Points whose rays are too close to parallel carry ``tri.weak``; the Reconstructor warns of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .correspond_kernel import consensus_kernel, nearest_kernel, new_points_kernel
from .errors import ReconError
from .triangulation import CameraPack, Points3D, triangulate_many

__all__ = ["CorrespondParams", "FramePoints", "correspond", "flatten", "triangulate_consistent"]


@dataclass(frozen=True)
class CorrespondParams:
    """seed_gate_px: how far from a track's projection its centroid may lie; seed_gate_m: how far
    its point may land from the prediction; epipolar_px: a pair's distance from the epipolar
    line; gate_px: a further view's distance from the pair's projection; max_px: the residual
    above which a view is dropped (leave one out): some five times a sharp centroid's error (the
    detector's 0.05 px), so that a centroid pulled off by a merged or clipped spot does not bend
    the point; raise it for noisier cameras or a calibration with a larger RMS; min_views: views of a new point; margin_px:
    how far inside a third camera's image a two-view point must project to be called a ghost."""

    seed_gate_px: float = 4.0
    seed_gate_m: float = 0.02
    epipolar_px: float = 2.0
    gate_px: float = 2.5
    max_px: float = 0.25
    min_views: int = 3
    margin_px: float = 4.0

    def __post_init__(self) -> None:
        for name in ("seed_gate_px", "seed_gate_m", "epipolar_px", "gate_px", "max_px"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ReconError(f"CorrespondParams.{name} must be a positive number, got {v!r}")
        if self.min_views < 2:
            raise ReconError(f"CorrespondParams.min_views must be at least 2, got {self.min_views}")


@dataclass
class FramePoints:
    """One frame's 3D points: tri (Points3D over P points); detection (C, P) index into each
    camera's centroids (-1 where a camera did not contribute); seed (P,) index of the predicted
    track that found the point, -1 for a new one; ghosts: two-view hypotheses rejected."""

    tri: Points3D
    detection: np.ndarray
    seed: np.ndarray
    ghosts: int

    @property
    def points(self) -> np.ndarray:
        return self.tri.points

    def __len__(self) -> int:
        return len(self.seed)


def flatten(centroids: Sequence[np.ndarray | None], pack: CameraPack) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per camera (N_c, 2) px (None: camera missing) -> uv (D, 2), xn (D, 2) normalised, start (C + 1,)."""
    if len(centroids) != len(pack):
        raise ReconError(f"correspondence needs one centroid array per calibrated camera ({len(pack)}), "
                         f"got {len(centroids)}")
    rows = [np.zeros((0, 2)) if c is None else np.asarray(c, float).reshape(-1, 2) for c in centroids]
    counts = np.array([len(r) for r in rows])
    start = np.zeros(len(rows) + 1, np.int64)
    np.cumsum(counts, out=start[1:])
    uv = np.ascontiguousarray(np.concatenate(rows)) if start[-1] else np.zeros((0, 2))
    ok = np.all(np.isfinite(uv), axis=1)
    uv[~ok] = np.nan
    xn = pack.undistort(uv, start)
    return uv, xn, start


def _gather(uv: np.ndarray, det: np.ndarray) -> np.ndarray:
    """(D, 2), (C, P) indices -> (C, P, 2) px, NaN where -1."""
    out = uv[np.maximum(det, 0)] if len(uv) else np.full(det.shape + (2,), np.nan)
    out[det < 0] = np.nan
    return out


def _take(tri: Points3D, keep: np.ndarray) -> Points3D:
    return Points3D(tri.points[keep], tri.residual_px[:, keep], tri.used[:, keep], tri.residual_m[keep],
                    tri.angle_deg[keep], tri.weak[keep])


def _join(tris: list[Points3D]) -> Points3D:
    cat = lambda f, axis: np.concatenate([getattr(t, f) for t in tris], axis=axis)  # noqa: E731
    return Points3D(cat("points", 0), cat("residual_px", 1), cat("used", 1), cat("residual_m", 0),
                    cat("angle_deg", 0), cat("weak", 0))


def _put(tri: Points3D, rows: np.ndarray, sub: Points3D) -> None:
    """Points rows of tri replaced by sub's (in place)."""
    tri.points[rows] = sub.points
    tri.residual_px[:, rows] = sub.residual_px
    tri.used[:, rows] = sub.used
    tri.residual_m[rows] = sub.residual_m
    tri.angle_deg[rows] = sub.angle_deg
    tri.weak[rows] = sub.weak


def triangulate_consistent(obs: np.ndarray, pack: CameraPack, *, min_views: int = 2,
                           max_px: float = CorrespondParams.max_px) -> Points3D:
    """(C, N, 2) distorted pixels (NaN unobserved) -> Points3D over the largest consistent set of
    each point's views: triangulate_many's leave-one-out, and where it dropped a view, the
    consensus of every pair of views (correspond_kernel.consensus_kernel) when that keeps more
    views, or as many with a smaller residual."""
    tri = triangulate_many(obs, pack, min_views=min_views, max_px=max_px, warn=False)
    seen = np.all(np.isfinite(obs), axis=2)
    n_seen = seen.sum(axis=0)
    redo = np.flatnonzero((n_seen >= min_views) & (tri.used.sum(axis=0) < n_seen))
    if not redo.size:
        return tri
    sub = np.ascontiguousarray(obs[:, redo])
    C, R = sub.shape[:2]
    xn = pack.undistort(sub.reshape(-1, 2), np.arange(C + 1) * R).reshape(C, R, 2)
    keep = consensus_kernel(sub, xn, pack.K, pack.dist, pack.R, pack.t, int(min_views), float(max_px))
    alt = triangulate_many(np.where(keep[..., None], sub, np.nan), pack, min_views=min_views, max_px=max_px,
                           warn=False)
    old = _take(tri, redo)
    n_old, n_alt = old.n_views * np.isfinite(old.points[:, 0]), alt.n_views * np.isfinite(alt.points[:, 0])
    with np.errstate(invalid="ignore"):
        better = (n_alt > n_old) | ((n_alt == n_old) & (n_alt > 0) & (alt.rms_px < old.rms_px))
    if better.any():
        _put(tri, redo[better], _take(alt, better))
    return tri


def correspond(centroids: Sequence[np.ndarray | None], pack: CameraPack, predicted: np.ndarray | None = None,
               params: CorrespondParams = CorrespondParams()) -> FramePoints:
    """Per camera (N_c, 2) px centroids (the pack's camera order), predicted (T, 3) m track positions
    (or None) -> FramePoints."""
    uv, xn, start = flatten(centroids, pack)
    C = len(pack)
    free = np.all(np.isfinite(uv), axis=1)
    parts: list[tuple[Points3D, np.ndarray, np.ndarray]] = []
    if predicted is not None and len(predicted) and start[-1]:
        pred = np.asarray(predicted, float).reshape(-1, 3)
        idx, _ = nearest_kernel(pack.project(pred), uv, start, free, params.seed_gate_px)
        tri = triangulate_consistent(_gather(uv, idx), pack, max_px=params.max_px)
        with np.errstate(invalid="ignore"):
            ok = np.linalg.norm(tri.points - pred, axis=1) <= params.seed_gate_m
        idx = np.where(tri.used & ok, idx, -1)
        free[idx[idx >= 0]] = False
        parts.append((_take(tri, ok), idx[:, ok], np.flatnonzero(ok)))
    new, ghosts = new_points_kernel(uv, xn, start, free, pack.K, pack.dist, pack.R, pack.t, pack.size, pack.max_r2,
                                    params.epipolar_px, params.gate_px, params.max_px, params.min_views,
                                    params.margin_px)
    if new.shape[1]:
        tri = triangulate_consistent(_gather(uv, new), pack, max_px=params.max_px)
        ok = np.isfinite(tri.points[:, 0])
        parts.append((_take(tri, ok), np.where(tri.used, new, -1)[:, ok], np.full(int(ok.sum()), -1)))
    if not parts:
        parts.append((_take(triangulate_many(np.zeros((C, 0, 2)), pack), np.zeros(0, bool)),
                      np.zeros((C, 0), np.int64), np.zeros(0, np.int64)))
    tri = parts[0][0] if len(parts) == 1 else _join([p[0] for p in parts])
    det = np.concatenate([p[1] for p in parts], axis=1)
    seed = np.concatenate([p[2] for p in parts])
    # start offsets back to per-camera indices
    det = np.where(det >= 0, det - start[:-1, None], -1)
    return FramePoints(tri, det, seed, int(ghosts))
