"""Multi-view linear (DLT) triangulation, compiled over points (dlt_kernel), with a weak-baseline warning.

Observations are per camera and per point, NaN where a camera did not see the point. The DLT runs
on undistorted normalised coordinates (so distortion is handled by OpenCV's inverse model and the
linear system is well scaled); residuals are reported in pixels against the distorted model.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .camera import CameraModel
from .dlt_kernel import dlt_points, widest_ray_angles
from .errors import GeometryError

__all__ = ["Triangulation", "triangulate", "normalized_observations", "ray_angles"]

log = logging.getLogger(__name__)

# Below this largest ray-pair angle a point's depth is poorly determined (the seed paper's
# "baseline too small" warning); 2 degrees gives ~30x the lateral error in depth.
MIN_ANGLE_DEG = 2.0


@dataclass
class Triangulation:
    """points (N, 3) metres (NaN with fewer than min_views); residuals (C, N) px (NaN unobserved);
    n_views (N,); angle_deg (N,) largest angle between two observing rays; weak (N,) angle below
    the threshold."""

    points: np.ndarray
    residuals: np.ndarray
    n_views: np.ndarray
    angle_deg: np.ndarray
    weak: np.ndarray

    def rms(self) -> float:
        """Root-mean-square reprojection error over all observations, px."""
        r = self.residuals[np.isfinite(self.residuals)]
        return float(np.sqrt(np.mean(r * r))) if r.size else float("nan")


def _check_obs(obs: np.ndarray, cameras: Sequence[CameraModel]) -> np.ndarray:
    obs = np.asarray(obs, float)
    if obs.ndim != 3 or obs.shape[2] != 2 or obs.shape[0] != len(cameras):
        raise GeometryError(f"triangulate: observations must be (C, N, 2) with C = {len(cameras)} cameras, "
                            f"got shape {obs.shape}; stack one (N, 2) array per camera")
    return obs


def normalized_observations(obs: np.ndarray, cameras: Sequence[CameraModel]) -> np.ndarray:
    """(C, N, 2) distorted pixels -> (C, N, 2) undistorted normalised coordinates (NaN kept)."""
    obs = _check_obs(obs, cameras)
    return np.stack([cam.undistort_points(obs[c]) for c, cam in enumerate(cameras)])


def ray_angles(xn: np.ndarray, cameras: Sequence[CameraModel]) -> np.ndarray:
    """(C, N, 2) normalised observations -> (N,) largest angle (degrees) between two observing rays."""
    R = np.ascontiguousarray(np.stack([cam.R for cam in cameras]), dtype=float)
    return widest_ray_angles(np.ascontiguousarray(xn, dtype=float), R)


def triangulate(obs: np.ndarray, cameras: Sequence[CameraModel], normalized: bool = False,
                min_views: int = 2, min_angle_deg: float = MIN_ANGLE_DEG) -> Triangulation:
    """(C, N, 2) observations + C cameras -> Triangulation with points (N, 3).

    obs are distorted pixels, or undistorted normalised coordinates if normalized=True; NaN marks a
    camera that did not see the point. Residuals are in pixels (for normalised input, normalised
    error times fx). Logs a warning when some triangulated points have a weak ray angle.
    """
    obs = _check_obs(obs, cameras)
    if min_views < 2:
        raise GeometryError(f"triangulate: min_views must be at least 2, got {min_views}")
    xn = obs if normalized else normalized_observations(obs, cameras)
    C, N = xn.shape[:2]
    seen = np.all(np.isfinite(xn), axis=2)                      # (C, N)
    n_views = seen.sum(axis=0)
    ok = n_views >= min_views
    R = np.ascontiguousarray(np.stack([cam.R for cam in cameras]), dtype=float)
    t = np.ascontiguousarray(np.stack([cam.t for cam in cameras]), dtype=float)
    xn = np.ascontiguousarray(xn, dtype=float)
    points = dlt_points(xn, R, t, int(min_views))
    residuals = np.full((C, N), np.nan)
    for c, cam in enumerate(cameras):
        m = seen[c] & ok
        if not m.any():
            continue
        if normalized:
            xc = cam.to_camera(points[m])
            with np.errstate(divide="ignore", invalid="ignore"):
                d = xc[:, :2] / xc[:, 2:3] - xn[c, m]
            residuals[c, m] = np.linalg.norm(d, axis=1) * cam.K[0, 0]
        else:
            residuals[c, m] = np.linalg.norm(cam.project(points[m]) - obs[c, m], axis=1)
    angle = widest_ray_angles(xn, R)
    weak = ok & (angle < min_angle_deg)
    if weak.any():
        log.warning("triangulate: %d of %d points have rays less than %.1f deg apart (baseline too small "
                    "for their distance); their depth is unreliable: spread the cameras further apart",
                    int(weak.sum()), int(ok.sum()), min_angle_deg)
    return Triangulation(points, residuals, n_views, angle, weak)
