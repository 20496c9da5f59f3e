"""A BVH writer: the reader's ``Bvh`` (``host_sdk.io.bvh``) back to text, read by any BVH tool.

The layout is the one Blender, MotionBuilder and CMU's files use: tab indentation, ``OFFSET``
then ``CHANNELS`` per joint, ``End Site`` blocks, then ``MOTION``, ``Frames:``, ``Frame Time:``
and one line of channel values per frame. Values are written with 6 decimals (a micro-degree,
a micro-unit), enough that reading back reproduces a clip to far below a marker's noise.
The file is replaced atomically, so a failed write never leaves half a clip.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from .atomic import atomic_write_text
from .bvh import Bvh, BvhError

__all__ = ["format_bvh", "write_bvh"]

log = logging.getLogger(__name__)


def _vec(v: np.ndarray) -> str:
    return " ".join(f"{x:.6f}" for x in v)


def format_bvh(bvh: Bvh) -> str:
    """Bvh -> BVH text. Raises BvhError when the joints are not parents first or values are not finite."""
    joints = bvh.joints
    n_ch = sum(len(j.channels) for j in joints)
    frames = np.asarray(bvh.frames, dtype=float)
    if frames.ndim != 2 or frames.shape[1] != n_ch:
        raise BvhError(f"cannot write BVH: {n_ch} channels but frames of shape {frames.shape}")
    if not np.all(np.isfinite(frames)):
        f = int(np.argwhere(~np.isfinite(frames))[0, 0])
        raise BvhError(f"cannot write BVH: frame {f} holds a value that is not finite")
    if not bvh.frame_time > 0:
        raise BvhError(f"cannot write BVH: frame time {bvh.frame_time} s must be positive")
    children: list[list[int]] = [[] for _ in joints]
    for i, j in enumerate(joints):
        if i == 0 and j.parent != -1 or i > 0 and not 0 <= j.parent < i:
            raise BvhError(f"cannot write BVH: joint {j.name!r} must come after its parent, with one root first")
        if i > 0:
            children[j.parent].append(i)
    out: list[str] = ["HIERARCHY"]
    visited: list[int] = []  # the file's joint order: depth first, which fixes the frame columns' order

    def write(i: int, depth: int) -> None:
        visited.append(i)
        j = joints[i]
        pad = "\t" * depth
        out.append(f"{pad}{'ROOT' if i == 0 else 'JOINT'} {j.name}")
        out.append(f"{pad}{{")
        out.append(f"{pad}\tOFFSET {_vec(j.offset)}")
        out.append(f"{pad}\tCHANNELS {len(j.channels)} {' '.join(j.channels)}".rstrip())
        for c in children[i]:
            write(c, depth + 1)
        if j.end_site is not None:
            out.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {_vec(j.end_site)}", f"{pad}\t}}"])
        out.append(f"{pad}}}")

    write(0, 0)
    cols = bvh.channel_columns()
    frames = frames[:, np.concatenate([np.arange(n_ch)[cols[i]] for i in visited])]
    out += ["MOTION", f"Frames: {len(frames)}", f"Frame Time: {bvh.frame_time:.9g}"]
    out += [_vec(row) for row in frames]
    return "\n".join(out) + "\n"


def write_bvh(bvh: Bvh, path: str | Path) -> Path:
    """Writes bvh to path atomically; returns the path."""
    path = Path(path)
    atomic_write_text(path, format_bvh(bvh))
    log.info("wrote %s: %d joints, %d frames", path, len(bvh.joints), bvh.n_frames)
    return path
