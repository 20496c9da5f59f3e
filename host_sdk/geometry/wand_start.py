"""The start of a wand calibration: which camera pairs to chain (the maximum co-visibility spanning
tree) and each camera's pose along it from the pair's essential matrix, metric from the wand.

A take of any length costs the start the same: each pair's essential matrix and scale come from
at most MAX_START_FRAMES of its shared frames, spread over both images (spread_frames); bundle
adjustment (wand.calibrate_wand) then uses every frame.
"""

from __future__ import annotations

import logging
from collections import deque
from typing import TYPE_CHECKING, Sequence

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree

from .bundle import Progress
from .camera import CameraModel
from .errors import CalibrationError
from .essential import relative_pose
from .triangulate import normalized_observations, triangulate

if TYPE_CHECKING:
    from .wand import Wand

__all__ = ["MAX_START_FRAMES", "covisibility", "spanning_tree", "without_edges", "spread_frames", "initial_poses"]

log = logging.getLogger("host_sdk.geometry.wand")   # the wand calibration's log, as before the split


def covisibility(labelled: np.ndarray) -> np.ndarray:
    """(C, F, M, 2) labelled wand observations -> (C, C) int frames in which both cameras saw the whole wand."""
    full = np.all(np.isfinite(labelled), axis=(2, 3)).astype(np.int64)   # (C, F)
    W = full @ full.T
    np.fill_diagonal(W, 0)
    return W


def without_edges(W: np.ndarray, edges) -> np.ndarray:
    """(C, C) co-visibility counts -> a copy with the camera pairs in edges set to 0 (never chained)."""
    W = W.copy()
    for a, b in edges:
        W[a, b] = W[b, a] = 0
    return W


def spanning_tree(W: np.ndarray, names: Sequence[str] | None = None) -> list[tuple[int, int]]:
    """(C, C) co-visibility counts -> tree edges (parent, child) from camera 0, maximising shared frames."""
    C = W.shape[0]
    names = list(names) if names is not None else [str(c) for c in range(C)]
    n_comp, comp = connected_components(csr_matrix(W > 0), directed=False)
    if n_comp > 1:
        lost = [names[c] for c in range(C) if comp[c] != comp[0]]
        raise CalibrationError(f"wand: cameras {lost} never see the wand together with camera {names[0]}'s group; "
                               f"wave the wand where their views overlap")
    cost = np.zeros_like(W, dtype=float)
    cost[W > 0] = 1.0 / W[W > 0]          # a maximum spanning tree over shared frames
    T = minimum_spanning_tree(csr_matrix(cost)).toarray()
    T = (T + T.T) > 0
    edges, seen, queue = [], {0}, deque([0])
    while queue:
        p = queue.popleft()
        for c in np.flatnonzero(T[p]):
            if int(c) not in seen:
                seen.add(int(c))
                edges.append((p, int(c)))
                queue.append(int(c))
    return edges


def _pair_scale(xa: np.ndarray, xb: np.ndarray, R: np.ndarray, t: np.ndarray, wand: "Wand") -> float:
    """(F, M, 2) normalised obs in a and b, unit-baseline pose -> metres per unit from the wand length."""
    cams = [CameraModel("a", (1, 1), np.eye(3)), CameraModel("b", (1, 1), np.eye(3), R=R, t=t)]
    F, M = xa.shape[:2]
    tri = triangulate(np.stack([xa.reshape(-1, 2), xb.reshape(-1, 2)]), cams, normalized=True, min_angle_deg=0.0)
    X = tri.points.reshape(F, M, 3)
    lengths = np.linalg.norm(X[:, -1] - X[:, 0], axis=1)
    lengths = lengths[np.isfinite(lengths)]
    if not len(lengths):
        raise CalibrationError("wand: no frame triangulates for a camera pair; check the labelling")
    return wand.length / float(np.median(lengths))


MAX_START_FRAMES = 500   # per camera pair: 1500 correspondences pin a pose far below the noise BA removes


