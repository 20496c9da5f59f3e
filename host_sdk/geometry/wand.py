"""Wand extrinsics: label the wand's blobs, chain pairwise essential-matrix poses over a maximum
co-visibility spanning tree, fix metric scale from the wand length, check the start against every
camera pair (a misposed camera restarts from another tree), set aside camera-frames the other
cameras contradict, bundle-adjust, report quality.

The wand is M collinear markers at known offsets along its axis. With three markers at unequal
spacing each image identifies them: the middle blob lies between the two ends, and the end nearer
the middle is the short arm's end (perspective moves the middle's image fraction only a little at
mocap distances, so a fraction near one half is refused rather than guessed). Among more blobs
(reflections, the L-frame left on the floor) the wand is the one triple that fits; a camera's frame
with none or several is dropped. One image cannot refuse an impostor, though: where the tracker lost
wand markers, a surviving one can line up with two reflections (which flicker and drift, so
static_blobs misses them) into the only qualifying triple; calibrate_wand sets such camera-frames
aside by the other cameras' view of the frame (reject_inconsistent). A 2-marker wand is labelled across cameras by epipolar geometry
(label_two_marker_wand).

The start (spanning tree, essential matrices) is in wand_start.py. The solution's frame is camera
0's (R = I, t = 0), scale from the wand; ground.py moves it onto the
floor.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .bundle import BundleResult, Progress, bundle_adjust
from .calibration import Calibration, CameraResiduals, WandStats, coverage_fraction
from .camera import CameraModel
from .errors import CalibrationError
from .triangulate import normalized_observations, triangulate
from .wand_start import without_edges, covisibility, initial_poses, spanning_tree, spread_frames

__all__ = ["Wand", "WandStats", "WandCalibration", "label_wand_blobs", "covisibility", "spanning_tree",
           "initial_poses", "spread_frames", "calibrate_wand", "reject_inconsistent", "pairwise_epipolar_px", "wand_stats", "static_blobs", "label_two_marker_wand"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Wand:
    """offsets: (M,) marker positions along the wand axis, metres, increasing from marker 0."""

    offsets: tuple[float, ...]

    def __post_init__(self) -> None:
        o = np.asarray(self.offsets, float)
        if o.ndim != 1 or len(o) not in (2, 3) or np.any(np.diff(o) <= 0):
            raise CalibrationError(f"Wand: offsets must be 2 or 3 increasing positions in metres, got {self.offsets}")
        if len(o) == 3 and abs((o[1] - o[0]) / (o[2] - o[0]) - 0.5) < 0.05:
            raise CalibrationError(f"Wand: the middle marker at {o[1] - o[0]:.3f} m of {o[2] - o[0]:.3f} m is too "
                                   f"near the centre to tell the ends apart; use unequal spacing (e.g. 1:2)")

    @classmethod
    def three_marker(cls, length_m: float, middle_m: float) -> "Wand":
        """Markers at 0, middle_m and length_m along the wand."""
        return cls((0.0, float(middle_m), float(length_m)))

    @property
    def length(self) -> float:
        """End-to-end marker distance, metres."""
        return float(self.offsets[-1] - self.offsets[0])

    @property
    def n_markers(self) -> int:
        return len(self.offsets)

    def pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """-> (K, 2) marker index pairs, (K,) their distances in metres (every pair)."""
        o = np.asarray(self.offsets)
        p = np.array([(a, b) for a in range(len(o)) for b in range(a + 1, len(o))])
        return p, o[p[:, 1]] - o[p[:, 0]]


def _triples(pts: np.ndarray, frac_lo: float, frac_hi: float, line_tol_px: float, min_length_px: float):
    """(..., 3, 2) candidate triples -> (ok (...,), (..., 3) the triple's indices as markers 0, 1, 2)."""
    d = np.linalg.norm(pts[..., :, None, :] - pts[..., None, :, :], axis=-1)        # (..., 3, 3)
    # the ends are the farthest pair; the middle is the third blob
    far = np.stack([d[..., 1, 2], d[..., 0, 2], d[..., 0, 1]], axis=-1)
    mid = np.argmax(far, axis=-1)
    pair_ends = np.array([(1, 2), (0, 2), (0, 1)])                                  # indexed by middle
    e1, e2 = pair_ends[mid, 0], pair_ends[mid, 1]
    take = lambda i: np.take_along_axis(pts, i[..., None, None], axis=-2)[..., 0, :]  # noqa: E731
    P1, P2, Pm = take(e1), take(e2), take(mid)
    length = np.linalg.norm(P2 - P1, axis=-1)
    safe = np.where(length > 0, length, 1.0)
    u = (P2 - P1) / safe[..., None]
    rel = Pm - P1
    off_line = np.abs(rel[..., 0] * u[..., 1] - rel[..., 1] * u[..., 0])
    t = np.sum(rel * u, axis=-1) / safe                       # the middle's fraction from e1
    with np.errstate(invalid="ignore"):
        from_e1 = (t >= frac_lo) & (t <= frac_hi)             # marker 0 is e1
        from_e2 = (1 - t >= frac_lo) & (1 - t <= frac_hi)
        ok = (off_line <= line_tol_px) & (length >= min_length_px) & (from_e1 ^ from_e2)
    lab = np.stack([np.where(from_e1, e1, e2), mid, np.where(from_e1, e2, e1)], axis=-1)
    return ok, lab


def static_blobs(blobs: np.ndarray, min_fraction: float = 0.5, cell_px: float = 0.5) -> np.ndarray:
    """(F, K, 2) one camera's blobs (NaN-padded) -> (F, K) bool: blobs at a spot that holds a blob in at
    least min_fraction of the frames (markers lying still, reflections); the wand never stays put."""
    F, K, _ = blobs.shape
    ok = np.all(np.isfinite(blobs), axis=2)
    out = np.zeros((F, K), bool)
    if not ok.any():
        return out
    cell = np.floor(blobs[ok] / cell_px).astype(np.int64)
    frame = np.broadcast_to(np.arange(F)[:, None], (F, K))[ok]
    span = 1 << 20

    def key(c):
        return (c[:, 0] + span // 2) * span + (c[:, 1] + span // 2)

    # frames holding a blob in each cell, counted once per frame; a blob's spot is its cell and the 8 around
    keys, counts = np.unique(np.unique(np.column_stack([key(cell), frame]), axis=0)[:, 0], return_counts=True)
    near = np.zeros(len(cell), np.int64)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            k = key(cell + [dx, dy])
            i = np.clip(np.searchsorted(keys, k), 0, len(keys) - 1)
            near += np.where(keys[i] == k, counts[i], 0)
    out[ok] = near >= min_fraction * F
    return out


MIN_WAND_FRAMES = 20  # calibrate_wand's default min_samples


def _check_marker_count(counts: np.ndarray, n_markers: int, cameras: Sequence[CameraModel] | None) -> None:
    """(C, F) blobs per camera-frame (static ones set aside): CalibrationError when a camera would keep too
    few frames because its frames mostly show another number of blobs than the wand has markers."""
    for c, row in enumerate(counts):
        row = row[row > 0]
        right = int(np.sum(row == 2 if n_markers == 2 else row >= n_markers))
        if len(row) < MIN_WAND_FRAMES or right >= min(MIN_WAND_FRAMES, 0.1 * len(row)):
            continue
        values, n = np.unique(row, return_counts=True)
        mode = int(values[np.argmax(n)])
        if mode != n_markers:
            name = cameras[c].name if cameras is not None else f"#{c}"
            raise CalibrationError(f"wand: camera {name} shows {mode} blobs in most of its {len(row)} frames with "
                                   f"blobs and {n_markers} in only {right}, but the wand has {n_markers} markers; "
                                   "check --markers (2 or 3)")


def label_wand_blobs(blobs: np.ndarray, wand: Wand, cameras: Sequence[CameraModel] | None = None,
                     line_tol_px: float = 1.5, min_length_px: float = 15.0, max_depth_ratio: float = 1.5,
                     progress: Progress | None = None) -> np.ndarray:
    """(C, F, K, 2) unlabelled blob centroids (NaN-padded, K >= M) -> (C, F, M, 2) labelled, NaN if dropped.

    A 2-marker wand goes to label_two_marker_wand (needs the cameras). For 3 markers, every triple of a camera's blobs is a candidate: collinear within line_tol_px, at least
    min_length_px long, and with a middle fraction possible for a wand whose ends' depths differ
    by at most max_depth_ratio. Blobs that stay put (static_blobs: the L-frame, fixed reflections)
    are set aside first. A frame is kept only when exactly one triple qualifies, so a stray
    reflection is ignored, but a missing wand marker or a second wand-like line drops the frame. With cameras given, the tests run on undistorted pixels
    (lines stay straight); the returned coordinates are the input's. progress(what, done, total), if
    given, is called after each camera.
    """
    from itertools import combinations

    blobs = np.asarray(blobs, float)
    if blobs.ndim != 4 or blobs.shape[3] != 2:
        raise CalibrationError(f"label_wand_blobs: blobs must be (C, F, K, 2) NaN-padded, got shape {blobs.shape}")
    if blobs.shape[0] < 2:
        raise CalibrationError(f"wand: {blobs.shape[0]} camera given; a wand calibration needs at least 2 cameras "
                               "that see the wand together")
    M = wand.n_markers
    if M == 2:
        if cameras is None:
            raise CalibrationError("label_wand_blobs: a 2-marker wand is labelled by epipolar geometry; "
                                   "give the cameras (intrinsics)")
        return label_two_marker_wand(blobs, cameras)
    C, F, K, _ = blobs.shape
    out = np.full((C, F, M, 2), np.nan)
    if K < M:
        return out
    o = np.asarray(wand.offsets)
    frac = (o[1] - o[0]) / (o[2] - o[0])
    # image fraction of the middle marker for end depth ratios rho in [1/max, max]
    f_ends = [frac * r / ((1 - frac) + frac * r) for r in (1 / max_depth_ratio, max_depth_ratio)]
    T = np.array(list(combinations(range(K), 3)))                                   # (T, 3)
    blobs = blobs.copy()
    for c in range(C):
        blobs[c][static_blobs(blobs[c])] = np.nan
    count = np.all(np.isfinite(blobs), axis=3).sum(axis=2)
    _check_marker_count(count, M, cameras)
    chunk = max(1, 400_000 // len(T))    # frames per pass: the (frames, triples, 3, 2) array stays small
    for c in range(C):
        for sel in np.array_split(np.flatnonzero(count[c] >= M), max(1, int(np.ceil((count[c] >= M).sum() / chunk)))):
            if not len(sel):
                continue
            raw = blobs[c, sel]                                                      # (n, K, 2)
            pts = raw
            if cameras is not None:
                cam = cameras[c]
                pts = cam.normalized_to_pixels(cam.undistort_points(raw.reshape(-1, 2))).reshape(raw.shape)
            ok, lab = _triples(pts[:, T], min(f_ends), max(f_ends), line_tol_px, min_length_px)   # (n, T)
            one = ok.sum(axis=1) == 1
            best = np.argmax(ok, axis=1)
            n = np.arange(len(sel))
            idx = T[best][n[:, None], lab[n, best]]                                  # (n, 3) blob per marker
            out[c, sel[one]] = np.take_along_axis(raw, idx[..., None], axis=1)[one]
        if progress is not None:
            progress("labelling the wand", c + 1, C)
    kept = np.all(np.isfinite(out), axis=(2, 3)).sum(axis=1)
    log.info("label_wand_blobs: frames kept per camera %s of %d", kept.tolist(), F)
    return out


def _sampson(E: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3), (N, 2), (N, 2) normalised points -> (N,) squared Sampson distance of b^T E a = 0."""
    ah = np.column_stack([a, np.ones(len(a))])
    bh = np.column_stack([b, np.ones(len(b))])
    Ea, Etb = ah @ E.T, bh @ E
    return np.sum(bh * Ea, axis=1) ** 2 / (Ea[:, 0] ** 2 + Ea[:, 1] ** 2 + Etb[:, 0] ** 2 + Etb[:, 1] ** 2)


def label_two_marker_wand(blobs: np.ndarray, cameras: Sequence[CameraModel], threshold_px: float = 1.0) -> np.ndarray:
    """(C, F, K, 2) unlabelled blobs of a 2-marker wand -> (C, F, 2, 2), the same marker first in every camera.

    One image cannot tell the two markers apart, and need not (the wand is symmetric): what must
    hold is that index 0 is the same marker in every camera. Camera 0's stored order names them;
    down the co-visibility spanning tree each camera's two blobs are matched to its parent's by
    the essential matrix (estimated over both matchings of every shared frame: the wrong half are
    outliers to RANSAC), keeping frames where one matching fits and the other clearly does not.
    A camera's frame with other than two (non-static) blobs, or not seen by its parent, is dropped.
    """
    from .essential import relative_pose

    blobs = np.asarray(blobs, float).copy()
    C, F = blobs.shape[:2]
    for c in range(C):
        blobs[c][static_blobs(blobs[c])] = np.nan
    fin = np.all(np.isfinite(blobs), axis=3)
    _check_marker_count(fin.sum(axis=2), 2, cameras)
    two = np.full((C, F, 2, 2), np.nan)
    for c in range(C):
        sel = np.flatnonzero(fin[c].sum(axis=1) == 2)
        order = np.argsort(~fin[c, sel], axis=1, kind="stable")[:, :2]
        two[c, sel] = np.take_along_axis(blobs[c, sel], order[..., None], axis=1)
    has = np.all(np.isfinite(two), axis=(2, 3))
    xn = np.stack([cam.undistort_points(two[c].reshape(-1, 2)).reshape(F, 2, 2) for c, cam in enumerate(cameras)])
    out = np.full_like(two, np.nan)
    out[0][has[0]] = two[0][has[0]]
    W = has.astype(np.int64) @ has.T.astype(np.int64)
    np.fill_diagonal(W, 0)
    for p, c in spanning_tree(W, [cam.name for cam in cameras]):
        both = np.flatnonzero(np.all(np.isfinite(out[p]), axis=(1, 2)) & has[c])
        if len(both) < 8:
            continue
        xp = cameras[p].undistort_points(out[p, both].reshape(-1, 2)).reshape(-1, 2, 2)
        xc = xn[c, both]
        a = np.concatenate([xp[:, 0], xp[:, 1], xp[:, 0], xp[:, 1]])
        b = np.concatenate([xc[:, 0], xc[:, 1], xc[:, 1], xc[:, 0]])
        f = 0.5 * (cameras[p].K[0, 0] + cameras[c].K[0, 0])
        rel = relative_pose(a, b, threshold=threshold_px / f)
        tx = np.array([[0, -rel.t[2], rel.t[1]], [rel.t[2], 0, -rel.t[0]], [-rel.t[1], rel.t[0], 0]])
        err = _sampson(tx @ rel.R, a, b).reshape(4, -1)
        straight, swapped = err[0] + err[1], err[2] + err[3]
        tol = (threshold_px / f) ** 2
        keep_s = (straight < 2 * tol) & (swapped > 16 * straight) & (swapped > 2 * tol)
        keep_w = (swapped < 2 * tol) & (straight > 16 * swapped) & (straight > 2 * tol)
        out[c, both[keep_s]] = two[c, both[keep_s]]
        out[c, both[keep_w]] = two[c, both[keep_w]][:, ::-1]
    kept = np.all(np.isfinite(out), axis=(2, 3)).sum(axis=1)
    log.info("label_two_marker_wand: frames kept per camera %s of %d", kept.tolist(), F)
    return out


def _present(x: np.ndarray) -> np.ndarray:
    """(..., M, 2) -> (...,) bool: any marker observed."""
    return np.any(np.isfinite(x[..., 0]), axis=-1)


def _frame_residuals(xn: np.ndarray, cameras: Sequence[CameraModel]) -> np.ndarray:
    """(C, F, M, 2) normalised obs -> (C, F) each camera's worst marker residual (px) against the points
    triangulated from every camera given, NaN where the camera is out or a point is not solvable."""
    C, F, M, _ = xn.shape
    tri = triangulate(xn.reshape(C, F * M, 2), cameras, normalized=True, min_angle_deg=0.0)
    res = tri.residuals.reshape(C, F, M)
    X = tri.points.reshape(F, M, 3)
    for c, cam in enumerate(cameras):
        behind = np.any(cam.to_camera(X)[..., 2] <= 0, axis=1)   # a DLT point behind a camera fits nothing
        res[c, behind & _present(xn[c])] = np.inf
    fin = np.isfinite(res) | np.isinf(res)
    worst = np.where(fin, res, -1.0).max(axis=2)
    return np.where(worst >= 0, worst, np.nan)


def reject_inconsistent(labelled: np.ndarray, cameras: Sequence[CameraModel], wand: Wand, floor_px: float = 2.0,
                        k_median: float = 10.0, length_tol_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(C, F, M, 2) labelled pixels + posed cameras -> (labelled with the rejects NaN, (C, F) bool rejected).

    One image cannot rule out an impostor triple (a wand marker lined up with two reflections while the
    other wand markers went undetected); the other cameras can. A frame whose worst residual after
    triangulating from all its cameras exceeds max(floor_px, k_median x the median camera-frame's) loses the
    camera whose removal leaves the rest most consistent, until it fits or fewer than two cameras remain.
    A frame whose triangulated wand distances miss the wand's by more than length_tol_m (default
    the median absolute deviation's tenfold, at least 1 mm) is dropped from every camera.
    """
    lab = np.array(labelled, float)
    C, F, M, _ = lab.shape
    xn = normalized_observations(lab.reshape(C, F * M, 2), cameras).reshape(C, F, M, 2)
    seen0 = _present(xn)
    for _ in range(C):
        res = _frame_residuals(xn, cameras)
        worst = np.fmax.reduce(np.where(np.isnan(res), -1.0, res), axis=0)          # (F,)
        ok = worst >= 0
        if not ok.any():
            break
        typical = res[np.isfinite(res)]         # over camera-frames: one camera posed wrong does not lift it
        thr = max(floor_px, k_median * float(np.median(typical))) if typical.size else floor_px
        bad = np.flatnonzero(ok & (worst > thr))
        if not len(bad):
            break
        # for each bad frame: the rest's worst residual without each of its cameras in turn
        without = np.full((C, len(bad)), np.inf)
        sub = xn[:, bad]
        for c in range(C):
            if not _present(sub[c]).any():
                continue
            trial = sub.copy()
            trial[c] = np.nan
            r = _frame_residuals(trial, cameras)
            w = np.fmax.reduce(np.where(np.isnan(r), -1.0, r), axis=0)
            two = _present(trial).sum(axis=0) >= 2
            without[c] = np.where(_present(sub[c]) & two, np.where(w >= 0, w, np.inf), np.inf)
        seen = _present(sub)
        culprit = np.argmin(np.where(seen, without, np.inf), axis=0)
        lone = ~np.isfinite(without[culprit, np.arange(len(bad))])     # two cameras that disagree: drop both
        xn[culprit, bad] = np.nan
        xn[:, bad[lone]] = np.nan
    pairs, dists = wand.pairs()
    tri = triangulate(xn.reshape(C, F * M, 2), cameras, normalized=True, min_angle_deg=0.0)
    X = tri.points.reshape(F, M, 3)
    dev = np.abs(np.linalg.norm(X[:, pairs[:, 0]] - X[:, pairs[:, 1]], axis=2) - dists).max(axis=1)    # (F,)
    fin = np.isfinite(dev)
    if fin.any():
        tol = length_tol_m if length_tol_m is not None else \
            max(1e-3, 10 * 1.4826 * float(np.median(np.abs(dev[fin] - np.median(dev[fin])))) + float(np.median(dev[fin])))
        xn[:, fin & (dev > tol)] = np.nan
    rejected = seen0 & ~_present(xn)
    lab[rejected] = np.nan
    if rejected.any():
        log.info("wand: %d camera-frames inconsistent with the other cameras or the wand length set aside "
                 "(per camera %s)", int(rejected.sum()), rejected.sum(axis=1).tolist())
    return lab, rejected


def pairwise_epipolar_px(labelled: np.ndarray, cameras: Sequence[CameraModel]) -> np.ndarray:
    """(C, F, M, 2) labelled pixels + posed cameras -> (C, C) median Sampson distance (px) of the wand's
    shared observations to the epipolar geometry the two poses imply (NaN: fewer than 8 shared)."""
    C, F, M, _ = labelled.shape
    xn = normalized_observations(labelled.reshape(C, F * M, 2), cameras)
    fin = np.all(np.isfinite(xn), axis=2)
    out = np.full((C, C), np.nan)
    for a in range(C):
        for b in range(a + 1, C):
            m = fin[a] & fin[b]
            if m.sum() < 8:
                continue
            R = cameras[b].R @ cameras[a].R.T
            t = cameras[b].t - R @ cameras[a].t
            tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
            f = 0.5 * (cameras[a].K[0, 0] + cameras[b].K[0, 0])
            out[a, b] = out[b, a] = f * float(np.sqrt(np.median(_sampson(tx @ R, xn[a, m], xn[b, m]))))
    return out


def _misposed(labelled: np.ndarray, cameras: Sequence[CameraModel], gate_px: float) -> np.ndarray:
    """-> (C,) bool: cameras whose poses disagree with most others' (each edge checked against every
    other camera): median pairwise epipolar error above gate_px and five times the median pair's."""
    E = pairwise_epipolar_px(labelled, cameras)
    if not np.isfinite(E).any():
        return np.zeros(len(cameras), bool)
    with np.errstate(all="ignore"):
        per = np.nanmedian(np.where(np.isfinite(E), E, np.nan), axis=1)
    return np.isfinite(per) & (per > max(gate_px, 5 * float(np.nanmedian(E))))


def _restart_avoiding(W: np.ndarray, edges, suspect: np.ndarray, avoid, cameras) -> list[tuple[int, int]]:
    """Cameras that disagree with the rest were posed wrong along their tree edges -> the edges into the
    wrong subtrees' roots, to build the next tree without ([] if no spanning tree would be left)."""
    roots = [(p, c) for p, c in edges if suspect[c] and not suspect[p]] or [(p, c) for p, c in edges if suspect[c]]
    try:
        spanning_tree(without_edges(W, [*avoid, *roots]))
    except CalibrationError:
        log.warning("wand: cameras %s disagree with the others, but no other spanning tree avoids %s",
                    [cameras[c].name for c in np.flatnonzero(suspect)], roots)
        return []
    log.warning("wand: cameras %s disagree with the others after the start from tree %s; restarting without %s",
                [cameras[c].name for c in np.flatnonzero(suspect)], [(cameras[p].name, cameras[c].name) for p, c in edges],
                [(cameras[p].name, cameras[c].name) for p, c in roots])
    return roots


@dataclass
class WandCalibration:
    """cameras in camera 0's frame (metres); stats; edges of the spanning tree; the bundle result;
    rejected (C, F) camera-frames set aside as inconsistent with the other cameras (reject_inconsistent);
    observed (C, F, M, 2) the labelled pixels it was solved from."""

    cameras: list[CameraModel]
    stats: WandStats
    edges: list[tuple[int, int]]
    bundle: BundleResult = field(repr=False)
    rejected: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), bool), repr=False)
    observed: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0, 2)), repr=False)

    def to_calibration(self) -> Calibration:
        """A Calibration, method "wand": the cameras, their residuals and coverage, the wand's figures."""
        residuals = {}
        for c, cam in enumerate(self.cameras):
            r = self.bundle.residuals[c]
            r = r[np.isfinite(r)]
            seen = self.observed[c].reshape(-1, 2) if len(self.observed) else np.zeros((0, 2))
            residuals[cam.name] = CameraResiduals(
                rms_px=float(self.stats.per_camera_rms_px[c]), max_px=float(r.max()) if r.size else math.nan,
                samples=int(r.size), views=int(self.stats.samples_per_camera[c]),
                coverage=coverage_fraction(seen[np.isfinite(seen).all(axis=1)], cam.size))
        return Calibration({c.name: c for c in self.cameras}, residuals, self.stats, method="wand")


