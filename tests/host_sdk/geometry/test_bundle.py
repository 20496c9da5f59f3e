"""Bundle adjustment against ground truth and against itself: the numpy projection Jacobian
against cv2.projectPoints, the reduced and full methods at the same minimum, intrinsics refined,
outliers held off by the robust loss, and the gauge checks."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from host_sdk.geometry.bundle import bundle_adjust, project_with_jacobian
from host_sdk.geometry.camera import CameraModel
from host_sdk.geometry.errors import CalibrationError
from host_sdk.geometry.triangulate import triangulate
from hw_mocks.scene.layout import ring_layout
from test_wand import WAND, pose_errors, wand_observations


def perturbed(cameras, seed: int, mm: float = 20.0, deg: float = 0.5):
    """Cameras 1.. moved by about mm and turned by about deg; camera 0 (the gauge) kept."""
    rng = np.random.default_rng(seed)
    out = [cameras[0]]
    for cam in cameras[1:]:
        dR = cv2.Rodrigues(np.radians(deg) * rng.normal(size=3) / np.sqrt(3))[0]
        out.append(CameraModel(cam.name, cam.size, cam.K, cam.dist, dR @ cam.R, cam.t + 1e-3 * mm * rng.normal(size=3) / np.sqrt(3)))
    return out


def start_points(obs, cameras):
    C, F, M, _ = obs.shape
    return triangulate(obs.reshape(C, F * M, 2), cameras, min_angle_deg=0.0).points.reshape(F, M, 3)


def test_projection_jacobian_matches_opencv():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(40, 3)) + [0, 0, 4]
    rvec, t = np.array([0.1, -0.2, 0.3]), np.array([0.1, 0.2, -0.3])
    K = np.array([[900.0, 0, 640], [0, 905, 400], [0, 0, 1]])
    dist = np.array([-0.28, 0.09, 0.0008, -0.0005, -0.012])
    uv, dX, J = project_with_jacobian(X, rvec, t, K, dist)
    ref, Jref = cv2.projectPoints(X, rvec, t, K, dist)
    assert np.allclose(uv, ref.reshape(-1, 2), atol=1e-9)
    assert np.allclose(J.reshape(-1, 15), Jref, rtol=1e-9, atol=1e-7)
    assert np.allclose(dX.reshape(-1, 3), Jref[:, 3:6] @ cv2.Rodrigues(rvec)[0], atol=1e-7)


@pytest.fixture(scope="module")
def small():
    truth = ring_layout(4)
    _, obs = wand_observations(truth, 150, 0.05, seed=3)
    return truth, obs, perturbed(truth, 1)


@pytest.mark.parametrize("method,jac", [("full", "analytic"), ("full", "2-point")])
def test_reduced_and_full_reach_the_same_minimum(small, method, jac):
    truth, obs, start = small
    pairs, dists = WAND.pairs()
    red = bundle_adjust(start, obs, start_points(obs, start), pairs=pairs, distances=dists)
    full = bundle_adjust(start, obs, start_points(obs, start), pairs=pairs, distances=dists, method=method, jac=jac)
    assert abs(red.cost - full.cost) <= 1e-6 * full.cost
    for a, b in zip(red.cameras, full.cameras):
        assert np.linalg.norm(a.center - b.center) < 2e-6
    assert np.nanmax(np.abs(red.points - full.points)) < 2e-6
    d_mm, d_deg = pose_errors(red.cameras, truth)      # camera 0 fixed at its true pose: the world frame
    assert d_mm.max() < 1.0 and d_deg.max() < 0.05


def test_intrinsics_refined_from_a_wrong_start():
    truth = ring_layout(6)
    X, obs = wand_observations(truth, 800, 0.05, seed=8)
    X = X.reshape(-1, 3)
    start = perturbed(truth, 2, mm=10.0, deg=0.2)
    wrong = []
    for i, cam in enumerate(start):
        K = cam.K.copy()
        K[0, 0] *= 1.01
        K[1, 1] *= 1.01
        K[0, 2] += 3.0 * (-1) ** i
        d = cam.dist.copy()
        d[0] += 0.01
        wrong.append(CameraModel(cam.name, cam.size, K, d, cam.R, cam.t))
    pairs, dists = WAND.pairs()
    res = bundle_adjust(wrong, obs, start_points(obs, wrong), pairs=pairs, distances=dists, refine_intrinsics=True)
    for a, b in zip(res.cameras, truth):
        assert abs(a.K[0, 0] / b.K[0, 0] - 1) < 5e-4
        assert abs(a.K[0, 2] - b.K[0, 2]) < 0.5 and abs(a.K[1, 2] - b.K[1, 2]) < 0.5
        # f, c, k1, k2 and the pose trade off a little; what matters is where the true points land
        assert np.abs(a.project(X) - b.project(X)).max() < 0.15, np.abs(a.project(X) - b.project(X)).max()
    d_mm, d_deg = pose_errors(res.cameras, truth)
    assert d_mm.max() < 2.0 and d_deg.max() < 0.05
    assert res.rms < 0.05 * np.sqrt(2)


def test_robust_loss_holds_off_outliers(small):
    truth, obs, start = small
    obs = obs.copy()
    rng = np.random.default_rng(5)
    seen = np.argwhere(np.all(np.isfinite(obs), axis=3))
    bad = seen[rng.choice(len(seen), len(seen) // 50, replace=False)]
    obs[bad[:, 0], bad[:, 1], bad[:, 2]] += rng.normal(0, 15.0, (len(bad), 2))      # 2% gross mismatches
    pairs, dists = WAND.pairs()
    kw = dict(pairs=pairs, distances=dists)
    robust = bundle_adjust(start, obs, start_points(obs, start), loss="soft_l1", f_scale_px=0.5, **kw)
    plain = bundle_adjust(start, obs, start_points(obs, start), loss="linear", **kw)
    e_robust = pose_errors(robust.cameras, truth)[0].max()
    e_plain = pose_errors(plain.cameras, truth)[0].max()
    assert e_robust < 2.0 and e_robust < e_plain / 10, (e_robust, e_plain)


def test_gauge_and_shape_errors(small):
    truth, obs, start = small
    P = start_points(obs, start)
    with pytest.raises(CalibrationError, match="scale is free"):
        bundle_adjust(start, obs, P)
    with pytest.raises(CalibrationError, match=r"\(G=150, M=3, 3\)"):
        bundle_adjust(start, obs, P[:10], pairs=[(0, 2)], distances=[0.5])
    with pytest.raises(CalibrationError, match="loss"):
        bundle_adjust(start, obs, P, pairs=[(0, 2)], distances=[0.5], loss="tukey")
    two_fixed = bundle_adjust(truth, obs, start_points(obs, truth), fixed_cameras=(0, 1))
    assert np.allclose(two_fixed.cameras[1].t, truth[1].t)
