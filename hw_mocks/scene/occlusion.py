"""Which markers a camera cannot see because the body is in the way: segment-capsule tests.

A capsule (segment a-b, radius r) hides a marker from a camera when the line of sight, the
segment from the camera centre to the marker, comes closer than r to the capsule's axis. A
marker that is itself inside a capsule (a hand resting on the hip) is not hidden by it: it
sits on that surface, and the capsules are only a rough stand-in for the body's shape.
"""

from __future__ import annotations

import numpy as np

__all__ = ["segment_distance", "point_segment_distance", "occluded"]


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Broadcast (..., 3) points, (..., 3) segment ends -> (...) distances m."""
    d = b - a
    dd = np.einsum("...k,...k->...", d, d)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(dd > 0, np.einsum("...k,...k->...", p - a, d) / dd, 0.0)
    w = np.clip(w, 0.0, 1.0)
    return np.linalg.norm(p - (a + w[..., None] * d), axis=-1)


def segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Broadcast (..., 3) segments p0-p1 and q0-q1 -> (...) closest distance m (clamped, Ericson §5.1.9)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.einsum("...k,...k->...", d1, d1)
    e = np.einsum("...k,...k->...", d2, d2)
    f = np.einsum("...k,...k->...", d2, r)
    c = np.einsum("...k,...k->...", d1, r)
    b = np.einsum("...k,...k->...", d1, d2)
    denom = a * e - b * b
    with np.errstate(invalid="ignore", divide="ignore"):
        # Parallel segments (denom ~ 0): any s works, take 0 and let the clamps below settle t.
        s = np.where(denom > 1e-12 * np.maximum(a * e, 1e-30), np.clip((b * f - c * e) / denom, 0, 1), 0.0)
        t = np.where(e > 0, (b * s + f) / e, 0.0)
        # t outside [0, 1]: clamp it and recompute s for that end of q.
        s = np.where(t < 0, np.clip(np.where(a > 0, -c / a, 0.0), 0, 1),
                     np.where(t > 1, np.clip(np.where(a > 0, (b - c) / a, 0.0), 0, 1), s))
    t = np.clip(t, 0, 1)
    return np.linalg.norm((p0 + s[..., None] * d1) - (q0 + t[..., None] * d2), axis=-1)


def occluded(eye: np.ndarray, points: np.ndarray, cap_a: np.ndarray, cap_b: np.ndarray,
             radii: np.ndarray) -> np.ndarray:
    """(C, 3) or (3,) camera centres, (M, 3) points, (B, 3), (B, 3), (B,) capsules -> (C, M) or (M,) bool.

    True where some capsule hides the point from the camera. NaN points are not hidden
    (they do not exist; the caller masks them separately).
    """
    eye = np.asarray(eye, float)
    single = eye.ndim == 1
    eye = np.atleast_2d(eye)[:, None, None, :]  # (C, 1, 1, 3)
    pts = np.asarray(points, float)[None, :, None, :]  # (1, M, 1, 3)
    a, b = cap_a[None, None], cap_b[None, None]  # (1, 1, B, 3)
    r = np.asarray(radii, float)
    inside = point_segment_distance(pts, a, b) < r  # (1, M, B)
    hidden = (segment_distance(eye, pts, a, b) < r) & ~inside
    out = hidden.any(axis=-1)
    return out[0] if single else out
