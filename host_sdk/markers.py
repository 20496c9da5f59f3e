"""``Markers3D``: labelled 3D marker trajectories, the type reconstruction hands on.

Reconstruction (``host_sdk.recon``) produces it, the marker files (C3D, TRC, CSV in
``host_sdk.io``) read and write it, skeleton solving (``host_sdk.animation``) and the live
stream (``host_sdk.stream``) consume it. Plain arrays, SI units, NaN for a missing sample, no
host state, so that it stays serialisable.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from firmware_proto.errors import MocapRigError

__all__ = ["Markers3D", "MarkersError"]


class MarkersError(MocapRigError, ValueError):
    """A Markers3D whose arrays do not agree; the message names the array and the shapes."""


@dataclass
class Markers3D:
    """Labelled marker trajectories over F frames and M markers.

    :labels: M names, unique (an unlabelled trajectory is named ``*N``).
    :xyz: (F, M, 3) float64 metres in the world frame, NaN where the marker was not seen.
    :rate_hz: frame rate.
    :first_frame: frame number of row 0 (the strobe number for a take), so that row i is frame
        ``first_frame + i``.
    :residual: (F, M) float64 metres, the reconstruction residual of each sample (NaN where
        missing or not measured). Default all NaN.
    :cameras: (F, M) uint64 bit mask of the cameras that contributed (bit c for camera c of the
        calibration); 0 where missing or filled. Default 0.
    :filled: (F, M) bool, True where a gap filler made the sample rather than a measurement.
    :t_s: (F,) float64 seconds, each frame's mid-exposure time on the host clock, or None.
    """

    labels: list[str]
    xyz: np.ndarray
    rate_hz: float
    first_frame: int = 0
    residual: np.ndarray | None = None
    cameras: np.ndarray | None = None
    filled: np.ndarray | None = None
    t_s: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.labels = [str(s) for s in self.labels]
        self.xyz = np.asarray(self.xyz, dtype=np.float64)
        if self.xyz.ndim != 3 or self.xyz.shape[2] != 3:
            raise MarkersError(f"Markers3D: xyz must be (F, M, 3), got shape {self.xyz.shape}")
        F, M = self.xyz.shape[:2]
        if len(self.labels) != M:
            raise MarkersError(f"Markers3D: {len(self.labels)} labels for {M} markers in xyz")
        if len(set(self.labels)) != M:
            dup = sorted({s for s in self.labels if self.labels.count(s) > 1})
            raise MarkersError(f"Markers3D: labels must be unique; repeated: {', '.join(dup)}")
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise MarkersError(f"Markers3D: rate_hz must be positive and finite, got {self.rate_hz}")
        self.rate_hz = float(self.rate_hz)
        self.first_frame = int(self.first_frame)
        self.residual = self._plane("residual", self.residual, np.float64, np.nan)
        self.cameras = self._plane("cameras", self.cameras, np.uint64, 0)
        self.filled = self._plane("filled", self.filled, bool, False)
        if self.t_s is not None:
            self.t_s = np.asarray(self.t_s, dtype=np.float64)
            if self.t_s.shape != (F,):
                raise MarkersError(f"Markers3D: t_s must be ({F},), got shape {self.t_s.shape}")

    def _plane(self, name: str, value, dtype, fill) -> np.ndarray:
        shape = self.xyz.shape[:2]
        if value is None:
            return np.full(shape, fill, dtype=dtype)
        arr = np.asarray(value).astype(dtype, copy=False)
        if arr.shape != shape:
            raise MarkersError(f"Markers3D: {name} must be {shape} like xyz's first two axes, got {arr.shape}")
        return arr

    @property
    def n_frames(self) -> int:
        return int(self.xyz.shape[0])

    @property
    def n_markers(self) -> int:
        return int(self.xyz.shape[1])

    def index(self, label: str) -> int:
        """Column of a label; MarkersError naming the labels there are when it is absent."""
        try:
            return self.labels.index(label)
        except ValueError:
            raise MarkersError(f"no marker {label!r}; the markers are {', '.join(self.labels)}") from None

    def select(self, labels: Sequence[str]) -> "Markers3D":
        """The same frames with only the named markers, in that order."""
        cols = [self.index(s) for s in labels]
        return Markers3D(list(labels), self.xyz[:, cols], self.rate_hz, self.first_frame,
                         self.residual[:, cols], self.cameras[:, cols], self.filled[:, cols],
                         None if self.t_s is None else self.t_s.copy(), dict(self.meta))

    def frames(self, start: int, stop: int) -> "Markers3D":
        """Rows start..stop-1 (row indices, not frame numbers)."""
        sl = slice(start, stop)
        return Markers3D(list(self.labels), self.xyz[sl], self.rate_hz, self.first_frame + start,
                         self.residual[sl], self.cameras[sl], self.filled[sl],
                         None if self.t_s is None else self.t_s[sl], dict(self.meta))

    def visible(self) -> np.ndarray:
        """(F, M) bool: the sample holds a position (measured or filled)."""
        return np.all(np.isfinite(self.xyz), axis=2)
