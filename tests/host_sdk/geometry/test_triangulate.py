"""Multi-view DLT triangulation against exact synthetic projections (with lens distortion)."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from host_sdk.geometry.camera import CameraModel
from host_sdk.geometry.errors import GeometryError
from host_sdk.geometry.triangulate import normalized_observations, triangulate
from hw_mocks.scene.layout import ring_layout


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(0)
    cams = ring_layout(6)
    X = rng.uniform([-1, -1, 0.3], [1, 1, 1.8], (400, 3))
    return cams, X, np.stack([c.project(X) for c in cams])


def test_exact_observations_give_the_points(scene):
    cams, X, obs = scene
    tri = triangulate(obs, cams)
    assert np.abs(tri.points - X).max() < 1e-7
    assert np.nanmax(tri.residuals) < 1e-5
    assert np.all(tri.n_views == 6) and not tri.weak.any()


def test_missing_views_and_too_few(scene):
    cams, X, obs = scene
    obs = obs.copy()
    obs[2:, :100] = np.nan          # points 0..99 seen by cameras 0 and 1 only
    obs[1:, :10] = np.nan           # points 0..9 by camera 0 only
    tri = triangulate(obs, cams)
    assert np.all(np.isnan(tri.points[:10])) and np.all(tri.n_views[:10] == 1)
    assert np.abs(tri.points[10:] - X[10:]).max() < 1e-6
    assert np.isnan(tri.residuals[3, 50]) and tri.residuals[0, 50] < 1e-5


def test_noise_error_matches_geometry(scene):
    cams, X, obs = scene
    rng = np.random.default_rng(1)
    sigma = 0.1
    tri = triangulate(obs + rng.normal(0, sigma, obs.shape), cams)
    err = np.linalg.norm(tri.points - X, axis=1)
    # ~4 m away with f ~ 820 px: 0.1 px is ~0.5 mm per ray; six rays average it down
    assert 0.05e-3 < np.median(err) < 0.5e-3
    # residual norm over six views with three fitted coordinates: sqrt(2 sigma^2 (12 - 3) / 12)
    assert abs(tri.rms() / (sigma * np.sqrt(2 * 9 / 12)) - 1) < 0.05


def test_normalized_input_gives_the_same_points(scene):
    cams, X, obs = scene
    a = triangulate(obs, cams)
    b = triangulate(normalized_observations(obs, cams), cams, normalized=True)
    assert np.allclose(a.points, b.points, atol=1e-9)
    assert np.allclose(a.residuals, b.residuals, atol=1e-4)


def test_small_baseline_warns(caplog):
    a = CameraModel.look_at("a", (1280, 800), 800.0, (0, -5, 1), (0, 0, 1))
    b = CameraModel.look_at("b", (1280, 800), 800.0, (0.05, -5, 1), (0, 0, 1))
    X = np.array([[0.0, 0.0, 1.0], [0.1, 0.2, 1.2]])
    obs = np.stack([a.project(X), b.project(X)])
    with caplog.at_level(logging.WARNING):
        tri = triangulate(obs, [a, b])
    assert tri.weak.all() and tri.angle_deg.max() < 1.0
    assert "baseline too small" in caplog.text
    assert np.allclose(tri.points, X, atol=1e-6)     # exact data still triangulates
    caplog.clear()
    cams = ring_layout(2)
    with caplog.at_level(logging.WARNING):
        tri = triangulate(np.stack([c.project(X) for c in cams]), cams)
    assert not tri.weak.any() and not caplog.text


def test_bad_shape_is_one_clear_error(scene):
    cams, X, obs = scene
    with pytest.raises(GeometryError, match=r"\(C, N, 2\) with C = 6"):
        triangulate(obs[:5], cams)
    with pytest.raises(GeometryError, match="min_views"):
        triangulate(obs, cams, min_views=1)
