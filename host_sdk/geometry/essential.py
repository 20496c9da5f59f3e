"""Relative pose of a camera pair from the essential matrix (OpenCV's 5-point USAC + cheirality).

Works on undistorted normalised coordinates, so each camera keeps its own intrinsics and
distortion. The translation comes back with unit length: metric scale is fixed elsewhere (wand).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .camera import CameraModel
from .errors import CalibrationError

__all__ = ["RelativePose", "relative_pose", "relative_pose_pixels", "MIN_CORRESPONDENCES"]

log = logging.getLogger(__name__)

MIN_CORRESPONDENCES = 8


@dataclass
class RelativePose:
    """Pose of camera b relative to camera a: x_b = R x_a + t. R (3, 3); t (3,) unit length;
    inliers (N,) bool over the correspondences given."""

    R: np.ndarray
    t: np.ndarray
    inliers: np.ndarray

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())


def relative_pose(xn_a: np.ndarray, xn_b: np.ndarray, threshold: float = 1e-3,
                  prob: float = 0.99999) -> RelativePose:
    """(N, 2), (N, 2) undistorted normalised coordinates of the same points -> RelativePose.

    threshold: RANSAC inlier distance in normalised units (pixels / focal length). Rows with NaN
    in either camera are ignored (and are not inliers).
    """
    import cv2

    xn_a, xn_b = np.asarray(xn_a, float), np.asarray(xn_b, float)
    if xn_a.shape != xn_b.shape or xn_a.ndim != 2 or xn_a.shape[1] != 2:
        raise CalibrationError(f"relative_pose: need two (N, 2) arrays of the same shape, got "
                               f"{xn_a.shape} and {xn_b.shape}")
    ok = np.all(np.isfinite(xn_a), axis=1) & np.all(np.isfinite(xn_b), axis=1)
    n = int(ok.sum())
    if n < MIN_CORRESPONDENCES:
        raise CalibrationError(f"relative_pose: only {n} shared observations, need at least "
                               f"{MIN_CORRESPONDENCES}; record longer so both cameras see the wand together")
    a = np.ascontiguousarray(xn_a[ok]).reshape(-1, 1, 2)
    b = np.ascontiguousarray(xn_b[ok]).reshape(-1, 1, 2)
    K = np.eye(3)
    # USAC_ACCURATE: 5-point RANSAC with local optimisation and a final fit on the inliers; plain
    # RANSAC keeps the best minimal sample (tenths of a degree off at 0.1 px noise here)
    E, mask = cv2.findEssentialMat(a, b, K, method=cv2.USAC_ACCURATE, prob=prob, threshold=threshold)
    if E is None or E.shape[0] < 3:
        raise CalibrationError("relative_pose: no essential matrix found; the wand points may be degenerate "
                               "(all on one plane or line): wave the wand through the whole volume")
    E = E[:3]  # with several solutions OpenCV stacks them; the first has the most inliers
    _, R, t, mask2 = cv2.recoverPose(E, a, b, K, mask=mask.copy())
    inl = np.zeros(len(xn_a), bool)
    inl[np.flatnonzero(ok)] = mask2.ravel() > 0
    if inl.sum() < MIN_CORRESPONDENCES:
        raise CalibrationError(f"relative_pose: only {int(inl.sum())} of {n} points pass RANSAC and lie in "
                               f"front of both cameras; check the labelling or raise the threshold")
    log.debug("relative_pose: %d of %d inliers", int(inl.sum()), n)
    return RelativePose(R, t.ravel() / np.linalg.norm(t), inl)


def relative_pose_pixels(uv_a: np.ndarray, uv_b: np.ndarray, cam_a: CameraModel, cam_b: CameraModel,
                         threshold_px: float = 1.0) -> RelativePose:
    """(N, 2), (N, 2) distorted pixels in cameras a and b -> RelativePose (intrinsics from the models)."""
    f = 0.25 * (cam_a.K[0, 0] + cam_a.K[1, 1] + cam_b.K[0, 0] + cam_b.K[1, 1])
    return relative_pose(cam_a.undistort_points(uv_a), cam_b.undistort_points(uv_b), threshold=threshold_px / f)
