"""CameraModel against OpenCV's own projection and undistortion."""

import cv2
import numpy as np
import pytest

from host_sdk.geometry.camera import CameraModel, look_at_rotation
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
