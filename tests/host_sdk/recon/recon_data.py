"""The rendered walk the reconstruction tests share (conftest.py makes it a session fixture)."""

from __future__ import annotations

import numpy as np

from host_sdk.vision import RigDetector
from hw_mocks.scene import Scene
from hw_mocks.scene.layout import ring_layout
from hw_mocks.scene_render import render_take
from sync.types import Frame

WALK_RATE = 240.0
WALK_FRAMES = 120   # half a second: every limb through a good part of its swing; the long tests take more


def render_walk(n_frames: int, rate: float = WALK_RATE, seed: int = 0):
    """-> (true cameras, scene, times (F,), [{camera: Detections}], [[ViewTruth per camera]])."""
    cams = ring_layout(8)
    scene = Scene.default(lframe=False, seed=seed)
    times = np.arange(n_frames) / rate
    detector = RigDetector()
    dets, truths = [], []
    for k, (t, images, tr) in enumerate(render_take(scene, cams, times, seed=seed)):
        t_us = int(round(t * 1e6))
        dets.append({c.name: detector(Frame(c.name, k, t_us, 0, img)) for c, img in zip(cams, images)})
        truths.append(tr)
    return cams, scene, times, dets, truths
