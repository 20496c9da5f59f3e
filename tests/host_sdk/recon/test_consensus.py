"""View selection by consensus (correspondence.triangulate_consistent) against truth.

The case it is for: two cameras' centroids pulled off together (each spot merged with a
neighbour's) agree with each other on a wrong point, and dropping the worst view one at a time
from all of them ends on that pair.
"""

from __future__ import annotations

import numpy as np

from host_sdk.recon import CameraPack, triangulate_many
from host_sdk.recon.correspondence import CorrespondParams, triangulate_consistent
from hw_mocks.scene.layout import ring_layout

CAMS = ring_layout(8)
PACK = CameraPack.from_cameras(CAMS)
MAX_PX = CorrespondParams().max_px


def points_and_views(n: int, seed: int, sigma: float = 0.05):
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-1.0, 1.0, n), rng.uniform(-1.0, 1.0, n), rng.uniform(0.2, 1.8, n)])
    obs = PACK.project(X)
    obs[~PACK.in_image(obs)] = np.nan
    return X, obs + rng.normal(0, sigma, obs.shape), rng


def with_a_wrong_pair(X, obs, rng, offset_m=(0.004, 0.010)):
    """Two of each point's views replaced by the projections of one wrong point (a few mm away)."""
    obs = obs.copy()
    bad = np.zeros(obs.shape[:2], bool)
    for i in range(len(X)):
        seen = np.flatnonzero(np.isfinite(obs[:, i, 0]))
        two = rng.choice(seen, 2, replace=False)
        d = rng.normal(size=3)
        Y = X[i] + rng.uniform(*offset_m) * d / np.linalg.norm(d)
        obs[two, i] = PACK.project(Y[None])[two, 0] + rng.normal(0, 0.05, (2, 2))
        bad[two, i] = True
    return obs, bad


def test_a_wrong_pair_among_good_views_is_dropped_and_the_good_views_kept():
    X, obs, rng = points_and_views(3000, seed=4)
    four = np.isfinite(obs[..., 0]).sum(axis=0) >= 4  # two good views left at least
    X, obs = X[four], obs[:, four]
    obs, bad = with_a_wrong_pair(X, obs, rng)
    tri = triangulate_consistent(obs, PACK, max_px=MAX_PX)
    err = np.linalg.norm(tri.points - X, axis=1)
    good = np.isfinite(obs[..., 0]) & ~bad
    # a wrong view within max_px of the true point's image cannot be told from a good one; one
    # twice as far off must go wherever three good views outvote the wrong pair
    off = np.linalg.norm(obs - PACK.project(X), axis=2)
    three = good.sum(axis=0) >= 3
    assert not (tri.used & bad & (off > 2 * MAX_PX))[:, three].any()
    assert (tri.used & good)[:, three].sum() >= 0.999 * good[:, three].sum()  # and the good views stay
    assert np.max(err[three]) < 1.5e-3 and np.sqrt(np.mean(err[three] ** 2)) < 0.3e-3
    # with two good views the two pairs tie on size, and the smaller residual decides
    assert np.mean(err < 1.5e-3) > 0.98
    # leave-one-out alone keeps a wrong view far off on a good share of these points
    loo = triangulate_many(obs, PACK, max_px=MAX_PX, warn=False)
    assert (loo.used & bad & (off > 2 * MAX_PX))[:, three].any(axis=0).mean() > 0.05


def test_without_outliers_it_is_triangulate_many():
    X, obs, _ = points_and_views(2000, seed=5)
    a = triangulate_consistent(obs, PACK, max_px=MAX_PX)
    b = triangulate_many(obs, PACK, max_px=MAX_PX, warn=False)
    assert np.array_equal(a.used, b.used)
    assert np.array_equal(a.points, b.points, equal_nan=True)


def test_one_outlier_view_as_leave_one_out_and_nan_where_no_views_agree():
    X, obs, rng = points_and_views(500, seed=6)
    three = np.isfinite(obs[..., 0]).sum(axis=0) >= 3
    X, obs = X[three], obs[:, three]
    first = np.argmax(np.isfinite(obs[..., 0]), axis=0)
    obs[first, np.arange(len(X))] += 6.0  # px: another marker's spot
    tri = triangulate_consistent(obs, PACK, max_px=MAX_PX)
    assert not tri.used[first, np.arange(len(X))].any()
    assert np.max(np.linalg.norm(tri.points - X, axis=1)) < 2e-3
    # two views 6 px apart from any point: nothing consistent, no point
    two = np.full((len(CAMS), 1, 2), np.nan)
    two[0, 0], two[1, 0] = obs[0, 0] if np.isfinite(obs[0, 0, 0]) else (640, 400), (10.0, 10.0)
    assert np.isnan(triangulate_consistent(two, PACK, max_px=MAX_PX).points).all()
