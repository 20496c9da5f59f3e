"""Relative pose from the essential matrix against the true relative pose of two ring cameras."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from host_sdk.geometry.errors import CalibrationError
from host_sdk.geometry.essential import relative_pose, relative_pose_pixels
from hw_mocks.scene.layout import ring_layout


def true_relative(a, b):
    R = b.R @ a.R.T
    t = b.t - R @ a.t
    return R, t / np.linalg.norm(t)


def angle_deg(R):
    return np.degrees(np.linalg.norm(cv2.Rodrigues(R)[0]))


@pytest.fixture(scope="module")
def pair():
    cams = ring_layout(8)
    a, b = cams[0], cams[2]           # 90 degrees apart on the ring
    rng = np.random.default_rng(0)
    X = rng.uniform([-1.2, -1.2, 0.3], [1.2, 1.2, 1.9], (600, 3))
    ua, ub = a.project(X), b.project(X)
    ok = a.in_image(ua) & b.in_image(ub)
    return a, b, ua[ok], ub[ok]


def test_pose_from_noisy_points_with_outliers(pair):
    a, b, ua, ub = pair
    rng = np.random.default_rng(1)
    ua = ua + rng.normal(0, 0.1, ua.shape)
    ub = ub + rng.normal(0, 0.1, ub.shape)
    bad = rng.choice(len(ub), len(ub) // 5, replace=False)
    ub[bad] = rng.uniform(0, 800, (len(bad), 2))               # 20% wrong matches
    ub[3] = np.nan                                             # and one missed sighting
    rel = relative_pose_pixels(ua, ub, a, b, threshold_px=1.0)
    R, t = true_relative(a, b)
    assert angle_deg(rel.R @ R.T) < 0.05
    assert np.degrees(np.arccos(np.clip(rel.t @ t, -1, 1))) < 0.2
    assert abs(np.linalg.norm(rel.t) - 1) < 1e-12
    good = np.setdiff1d(np.arange(len(ub)), np.r_[bad, 3])
    assert rel.inliers[good].mean() > 0.97 and rel.inliers[bad].mean() < 0.05 and not rel.inliers[3]


def test_too_few_or_mismatched_points(pair):
    a, b, ua, ub = pair
    xa, xb = a.undistort_points(ua), b.undistort_points(ub)
    with pytest.raises(CalibrationError, match="only 5 shared observations"):
        relative_pose(xa[:5], xb[:5])
    with pytest.raises(CalibrationError, match="same shape"):
        relative_pose(xa[:20], xb[:21])
