"""Intrinsics: OpenCV's published chessboard figures, ChArUco on rendered views of a known camera, live frames."""

import cv2
import numpy as np
import pytest

from host_sdk.geometry.calibration import coverage_fraction
from host_sdk.geometry.camera import CameraModel, distort_normalized
from host_sdk.geometry.errors import CalibrationError
from host_sdk.geometry.intrinsics import (IntrinsicsCollector, calibrate_intrinsics, find_corners, parse_pattern)
from sync.types import Frame

# OpenCV modules/python/test/test_calibration.py (13 photos, 9x6 inner corners, square 1, flags 0)
PUBLISHED_RMS = 0.196334638034
PUBLISHED_K = (532.80992189, 532.93346422, 342.4952186, 233.8879292)  # fx fy cx cy
PUBLISHED_DIST = [-2.81325576e-01, 2.91130406e-02, 1.21234330e-03, -1.40825372e-04, 1.54865844e-01]

CHARUCO = "charuco:7x5:0.04:0.03:4X4_50"
TRUE_K = np.array([[600.0, 0, 319.7], [0, 602.0, 240.2], [0, 0, 1]])
TRUE_DIST = np.array([-0.12, 0.05, 0.001, -0.0005, 0.0])
SIZE = (640, 480)


class BoardRenderer:
    """A ChArUco board (cv2.aruco generateImage) on the world plane z = 0, seen through a camera with
    distortion: each output pixel's ray (cv2.undistortPoints) meets the plane and samples the board
    image; rendered 2x supersampled and area-averaged down, plus Gaussian noise."""

    def __init__(self, pattern, K, dist, size, px_per_m=6000.0, ss=2):
        self.size, self.ss, self.s = size, ss, px_per_m
        w_m, h_m = pattern.cols * pattern.square, pattern.rows * pattern.square
        self.tex = pattern.charuco_board().generateImage((round(w_m * px_per_m), round(h_m * px_per_m)),
                                                         marginSize=0, borderBits=1)
        K2 = np.array(K, float)
        K2[:2] *= ss
        K2[:2, 2] += (ss - 1) / 2  # pixel (0, 0) is a pixel's centre at both scales
        w, h = size[0] * ss, size[1] * ss
        uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        xn = cv2.undistortPoints(np.stack([uu.ravel(), vv.ravel()], 1).reshape(-1, 1, 2), K2, np.asarray(dist, float),
                                 None, None, None, (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-10))
        self.rays = np.hstack([xn.reshape(-1, 2), np.ones((w * h, 1))]).astype(np.float32)

    def render(self, R, t, rng, noise=2.0):
        w, h = self.size[0] * self.ss, self.size[1] * self.ss
        d = self.rays @ R.astype(np.float32)  # R^T x: the rays in world coordinates
        C = (-R.T @ t).astype(np.float32)
        lam = -C[2] / d[:, 2]
        mx = ((C[0] + lam * d[:, 0]) * self.s - 0.5).reshape(h, w)
        my = ((C[1] + lam * d[:, 1]) * self.s - 0.5).reshape(h, w)
        mx[(lam <= 0).reshape(h, w)] = -1e6
        big = cv2.remap(self.tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=110)
        img = cv2.resize(big, self.size, interpolation=cv2.INTER_AREA).astype(float)
        return np.clip(np.round(img + rng.normal(0, noise, img.shape)), 0, 255).astype(np.uint8)


def board_poses(n, rng, centre=(0.14, 0.10, 0.0)):
    """n camera poses (R, t) around the board, tilted 17..40 degrees, aimed at spread-out points."""
    centre = np.asarray(centre)
    out = []
    for i in range(n):
        ang, tilt, dist = 2 * np.pi * i / n + rng.uniform(-0.2, 0.2), rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.4)
        eye = centre + dist * np.array([np.sin(tilt) * np.cos(ang), np.sin(tilt) * np.sin(ang), -np.cos(tilt)])
        cam = CameraModel.look_at("v", SIZE, 600.0, eye, centre + np.r_[rng.uniform(-0.12, 0.12, 2), 0], up=(0, -1, 0))
        out.append((cam.R, cam.t))
    return out


@pytest.fixture(scope="module")
def charuco_views():
    pattern = parse_pattern(CHARUCO)
    rng = np.random.default_rng(3)
    renderer = BoardRenderer(pattern, TRUE_K, TRUE_DIST, SIZE)
    return pattern, [renderer.render(R, t, rng) for R, t in board_poses(12, rng)]


