"""2D marker tracks of one camera: prediction, gated assignment, birth, occlusion and death.

Each frame (``Tracker2D.step(xy)``):

1. every track is predicted one frame ahead (host_sdk.track.kalman2d, batched);
2. detections are assigned to tracks by ``scipy.optimize.linear_sum_assignment`` on the
   Mahalanobis distances ``|z - ẑ|² / S``; a pair is allowed only inside the seed's search
   range (``search_px`` around the prediction) and the Mahalanobis gate (``gate_sigma``);
3. assigned tracks are updated; a track with nothing in its search range keeps its prediction
   as its value (the seed's occlusion rule) and counts a miss; after ``max_missed`` misses in a
   row it dies; detections no track took start new tracks; a coasting track within
   ``merge_px`` of an observed one is the same marker twice and ends.

Ids are never reused within a tracker. ``predicted()`` gives the window detector its search
centres for the next frame.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from .kalman2d import KalmanModel, TrackError, init_state, innovation_variance, predict, update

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


class Tracker2D:
    """Tracks of one camera's markers. ``step(xy (N, 2)) -> TrackFrame``; NaN rows of xy are ignored."""

    def __init__(self, params: TrackParams = TrackParams()):
        self.params = params
        self.ids = np.zeros(0, np.int64)
        self.X = np.zeros((0, 4))
        self.P = np.zeros((0, 3))
        self.missed = np.zeros(0, np.int64)
        self._next_id = 0

    def __len__(self) -> int:
        return len(self.ids)

    def predicted(self, dt: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(ids (T,), positions (T, 2) px) one frame ahead, without changing the tracks."""
        X, _ = predict(self.X, self.P, self.params.model, dt)
        return self.ids.copy(), X[:, :2]

    def _duplicates(self, X: np.ndarray, hit: np.ndarray) -> np.ndarray:
        """(T,) bool: coasting tracks within merge_px of a track that was observed this frame."""
        if not hit.any() or hit.all():
            return np.zeros(len(X), bool)
        d2 = np.sum((X[~hit, None, :2] - X[None, hit, :2]) ** 2, axis=2)
        dup = np.zeros(len(X), bool)
        dup[~hit] = np.any(d2 < self.params.merge_px ** 2, axis=1)
        return dup

    def step(self, xy: np.ndarray, dt: float | None = None) -> TrackFrame:
        """One frame's detections (N, 2) px (dt s since the last frame, default the model's) -> TrackFrame."""
        z = np.asarray(xy, float)
        if z.ndim != 2 or z.shape[1] != 2:
            raise TrackError(f"detections must be (N, 2) px, got shape {z.shape}")
        if dt is not None and not (np.isfinite(dt) and dt > 0):
            raise TrackError(f"dt must be a positive number of seconds, got {dt!r}")
        p, m = self.params, self.params.model
        X, P = predict(self.X, self.P, m, dt)
        T, N = len(X), len(z)
        det = np.full(T, -1, np.int64)
        if T and N:
            nu2 = (z[None, :, 0] - X[:, :1]) ** 2 + (z[None, :, 1] - X[:, 1:2]) ** 2  # (T, N) px²; NaN rows never pass
            S = innovation_variance(P, m)
            ok = (nu2 <= p.search_px ** 2) & (nu2 <= (p.gate_sigma ** 2) * S[:, None])
            per_row = ok.sum(axis=1)
            if per_row.max(initial=0) <= 1 and ok.sum(axis=0).max(initial=0) <= 1:
                r, c = np.nonzero(ok)  # no track or detection has a rival: nothing to assign
                det[r] = c
            else:
                rows, cols = np.flatnonzero(per_row), np.flatnonzero(ok.any(axis=0))
                okr = ok[np.ix_(rows, cols)]
                sub = np.where(okr, nu2[np.ix_(rows, cols)] / S[rows, None], _FORBIDDEN)
                r, c = linear_sum_assignment(sub)
                keep = okr[r, c]
                det[rows[r[keep]]] = cols[c[keep]]
        hit = det >= 0
        if hit.all():
            X, P = update(X, P, z[det], m)
        elif hit.any():
            X[hit], P[hit] = update(X[hit], P[hit], z[det[hit]], m)
        missed = np.where(hit, 0, self.missed + 1)
        alive = missed <= p.max_missed
        if not hit.all():
            alive &= ~self._duplicates(X, hit)
        taken = np.zeros(N, bool)
        taken[det[hit]] = True
        new = np.flatnonzero(~taken & np.isfinite(z[:, 0]) & np.isfinite(z[:, 1]))
        born = np.arange(self._next_id, self._next_id + len(new), dtype=np.int64)
        if alive.all() and not len(new):
            died = born  # empty
            self.X, self.P, self.missed = X, P, missed
            detection = det
        else:
            died = self.ids[~alive]
            Xb, Pb = init_state(z[new], m)
            self._next_id += len(new)
            self.ids = np.concatenate([self.ids[alive], born])
            self.X = np.concatenate([X[alive], Xb])
            self.P = np.concatenate([P[alive], Pb])
            self.missed = np.concatenate([missed[alive], np.zeros(len(new), np.int64)])
            detection = np.concatenate([det[alive], new])
            log.debug("tracks: %d born, %d died, %d alive", len(born), len(died), len(self.ids))
        return TrackFrame(self.ids.copy(), self.X[:, :2].copy(), detection >= 0, detection, self.missed.copy(),
                          born, died)
