"""The seed paper's DLT: a camera from >= 6 known 3D points and their images.

1. Linear: the 11-parameter projection matrix P (3x4 up to scale) from the normalised (Hartley)
   system A p = 0, solved by SVD, then un-normalised.
2. Decomposition: P = K [R | t] by RQ decomposition of its left 3x3 block, the signs chosen so that
   K has positive focal lengths and det R = +1.
3. Nonlinear: the same 11 parameters as K (fx, fy, cx, cy, skew), R (Rodrigues vector) and t, plus
   radial distortion k1, k2, refined together by least squares on the pixel residuals (scipy).

Points with a NaN (unseen) are refused rather than dropped: a DLT target's points are surveyed and
should all be seen; drop the unseen rows explicitly if that is what is meant.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.linalg import rq
from scipy.optimize import least_squares

from .calibration import Calibration, CameraResiduals, coverage_fraction
from .camera import CameraModel
from .errors import CalibrationError

__all__ = ["MIN_POINTS", "DLTResult", "dlt_linear", "decompose_projection", "dlt_camera"]

log = logging.getLogger(__name__)

MIN_POINTS = 6  # 11 unknowns, two equations per point
PLANAR_RATIO = 0.01  # thinnest / widest spread of the 3D points below which the system is degenerate


@dataclass
class DLTResult:
    """A DLT-calibrated camera.

    camera: K (with skew), dist (k1, k2, 0, 0, 0), R, t. P_linear: (3, 4) the linear DLT's matrix
    (scaled so that ||P[2, :3]|| = 1). residuals_uv: (N, 2) observed minus reprojected (px).
    coverage: fraction of the image grid the points reach (see coverage_fraction).
    """

    camera: CameraModel
    P_linear: np.ndarray
    rms_px: float
    rms_linear_px: float
    residuals_uv: np.ndarray
    coverage: float

    def residuals(self) -> CameraResiduals:
        """The quality figures of this camera for a Calibration (one view: the target)."""
        r = np.hypot(*self.residuals_uv.T)
        return CameraResiduals(rms_px=self.rms_px, max_px=float(r.max()), samples=len(r), views=1,
                               coverage=self.coverage)

    def to_calibration(self) -> Calibration:
        """A one-camera Calibration, method "dlt"."""
        return Calibration({self.camera.name: self.camera}, {self.camera.name: self.residuals()}, method="dlt")


def _check(X: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    X = np.asarray(X, float)
    uv = np.asarray(uv, float)
    if X.ndim != 2 or X.shape[1] != 3 or uv.ndim != 2 or uv.shape[1] != 2 or len(X) != len(uv):
        raise CalibrationError(f"DLT needs (N, 3) world points and (N, 2) image points; got {X.shape} and {uv.shape}")
    bad = ~(np.all(np.isfinite(X), axis=1) & np.all(np.isfinite(uv), axis=1))
    if bad.any():
        rows = np.flatnonzero(bad)
        raise CalibrationError(f"DLT input has NaN/inf in {bad.sum()} row(s) (first: {rows[:5].tolist()}); "
                               "drop the points that were not seen or not surveyed")
    if len(X) < MIN_POINTS:
        raise CalibrationError(f"DLT needs at least {MIN_POINTS} known points (11 unknowns); got {len(X)}")
    spread = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
    if spread[0] <= 0 or spread[2] < PLANAR_RATIO * spread[0]:
        raise CalibrationError(f"DLT points are coplanar or collinear (thickness {spread[2] / max(spread[0], 1e-300):.2g} "
                               f"of their extent, need >= {PLANAR_RATIO:g}); use a 3D target, or the "
                               "chessboard/ChArUco intrinsics for a flat one")
    return X, uv


def _normaliser(pts: np.ndarray) -> np.ndarray:
    """(N, d) -> (d+1, d+1) similarity taking the centroid to 0 and the mean distance to sqrt(d)."""
    d = pts.shape[1]
    c = pts.mean(axis=0)
    s = np.sqrt(d) / np.mean(np.linalg.norm(pts - c, axis=1))
    T = np.eye(d + 1)
    T[:d, :d] *= s
    T[:d, d] = -s * c
    return T


def dlt_linear(X: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N, 3) world, (N, 2) pixels -> (3, 4) projection matrix, Hartley-normalised DLT, ||P[2, :3]|| = 1."""
    X, uv = _check(X, uv)
    T3, T2 = _normaliser(X), _normaliser(uv)
    Xn = np.hstack([X, np.ones((len(X), 1))]) @ T3.T
    xn = np.hstack([uv, np.ones((len(uv), 1))]) @ T2.T
    n = len(X)
    A = np.zeros((2 * n, 12))
    A[0::2, 0:4] = Xn
    A[0::2, 8:12] = -xn[:, 0:1] * Xn
    A[1::2, 4:8] = Xn
    A[1::2, 8:12] = -xn[:, 1:2] * Xn
    _, s, vt = np.linalg.svd(A)
    if s[10] < 1e-9 * s[0]:
        raise CalibrationError("DLT system is degenerate (more than one solution); the points and camera are in "
                               "a critical configuration: add points spread through the volume")
    P = np.linalg.solve(T2, vt[-1].reshape(3, 4) @ T3)
    return P / np.linalg.norm(P[2, :3])


