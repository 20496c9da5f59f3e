"""The synthetic scene: every marker that exists, where it is at any time, and what hides it.

    scene = Scene.default()                      # procedural walker + L-frame, no data files
    scene = Scene.default(bvh="131_01.bvh")      # markers on a real take
    scene = Scene.calibration(seed=3)            # wand waved through the volume + L-frame
    scene = Scene.sweep(seed=3)                  # an operator sweeping the whole studio with it
    xyz = scene.markers_at(t)                    # (..., M, 3) m, NaN where a marker is absent
    scene.labels                                 # M labels, e.g. 'LFHD', 'WAND2', 'LFRAME_X'

A scene is parts (``BodyMarkers``, ``Wand``, ``LFrame``, or anything with ``labels``,
``radius`` (M,) m and ``positions_at(t) -> (..., M, 3)``); parts with ``capsules_at`` hide
markers from cameras. Ground truth is the scene itself: it is pure (no state changes on
sampling) and deterministic for its seed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from .markerset import BodyMarkers
from .motion import SceneError, SkeletonMotion
from .sweep import WandSweep
from .wand import LFrame, Wand

__all__ = ["Scene", "StaticMarkers"]


class StaticMarkers:
    """A scene part: markers fixed in the world, and optional fixed capsules that hide things.

    points (M, 3) m; capsules: (ends a (B, 3), ends b (B, 3), radii (B,)) m or None.
    """

    kind = "static"

    def __init__(self, points, labels: Sequence[str] | None = None, radius: float = 0.007, capsules=None):
        self.points = np.asarray(points, float).reshape(-1, 3)
        self.labels = list(labels) if labels is not None else [f"M{i}" for i in range(len(self.points))]
        if len(self.labels) != len(self.points):
            raise SceneError(f"{len(self.labels)} labels for {len(self.points)} static markers")
        self.radius = np.full(len(self.points), float(radius))
        if capsules is not None:
            a, b, r = (np.asarray(c, float) for c in capsules)
            self._caps = (a.reshape(-1, 3), b.reshape(-1, 3), r.reshape(-1))
            self.capsules_at = self._capsules_at

    def positions_at(self, t) -> np.ndarray:
        t = np.asarray(t, float)
        return np.broadcast_to(self.points, t.shape + self.points.shape).copy()

    def _capsules_at(self, t):
        t = np.asarray(t, float)
        a, b, r = self._caps
        return np.broadcast_to(a, t.shape + a.shape), np.broadcast_to(b, t.shape + b.shape), r


class Scene:
    def __init__(self, parts: Sequence, volume_centre=(0.0, 0.0, 0.9)):
        if not parts:
            raise SceneError("a scene needs at least one part (body markers, wand or L-frame)")
        self.parts = list(parts)
        self.labels: list[str] = [lab for p in self.parts for lab in p.labels]
        if len(set(self.labels)) != len(self.labels):
            raise SceneError(f"marker labels repeat across the scene's parts: {self.labels}")
        self.kinds: list[str] = [p.kind for p in self.parts for _ in p.labels]
        self.radius = np.concatenate([np.asarray(p.radius, float) for p in self.parts])
        self.volume_centre = np.asarray(volume_centre, float)
        self._occluders = [p for p in self.parts if hasattr(p, "capsules_at")]

    @classmethod
    def default(cls, bvh: str | Path | None = None, lframe: bool = True, wand: bool = False,
                seed: int = 0) -> "Scene":
        """A subject in a marker suit (on bvh, else the procedural walk), plus the L-frame."""
        motion = SkeletonMotion.from_bvh(bvh) if bvh is not None else SkeletonMotion.walk(seed=seed)
        parts: list = [BodyMarkers(motion)]
        if lframe:
            parts.append(LFrame(origin=(1.3, -1.3), yaw=0.0))
        if wand:
            parts.append(Wand(seed=seed))
        return cls(parts)

    @classmethod
    def calibration(cls, seed: int = 0, lframe: bool = True, **wand_kw) -> "Scene":
        """A wand take: the wand waved through the volume, the L-frame at the origin."""
        parts: list = [Wand(seed=seed, **wand_kw)]
        if lframe:
            parts.append(LFrame())
        return cls(parts)

    @classmethod
    def sweep(cls, seed: int = 0, lframe: bool = True, **sweep_kw) -> "Scene":
        """A studio wand take: an operator sweeping the whole volume (hw_mocks.scene.sweep), the L-frame
        at the origin; the operator's body hides both from the cameras behind them."""
        parts: list = [WandSweep(seed=seed, **sweep_kw)]
        if lframe:
            parts.append(LFrame())
        return cls(parts)

    @property
    def n_markers(self) -> int:
        return len(self.labels)

    def part(self, kind: str):
        """The first part of a kind ('body', 'wand', 'lframe'); SceneError if there is none."""
        for p in self.parts:
            if p.kind == kind:
                return p
        raise SceneError(f"this scene has no {kind}; its parts are {', '.join(p.kind for p in self.parts)}")

    def markers_at(self, t) -> np.ndarray:
        """times (...,) s -> (..., M, 3) m world positions; NaN where a marker does not exist."""
        t = np.asarray(t, float)
        return np.concatenate([p.positions_at(t) for p in self.parts], axis=-2)

    def capsules_at(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """times (...,) s -> (ends a (..., B, 3), ends b (..., B, 3), radii (B,)) of every occluder."""
        t = np.asarray(t, float)
        if not self._occluders:
            z = np.zeros(t.shape + (0, 3))
            return z, z, np.zeros(0)
        caps = [p.capsules_at(t) for p in self._occluders]
        return (np.concatenate([c[0] for c in caps], axis=-2), np.concatenate([c[1] for c in caps], axis=-2),
                np.concatenate([c[2] for c in caps]))
