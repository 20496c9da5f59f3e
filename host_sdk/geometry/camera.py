"""The pinhole camera with OpenCV's distortion model, as every stage of the rig uses it.

Conventions (OpenCV's): a world point X (metres) maps to camera coordinates x_c = R X + t,
then to normalised coordinates (x, y) = x_c[:2] / x_c[2], then through radial (k1, k2, k3) and
tangential (p1, p2) distortion, then through K to pixels. Pixel (0, 0) is the *centre* of the
top-left pixel, so a spot centred on column 10, row 20 has image coordinates (10.0, 20.0).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from .errors import GeometryError

__all__ = ["CameraModel", "as_dist5", "distort_normalized", "fold_radius", "look_at_rotation"]


def as_dist5(dist) -> np.ndarray:
    """OpenCV distortion coefficients (0, 4 or 5 of k1 k2 p1 p2 [k3]) -> (5,); others are refused."""
    d = np.asarray(dist, float).ravel()
    if d.size not in (0, 4, 5):
        raise GeometryError(f"distortion needs 4 or 5 coefficients (k1 k2 p1 p2 [k3]), got {d.size}: {d.tolist()}")
    return np.concatenate([d, np.zeros(5 - d.size)])


def distort_normalized(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """(N, 2) undistorted normalised coordinates -> (N, 2) distorted ones. dist: (5,) k1 k2 p1 p2 k3."""
    k1, k2, p1, p2, k3 = as_dist5(dist)
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


@functools.lru_cache(maxsize=256)
def _fold_radius(k1: float, k2: float, k3: float) -> float:
    r = np.linspace(0, 4, 4001)[1:]
    slope = 1 + 3 * k1 * r ** 2 + 5 * k2 * r ** 4 + 7 * k3 * r ** 6  # d(r * radial(r)) / dr
    bad = np.nonzero(slope <= 0)[0]
    return float(r[bad[0]]) if len(bad) else np.inf


def fold_radius(dist) -> float:
    """The undistorted normalised radius where the radial polynomial stops growing (inf if not by r = 4).

    Beyond it the model folds back: points far off-axis would land inside the image, on the
    wrong side, so nothing beyond it is imaged.
    """
    k1, k2, _, _, k3 = as_dist5(dist)
    return _fold_radius(float(k1), float(k2), float(k3))


def look_at_rotation(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """(3,), (3,), (3,) -> (3, 3) world-to-camera rotation of a camera at eye looking at target.

    Camera axes as OpenCV's: +z forward, +x right in the image, +y down in the image.
    """
    eye, target, up = (np.asarray(v, float) for v in (eye, target, up))
    z = target - eye
    if not np.linalg.norm(z) > 0:
        raise GeometryError("look_at: eye and target are the same point; put the camera somewhere else")
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise GeometryError("look_at: the view direction is parallel to up; pick another up vector")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


@dataclass
class CameraModel:
    """One calibrated camera.

    size: (width, height) px. K: (3, 3). dist: (5,) k1 k2 p1 p2 k3. R: (3, 3) and t: (3,) metres,
    world to camera.
    """

    name: str
    size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, float).reshape(3, 3)
        self.dist = as_dist5(self.dist)
        self.R = np.asarray(self.R, float).reshape(3, 3)
        self.t = np.asarray(self.t, float).reshape(3)
        self.size = (int(self.size[0]), int(self.size[1]))

    @classmethod
    def look_at(cls, name: str, size: tuple[int, int], f_px: float, eye, target, up=(0.0, 0.0, 1.0),
                dist=(0.0, 0.0, 0.0, 0.0, 0.0), principal: tuple[float, float] | None = None) -> "CameraModel":
        """A camera at eye (metres) aimed at target, focal length f_px, principal point at the centre."""
        w, h = size
        cx, cy = principal if principal is not None else ((w - 1) / 2, (h - 1) / 2)
        R = look_at_rotation(eye, target, up)
        return cls(name, size, np.array([[f_px, 0, cx], [0, f_px, cy], [0, 0, 1.0]]), np.asarray(dist, float),
                   R, -R @ np.asarray(eye, float))

    @property
    def center(self) -> np.ndarray:
        """(3,) the camera's optical centre in world coordinates."""
        return -self.R.T @ self.t

    @property
    def P(self) -> np.ndarray:
        """(3, 4) projection matrix K [R | t] (no distortion)."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    def to_camera(self, X: np.ndarray) -> np.ndarray:
        """(..., 3) world -> (..., 3) camera coordinates."""
        return np.asarray(X, float) @ self.R.T + self.t

    def project(self, X: np.ndarray, min_depth: float = 1e-6) -> np.ndarray:
        """(..., 3) world points -> (..., 2) distorted pixel coordinates.

        NaN behind the camera and beyond the distortion model's fold radius (fold_radius).
        """
        return self.project_with_camera(X, min_depth)[0]

    def project_with_camera(self, X: np.ndarray, min_depth: float = 1e-6,
                            field: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """(..., 3) world points -> ((..., 2) distorted pixels, (..., 3) camera coordinates).

        Pixels are NaN behind the camera and at or beyond field x the fold radius (fold_radius);
        field < 1 keeps a margin off the region where the model bends over.
        """
        xc = self.to_camera(X)
        z = xc[..., 2:3]
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = xc[..., :2] / z
            r2 = xn[..., 0] ** 2 + xn[..., 1] ** 2
        uv = self.normalized_to_pixels(distort_normalized(xn, self.dist))
        with np.errstate(invalid="ignore"):
            out = (z[..., 0] <= min_depth) | ~np.isfinite(z[..., 0]) | (r2 >= (field * fold_radius(self.dist)) ** 2)
        uv[out] = np.nan
        return uv, xc

    def normalized_to_pixels(self, xd: np.ndarray) -> np.ndarray:
        """(..., 2) distorted normalised -> (..., 2) pixels."""
        K = self.K
        u = K[0, 0] * xd[..., 0] + K[0, 1] * xd[..., 1] + K[0, 2]
        v = K[1, 1] * xd[..., 1] + K[1, 2]
        return np.stack([u, v], axis=-1)

    def undistort_points(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) distorted pixels -> (N, 2) undistorted normalised coordinates (NaN stays NaN)."""
        import cv2  # OpenCV's iterative inverse of the distortion model

        uv = np.asarray(uv, float).reshape(-1, 2)
        out = np.full_like(uv, np.nan)
        ok = np.all(np.isfinite(uv), axis=1)
        if ok.any():
            pts = cv2.undistortPoints(uv[ok].reshape(-1, 1, 2), self.K, self.dist, None, None, None,
                                          (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12))
            out[ok] = pts.reshape(-1, 2)
        return out

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(..., 2) pixels -> (...,) bool: inside the image by at least margin px."""
        w, h = self.size
        u, v = uv[..., 0], uv[..., 1]
        with np.errstate(invalid="ignore"):
            return (u >= -0.5 + margin) & (u <= w - 0.5 - margin) & (v >= -0.5 + margin) & (v <= h - 0.5 - margin)
