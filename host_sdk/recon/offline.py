"""A recorded take to labelled 3D trajectories: the Reconstructor over every frameset, then gaps and smoothing.

    markers, summary = process_take(Take.open("walk.take"), load_calibration("world.toml"), "plug-in-gait-39")
    save_markers_npz(markers, "walk.npz")

The columns are the marker set's labels, then every unlabelled track of at least
``min_unlabelled`` samples as ``*<track id>`` (nothing reconstructed is dropped).
"""

from __future__ import annotations

import io
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from host_sdk.geometry.calibration import Calibration
from host_sdk.io.atomic import atomic_write_bytes
from host_sdk.io.inputs import check_input
from host_sdk.markers import Markers3D

from .errors import ReconError
from .gapfill import GapReport, check_cutoff, fill_gaps, smooth
from .correspondence import CorrespondParams
from .markerset import MarkerSet
from .reconstruct import FrameResult, Reconstructor, check_cameras

__all__ = ["ProcessSummary", "assemble", "process_framesets", "process_take", "save_markers_npz",
           "load_markers_npz", "NPZ_VERSION"]

log = logging.getLogger(__name__)

NPZ_VERSION = 1


@dataclass
class ProcessSummary:
    """frames, markers (labelled columns), labelled_fraction of reconstructed samples, gaps_filled,
    samples_filled, mean_residual_mm, ghosts (two-view hypotheses rejected), unlabelled_tracks."""

    frames: int = 0
    markers: int = 0
    labelled_fraction: float = 0.0
    gaps_filled: int = 0
    samples_filled: int = 0
    mean_residual_mm: float = float("nan")
    ghosts: int = 0
    unlabelled_tracks: int = 0
    points: int = 0
    gaps_left: int = 0
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("frames", "markers", "labelled_fraction", "gaps_filled", "samples_filled",
                                           "mean_residual_mm", "ghosts", "unlabelled_tracks", "points", "gaps_left")}
        d.update(self.extra)
        return d


def process_framesets(framesets: Iterable, recon: Reconstructor,
                      progress: Callable[[int], None] | None = None) -> list[FrameResult]:
    """FrameSets in strobe order -> one FrameResult each."""
    out = []
    for fs in framesets:
        if not fs.detections:
            continue  # detection did not run on this strobe (recorded without --detect, or every camera missing)
        out.append(recon.step(fs))
        if progress is not None:
            progress(1)
    return out


def assemble(results: list[FrameResult], labels: list[str], rate_hz: float, min_unlabelled: int = 10) -> Markers3D:
    """FrameResults -> Markers3D: rows from the first to the last strobe, labelled columns then
    unlabelled tracks with at least min_unlabelled samples."""
    if not results:
        raise ReconError("the take has no framesets with detections: nothing to reconstruct")
    seqs = np.array([r.seq for r in results])
    first = int(seqs.min())
    F = int(seqs.max()) - first + 1
    M = len(labels)
    counts: dict[int, int] = {}
    for r in results:
        for tid in r.track[r.label < 0].tolist():
            counts[tid] = counts.get(tid, 0) + 1
    extra = sorted(t for t, n in counts.items() if n >= min_unlabelled)
    col_of = {t: M + k for k, t in enumerate(extra)}
    W = M + len(extra)
    xyz = np.full((F, W, 3), np.nan)
    res = np.full((F, W), np.nan)
    cams = np.zeros((F, W), np.uint64)
    t_s = np.full(F, np.nan)
    for r in results:
        row = r.seq - first
        cols = np.where(r.label >= 0, r.label, [col_of.get(int(t), -1) for t in r.track]).astype(np.int64) \
            if len(r.label) else np.zeros(0, np.int64)
        k = cols >= 0
        xyz[row, cols[k]] = r.points[k]
        res[row, cols[k]] = r.residual_m[k]
        cams[row, cols[k]] = r.cameras[k]
        if r.t_s is not None:
            t_s[row] = r.t_s
    names = list(labels) + [f"*{t}" for t in extra]
    return Markers3D(names, xyz, rate_hz, first, res, cams, t_s=t_s if np.isfinite(t_s).any() else None)


