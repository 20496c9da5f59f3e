"""Skeleton motion in the rig's world: a BVH take or a procedural walk, in metres, Z up.

World convention (the rig's): metres, right-handed, Z up, the floor at z = 0, the capture
volume centred on x = y = 0. A BVH file's Y-up frame maps by a +90° turn about X:
(x, y, z)_bvh -> (x, -z, y)_world, so a subject facing +Z in the BVH rest pose faces -Y here,
with their left side towards +X.

CMU's BVH conversions (cgspeed) keep the ASF length unit, 1/0.45 inch (``:units length 0.45``),
so ``CMU_UNIT_M`` (``host_sdk.io.units``) is 0.0254 / 0.45 m per file unit: subject 131's hips stand 0.95 m high.
The take is moved so that its mean root position is over the volume centre and its lowest
joint or end site over the whole take touches the floor.

A motion keeps the joints' world positions and rotations at its frames; ``sample(values, t)``
interpolates any per-frame array linearly in time (markers and capsule ends are sampled that
way, which at 120 frames/s is far finer than a marker's motion over an exposure needs).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from firmware_proto.errors import MocapRigError
from host_sdk.io.bvh import BVH_TO_WORLD, Bvh, BvhJoint, read_bvh
from host_sdk.io.units import CMU_UNIT_M

from .gait import Gait, walk_channels

__all__ = ["CMU_UNIT_M", "BVH_TO_WORLD", "SkeletonMotion", "SceneError", "procedural_walk_bvh"]

log = logging.getLogger(__name__)



class SceneError(MocapRigError, ValueError):
    """A synthetic scene that cannot be built or sampled; the message says what to change."""


@dataclass
class SkeletonMotion:
    """Joint (and End Site) world positions (F, J, 3) m and rotations (F, J, 3, 3) at frames.

    rotations[f, j] maps an offset given in the world's rest-pose axes (the BVH rest frame
    turned to Z up) to its world direction at frame f, for the bone that joint j moves. End
    sites are named '<joint>_end' and carry their joint's rotation.
    loop: times past the end wrap round (a rig left running replays the take); else they
    hold the last frame.
    """

    names: list[str]
    parents: np.ndarray
    positions: np.ndarray
    rotations: np.ndarray
    frame_time: float
    rest_positions: np.ndarray  # (J, 3) m, all rotations zero, same world placement as frame 0's root
    loop: bool = True

    @property
    def n_frames(self) -> int:
        return len(self.positions)

    @property
    def duration(self) -> float:
        return self.n_frames * self.frame_time

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise SceneError(f"the motion has no joint {name!r}; it has {', '.join(self.names)}") from None

    @classmethod
    def from_bvh(cls, bvh: Bvh | str | Path, unit_m: float = CMU_UNIT_M, loop: bool = True,
                 centre_xy: tuple[float, float] = (0.0, 0.0)) -> "SkeletonMotion":
        """A BVH take (object or path) in the rig's world: metres, Z up, over centre_xy, on the floor."""
        if not isinstance(bvh, Bvh):
            bvh = read_bvh(bvh)
        if not unit_m > 0:
            raise SceneError(f"unit_m {unit_m} must be the positive length of one BVH unit in metres")
        pos, rot = bvh.forward_kinematics()
        rest = _rest_positions(bvh)
        names = bvh.names
        parents = list(bvh.parents)
        ends = [(i, j) for i, j in enumerate(bvh.joints) if j.end_site is not None]
        if ends:
            idx = [i for i, _ in ends]
            off = np.stack([j.end_site for _, j in ends])
            pos = np.concatenate([pos, pos[:, idx] + np.einsum("fjab,jb->fja", rot[:, idx], off)], axis=1)
            rot = np.concatenate([rot, rot[:, idx]], axis=1)
            rest = np.concatenate([rest, rest[idx] + off])
            names = names + [f"{j.name}_end" for _, j in ends]
            parents = parents + idx
        C = BVH_TO_WORLD
        pos = unit_m * pos @ C.T
        rest = unit_m * rest @ C.T
        rot = C @ rot @ C.T
        shift = np.array([*centre_xy, 0.0]) - np.array([*pos[:, 0, :2].mean(axis=0), pos[..., 2].min()])
        pos += shift
        rest += pos[0, 0] - rest[0]
        return cls(names, np.array(parents), pos, rot, float(bvh.frame_time), rest, loop)

    @classmethod
    def walk(cls, duration: float | None = None, rate: float = 120.0, radius: float = 1.2, speed: float = 1.1,
             seed: int = 0) -> "SkeletonMotion":
        """The procedural walk: a circle of radius (m) at speed (m/s), needing no data file.

        duration: seconds; by default two whole laps, so the circle is centred on the volume.
        """
        if duration is None:
            duration = 2 * 2 * np.pi * radius / speed
        return cls.from_bvh(procedural_walk_bvh(duration, rate, radius, speed, seed), unit_m=1.0)

    def frame_position(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """times (...,) s -> (frame i0 (...,) int, i1, weight of i1 (...,)) for linear interpolation."""
        t = np.asarray(t, float)
        f = t / self.frame_time
        n = self.n_frames
        if self.loop:
            f = np.mod(f, n)
            i0 = np.floor(f).astype(int)
            return i0 % n, (i0 + 1) % n, f - i0
        f = np.clip(f, 0, n - 1)
        i0 = np.minimum(np.floor(f).astype(int), n - 2) if n > 1 else np.zeros_like(f, int)
        i1 = np.minimum(i0 + 1, n - 1)
        return i0, i1, f - i0

    def sample(self, values: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(F, ...) per-frame values, times (...T) s -> (...T, ...) linearly interpolated."""
        i0, i1, w = self.frame_position(t)
        w = w.reshape(w.shape + (1,) * (values.ndim - 1))
        return values[i0] * (1 - w) + values[i1] * w

    def attach(self, joints: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """(M,) joint indices, (M, 3) rest-frame offsets m -> (F, M, 3) world positions at every frame."""
        return self.positions[:, joints] + np.einsum("fmab,mb->fma", self.rotations[:, joints], offsets)


def _rest_positions(bvh: Bvh) -> np.ndarray:
    """(J, 3) joint positions with every channel zero (file units and axes)."""
    rest = np.zeros((len(bvh.joints), 3))
    for i, j in enumerate(bvh.joints):
        rest[i] = j.offset + (rest[j.parent] if j.parent >= 0 else 0)
    return rest


# The procedural skeleton: CMU's joint names (so one marker set fits both), metres, BVH axes
# (Y up, facing +Z, left +X). (name, parent, offset, end site or None)
_WALKER = [
    ("Hips", None, (0, 0, 0), None),
    ("LeftHip", "Hips", (0.09, -0.08, 0.0), None),
    ("LeftKnee", "LeftHip", (0.0, -0.42, 0.0), None),
    ("LeftAnkle", "LeftKnee", (0.0, -0.41, -0.02), None),
    ("LeftToe", "LeftAnkle", (0.0, -0.06, 0.13), (0.0, 0.0, 0.06)),
    ("RightHip", "Hips", (-0.09, -0.08, 0.0), None),
    ("RightKnee", "RightHip", (0.0, -0.42, 0.0), None),
    ("RightAnkle", "RightKnee", (0.0, -0.41, -0.02), None),
    ("RightToe", "RightAnkle", (0.0, -0.06, 0.13), (0.0, 0.0, 0.06)),
    ("Chest", "Hips", (0.0, 0.12, -0.01), None),
    ("Chest2", "Chest", (0.0, 0.32, 0.0), None),
    ("Neck", "Chest2", (0.0, 0.08, 0.01), None),
    ("Head", "Neck", (0.0, 0.09, 0.01), (0.0, 0.17, 0.0)),
    ("LeftShoulder", "Chest2", (0.18, -0.02, 0.0), None),
    ("LeftElbow", "LeftShoulder", (0.0, -0.29, 0.0), None),
    ("LeftWrist", "LeftElbow", (0.0, -0.25, 0.0), None),
    ("LFingers", "LeftWrist", (0.0, -0.09, 0.0), (0.0, -0.06, 0.0)),
    ("RightShoulder", "Chest2", (-0.18, -0.02, 0.0), None),
    ("RightElbow", "RightShoulder", (0.0, -0.29, 0.0), None),
    ("RightWrist", "RightElbow", (0.0, -0.25, 0.0), None),
    ("RFingers", "RightWrist", (0.0, -0.09, 0.0), (0.0, -0.06, 0.0)),
]


def procedural_walk_bvh(duration: float = 10.0, rate: float = 120.0, radius: float = 1.2, speed: float = 1.1,
                        seed: int = 0, gait: Gait | None = None) -> Bvh:
    """A walk in a circle as a Bvh in metres (Y up): feet planted on the floor through each stance
    (a few mm of creep, as a capture shows before cleanup), a smooth root, knees flexing through
    stance, arms swinging; a small seeded jitter (``hw_mocks.scene.gait``).

    The cadence is the seed's (``gait.cadence`` ± 5 %) rounded to a whole
    number of strides per lap, so a looping take of whole laps replays without a jump.
    """
    if not (duration > 0 and rate > 0 and radius > 0 and speed > 0):
        raise SceneError(f"walk needs positive duration, rate, radius and speed; got {duration}, {rate}, {radius}, {speed}")
    gait = Gait() if gait is None else gait
    if not (0 < gait.flat < gait.heel_off < gait.stance < 1 and gait.cadence > 0):
        raise SceneError(f"gait phases need 0 < flat < heel_off < stance < 1 and a positive cadence; got {gait}")
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(duration * rate))) / rate
    lap = 2 * np.pi * radius / speed
    cadence = gait.cadence * (1 + 0.05 * rng.uniform(-1, 1))  # strides per second
    cadence = max(1, round(cadence * lap)) / lap
    names = [w[0] for w in _WALKER]
    joints = []
    for name, parent, off, end in _WALKER:
        # The root turns about Y outermost: walking whole circles never meets the singularity
        # that Z, Y, X order has where its middle angle (here the heading) passes ±90°.
        ch = ("Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation") if parent is None \
            else ("Zrotation", "Yrotation", "Xrotation")
        joints.append(BvhJoint(name, -1 if parent is None else names.index(parent), np.array(off, float), ch,
                               None if end is None else np.array(end, float)))
    offsets = {j.name: j.offset for j in joints}
    channels = walk_channels(names, offsets, t, radius, speed, cadence, rng, gait)
    return Bvh(joints, np.concatenate([channels[n] for n in names], axis=1), 1.0 / rate)