def test_chessboard_reproduces_opencv_published_figures(shared_data):
    images = sorted((shared_data / "chessboard").glob("left*.jpg"))
    assert len(images) == 13
    res = calibrate_intrinsics(images, parse_pattern("chessboard:9x6:1.0"), flags=0)
    assert not res.rejected and len(res.images_used) == 13
    assert abs(res.rms_px - PUBLISHED_RMS) < 0.01  # measured 0.196235
    K = res.camera.K
    np.testing.assert_allclose([K[0, 0], K[1, 1], K[0, 2], K[1, 2]], PUBLISHED_K, atol=1.0)  # measured <= 0.03 px
    assert np.abs(res.camera.dist - PUBLISHED_DIST).sum() < 0.01  # measured L1 0.0057
    # per-image errors: OpenCV's per-view figures agree with our own reprojection of its poses,
    # and pool back to the overall RMS
    n = np.array([len(res.corners[v].uv) for v in res.images_used])
    ours = np.array([np.sqrt(np.mean(np.sum(res.residuals_uv[v] ** 2, axis=1))) for v in res.images_used])
    np.testing.assert_allclose(ours, [res.per_image_rms_px[v] for v in res.images_used], rtol=1e-4)
    assert np.sqrt(np.sum(n * ours ** 2) / n.sum()) == pytest.approx(res.rms_px, rel=1e-4)
    assert 0.5 < res.coverage <= 1.0 and res.samples == 13 * 54


def test_charuco_recovers_a_known_camera(charuco_views):
    pattern, images = charuco_views
    res = calibrate_intrinsics(images, pattern, flags=cv2.CALIB_FIX_K3)
    assert len(res.images_used) == 12
    K = res.camera.K
    # measured over seeds 3-5: f within 1.1 px (0.2%), c within 1.9 px, k1 within 0.006, RMS 0.11-0.14 px
    np.testing.assert_allclose([K[0, 0], K[1, 1]], [TRUE_K[0, 0], TRUE_K[1, 1]], rtol=0.005)
    np.testing.assert_allclose([K[0, 2], K[1, 2]], [TRUE_K[0, 2], TRUE_K[1, 2]], atol=3.0)
    assert abs(res.camera.dist[0] - TRUE_DIST[0]) < 0.01 and abs(res.camera.dist[1] - TRUE_DIST[1]) < 0.03
    np.testing.assert_allclose(res.camera.dist[2:4], TRUE_DIST[2:4], atol=0.002)
    assert res.rms_px < 0.3
    # the estimate also explains where the true camera puts the corners across the area the board covered
    truth = CameraModel("t", SIZE, TRUE_K, TRUE_DIST)
    uv = np.concatenate([c.uv for c in res.corners.values()])
    rays = truth.undistort_points(uv)
    est = res.camera.normalized_to_pixels(distort_normalized(rays, res.camera.dist))
    assert np.percentile(np.hypot(*(est - uv).T), 95) < 3.0


def test_live_frames_keep_new_views_only(charuco_views):
    pattern, images = charuco_views
    col = IntrinsicsCollector(pattern, camera="oak0")
    blank = np.full(SIZE[::-1], 110, np.uint8)
    seq = 0
    for img in images:
        for repeat in range(2):  # the board held still for two frames: the second adds nothing
            assert (col.add(Frame("oak0", seq, 0, 0, img)) is not None) == (repeat == 0)
            seq += 1
        col.add(Frame("oak0", seq, 0, 0, blank))
        seq += 1
    assert len(col.views) == len(images) and col.seen == 3 * len(images)
    assert [v.view for v in col.views] == [f"frame{3 * i}" for i in range(len(images))]
    res = col.calibrate(flags=cv2.CALIB_FIX_K3)
    assert res.camera.name == "oak0"
    np.testing.assert_allclose(res.camera.K[0, 0], TRUE_K[0, 0], rtol=0.005)
    assert col.coverage == pytest.approx(res.coverage)