def wand_stats(labelled: np.ndarray, cameras: Sequence[CameraModel], wand: Wand) -> WandStats:
    """(C, F, M, 2) labelled pixels + final cameras -> WandStats (independent DLT triangulation)."""
    C, F, M, _ = labelled.shape
    tri = triangulate(labelled.reshape(C, F * M, 2), cameras)
    X = tri.points.reshape(F, M, 3)
    L = np.linalg.norm(X[:, -1] - X[:, 0], axis=1)
    L = L[np.isfinite(L)]
    res = tri.residuals
    per_cam = np.array([np.sqrt(np.nanmean(res[c] ** 2)) if np.isfinite(res[c]).any() else np.nan for c in range(C)])
    r = res[np.isfinite(res)]
    full = np.all(np.isfinite(labelled), axis=(2, 3))
    return WandStats(float(np.mean(L)) if len(L) else math.nan, float(np.std(L, ddof=1)) if len(L) > 1 else math.nan,
                     int(len(L)), wand.length, float(np.sqrt(np.mean(r * r))) if r.size else math.nan, per_cam,
                     full.sum(axis=1), L)


def calibrate_wand(labelled: np.ndarray, cameras: Sequence[CameraModel], wand: Wand,
                   refine_intrinsics: bool = False, f_scale_px: float = 1.0, min_samples: int = 20,
                   max_nfev: int = 100, start_gate_px: float = 3.0, start_length_tol: float = 0.05,
                   gate_px: float = 1.0, max_reject_fraction: float = 0.2, max_restarts: int = 2,
                   progress: Progress | None = None) -> WandCalibration:
    """(C, F, M, 2) labelled wand pixels (label_wand_blobs) + cameras with intrinsics -> WandCalibration.

    No initial extrinsics are needed: essential matrices over the spanning tree give them. Camera-frames
    that disagree with the other cameras (reject_inconsistent) are set aside before the bundle adjustment
    (residual gate start_gate_px, wand distances within start_length_tol of the wand's length) and again
    after it (gate_px), with a second adjustment; stats are over what is kept. A camera whose start pose
    disagrees with most other cameras' (pairwise epipolar error above start_gate_px), or that loses more
    than max_reject_fraction of its frames so, or whose RMS after adjustment stays above gate_px and five
    times the median camera's, was posed wrong from its tree edge: the start is rebuilt from a spanning
    tree without that edge (at most max_restarts times). progress(what, done, total), if given, follows
    the start's edges and the bundle adjustments' evaluations.
    """
    labelled = np.asarray(labelled, float)
    C = len(cameras)
    if C < 2:
        raise CalibrationError(f"calibrate_wand: {C} camera given; a wand calibration needs at least 2 cameras "
                               "that see the wand together")
    if labelled.ndim != 4 or labelled.shape[0] != C or labelled.shape[2] != wand.n_markers or labelled.shape[3] != 2:
        raise CalibrationError(f"calibrate_wand: labelled observations must be (C={C}, F, M={wand.n_markers}, 2), "
                               f"got {labelled.shape}")
    samples = np.all(np.isfinite(labelled), axis=(2, 3)).sum(axis=1)
    few = [f"{cameras[c].name} ({samples[c]})" for c in range(C) if samples[c] < min_samples]
    if few:
        raise CalibrationError(f"calibrate_wand: cameras with fewer than {min_samples} wand frames: {', '.join(few)}; "
                               f"wave the wand longer in their view")
    F, M = labelled.shape[1:3]
    pairs, dists = wand.pairs()

    def adjust(lab, start_cams):
        start = triangulate(lab.reshape(C, F * M, 2), start_cams, min_angle_deg=0.0)
        ba = bundle_adjust(start_cams, lab, start.points.reshape(F, M, 3), fixed_cameras=(0,),
                           refine_intrinsics=refine_intrinsics, pairs=pairs, distances=dists, f_scale_px=f_scale_px,
                           max_nfev=max_nfev, progress=progress)
        log.info("wand: start rms %.3f px -> %.4f px after bundle adjustment", start.rms(), ba.rms)
        return ba

    W = covisibility(labelled)
    avoid: list[tuple[int, int]] = []
    for attempt in range(max_restarts + 1):
        posed, edges = initial_poses(labelled, cameras, wand, avoid=avoid, progress=progress)
        # the start poses are good to a few px: set aside gross misfits (impostor triples) before BA, then
        # the finer ones the refined cameras reveal, and adjust again without them
        suspect = _misposed(labelled, posed, start_gate_px)
        last = attempt == max_restarts
        if suspect.any() and not last and (more := _restart_avoiding(W, edges, suspect, avoid, cameras)):
            avoid += more
            continue
        clean, rejected = reject_inconsistent(labelled, posed, wand, floor_px=start_gate_px,
                                              length_tol_m=start_length_tol * wand.length)
        suspect = rejected.sum(axis=1) > max_reject_fraction * samples
        if suspect.any() and not last and (more := _restart_avoiding(W, edges, suspect, avoid, cameras)):
            avoid += more
            continue
        ba = adjust(clean, posed)
        clean2, rejected2 = reject_inconsistent(clean, ba.cameras, wand, floor_px=gate_px)
        if rejected2.any():
            clean, rejected = clean2, rejected | rejected2
            ba = adjust(clean, ba.cameras)
        rms = ba.per_camera_rms
        suspect = np.isfinite(rms) & (rms > max(gate_px, 5 * float(np.nanmedian(rms))))
        if not suspect.any() or last or not (more := _restart_avoiding(W, edges, suspect, avoid, cameras)):
            break
        avoid += more
    few = [f"{cameras[c].name} ({n})" for c, n in enumerate(np.all(np.isfinite(clean), axis=(2, 3)).sum(axis=1))
           if n < min_samples]
    if few:
        raise CalibrationError(f"calibrate_wand: after setting aside frames that disagree with the other cameras, "
                               f"cameras with fewer than {min_samples} wand frames: {', '.join(few)}; check the "
                               f"labelling (reflections lined up with the wand?) or wave the wand longer")
    stats = wand_stats(clean, ba.cameras, wand)
    return WandCalibration(ba.cameras, stats, edges, ba, rejected, labelled)