def spread_frames(xa: np.ndarray, xb: np.ndarray, max_frames: int = MAX_START_FRAMES, grid: int = 6,
                  seed: int = 0) -> np.ndarray:
    """(F, M, 2), (F, M, 2) a camera pair's shared wand frames (normalised) -> (n,) indices, n <= max_frames,
    spread over both images: the frames are binned by where the wand's centre falls in a grid x grid over
    each image's extent, and taken round-robin over the (cell in a, cell in b) bins, so that a pause or a
    stretch in one corner of the view does not crowd out the rest."""
    F = len(xa)
    if F <= max_frames:
        return np.arange(F)

    def cell(x):
        c = np.nanmean(x, axis=1)                                          # (F, 2)
        lo, hi = c.min(axis=0), c.max(axis=0)
        ij = np.clip(((c - lo) / np.where(hi > lo, hi - lo, 1.0) * grid).astype(int), 0, grid - 1)
        return ij[:, 0] * grid + ij[:, 1]

    key = cell(xa) * grid * grid + cell(xb)
    rng = np.random.default_rng(seed)
    order = rng.permutation(F)                                             # which frames of a bin come first
    order = order[np.argsort(key[order], kind="stable")]
    k = key[order]
    first = np.r_[0, np.flatnonzero(np.diff(k)) + 1]
    rank = np.arange(F) - np.repeat(first, np.diff(np.r_[first, F]))       # position within its bin
    shuffle = rng.permutation(grid ** 4)                                   # bins of one round in random order
    pick = order[np.lexsort((shuffle[k], rank))[:max_frames]]
    return np.sort(pick)


def initial_poses(labelled: np.ndarray, cameras: Sequence[CameraModel], wand: "Wand",
                  threshold_px: float = 1.0, avoid: Sequence[tuple[int, int]] = (),
                  max_frames: int = MAX_START_FRAMES, progress: Progress | None = None
                  ) -> tuple[list[CameraModel], list[tuple[int, int]]]:
    """(C, F, M, 2) labelled pixels + cameras (intrinsics used) -> cameras posed in camera 0's frame
    (metric, from the wand), and the spanning-tree edges used (never one of the camera pairs in avoid).

    Each edge's essential matrix is estimated from at most max_frames of the pair's shared frames,
    spread over both images (spread_frames), and so is its scale (the median wand length): the start's
    cost and memory stay bounded however long the take; bundle adjustment then uses every frame.
    progress(what, done, total), if given, is called after each edge."""
    C, F, M, _ = labelled.shape
    xn = normalized_observations(labelled.reshape(C, F * M, 2), cameras).reshape(C, F, M, 2)
    W = without_edges(covisibility(labelled), avoid)
    edges = spanning_tree(W, [cam.name for cam in cameras])
    R = {0: np.eye(3)}
    t = {0: np.zeros(3)}
    for p, c in edges:
        both = np.all(np.isfinite(xn[p]), axis=(1, 2)) & np.all(np.isfinite(xn[c]), axis=(1, 2))
        f = 0.5 * (cameras[p].K[0, 0] + cameras[c].K[0, 0])
        sub = np.flatnonzero(both)[spread_frames(xn[p, both], xn[c, both], max_frames)]
        rel = relative_pose(xn[p, sub].reshape(-1, 2), xn[c, sub].reshape(-1, 2), threshold=threshold_px / f)
        s = _pair_scale(xn[p, sub], xn[c, sub], rel.R, rel.t, wand)
        R[c] = rel.R @ R[p]
        t[c] = rel.R @ t[p] + s * rel.t
        log.info("wand: %s -> %s over %d of %d shared frames, %d inliers, scale %.4f m", cameras[p].name,
                 cameras[c].name, len(sub), int(both.sum()), rel.n_inliers, s)
        if progress is not None:
            progress("camera pairs' essential matrices", len(R) - 1, len(edges))
    posed = [CameraModel(cam.name, cam.size, cam.K.copy(), cam.dist.copy(), R[c], t[c]) for c, cam in enumerate(cameras)]
    return posed, edges
