"""Marker positions for synthetic frames: points spread over an image, far enough apart to be separate blobs.

Used by the vision tests and by benchmarks/bench_detection.py to lay out the spots that
hw_mocks.render.SpotRenderer draws.
"""

from __future__ import annotations

import numpy as np

__all__ = ["spread_points"]

_TRIES_PER_POINT = 1000  # rejection sampling: give up, rather than loop for ever, on an impossible request


def spread_points(rng: np.random.Generator, n: int, margin: float = 12, gap: float = 20.0,
                  size: tuple[int, int] = (1280, 800)) -> np.ndarray:
    """n points -> (n, 2) pixel positions (x, y) at least margin px inside a size = (W, H) image and
    more than gap px from each other, drawn uniformly by rejection.

    ValueError when n points do not fit (the image is too small for that gap).
    """
    if n < 0 or size[0] <= 2 * margin or size[1] <= 2 * margin:
        raise ValueError(f"spread_points: need n >= 0 and an image larger than twice the margin, got n={n}, "
                         f"size={size}, margin={margin}")
    pts = np.zeros((0, 2))
    tries = 0
    while len(pts) < n:
        tries += 1
        if tries > _TRIES_PER_POINT * (n + 1):
            raise ValueError(f"spread_points: placed only {len(pts)} of {n} points {gap} px apart in a {size[0]}x"
                             f"{size[1]} image; ask for fewer points or a smaller gap")
        p = rng.uniform(margin, (size[0] - margin, size[1] - margin))
        if not len(pts) or np.min(np.hypot(*(pts - p).T)) > gap:
            pts = np.vstack([pts, p])
    return pts
