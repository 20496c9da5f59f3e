"""``Motion``: a skeleton moving — root translation, joint rotations, frame time.

The type animation hands on: solving produces it, footskate cleanup and splicing take and
return it, the BVH writer writes it. Rotations are kept as matrices (local, each joint in its
parent's frame) so that editing never meets Euler singularities; Euler angles are made only
when a BVH is written, continuous from frame to frame (no 360° wraps, no flips between the two
equivalent triples), and as close as possible to a reference clip's own angles when one is given.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numba
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from host_sdk.io.bvh import Bvh

from .errors import AnimationError
from .skeleton import Skeleton

__all__ = ["Motion", "forward_kinematics", "continuous_euler"]

log = logging.getLogger(__name__)


def forward_kinematics(skeleton: Skeleton, root: np.ndarray, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """root (F, 3) m, local rotations (F, J, 3, 3) -> (world positions (F, J, 3) m, world rotations (F, J, 3, 3))."""
    F, J = rotations.shape[:2]
    pos = np.empty((F, J, 3))
    world = np.empty((F, J, 3, 3))
    pos[:, 0] = root
    world[:, 0] = rotations[:, 0]
    for j in range(1, J):
        p = skeleton.parents[j]
        pos[:, j] = pos[:, p] + world[:, p] @ skeleton.offsets[j]
        world[:, j] = world[:, p] @ rotations[:, j]
    return pos, world


def _nearest_turn(x: np.ndarray, near: np.ndarray) -> np.ndarray:
    """x shifted by whole turns (degrees) to lie nearest near."""
    return x + 360.0 * np.round((near - x) / 360.0)


@numba.njit(cache=True)
def _follow(a: np.ndarray, b: np.ndarray, start: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """Frame by frame, the triple of a or b (shifted by whole turns) nearest the frame before
    (the first frame: nearest start)."""
    out = np.empty_like(a)
    prev = start
    for f in range(a.shape[0]):
        best = 1e300
        for cand in (a[f], b[f]):
            c = cand + 360.0 * np.round((prev - cand) / 360.0)
            d = np.abs(c - prev).sum()
            if d < best:
                best = d
                out[f] = c
        prev = out[f]
    return out


def continuous_euler(rot: np.ndarray, order: str, reference: np.ndarray | None = None,
                     start: np.ndarray | None = None) -> np.ndarray:
    """(F, 3, 3) rotations -> (F, 3) intrinsic Euler degrees in order, continuous over frames.

    Each frame takes whichever of the two equivalent triples, shifted by whole turns, lies
    nearest the reference's angles for that frame (F, 3), or else the previous frame's (the
    first frame's: nearest start (3,), by default its own canonical triple).
    """
    a = Rotation.from_matrix(rot).as_euler(order, degrees=True)
    b = np.stack([a[:, 0] + 180.0, 180.0 - a[:, 1], a[:, 2] + 180.0], axis=1)
    if reference is None:
        return _follow(a, b, a[0] if start is None else np.asarray(start, float)) if len(a) else a
    ca, cb = _nearest_turn(a, reference), _nearest_turn(b, reference)
    use_b = np.abs(cb - reference).sum(axis=1) < np.abs(ca - reference).sum(axis=1)
    return np.where(use_b[:, None], cb, ca)


@dataclass
class Motion:
    """skeleton; root (F, 3) m, the root joint's position in the skeleton's axes;
    rotations (F, J, 3, 3) local joint rotations; frame_time s."""

    skeleton: Skeleton
    root: np.ndarray
    rotations: np.ndarray
    frame_time: float

    def __post_init__(self) -> None:
        self.root = np.asarray(self.root, dtype=float)
        self.rotations = np.asarray(self.rotations, dtype=float)
        F = len(self.root)
        if self.root.shape != (F, 3) or self.rotations.shape != (F, self.skeleton.n_joints, 3, 3):
            raise AnimationError(f"Motion: root must be (F, 3) and rotations (F, {self.skeleton.n_joints}, 3, 3); "
                                 f"got {self.root.shape} and {self.rotations.shape}")
        if not (np.isfinite(self.frame_time) and self.frame_time > 0):
            raise AnimationError(f"Motion: frame time {self.frame_time} s must be positive")

    @property
    def n_frames(self) -> int:
        return len(self.root)

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.frame_time

    def forward(self) -> tuple[np.ndarray, np.ndarray]:
        """-> (world positions (F, J, 3) m, world rotations (F, J, 3, 3)) of every joint."""
        return forward_kinematics(self.skeleton, self.root, self.rotations)

    def resampled(self, frame_time: float, speed: float = 1.0) -> "Motion":
        """The motion played at speed (2 = twice as fast) and sampled every frame_time s: root
        linearly, rotations by slerp."""
        if not (frame_time > 0 and speed > 0):
            raise AnimationError(f"resample: frame time {frame_time} s and speed {speed} must be positive")
        src = np.arange(self.n_frames) * self.frame_time
        t = np.arange(0.0, src[-1] / speed + 1e-9, frame_time) * speed
        root = np.stack([np.interp(t, src, self.root[:, k]) for k in range(3)], axis=1)
        rot = np.empty((len(t), self.skeleton.n_joints, 3, 3))
        for j in range(self.skeleton.n_joints):
            rot[:, j] = Slerp(src, Rotation.from_matrix(self.rotations[:, j]))(t).as_matrix()
        return Motion(self.skeleton, root, rot, frame_time)

    def copy(self) -> "Motion":
        return Motion(self.skeleton, self.root.copy(), self.rotations.copy(), self.frame_time)

    @classmethod
    def from_bvh(cls, bvh: Bvh, unit_m: float) -> "Motion":
        """A BVH clip in metres (unit_m: metres per file unit), in its own axes.

        Only the root may translate: a position channel on another joint must hold one value
        over the clip (it is folded into the offset), else AnimationError.
        """
        trans, rots = bvh.local_transforms()
        skeleton = Skeleton.from_bvh(bvh, unit_m)
        for j, joint in enumerate(bvh.joints[1:], start=1):
            if any(c.endswith("position") for c in joint.channels):
                if np.ptp(trans[:, j], axis=0).max() > 1e-9:
                    raise AnimationError(f"joint {joint.name!r} translates during the clip; only the root "
                                         "may move (BVH with stretching bones is not supported)")
                skeleton.offsets[j] = trans[0, j] * unit_m
        return cls(skeleton, trans[:, 0] * unit_m, rots, float(bvh.frame_time))

    def to_bvh(self, unit_m: float, reference: Bvh | None = None) -> Bvh:
        """A Bvh in file units (unit_m metres each): root position and rotation channels, others rotations.

        reference: the clip this motion came from (same joints and frames); the Euler angles
        written then lie nearest its own, so untouched joints keep their values.
        """
        joints = self.skeleton.bvh_joints(unit_m)
        ref_cols = None
        if reference is not None:
            if reference.names != self.skeleton.names or reference.n_frames != self.n_frames:
                raise AnimationError("to_bvh: the reference clip must have the same joints and frame count")
            ref_cols = reference.channel_columns()
        cols = [self.root / unit_m]
        for j, joint in enumerate(joints):
            order = self.skeleton.orders[j]
            if not order:
                continue
            ref = None
            if ref_cols is not None:
                ch = reference.joints[j].channels
                values = reference.frames[:, ref_cols[j]]
                ref = np.stack([values[:, ch.index(f"{a}rotation")] for a in order], axis=1) \
                    if all(f"{a}rotation" in ch for a in order) else None
            cols.append(continuous_euler(self.rotations[:, j], order, ref))
        return Bvh(joints, np.concatenate(cols, axis=1), self.frame_time)
