"""Camera layouts for the synthetic rig: a ring of cameras round the capture volume.

Every camera is a ``host_sdk.geometry.CameraModel`` (OpenCV conventions): placed on a circle
at alternating heights, aimed at the volume centre, with a wide-angle lens's radial and
tangential distortion. A seeded per-camera spread (focal length, principal point,
distortion, aim) makes the cameras differ the way units of one model do, so that a
calibration that assumed them identical would fail.
"""

from __future__ import annotations

import zlib

import numpy as np

from host_sdk.geometry.camera import CameraModel

from .motion import SceneError

__all__ = ["DEFAULT_DIST", "ring_layout"]

# k1 k2 p1 p2 k3 of a 3.x mm M12 lens on a 1/4" sensor: barrel, a little decentring.
DEFAULT_DIST = (-0.28, 0.09, 0.0008, -0.0005, -0.012)


def ring_layout(n: int = 8, radius: float = 4.0, heights=(2.4, 1.6), target=(0.0, 0.0, 0.9),
                size: tuple[int, int] = (1280, 800), f_px: float = 820.0, dist=DEFAULT_DIST,
                seed: int = 0, spread: float = 1.0, names: list[str] | None = None) -> list[CameraModel]:
    """n cameras on a circle of radius m, heights cycling through heights, aimed at target.

    spread scales the per-camera variation (0: identical lenses, exact aim): focal length
    ±1.5 %, principal point ±8 px, k1 ±0.02, k2 ±0.01, p1 p2 ±3e-4, aim ±0.15 m at the target.
    names default to cam0..cam{n-1}, as the SimRig names its cameras.
    """
    if not 1 <= n <= 64:
        raise SceneError(f"a ring layout has 1..64 cameras, not {n}")
    if not radius > 0 or not f_px > 0:
        raise SceneError(f"ring radius {radius} m and focal length {f_px} px must be positive")
    names = names or [f"cam{i}" for i in range(n)]
    if len(names) != n:
        raise SceneError(f"{len(names)} names for {n} cameras")
    heights = np.atleast_1d(np.asarray(heights, float))
    w, h = size
    cams = []
    for i, name in enumerate(names):
        # Seeded per camera name, so one camera's model does not change when the rig grows.
        rng = np.random.default_rng(zlib.crc32(f"layout-{seed}-{name}".encode()))
        u = lambda lim: spread * rng.uniform(-lim, lim)  # noqa: E731
        a = 2 * np.pi * i / n
        eye = np.array([radius * np.cos(a), radius * np.sin(a), heights[i % len(heights)]])
        aim = np.asarray(target, float) + np.array([u(0.15), u(0.15), u(0.15)])
        f = f_px * (1 + u(0.015))
        d = np.asarray(dist, float) + np.array([u(0.02), u(0.01), u(3e-4), u(3e-4), u(0.004)])
        cam = CameraModel.look_at(name, size, f, eye, aim, dist=d,
                                  principal=((w - 1) / 2 + u(8), (h - 1) / 2 + u(8)))
        cam.K[1, 1] = f * (1 + u(0.002))  # square pixels, to a fraction of a percent
        cams.append(cam)
    return cams
