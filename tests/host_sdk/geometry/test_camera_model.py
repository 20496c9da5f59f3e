"""CameraModel against OpenCV's own projection and undistortion."""

import cv2
import numpy as np
import pytest

from host_sdk.geometry.camera import CameraModel, fold_radius, look_at_rotation
from host_sdk.geometry.errors import GeometryError

DIST = [-0.25, 0.08, 0.0015, -0.002, -0.01]


def _camera() -> CameraModel:
    return CameraModel.look_at("c", (1280, 800), 900.0, eye=[3.0, -1.0, 2.2], target=[0, 0, 1.0], dist=DIST)


def test_projection_matches_opencv_with_distortion():
    cam = _camera()
    X = np.random.default_rng(0).uniform(-1, 1, (200, 3)) + [0, 0, 1]
    rvec, _ = cv2.Rodrigues(cam.R)
    ref, _ = cv2.projectPoints(X, rvec, cam.t, cam.K, cam.dist)
    np.testing.assert_allclose(cam.project(X), ref.reshape(-1, 2), atol=1e-9)


def test_pose_conventions():
    cam = _camera()
    np.testing.assert_allclose(cam.center, [3.0, -1.0, 2.2], atol=1e-12)
    np.testing.assert_allclose(cam.R @ cam.R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(cam.R) == pytest.approx(1.0)
    # The target projects to the principal point; up in the world is up (smaller v) in the image.
    c = cam.project(np.array([[0, 0, 1.0], [0, 0, 1.2]]))
    np.testing.assert_allclose(c[0], cam.K[:2, 2], atol=1e-9)
    assert c[1, 1] < c[0, 1]


def test_behind_camera_is_nan_and_undistort_inverts():
    cam = _camera()
    behind = cam.center + 2 * (cam.center - np.array([0, 0, 1.0]))
    assert np.isnan(cam.project(behind[None])).all()
    X = np.random.default_rng(1).uniform(-0.8, 0.8, (100, 3)) + [0, 0, 1]
    uv = cam.project(X)
    uv[3] = np.nan
    xn = cam.undistort_points(uv)
    xc = cam.to_camera(X)
    ok = np.arange(100) != 3
    np.testing.assert_allclose(xn[ok], xc[ok, :2] / xc[ok, 2:], atol=1e-9)
    assert np.isnan(xn[3]).all()


def test_degenerate_look_at_is_refused():
    with pytest.raises(GeometryError, match="same point"):
        look_at_rotation([1, 1, 1], [1, 1, 1])
    with pytest.raises(GeometryError, match="parallel"):
        look_at_rotation([0, 0, 3], [0, 0, 0])


def test_four_distortion_terms_mean_k3_zero_and_other_lengths_are_refused():
    cam4 = CameraModel("c", (1280, 800), np.diag([900.0, 900.0, 1.0]) + [[0, 0, 640], [0, 0, 400], [0, 0, 0]],
                       dist=[-0.3, 0.1, 0.001, 0.001])
    np.testing.assert_array_equal(cam4.dist, [-0.3, 0.1, 0.001, 0.001, 0.0])
    X = np.array([[0.5, 0.3, 1.0]])
    ref, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), cam4.K, np.array([-0.3, 0.1, 0.001, 0.001]))
    np.testing.assert_allclose(cam4.project(X), ref.reshape(-1, 2), atol=1e-9)
    with pytest.raises(GeometryError, match="4 or 5 coefficients"):
        CameraModel("c", (10, 10), np.eye(3), dist=[0.1, 0.2, 0.3])


def test_points_beyond_the_distortion_fold_are_not_imaged():
    # k1 < 0 makes r * (1 + k1 r^2) turn back at r = 1 / sqrt(-3 k1): a point 69 deg off-axis
    # would otherwise land inside the image, on the wrong side.
    cam = CameraModel("c", (1280, 800), [[500.0, 0, 640], [0, 500.0, 400], [0, 0, 1]], dist=[-0.3, 0, 0, 0, 0])
    r_fold = fold_radius(cam.dist)
    assert r_fold == pytest.approx(1 / np.sqrt(0.9), abs=2e-3)
    inside, beyond = 0.9 * r_fold, 1.5 * r_fold
    uv = cam.project(np.array([[inside, 0, 1.0], [beyond, 0, 1.0]]))
    assert np.isfinite(uv[0]).all() and uv[0, 0] > 640
    assert np.isnan(uv[1]).all()
    assert fold_radius(np.zeros(5)) == np.inf
