"""Gap filling and smoothing of labelled trajectories (Markers3D in, Markers3D out).

A gap is a run of missing frames with a measured sample on both sides. A marker of a rigid
cluster (the marker set's) is rebuilt from three or more of its cluster mates seen throughout
the gap: the mates' motion from each end of the gap (Kabsch) carries the marker's position at
that end, and the two are blended across the gap. Other gaps up to ``max_spline`` frames get a
cubic spline through the samples around them: of the marker's offset from a segment mate (or
else a marker of a joined segment) seen throughout (the offset only turns with the segment,
while the body's own speed-ups cancel), or of its position when none was seen. Every filled sample is flagged (``filled``),
carries no cameras and no residual. Longer gaps stay NaN.

``smooth`` is a zero-phase Butterworth low-pass (``scipy.signal.filtfilt``) over each run of
samples, with a user-set cut-off.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.signal import butter, filtfilt

from host_sdk.markers import Markers3D

from .errors import ReconError
from .labels import kabsch
from .markerset import MarkerSet

__all__ = ["fill_gaps", "gaps", "smooth", "check_cutoff", "GapReport"]


@dataclasses.dataclass
class GapReport:
    """gaps_filled, samples_filled; rigid: gaps filled from cluster mates; spline: by spline;
    left: gaps left open (too long, or no mates)."""

    gaps_filled: int = 0
    samples_filled: int = 0
    rigid: int = 0
    spline: int = 0
    left: int = 0


def gaps(valid: np.ndarray) -> list[tuple[int, int]]:
    """(F,) bool -> [(start, stop)] runs of False with a True on both sides."""
    v = np.asarray(valid, bool)
    d = np.diff(np.r_[1, v.astype(np.int8), 1])
    starts, stops = np.flatnonzero(d == -1), np.flatnonzero(d == 1)
    return [(int(a), int(b)) for a, b in zip(starts, stops) if a > 0 and b < len(v)]


def _rigid_fill(xyz: np.ndarray, valid: np.ndarray, m: int, mates: np.ndarray, a: int, b: int) -> np.ndarray | None:
    """Frames a..b-1 of marker m from the mates seen at a-1, b and throughout -> (b - a, 3) or None."""
    ok = valid[a - 1, mates] & valid[b, mates] & valid[a:b, mates].all(axis=0)
    use = mates[ok]
    if len(use) < 3:
        return None
    out = np.empty((b - a, 3))
    P0, P1 = xyz[a - 1, use], xyz[b, use]
    for k, f in enumerate(range(a, b)):
        R0, t0 = kabsch(P0, xyz[f, use])
        R1, t1 = kabsch(P1, xyz[f, use])
        w = (f - a + 1) / (b - a + 1)
        out[k] = (1 - w) * (R0 @ xyz[a - 1, m] + t0) + w * (R1 @ xyz[b, m] + t1)
    return out


def _steady_mate(valid: np.ndarray, mates, knots: np.ndarray, a: int, b: int) -> int | None:
    """A mate column seen at every knot and throughout a..b-1, or None."""
    for k in mates:
        if valid[knots, k].all() and valid[a:b, k].all():
            return int(k)
    return None


def fill_gaps(markers: Markers3D, markerset: MarkerSet | None = None, max_spline: int = 10,
              max_rigid: int = 240, context: int = 8) -> tuple[Markers3D, GapReport]:
    """Markers3D -> (a copy with gaps filled and flagged, GapReport).

    Rigid fill (markers of the set's clusters, labels matched by name) for gaps up to max_rigid
    frames, spline for gaps up to max_spline frames, using context samples each side.
    """
    if max_spline < 0 or max_rigid < 0:
        raise ReconError(f"fill_gaps: max_spline and max_rigid must be >= 0 frames, got {max_spline}, {max_rigid}")
    xyz = markers.xyz.copy()
    filled = markers.filled.copy()
    cams = markers.cameras.copy()
    res = markers.residual.copy()
    valid = markers.visible()
    rep = GapReport()
    col = {lab: k for k, lab in enumerate(markers.labels)}
    cluster_cols: dict[int, np.ndarray] = {}
    mate_cols: dict[int, list[int]] = {}
    if markerset is not None:
        seg = markerset.segment_of
        for i, lab in enumerate(markerset.labels):
            if lab in col:
                # segment mates first, then the markers of the segments joined to it
                near = [s for s in range(len(markerset.segments))
                        if markerset.parent[s] == seg[i] or markerset.parent[seg[i]] == s]
                order = list(markerset.mates(i)) + [j for s in near for j in np.flatnonzero(seg == s)]
                mate_cols[col[lab]] = [col[markerset.labels[j]] for j in order if markerset.labels[j] in col]
        for _, idx in markerset.clusters:
            cc = np.array([col[markerset.labels[i]] for i in idx if markerset.labels[i] in col])
            for k in cc:
                cluster_cols.setdefault(int(k), cc[cc != k])
    F = markers.n_frames
    t = np.arange(F, dtype=float)
    for m in range(markers.n_markers):
        for a, b in gaps(valid[:, m]):
            n = b - a
            fill = None
            if m in cluster_cols and n <= max_rigid:
                fill = _rigid_fill(markers.xyz, valid, m, cluster_cols[m], a, b)
                rep.rigid += fill is not None
            if fill is None and n <= max_spline:
                lo = np.flatnonzero(valid[max(0, a - context):a, m]) + max(0, a - context)
                hi = np.flatnonzero(valid[b:b + context, m]) + b
                knots = np.r_[lo, hi]
                if len(knots) >= 2:
                    # Spline the offset from a mate seen throughout (it only turns with the segment),
                    # else the position itself.
                    ref = _steady_mate(valid, mate_cols.get(m, ()), knots, a, b)
                    base = markers.xyz[:, ref] if ref is not None else np.zeros_like(markers.xyz[:, m])
                    fill = CubicSpline(t[knots], markers.xyz[knots, m] - base[knots], bc_type="natural")(t[a:b]) \
                        + base[a:b]
                    rep.spline += 1
            if fill is None:
                rep.left += 1
                continue
            xyz[a:b, m] = fill
            filled[a:b, m] = True
            cams[a:b, m] = 0
            res[a:b, m] = np.nan
            rep.gaps_filled += 1
            rep.samples_filled += n
    out = Markers3D(list(markers.labels), xyz, markers.rate_hz, markers.first_frame, res, cams, filled,
                    None if markers.t_s is None else markers.t_s.copy(), dict(markers.meta))
    return out, rep


def check_cutoff(cutoff_hz: float, rate_hz: float) -> None:
    """ReconError unless 0 < cutoff_hz < rate_hz / 2 (checked before a take is processed, too)."""
    nyq = 0.5 * rate_hz
    if not (np.isfinite(cutoff_hz) and 0 < cutoff_hz < nyq):
        raise ReconError(f"smoothing cut-off {cutoff_hz} Hz must be above 0 and below half the frame rate "
                         f"({nyq:g} Hz)")


def smooth(markers: Markers3D, cutoff_hz: float, order: int = 2) -> Markers3D:
    """Zero-phase low-pass at cutoff_hz (Butterworth of order, forward and back) over each run of samples."""
    check_cutoff(cutoff_hz, markers.rate_hz)
    nyq = 0.5 * markers.rate_hz
    b, a = butter(order, cutoff_hz / nyq)
    pad = 3 * max(len(a), len(b))
    xyz = markers.xyz.copy()
    valid = markers.visible()
    for m in range(markers.n_markers):
        v = np.r_[False, valid[:, m], False].astype(np.int8)
        d = np.diff(v)
        for s, e in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
            if e - s > pad:
                xyz[s:e, m] = filtfilt(b, a, xyz[s:e, m], axis=0)
    return dataclasses.replace(markers, xyz=xyz)
