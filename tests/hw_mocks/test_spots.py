"""hw_mocks.spots.spread_points: inside the margin, apart by the gap, reproducible; an impossible request is an error."""

import numpy as np
import pytest

from hw_mocks.spots import spread_points


def test_points_are_inside_and_apart():
    pts = spread_points(np.random.default_rng(1), 40, margin=12, gap=20.0, size=(1280, 800))
    assert pts.shape == (40, 2)
    assert pts.min() >= 12 and pts[:, 0].max() <= 1280 - 12 and pts[:, 1].max() <= 800 - 12
    d = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
    assert d[np.triu_indices(40, 1)].min() > 20.0
    np.testing.assert_array_equal(pts, spread_points(np.random.default_rng(1), 40))


def test_impossible_request_is_an_error():
    # a 44x44 image with margin 12 leaves a 20x20 square: at most 4 points more than 20 px apart
    with pytest.raises(ValueError, match=r"placed only \d of 10 points"):
        spread_points(np.random.default_rng(0), 10, size=(44, 44))
