"""A BVH (Biovision Hierarchy) reader: skeleton, channels, frames, and forward kinematics.

The file's own units and axes are kept (CMU's cgspeed conversions: Y up, the subject faces +Z
in the rest pose, lengths in the ASF's unit of 1/0.45 inch); converting to a world frame is
the caller's job (the simulated scene does metres and Z up).

Conventions, as the format's common readers (Blender, bvh11) have them:
- a joint's rotation channels are Euler angles in degrees, applied in the order listed, as
  intrinsic rotations: ``Zrotation Yrotation Xrotation`` is R = Rz @ Ry @ Rx; each joint may
  list its own order (CMU's arms use Z X Y);
- a joint's translation relative to its parent is OFFSET + its position channels (the root's
  are its only ones in practice);
- world position of joint j = parent_position + parent_world_R @ translation_j, and
  world_R_j = parent_world_R @ R_j. An End Site is kept as an offset on its joint.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from firmware_proto.errors import MocapRigError

from .textfile import read_text

__all__ = ["Bvh", "BvhError", "BvhJoint", "read_bvh", "parse_bvh", "BVH_TO_WORLD", "WORLD_TO_BVH"]

log = logging.getLogger(__name__)

# BVH's Y up -> the rig's Z up, a +90 degree turn about X: (x, y, z)_bvh -> (x, -z, y)_world;
# WORLD_TO_BVH turns back. The one definition of the turn (the scene, marker files and the solve use it).
BVH_TO_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
WORLD_TO_BVH = BVH_TO_WORLD.T

_ROT = {"Xrotation": "X", "Yrotation": "Y", "Zrotation": "Z"}
_POS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}


class BvhError(MocapRigError, ValueError):
    """A BVH file this reader cannot use; the message says where and what."""


@dataclass
class BvhJoint:
    """One joint of the hierarchy. offset (3,) in file units; end_site (3,) or None."""

    name: str
    parent: int  # index into Bvh.joints, -1 for the root
    offset: np.ndarray
    channels: tuple[str, ...]
    end_site: np.ndarray | None = None


@dataclass
class Bvh:
    """A parsed BVH file: joints in file order (parents first), frames (F, C) in channel order."""

    joints: list[BvhJoint]
    frames: np.ndarray
    frame_time: float

    @property
    def names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def parents(self) -> np.ndarray:
        return np.array([j.parent for j in self.joints])

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise BvhError(f"no joint {name!r} in this BVH; it has {', '.join(self.names)}") from None

    def channel_columns(self) -> list[slice]:
        """The frame columns of each joint's channels."""
        out, c = [], 0
        for j in self.joints:
            out.append(slice(c, c + len(j.channels)))
            c += len(j.channels)
        return out

    def local_transforms(self) -> tuple[np.ndarray, np.ndarray]:
        """-> (translations (F, J, 3) file units, rotations (F, J, 3, 3)) of each joint in its parent's frame."""
        F, J = self.n_frames, len(self.joints)
        trans = np.empty((F, J, 3))
        rots = np.empty((F, J, 3, 3))
        for j, (joint, cols) in enumerate(zip(self.joints, self.channel_columns())):
            values = self.frames[:, cols]
            trans[:, j] = joint.offset
            order = ""
            angles = []
            for k, ch in enumerate(joint.channels):
                if ch in _POS:
                    trans[:, j, _POS[ch]] += values[:, k]
                else:
                    order += _ROT[ch]
                    angles.append(values[:, k])
            if order:
                # Uppercase axes: intrinsic, R = R_first @ R_second @ R_third, the BVH convention.
                rots[:, j] = Rotation.from_euler(order, np.stack(angles, axis=1), degrees=True).as_matrix()
            else:
                rots[:, j] = np.eye(3)
        return trans, rots

    def forward_kinematics(self) -> tuple[np.ndarray, np.ndarray]:
        """-> (world positions (F, J, 3) file units, world rotations (F, J, 3, 3)) of every joint."""
        trans, rots = self.local_transforms()
        pos = np.empty_like(trans)
        world = np.empty_like(rots)
        for j, joint in enumerate(self.joints):
            p = joint.parent
            if p < 0:
                pos[:, j] = trans[:, j]
                world[:, j] = rots[:, j]
            else:
                pos[:, j] = pos[:, p] + np.einsum("fab,fb->fa", world[:, p], trans[:, j])
                world[:, j] = world[:, p] @ rots[:, j]
        return pos, world

    def end_site_positions(self, positions: np.ndarray, rotations: np.ndarray) -> dict[str, np.ndarray]:
        """FK output -> {joint name: (F, 3) world position of its End Site} for joints that have one."""
        return {j.name: positions[:, i] + rotations[:, i] @ j.end_site
                for i, j in enumerate(self.joints) if j.end_site is not None}


