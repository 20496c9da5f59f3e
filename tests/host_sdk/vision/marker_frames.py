"""Helpers shared by the vision tests (imported by name: pytest puts this folder on sys.path)."""

import numpy as np


def spread_points(rng, n, margin=12, gap=20.0, size=(1280, 800)):
    """n points inside the frame, at least gap px apart (separate blobs)."""
    pts = np.zeros((0, 2))
    while len(pts) < n:
        p = rng.uniform(margin, (size[0] - margin, size[1] - margin))
        if not len(pts) or np.min(np.hypot(*(pts - p).T)) > gap:
            pts = np.vstack([pts, p])
    return pts