def process_take(take, calibration: Calibration, markerset: MarkerSet | str | None = "plug-in-gait-39", *,
                 rate_hz: float | None = None, max_spline: int = 10, cutoff_hz: float | None = None,
                 correspond_params: CorrespondParams = CorrespondParams(),
                 progress: Callable[[int], None] | None = None,
                 on_frame: Callable[[FrameResult], None] | None = None) -> tuple[Markers3D, ProcessSummary]:
    """A Take (host_sdk.io.take) + its calibration -> (labelled Markers3D, ProcessSummary).

    on_frame, if given, sees every frameset's FrameResult (all its points, the unlabelled ones
    and those of tracks too short to become columns).

    ReconError when the calibration's cameras are not the take's, when the take holds no
    detections, or when the marker set names no marker the take shows.
    """
    check_cameras(list(take.cameras), list(calibration.cameras), f"take {take.path}")
    rate = rate_hz or _take_rate(take)
    if cutoff_hz is not None:
        check_cutoff(cutoff_hz, rate)  # before the work, not after it
    recon = Reconstructor(calibration, markerset, rate_hz=rate, correspond_params=correspond_params)
    results = process_framesets(take.framesets(images=False), recon, progress)
    if on_frame is not None:
        for r in results:
            on_frame(r)
    if not results:
        raise ReconError(f"take {take.path} has no 2D detections: record it with --detect "
                         "(mocap-rig record --detect), then process it")
    labels = recon.labels
    markers = assemble(results, labels, rate)
    n_points = int(sum(len(r.points) for r in results))
    n_labelled = int(sum(int((r.label >= 0).sum()) for r in results))
    if labels and n_points and n_labelled == 0:
        raise ReconError(f"marker set {recon.markerset.name}: none of its {len(labels)} markers "
                         f"({', '.join(labels[:6])}{' ...' if len(labels) > 6 else ''}) was found among the take's "
                         f"{n_points} reconstructed points; give the marker set the subject wears (--markerset)")
    markers, rep = fill_gaps(markers, recon.markerset, max_spline=max_spline)
    if cutoff_hz is not None:
        markers = smooth(markers, cutoff_hz)
    measured = markers.residual[np.isfinite(markers.residual)]
    summary = ProcessSummary(frames=markers.n_frames, markers=len(labels),
                             labelled_fraction=n_labelled / n_points if n_points else 0.0,
                             gaps_filled=rep.gaps_filled, samples_filled=rep.samples_filled,
                             mean_residual_mm=float(1e3 * measured.mean()) if measured.size else float("nan"),
                             ghosts=recon.ghosts, unlabelled_tracks=markers.n_markers - len(labels),
                             points=n_points, gaps_left=rep.left)
    markers.meta.update(markerset=recon.markerset.name if recon.markerset else None, take=str(take.path))
    return markers, summary


def _take_rate(take) -> float:
    """The strobe rate from the take's strobes (seq, t_board_us), else its rig's rate_hz."""
    st = np.asarray(getattr(take, "strobes", np.empty((0, 2))), float).reshape(-1, 2)
    if len(st) > 1:
        dseq, dt = np.diff(st[:, 0]), np.diff(st[:, 1]) * 1e-6
        ok = (dseq > 0) & (dt > 0)
        if ok.any():
            return float(np.median(dseq[ok] / dt[ok]))
    rate = (take.rig or {}).get("rate_hz")
    if rate:
        return float(rate)
    raise ReconError(f"take {take.path}: cannot tell its frame rate (no strobes, no rig rate); pass --rate")


def save_markers_npz(markers: Markers3D, path: str | os.PathLike) -> Path:
    """Markers3D -> a NumPy .npz (until C3D export lands): version, labels (M,) str, xyz (F, M, 3) m,
    rate_hz, first_frame, residual (F, M) m, cameras (F, M) uint64, filled (F, M) bool, t_s (F,) s
    (NaN when unknown). Written atomically (host_sdk.io.atomic), so a crash leaves no half file."""
    buf = io.BytesIO()
    np.savez_compressed(buf, version=NPZ_VERSION, labels=np.array(markers.labels), xyz=markers.xyz,
                        rate_hz=markers.rate_hz, first_frame=markers.first_frame, residual=markers.residual,
                        cameras=markers.cameras, filled=markers.filled,
                        t_s=markers.t_s if markers.t_s is not None else np.full(markers.n_frames, np.nan))
    return atomic_write_bytes(path, buf.getvalue())


def load_markers_npz(path: str | os.PathLike) -> Markers3D:
    """A file save_markers_npz wrote -> Markers3D."""
    check_input(path, "markers .npz", ReconError)
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ReconError(f"{path}: not a markers .npz this mocap-rig wrote ({exc})") from None
    with z:
        if int(z["version"]) != NPZ_VERSION:
            raise ReconError(f"{path}: markers file version {int(z['version'])}, this mocap-rig reads {NPZ_VERSION}")
        t = z["t_s"]
        return Markers3D([str(s) for s in z["labels"]], z["xyz"], float(z["rate_hz"]), int(z["first_frame"]),
                         z["residual"], z["cameras"], z["filled"], None if not np.isfinite(t).any() else t)