def read_bvh(path: str | Path) -> Bvh:
    """Reads a .bvh file; raises BvhError naming the line when the file is malformed."""
    path = Path(path)
    text = read_text(path, "BVH", BvhError)
    bvh = parse_bvh(text, str(path))
    log.debug("read %s: %d joints, %d frames at %.6f s", path, len(bvh.joints), bvh.n_frames, bvh.frame_time)
    return bvh


def parse_bvh(text: str, source: str = "<bvh>") -> Bvh:
    """BVH text -> Bvh. Indentation is free (CMU files mix tabs and none)."""
    tokens = _Tokens(text, source)
    tokens.expect("HIERARCHY")
    tokens.expect("ROOT")
    joints: list[BvhJoint] = []
    _read_joint(tokens, tokens.take(), -1, joints)
    n_frames, frame_time = _read_motion_header(tokens)
    frames = _read_frames(tokens, n_frames, sum(len(j.channels) for j in joints))
    return Bvh(joints, frames, frame_time)


class _Tokens:
    """The file's whitespace-separated words with their line numbers, read in order."""

    def __init__(self, text: str, source: str):
        self.source = source
        self.words = [(n + 1, tok) for n, line in enumerate(text.splitlines()) for tok in line.split()]
        self.pos = 0

    def fail(self, msg: str) -> BvhError:
        line = self.words[min(self.pos, len(self.words) - 1)][0] if self.words else 0
        return BvhError(f"{self.source} line {line}: {msg}")

    def take(self) -> str:
        if self.pos >= len(self.words):
            raise self.fail("file ends inside the hierarchy")
        self.pos += 1
        return self.words[self.pos - 1][1]

    def expect(self, word: str) -> None:
        got = self.take()
        if got != word:
            raise self.fail(f"expected {word!r}, found {got!r}")

    def offset(self) -> np.ndarray:
        """OFFSET x y z -> (3,) finite floats."""
        self.expect("OFFSET")
        try:
            values = np.array([float(self.take()) for _ in range(3)])
        except ValueError:
            raise self.fail("expected 3 numbers") from None
        if not np.isfinite(values).all():
            raise self.fail(f"an OFFSET holds {values}; offsets must be finite numbers")
        return values

    def rest(self) -> list[tuple[int, str]]:
        return self.words[self.pos:]


def _read_channels(tokens: _Tokens, name: str) -> tuple[str, ...]:
    tokens.expect("CHANNELS")
    try:
        n = int(tokens.take())
    except ValueError:
        raise tokens.fail("CHANNELS needs a count") from None
    channels = tuple(tokens.take() for _ in range(n))
    bad = [c for c in channels if c not in _ROT and c not in _POS]
    if bad:
        raise tokens.fail(f"unknown channel {bad[0]!r} on joint {name!r}")
    return channels


def _read_joint(tokens: _Tokens, name: str, parent: int, joints: list[BvhJoint]) -> None:
    """One joint's block (its children too, depth first) appended to joints."""
    tokens.expect("{")
    offset = tokens.offset()
    me = len(joints)
    joints.append(BvhJoint(name, parent, offset, _read_channels(tokens, name)))
    while True:
        word = tokens.take()
        if word == "JOINT":
            _read_joint(tokens, tokens.take(), me, joints)
        elif word == "End":
            tokens.expect("Site")
            tokens.expect("{")
            joints[me].end_site = tokens.offset()
            tokens.expect("}")
        elif word == "}":
            return
        else:
            raise tokens.fail(f"expected JOINT, End Site or '}}' in joint {name!r}, found {word!r}")


def _read_motion_header(tokens: _Tokens) -> tuple[int, float]:
    """MOTION / Frames: N / Frame Time: s -> (N, s)."""
    tokens.expect("MOTION")
    tokens.expect("Frames:")
    try:
        n_frames = int(tokens.take())
        tokens.expect("Frame")
        tokens.expect("Time:")
        frame_time = float(tokens.take())
    except ValueError:
        raise tokens.fail("the MOTION header needs 'Frames: N' and 'Frame Time: seconds'") from None
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise tokens.fail(f"frame time {frame_time} s must be positive and finite")
    if n_frames < 0:
        raise tokens.fail(f"'Frames: {n_frames}' must not be negative")
    return n_frames, frame_time


def _read_frames(tokens: _Tokens, n_frames: int, n_ch: int) -> np.ndarray:
    """The motion's numbers -> (n_frames, n_ch) finite floats."""
    source, body = tokens.source, tokens.rest()
    if len(body) < n_frames * n_ch:
        raise BvhError(f"{source}: {n_frames} frames of {n_ch} channels need {n_frames * n_ch} numbers, "
                       f"the file has {len(body)}; it is truncated")
    try:
        frames = np.array([float(t) for _, t in body[:n_frames * n_ch]]).reshape(n_frames, n_ch)
    except ValueError:
        raise BvhError(f"{source}: a frame value is not a number") from None
    if not np.isfinite(frames).all():
        f, c = np.argwhere(~np.isfinite(frames))[0]
        raise BvhError(f"{source}: frame {f} channel {c} is {frames[f, c]}; channel values must be finite numbers")
    return frames