def test_corners_of_an_unseen_board_and_colour_and_16_bit_images(charuco_views):
    pattern, images = charuco_views
    grey = find_corners(images[0], pattern)
    colour = find_corners(cv2.cvtColor(images[0], cv2.COLOR_GRAY2BGR), pattern)
    deep = find_corners(images[0].astype(np.uint16) * 256, pattern)
    for c in (colour, deep):
        np.testing.assert_array_equal(c.ids, grey.ids)
        np.testing.assert_allclose(c.uv, grey.uv, atol=0.05)
    assert find_corners(np.full((480, 640), 128, np.uint8), pattern) is None
    assert find_corners(images[0], parse_pattern("chessboard:9x6:0.02")) is None


def test_pattern_nowhere_is_a_clear_error():
    blank = [np.full((480, 640), v, np.uint8) for v in (0, 128, 255)]
    with pytest.raises(CalibrationError, match=r"found in none of the 3 images"):
        calibrate_intrinsics(blank, parse_pattern("chessboard:9x6:0.025"))
    with pytest.raises(CalibrationError, match="no images"):
        calibrate_intrinsics([], parse_pattern("chessboard:9x6:0.025"))


def test_too_few_views(charuco_views):
    pattern, images = charuco_views
    with pytest.raises(CalibrationError, match=r"only 2 usable"):
        calibrate_intrinsics(images[:2], pattern)


def test_rejections_say_why(charuco_views, tmp_path):
    pattern, images = charuco_views
    big = cv2.resize(images[0], (800, 600))  # the board found, but at another size
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"not a png")
    # the odd-sized view comes first: the size most views share is the one calibrated
    r = calibrate_intrinsics([big, *images[:4]], pattern)
    assert r.camera.size == SIZE and len(r.images_used) == 4
    assert r.rejected == {"frame0": "image size 800x600 differs from the others' 640x480"}
    views = [big, cv2.resize(images[1], (800, 600)), images[2], str(bad), np.full((480, 640), 90, np.uint8)]
    with pytest.raises(CalibrationError, match=r"only 2 usable 800x600 image\(s\) of 5 \(1 unreadable, "
                                               r"1 without the board, 1 of another size\)") as info:
        calibrate_intrinsics(views, pattern)
    assert "\n" not in str(info.value)
    with pytest.raises(CalibrationError, match=r"none of the 2 images \(1 unreadable, 1 without the board\)"):
        calibrate_intrinsics([str(bad), np.zeros((480, 640), np.uint8)], pattern)


@pytest.mark.parametrize("spec, want", [
    ("chessboard:9x6:0.025", ("chessboard", 9, 6, 0.025)),
    ("CHESSBOARD:8X5:1", ("chessboard", 8, 5, 1.0)),
    ("charuco:7x5:0.04:0.03:4X4_50", ("charuco", 7, 5, 0.04)),
    ("charuco:11x8:0.03:0.022:DICT_5X5_100", ("charuco", 11, 8, 0.03)),
])
def test_parse_pattern(spec, want):
    p = parse_pattern(spec)
    assert (p.kind, p.cols, p.rows, p.square) == want
    assert parse_pattern(str(p)) == p


@pytest.mark.parametrize("spec, why", [
    ("chessboard:9x6", "not understood"), ("checker:9x6:1", "not understood"), ("chessboard:9by6:1", "COLSxROWS"),
    ("chessboard:9x6:big", "must be numbers"), ("chessboard:9x6:-1", "positive"), ("chessboard:6x6:1", "COLS != ROWS"),
    ("charuco:7x5:0.04:0.05:4X4_50", "smaller than square"), ("charuco:7x5:0.04:0.03:7X7_9", "unknown aruco"),
    ("charuco:20x20:0.04:0.03:4X4_50", "has 50"),
])
def test_bad_pattern_is_one_line(spec, why):
    with pytest.raises(CalibrationError, match=why) as info:
        parse_pattern(spec)
    assert "\n" not in str(info.value)


def test_coverage_fraction():
    # corners of the image and its centre: 5 of the 8x6 cells; NaN and outside points ignored
    uv = np.array([[0, 0], [639, 0], [0, 479], [639, 479], [320, 240], [np.nan, 3], [700, 10]], float)
    assert coverage_fraction(uv, (640, 480)) == pytest.approx(5 / 48)
    assert coverage_fraction(np.empty((0, 2)), (640, 480)) == 0.0


def test_models_beyond_five_terms_are_refused(charuco_views):
    pattern, images = charuco_views
    with pytest.raises(CalibrationError, match="5 distortion terms"):
        calibrate_intrinsics(images, pattern, flags=cv2.CALIB_RATIONAL_MODEL)
