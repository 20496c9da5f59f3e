"""The seed's DLT: exact without noise, within stated tolerances with noise and distortion, clear errors."""

import numpy as np
import pytest

from host_sdk.geometry.calibration import QualityGates
from host_sdk.geometry.camera import CameraModel
from host_sdk.geometry.dlt import decompose_projection, dlt_camera, dlt_linear
from host_sdk.geometry.errors import CalibrationError


def _camera(dist=(-0.2, 0.05, 0, 0, 0)) -> CameraModel:
    cam = CameraModel.look_at("c", (1280, 800), 1000.0, [4.0, -3.0, 2.0], [0, 0, 1.0], dist=dist)
    cam.K[1, 1], cam.K[0, 2], cam.K[1, 2] = 1010.0, 640.3, 395.2
    return cam


def _points(cam, n, rng):
    """n surveyed points in a 3 x 3 x 2 m capture volume that the camera sees."""
    X = rng.uniform([-1.5, -1.5, 0], [1.5, 1.5, 2], (4 * n, 3))
    X = X[cam.in_image(cam.project(X), margin=5)][:n]
    assert len(X) == n
    return X


def _rotation_deg(A, B):
    return np.degrees(np.arccos(np.clip((np.trace(A @ B.T) - 1) / 2, -1, 1)))


def test_exact_without_noise():
    cam = _camera()
    X = _points(cam, 20, np.random.default_rng(1))
    res = dlt_camera(X, cam.project(X), cam.size)
    np.testing.assert_allclose(res.camera.K, cam.K, atol=1e-6)
    np.testing.assert_allclose(res.camera.dist, cam.dist, atol=1e-9)
    np.testing.assert_allclose(res.camera.R, cam.R, atol=1e-9)
    np.testing.assert_allclose(res.camera.t, cam.t, atol=1e-9)
    assert res.rms_px < 1e-8 and res.rms_linear_px > 0.5  # the linear 11 cannot model the distortion


def test_linear_dlt_is_exact_for_a_pinhole_with_skew():
    cam = _camera(dist=(0, 0, 0, 0, 0))
    cam.K[0, 1] = 2.5  # the DLT's 11 parameters include skew
    X = _points(cam, 6, np.random.default_rng(2))  # the minimum
    P = dlt_linear(X, cam.project(X))
    np.testing.assert_allclose(P / P[2, 3], cam.P / cam.P[2, 3], rtol=1e-8, atol=1e-8)
    K, R, t = decompose_projection(P)
    np.testing.assert_allclose(K, cam.K, atol=1e-6)
    np.testing.assert_allclose(R, cam.R, atol=1e-9)
    np.testing.assert_allclose(t, cam.t, atol=1e-8)


@pytest.mark.parametrize("scale", [3.7, -0.02])
def test_decomposition_signs(scale):
    cam = _camera()
    K, R, t = decompose_projection(scale * cam.P)  # P is known only up to scale and sign
    assert K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] == pytest.approx(1)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(K, cam.K, atol=1e-8)
    np.testing.assert_allclose(R, cam.R, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_noisy_points_recover_the_camera(seed):
    rng = np.random.default_rng(seed)
    cam = _camera()
    X = _points(cam, 60, rng)
    uv = cam.project(X) + rng.normal(0, 0.2, (len(X), 2))
    res = dlt_camera(X, uv, cam.size)
    est = res.camera
    # measured over seeds 0-3: f within 1.8 px, c within 4 px, rotation 0.24 deg, centre 7.4 mm, k1 0.026
    np.testing.assert_allclose([est.K[0, 0], est.K[1, 1]], [cam.K[0, 0], cam.K[1, 1]], rtol=0.005)
    np.testing.assert_allclose(est.K[:2, 2], cam.K[:2, 2], atol=8.0)
    assert abs(est.K[0, 1]) < 2.0
    assert _rotation_deg(est.R, cam.R) < 0.5
    assert np.linalg.norm(est.center - cam.center) < 0.015
    assert abs(est.dist[0] - cam.dist[0]) < 0.05
    # 0.2 px per axis: an RMS of sqrt(2) * 0.2 = 0.28 px less the 13 fitted parameters' share
    assert 0.2 < res.rms_px < 0.36 and res.rms_px < 0.5 * res.rms_linear_px
    assert np.linalg.det(est.R) == pytest.approx(1.0) and est.K[0, 0] > 0 and est.K[1, 1] > 0
    # what matters downstream: fresh points in the volume reproject where the true camera puts them
    Y = _points(cam, 200, rng)
    assert np.percentile(np.hypot(*(est.project(Y) - cam.project(Y)).T), 95) < 1.0
    r = res.residuals()
    assert r.samples == len(X) and r.rms_px == res.rms_px and 0 < r.coverage <= 1
    cal = res.to_calibration()
    assert cal.method == "dlt" and cal.cameras["dlt"] is est
    # one view of 60 points passes the DLT's gates except, for some seeds, coverage (the volume's
    # points reach 31-40% of the image); the chessboard's gates would want more views and points
    assert all("cover" in w for w in cal.quality_warnings())
    assert any("views" in w for w in cal.quality_warnings(QualityGates()))


def test_fewer_than_six_points():
    cam = _camera()
    X = _points(cam, 5, np.random.default_rng(0))
    with pytest.raises(CalibrationError, match=r"at least 6 known points.*got 5"):
        dlt_camera(X, cam.project(X), cam.size)


def test_coplanar_points():
    cam = _camera()
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-1, 1, (30, 2)), np.full(30, 0.5)]
    with pytest.raises(CalibrationError, match="coplanar"):
        dlt_camera(X, cam.project(X), cam.size)
    # a tilted plane is just as flat
    R = CameraModel.look_at("p", (10, 10), 1, [1, 2, 3], [0, 0, 0]).R
    with pytest.raises(CalibrationError, match="coplanar"):
        dlt_linear(X @ R.T, cam.project(X))


def test_nan_and_shape_errors():
    cam = _camera()
    X = _points(cam, 10, np.random.default_rng(0))
    uv = cam.project(X)
    uv[3, 1] = np.nan
    with pytest.raises(CalibrationError, match=r"NaN/inf in 1 row\(s\) \(first: \[3\]\)"):
        dlt_camera(X, uv, cam.size)
    with pytest.raises(CalibrationError, match=r"\(N, 3\) world points and \(N, 2\) image points"):
        dlt_camera(X[:, :2], uv, cam.size)
    behind = 2 * cam.center - X  # the same rays, through the centre to the far side
    with pytest.raises(CalibrationError, match="10 of the points behind the camera"):
        dlt_camera(behind, cam.project(X), cam.size)
