"""2D marker tracks of one camera: prediction, gated assignment, birth, occlusion and death.

Each frame (``Tracker2D.step(xy)``):

1. every track is predicted one frame ahead (kalman2d's model and algebra);
2. detections are assigned to tracks by ``scipy.optimize.linear_sum_assignment`` on the
   Mahalanobis distances ``|z - ẑ|² / S``; a pair is allowed only inside the seed's search
   range (``search_px`` around the prediction) and the Mahalanobis gate (``gate_sigma``).
   A track and a detection that are each other's only candidate are paired directly (that
   pair is in every optimal assignment); the assignment runs on the competing rest alone;
3. assigned tracks are updated; a track with nothing in its search range keeps its prediction
   as its value (the seed's occlusion rule) and counts a miss; after ``max_missed`` misses in a
   row it dies; detections no track took start new tracks; a coasting track within
   ``merge_px`` of an observed one is the same marker twice and ends.

Ids are never reused within a tracker. ``predicted()`` gives the window detector its search
centres for the next frame.

Cost: the filter, gates and bookkeeping are two compiled passes (host_sdk.track.kernels), ~12 µs
a frame for 40 tracks (benchmarks/bench_tracking.py); the first Tracker2D of a process loads
them from numba's cache (or compiles them, a few seconds, once).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from .kalman2d import KalmanModel, TrackError
from .kernels import cost_kernel, finish_kernel, gate_kernel, warm_up

__all__ = ["TrackParams", "TrackFrame", "Tracker2D"]

log = logging.getLogger(__name__)

_FORBIDDEN = 1e9  # cost of a pair outside the gates: larger than any sum of allowed costs


@dataclass(frozen=True)
class TrackParams:
    """model: the Kalman model (frame time, acceleration noise); search_px: the seed's search
    range around a prediction; gate_sigma: Mahalanobis gate; max_missed: frames a track
    survives on its prediction alone (occlusion) before it dies; merge_px: a coasting track
    this close to an observed one is that marker counted twice (a track born while the old one
    coasted, or two markers in one blob) and ends."""

    model: KalmanModel = field(default_factory=KalmanModel)
    search_px: float = 10.0
    gate_sigma: float = 6.0
    max_missed: int = 8
    merge_px: float = 1.0

    def __post_init__(self) -> None:
        if not (self.search_px > 0 and self.gate_sigma > 0):
            raise TrackError(f"search_px and gate_sigma must be positive, got {self.search_px}, {self.gate_sigma}")
        if int(self.max_missed) != self.max_missed or self.max_missed < 0:
            raise TrackError(f"max_missed must be a whole number of frames >= 0, got {self.max_missed!r}")


class TrackFrame(NamedTuple):
    """The tracks after one step, T rows: ids (T,); xy (T, 2) px (filtered, or the prediction
    when missed); observed (T,) bool; detection (T,) index into the step's xy, -1 when missed;
    missed (T,) misses in a row; born (B,) ids started this step; died (D,) ids ended this step."""

    ids: np.ndarray
    xy: np.ndarray
    observed: np.ndarray
    detection: np.ndarray
    missed: np.ndarray
    born: np.ndarray
    died: np.ndarray


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


class Tracker2D:
    """Tracks of one camera's markers. ``step(xy (N, 2)) -> TrackFrame``; NaN rows of xy are ignored.

    ``ids`` (T,), ``X`` (T, 4) [x, y, vx, vy] px and px/s, ``P`` (T, 3) per-axis (p_pp, p_pv,
    p_vv) and ``missed`` (T,) are read-only views of the current tracks.
    """

    def __init__(self, params: TrackParams = TrackParams()):
        self.params = params
        self._F = np.zeros((7, 0))  # rows x, y, vx, vy, p_pp, p_pv, p_vv (host_sdk.track.kernels)
        self._I = np.zeros((2, 0), np.int64)  # rows id, misses in a row
        self._next_id = 0
        m = params.model
        # The kernels' scalar settings, worked out once: a step is ~10 µs, attribute lookups count.
        self._gate = (m.accel_noise ** 2, m.meas_noise ** 2, params.search_px ** 2, params.gate_sigma ** 2)
        self._finish = (m.meas_noise ** 2, m.init_speed ** 2, int(params.max_missed), params.merge_px ** 2)
        warm_up()

    ids = property(lambda self: _read_only(self._I[0]), doc="(T,) track ids")
    missed = property(lambda self: _read_only(self._I[1]), doc="(T,) misses in a row")
    X = property(lambda self: _read_only(self._F[:4].T), doc="(T, 4) [x, y, vx, vy] px, px/s")
    P = property(lambda self: _read_only(self._F[4:].T), doc="(T, 3) per-axis covariance (p_pp, p_pv, p_vv)")

    def __len__(self) -> int:
        return self._F.shape[1]

    def predicted(self, dt: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(ids (T,), positions (T, 2) px, C-contiguous) one frame ahead, without changing the tracks."""
        F = self._F
        return self._I[0].copy(), (F[:2] + (self.params.model.dt if dt is None else float(dt)) * F[2:4]).T.copy()

    def step(self, xy: np.ndarray, dt: float | None = None) -> TrackFrame:
        """One frame's detections (N, 2) px (dt s since the last frame, default the model's) -> TrackFrame."""
        z = xy if type(xy) is np.ndarray and xy.dtype == np.float64 else np.asarray(xy, float)
        if z.ndim != 2 or z.shape[1] != 2:
            raise TrackError(f"detections must be (N, 2) px, got shape {z.shape}")
        if dt is None:
            dt = self.params.model.dt
        elif not (np.isfinite(dt) and dt > 0):
            raise TrackError(f"dt must be a positive number of seconds, got {dt!r}")
        flags = z.flags
        if not (flags.c_contiguous and flags.writeable):  # the one array type the kernels are compiled for
            z = z.copy()
        accel2, r2, search2, gate2 = self._gate
        Fp, det, n_conflict = gate_kernel(self._F, z, float(dt), accel2, r2, search2, gate2)
        if n_conflict:
            # Tracks that compete for detections (or a detection for tracks): the optimal assignment
            # over those alone; the uncontested pairs are the same in it as without it.
            rows = np.flatnonzero(det == -2)
            cols, cost = cost_kernel(Fp, z, rows, search2, gate2, _FORBIDDEN)
            r, c = linear_sum_assignment(cost)
            keep = cost[r, c] < _FORBIDDEN
            det[rows] = -1
            det[rows[r[keep]]] = cols[c[keep]]
        F, I, died = finish_kernel(Fp, self._I, det, z, *self._finish, self._next_id)
        self._F, self._I = F, I[:2]
        n_born = I.shape[1] - (Fp.shape[1] - len(died))
        if n_born or len(died):
            log.debug("tracks: %d born, %d died, %d alive", n_born, len(died), I.shape[1])
        out = I.copy()  # the frame's arrays are the caller's: none is a view of the tracker's state
        born = out[0, out.shape[1] - n_born:]
        self._next_id += n_born
        return TrackFrame(out[0], F[:2].T.copy(), out[2] >= 0, out[2], out[1], born, died)
