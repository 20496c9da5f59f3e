"""Calibration boards (chessboard, ChArUco) as a camera in visible light records them.

A board is a flat pattern in its own frame: u along its columns, v along its rows (down the
printed pattern, as OpenCV's ``CharucoBoard`` and its ``generateImage`` have it), metres, origin at
the pattern's top-left corner, plus a white quiet zone of ``margin`` m round it (the detector
needs it). ``pose`` puts it in the world: X = R @ (u, v, 0) + t.

Rendering is forward: the board is sampled densely enough that neighbouring samples land at
most a quarter of a pixel apart, every sample is projected with ``CameraModel.project`` (the
same distortion model the rest of the rig uses: no inverse needed), and each pixel averages
the samples that fall in it, which is the pattern integrated over the pixel's area. A mild
lens blur, then shot and read noise, round and clip to 8 bits.
"""

from __future__ import annotations

import functools
import zlib
from dataclasses import dataclass

import numpy as np

from host_sdk.geometry.camera import CameraModel, distort_normalized, fold_radius, look_at_rotation
from hw_mocks.render import Sensor

from .motion import SceneError

__all__ = ["Board", "Chessboard", "CharucoTarget", "BoardView", "board_pose_in_view", "render_board_view"]


@dataclass(frozen=True)
class Chessboard:
    """cols x rows inner corners (OpenCV's pattern size), squares of square_m; the top-left square is black."""

    cols: int = 9
    rows: int = 6
    square_m: float = 0.03
    margin: float = 0.03

    @property
    def pattern_m(self) -> tuple[float, float]:
        return (self.cols + 1) * self.square_m, (self.rows + 1) * self.square_m

    def corners(self) -> np.ndarray:
        """(rows * cols, 3) inner corners in the board frame, row by row."""
        u, v = np.meshgrid(np.arange(1, self.cols + 1), np.arange(1, self.rows + 1))
        return np.column_stack([u.ravel(), v.ravel(), np.zeros(u.size)]) * self.square_m

    def reflectance(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(N,), (N,) m -> (N,) in [0, 1]: 1 white, 0 black."""
        i = np.floor(u / self.square_m).astype(int)
        j = np.floor(v / self.square_m).astype(int)
        return ((i + j) % 2).astype(float)


@functools.lru_cache(maxsize=8)
def _charuco_texture(sx: int, sy: int, square_m: float, marker_m: float, dictionary: str, px_per_square: int):
    import cv2

    board = cv2.aruco.CharucoBoard((sx, sy), square_m, marker_m,
                                   cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)))
    img = board.generateImage((sx * px_per_square, sy * px_per_square), marginSize=0, borderBits=1)
    tex = (img.astype(np.float32) / 255.0)
    tex.setflags(write=False)
    return board, tex


@dataclass(frozen=True)
class CharucoTarget:
    """squares_x x squares_y squares of square_m, ArUco markers of marker_m from dictionary (cv2.aruco name)."""

    squares_x: int = 7
    squares_y: int = 5
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: str = "DICT_4X4_50"
    margin: float = 0.03
    px_per_square: int = 120  # texture resolution: finer than any sample spacing in practice

    @property
    def pattern_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    def cv_board(self):
        """The cv2.aruco.CharucoBoard this target prints (for its detector)."""
        return _charuco_texture(self.squares_x, self.squares_y, self.square_m, self.marker_m, self.dictionary,
                                self.px_per_square)[0]

    def corners(self) -> np.ndarray:
        """(N, 3) ChArUco corners in the board frame, in OpenCV's id order."""
        return np.asarray(self.cv_board().getChessboardCorners(), float)

    def reflectance(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        _, tex = _charuco_texture(self.squares_x, self.squares_y, self.square_m, self.marker_m, self.dictionary,
                                  self.px_per_square)
        k = self.px_per_square / self.square_m
        col = np.clip(np.floor(u * k).astype(int), 0, tex.shape[1] - 1)
        row = np.clip(np.floor(v * k).astype(int), 0, tex.shape[0] - 1)
        return tex[row, col].astype(float)


Board = Chessboard | CharucoTarget


def _reflectance(board: Board, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The board's reflectance with its white quiet zone: 1 in the margin, NaN off the board."""
    w, h = board.pattern_m
    m = board.margin
    out = np.full(u.shape, np.nan)
    on = (u >= -m) & (u < w + m) & (v >= -m) & (v < h + m)
    out[on] = 1.0
    inner = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out[inner] = board.reflectance(u[inner], v[inner])
    return out


@dataclass
class BoardView:
    """Truth of a rendered board: corners (N, 2) px (NaN outside the image), all its corners
    in the board frame (N, 3), and the pose used."""

    corners_px: np.ndarray
    corners_board: np.ndarray
    R: np.ndarray
    t: np.ndarray


def board_pose_in_view(camera: CameraModel, board: Board, distance: float, at_px=None, tilt_deg=(0.0, 0.0),
                       roll_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(R (3, 3), t (3,)) placing the board's centre distance m from the camera along the ray
    through pixel at_px (default the principal point), facing the camera, then tilted about
    its own u and v axes and rolled about its normal by the given angles."""
    from scipy.spatial.transform import Rotation

    at_px = camera.K[:2, 2] if at_px is None else np.asarray(at_px, float)
    ray = camera.undistort_points(np.asarray(at_px, float).reshape(1, 2))[0]
    d_cam = np.array([ray[0], ray[1], 1.0])
    d_cam /= np.linalg.norm(d_cam)
    centre = camera.center + distance * (camera.R.T @ d_cam)
    # Facing the camera: board normal along the ray back, u along the camera's x, v down.
    axes = look_at_rotation(camera.center, centre, up=-(camera.R.T @ np.array([0.0, 1.0, 0.0])))
    R0 = axes.T  # columns: u (image right), v (image down), n (away from the camera)
    tilt = Rotation.from_euler("yxz", [tilt_deg[0], tilt_deg[1], roll_deg], degrees=True).as_matrix()
    R = R0 @ tilt
    w, h = board.pattern_m
    t = centre - R @ np.array([w / 2, h / 2, 0.0])
    return R, t


def render_board_view(camera: CameraModel, board: Board, R: np.ndarray, t: np.ndarray, sensor: Sensor | None = None,
                      rng: np.random.Generator | None = None, *, white_dn: float = 210.0, black_dn: float = 25.0,
                      ambient_dn: float = 70.0, blur_px: float = 1.0, oversample: float = 4.0
                      ) -> tuple[np.ndarray, BoardView]:
    """The board at pose (R, t) as camera sees it -> ((H, W) uint8, BoardView truth).

    oversample: board samples per pixel along each axis where the board is densest in the image.
    """
    import cv2

    sensor = sensor or Sensor(width=camera.size[0], height=camera.size[1])
    W, H = camera.size
    if (sensor.width, sensor.height) != (W, H):
        raise SceneError(f"sensor {sensor.width}x{sensor.height} does not match camera {camera.name}'s {W}x{H}")
    R, t = np.asarray(R, float), np.asarray(t, float)
    w, h = board.pattern_m
    m = board.margin

    def project(u, v):
        return camera.project(np.stack([u, v, np.zeros_like(u)], axis=-1) @ R.T + t)

    # Pixels per metre on the board, from a coarse grid: sets the sampling step.
    cu, cv = np.meshgrid(np.linspace(-m, w + m, 25), np.linspace(-m, h + m, 25))
    puv = project(cu, cv)
    if not np.isfinite(puv).any():
        raise SceneError("the board is behind the camera or outside its lens's field; put it in view "
                         "(board_pose_in_view helps)")
    du = np.linalg.norm(np.diff(puv, axis=1), axis=-1) / ((w + 2 * m) / 24)
    dv = np.linalg.norm(np.diff(puv, axis=0), axis=-1) / ((h + 2 * m) / 24)
    px_per_m = np.nanmax([np.nanmax(du), np.nanmax(dv)])
    step = 1.0 / (oversample * px_per_m)
    n_u, n_v = int(np.ceil((w + 2 * m) / step)), int(np.ceil((h + 2 * m) / step))
    if n_u * n_v > 4e7:
        raise SceneError(f"the board fills too much of the view ({n_u}x{n_v} samples); move it further away")
    acc = np.zeros(W * H)
    cnt = np.zeros(W * H)
    # The board is a plane: camera coordinates are affine in (u, v), so each chunk's are an
    # outer sum; only the distortion is per sample (the camera model's own polynomial).
    Rc = camera.R @ R
    tc = camera.R @ t + camera.t
    us = -m + (np.arange(n_u) + 0.5) * step
    rows_per_chunk = max(1, int(1e6 // n_u))
    fold_r2 = fold_radius(camera.dist) ** 2
    for v0 in range(0, n_v, rows_per_chunk):  # chunks keep memory flat for big boards
        vs = -m + (np.arange(v0, min(n_v, v0 + rows_per_chunk)) + 0.5) * step
        xc = Rc[:, 0, None, None] * us[None, None, :] + (Rc[:, 1, None] * vs[None, :] + tc[:, None])[:, :, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = np.stack([xc[0] / xc[2], xc[1] / xc[2]], axis=-1).reshape(-1, 2)
        uv = camera.normalized_to_pixels(distort_normalized(xn, camera.dist))
        with np.errstate(invalid="ignore"):
            # Behind the camera, or past the radius where the distortion folds back (not imaged).
            uv[(xc[2].ravel() <= 1e-6) | (np.einsum("ij,ij->i", xn, xn) >= fold_r2)] = np.nan
        col, row = np.rint(uv[:, 0]), np.rint(uv[:, 1])
        U = np.broadcast_to(us[None, :], (len(vs), n_u)).ravel()
        V = np.broadcast_to(vs[:, None], (len(vs), n_u)).ravel()
        refl = _reflectance(board, U, V)
        ok = (col >= 0) & (col < W) & (row >= 0) & (row < H) & np.isfinite(refl)
        idx = (row[ok] * W + col[ok]).astype(np.int64)
        acc += np.bincount(idx, weights=refl[ok], minlength=W * H)
        cnt += np.bincount(idx, minlength=W * H)
    covered = cnt > 0
    refl = np.divide(acc, cnt, out=np.zeros_like(acc), where=covered)
    sig = np.full(W * H, ambient_dn)
    sig[covered] = black_dn + (white_dn - black_dn) * refl[covered]
    img = sig.reshape(H, W).astype(np.float32)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    if rng is None:
        rng = np.random.default_rng(zlib.crc32(f"board-{camera.name}".encode()))
    noise = rng.standard_normal(img.shape).astype(np.float32)
    out = sensor.to_dn(img + noise * sensor.noise_sd(img))
    corners = board.corners()
    cpx = camera.project(corners @ R.T + t)
    cpx[~camera.in_image(cpx)] = np.nan
    return out, BoardView(cpx, corners, R, t)
