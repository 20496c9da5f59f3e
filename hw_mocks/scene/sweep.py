"""A studio wand sweep: an operator walks the whole floor in lanes, waving the wand from the floor to
above their head, stopping now and then, and their body hides the wand from the cameras behind them.

The operator's floor path zig-zags across the area (lanes along x, drifting back and forth along y
over the take); the wand is held at arm's length, going round the body and up and down between
``z_range``, and turns like the plain ``Wand`` (yaw all round, pitch within ±60°). Pauses freeze
both the operator and the wand for one to three seconds (the take's clock runs on, the sweep's does
not: ``sweep_time``). The body is two capsules (torso, head) that the scene's occlusion test uses.

``observe`` projects any part's markers into cameras without rendering images (visibility in the
image, occlusion by the part's capsules, Gaussian centroid noise): the truth behind the wand and
bundle-adjustment tests and benchmarks at take sizes the renderer cannot reach.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from host_sdk.geometry.calibration import coverage_fraction
from host_sdk.geometry.camera import CameraModel

from .motion import SceneError
from .occlusion import point_segment_distance, segment_distance
from .wand import WAND_SPACING_M, smooth_signal

__all__ = ["WandSweep", "observe", "coverage_per_camera"]

_TORSO = (0.15, 1.45, 0.17)   # floor height of its ends, radius, m
_HEAD = (1.55, 1.72, 0.11)


def _zigzag(phase: np.ndarray) -> np.ndarray:
    """A triangle wave in [-1, 1] with rounded turns (cycles -> values): lanes walked end to end."""
    return (2 / np.pi) * np.arcsin(0.98 * np.sin(2 * np.pi * phase)) / ((2 / np.pi) * np.arcsin(0.98))


class WandSweep:
    """A scene part: the calibration wand as an operator sweeps the studio with it.

    area_half (x, y) m: the floor area walked; z_range: wand centre heights, floor to overhead;
    reach: hand-to-body distance; lane_s: seconds per lane; pause_every_s: mean time between pauses,
    pause_s: their length range. present: (t_start, t_end) s, NaN outside. Deterministic for its seed.
    """

    kind = "wand"

    def __init__(self, area_half=(2.2, 2.2), z_range=(0.15, 2.5), seed: int = 0, spacing=WAND_SPACING_M,
                 marker_radius: float = 0.007, reach: float = 0.6, lane_s: float = 9.0, pass_s: float = 60.0,
                 pause_every_s: float = 12.0, pause_s=(1.0, 3.0), duration_s: float = 600.0,
                 present: tuple[float, float] = (-np.inf, np.inf)):
        self.spacing = np.asarray(spacing, float)
        if self.spacing.ndim != 1 or len(self.spacing) < 2 or np.any(np.diff(self.spacing) <= 0):
            raise SceneError(f"wand spacing {spacing} must be 2+ increasing distances along the bar (m)")
        if not (z_range[1] > z_range[0] >= 0 and min(area_half) > 0 and lane_s > 0 and pass_s > 0 and duration_s > 0):
            raise SceneError(f"sweep: z_range {z_range} m must rise from the floor, area {area_half} m, lane {lane_s} s, "
                             f"pass {pass_s} s and duration {duration_s} s must be positive")
        self.labels = [f"WAND{i + 1}" for i in range(len(self.spacing))]
        self.radius = np.full(len(self.spacing), float(marker_radius))
        self.area_half = np.asarray(area_half, float)
        self.z_range = (float(z_range[0]), float(z_range[1]))
        self.reach, self.lane_s, self.pass_s = float(reach), float(lane_s), float(pass_s)
        self.present = present
        rng = np.random.default_rng(seed)
        self._phase = rng.uniform(0, 1, 2)
        self._around = smooth_signal(rng, 3, 0.05, 0.2)        # the hand's angle round the body
        self._updown = smooth_signal(rng, 3, 0.15, 0.35)       # floor to overhead, a few seconds each way
        self._yaw_rate = rng.choice([-1, 1]) * rng.uniform(0.5, 1.0)
        self._yaw = smooth_signal(rng, 2, 0.05, 0.2)
        self._pitch = smooth_signal(rng, 2, 0.05, 0.3)
        self._mid = (self.spacing[0] + self.spacing[-1]) / 2
        # pauses: (start, length) on the take's clock; the sweep's clock stands still inside them
        starts, t = [], rng.exponential(pause_every_s)
        while t < duration_s:
            starts.append((t, rng.uniform(*pause_s)))
            t += starts[-1][1] + rng.exponential(pause_every_s)
        self.pauses = np.array(starts).reshape(-1, 2)

    def sweep_time(self, t: np.ndarray) -> np.ndarray:
        """take times (...,) s -> the sweep's own time (...,) s: the take's time less the pauses before it."""
        t = np.asarray(t, float)
        if not len(self.pauses):
            return t.copy()
        start, length = self.pauses[:, 0], self.pauses[:, 1]
        inside = np.clip(t[..., None] - start, 0.0, length)        # (..., P) time spent in each pause so far
        return t - inside.sum(axis=-1)

    def operator_at(self, t: np.ndarray) -> np.ndarray:
        """take times (...,) -> (..., 2) the operator's floor position, m."""
        s = self.sweep_time(t)
        x = self.area_half[0] * _zigzag(s / (2 * self.lane_s) + self._phase[0])
        y = self.area_half[1] * _zigzag(s / (2 * self.pass_s) + self._phase[1])
        return np.stack([x, y], axis=-1)

    def pose_at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """take times (...,) -> (centre (..., 3) m, unit direction of the bar (..., 3))."""
        s = self.sweep_time(t)
        body = self.operator_at(t)
        a = 2 * np.pi * self._around(s) + 0.3 * s
        lo, hi = self.z_range
        z = lo + (hi - lo) * np.clip(0.5 + 0.75 * self._updown(s), 0.0, 1.0)
        yaw = self._yaw_rate * s + 2.0 * self._yaw(s)
        pitch = np.radians(60) * np.clip(1.4 * self._pitch(s), -1, 1)
        d = np.stack([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)], axis=-1)
        # a wand swept along the floor tilts up rather than through it: its lowest marker stays 3 cm up
        half = np.max(np.abs(self.spacing - self._mid))
        z = np.maximum(z, 0.03 + half * np.abs(d[..., 2]))
        c = np.concatenate([body + self.reach * np.stack([np.cos(a), np.sin(a)], axis=-1), z[..., None]], axis=-1)
        return c, d

    def positions_at(self, t: np.ndarray) -> np.ndarray:
        """times (...,) s -> (..., M markers, 3) m; NaN outside the present window."""
        t = np.asarray(t, float)
        c, d = self.pose_at(t)
        p = c[..., None, :] + (self.spacing - self._mid)[:, None] * d[..., None, :]
        p[(t < self.present[0]) | (t > self.present[1])] = np.nan
        return p

    def capsules_at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """times (...,) -> the operator's torso and head: (ends a (..., 2, 3), ends b (..., 2, 3), radii (2,)) m."""
        xy = self.operator_at(t)
        ends = lambda z: np.concatenate([xy, np.full(xy.shape[:-1] + (1,), z)], axis=-1)  # noqa: E731
        a = np.stack([ends(_TORSO[0]), ends(_HEAD[0])], axis=-2)
        b = np.stack([ends(_TORSO[1]), ends(_HEAD[1])], axis=-2)
        return a, b, np.array([_TORSO[2], _HEAD[2]])