def decompose_projection(P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(3, 4) P -> K (3, 3) with positive focal lengths and K[2, 2] = 1, R (3, 3) with det +1, t (3,)."""
    P = np.asarray(P, float)
    M = P[:, :3]
    if np.linalg.det(M) < 0:
        P, M = -P, -M  # P is defined up to scale, sign included; this sign makes R proper
    K, R = rq(M)
    S = np.diag(np.sign(np.diag(K)))  # S S = I: move the signs from K into R
    K, R = K @ S, S @ R
    t = np.linalg.solve(K, P[:, 3])
    scale = K[2, 2]
    return K / scale, R, t / scale


def _project(params: np.ndarray, X: np.ndarray) -> np.ndarray:
    fx, fy, cx, cy, skew = params[:5]
    R = cv2.Rodrigues(params[5:8])[0]
    t, (k1, k2) = params[8:11], params[11:13]
    xc = X @ R.T + t
    xy = xc[:, :2] / xc[:, 2:3]
    r2 = np.sum(xy * xy, axis=1, keepdims=True)
    xd = xy * (1 + r2 * (k1 + r2 * k2))
    return np.stack([fx * xd[:, 0] + skew * xd[:, 1] + cx, fy * xd[:, 1] + cy], axis=1)


def dlt_camera(X: np.ndarray, uv: np.ndarray, size: tuple[int, int], name: str = "dlt",
               refine_distortion: bool = True) -> DLTResult:
    """(N, 3) surveyed points (m), (N, 2) their pixels -> DLTResult (11 DLT parameters + k1, k2).

    size: (width, height) of the image in px. Errors (CalibrationError): fewer than 6 points, NaN,
    coplanar points, points behind the camera.
    """
    X, uv = _check(X, uv)
    P = dlt_linear(X, uv)
    depth = np.hstack([X, np.ones((len(X), 1))]) @ P[2] * np.sign(np.linalg.det(P[:, :3]))
    if not np.all(depth > 0):
        raise CalibrationError(f"DLT puts {int(np.sum(depth <= 0))} of the points behind the camera; check that "
                               "the world and image points are listed in the same order")
    K, R, t = decompose_projection(P)
    h = np.hstack([X, np.ones((len(X), 1))]) @ P.T
    lin_res = uv - h[:, :2] / h[:, 2:3]
    x0 = np.r_[K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1], cv2.Rodrigues(R)[0].ravel(), t, 0.0, 0.0]
    if refine_distortion:
        if len(X) < 7:
            log.warning("DLT with %d points: 13 parameters with distortion from %d equations; add points", len(X),
                        2 * len(X))
        sol = least_squares(lambda p: (_project(p, X) - uv).ravel(), x0, method="lm" if 2 * len(X) >= 13 else "trf",
                            x_scale="jac")
        x = sol.x
    else:
        x = x0
    Kf = np.array([[x[0], x[4], x[2]], [0, x[1], x[3]], [0, 0, 1.0]])
    cam = CameraModel(name, size, Kf, np.r_[x[11:13], 0.0, 0.0, 0.0], cv2.Rodrigues(x[5:8])[0], x[8:11])
    res = uv - cam.project(X)
    rms = float(np.sqrt(np.mean(np.sum(res ** 2, axis=1))))
    rms_lin = float(np.sqrt(np.mean(np.sum(lin_res ** 2, axis=1))))
    log.info("DLT %s: %d points, RMS %.3f px (linear %.3f px), f %.1f/%.1f px, k1 %.4f, k2 %.4f", name, len(X), rms,
             rms_lin, x[0], x[1], x[11], x[12])
    return DLTResult(cam, P, rms, rms_lin, res, coverage_fraction(uv, cam.size))