def observe(part, cameras: Sequence[CameraModel], times: np.ndarray, sigma_px: float = 0.0, seed: int = 0,
            dropout: float = 0.0, margin_px: float = 3.0, occluder=None) -> tuple[np.ndarray, np.ndarray]:
    """A part's markers seen by cameras at times (F,) -> (true points (F, M, 3) m, pixels (C, F, M, 2)).

    A marker is seen where it exists, projects in front of the camera at least margin_px inside the
    image, is not hidden by the occluder's capsules (default: the part's own, if it has any; e.g. the
    sweep's operator for the L-frame on the floor) and is not lost to dropout (a fraction of
    sightings, independently); seen pixels get Gaussian noise of sigma_px. NaN: not seen.
    """
    times = np.asarray(times, float).reshape(-1)
    rng = np.random.default_rng(seed)
    X = part.positions_at(times)                                   # (F, M, 3)
    F, M, _ = X.shape
    exists = np.all(np.isfinite(X), axis=2)
    hidden = np.zeros((len(cameras), F, M), bool)
    occluder = occluder if occluder is not None else part
    if hasattr(occluder, "capsules_at"):
        a, b, r = occluder.capsules_at(times)                          # (F, B, 3), (F, B, 3), (B,)
        eye = np.stack([cam.center for cam in cameras])[:, None, None, None]     # (C, 1, 1, 1, 3)
        P = np.where(exists[..., None], X, 0.0)
        for s in np.array_split(np.arange(F), max(1, F // 5000)):   # (C, f, M, B) at a time
            pts, ca, cb = P[s][None, :, :, None], a[s][None, :, None], b[s][None, :, None]
            inside = point_segment_distance(pts, ca, cb) < r
            hidden[:, s] = ((segment_distance(eye, pts, ca, cb) < r) & ~inside).any(axis=-1)
    obs = np.full((len(cameras), F, M, 2), np.nan)
    for c, cam in enumerate(cameras):
        uv = cam.project(np.where(exists[..., None], X, 0.0).reshape(-1, 3)).reshape(F, M, 2)
        front = cam.to_camera(np.where(exists[..., None], X, 0.0))[..., 2] > 0
        vis = exists & front & ~hidden[c] & cam.in_image(uv, margin_px) & (rng.random((F, M)) >= dropout)
        noisy = uv + rng.normal(0.0, sigma_px, uv.shape) if sigma_px > 0 else uv
        obs[c][vis] = noisy[vis]
    return X, obs


def coverage_per_camera(obs: np.ndarray, cameras: Sequence[CameraModel]) -> np.ndarray:
    """(C, F, M, 2) pixels (NaN: not seen) -> (C,) fraction of each image's 8 x 6 grid the markers reach
    (host_sdk's coverage_fraction, the figure `calibrate wand` gates on)."""
    return np.array([coverage_fraction(obs[c].reshape(-1, 2), cam.size) for c, cam in enumerate(cameras)])
