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

__all__ = ["Bvh", "BvhError", "BvhJoint", "read_bvh", "parse_bvh"]

log = logging.getLogger(__name__)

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
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise BvhError(f"cannot read BVH file {path}: {e.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise BvhError(f"{path} line {line}: byte {e.start} (0x{raw[e.start]:02x}) is not UTF-8 text; "
                       "is this a BVH file? BVH is plain text") from None
    bvh = parse_bvh(text, str(path))
    log.debug("read %s: %d joints, %d frames at %.6f s", path, len(bvh.joints), bvh.n_frames, bvh.frame_time)
    return bvh


def parse_bvh(text: str, source: str = "<bvh>") -> Bvh:
    """BVH text -> Bvh. Indentation is free (CMU files mix tabs and none)."""
    lines = text.splitlines()
    tokens: list[tuple[int, str]] = [(n + 1, tok) for n, line in enumerate(lines) for tok in line.split()]
    pos = 0

    def fail(msg: str) -> BvhError:
        line = tokens[min(pos, len(tokens) - 1)][0] if tokens else 0
        return BvhError(f"{source} line {line}: {msg}")

    def take() -> str:
        nonlocal pos
        if pos >= len(tokens):
            raise fail("file ends inside the hierarchy")
        pos += 1
        return tokens[pos - 1][1]

    def expect(word: str) -> None:
        got = take()
        if got != word:
            raise fail(f"expected {word!r}, found {got!r}")

    def numbers(n: int) -> np.ndarray:
        try:
            values = np.array([float(take()) for _ in range(n)])
        except ValueError:
            raise fail(f"expected {n} numbers") from None
        if not np.isfinite(values).all():
            raise fail(f"an OFFSET holds {values}; offsets must be finite numbers")
        return values

    joints: list[BvhJoint] = []

    def joint(name: str, parent: int) -> None:
        expect("{")
        expect("OFFSET")
        offset = numbers(3)
        expect("CHANNELS")
        try:
            n = int(take())
        except ValueError:
            raise fail("CHANNELS needs a count") from None
        channels = tuple(take() for _ in range(n))
        bad = [c for c in channels if c not in _ROT and c not in _POS]
        if bad:
            raise fail(f"unknown channel {bad[0]!r} on joint {name!r}")
        me = len(joints)
        joints.append(BvhJoint(name, parent, offset, channels))
        while True:
            word = take()
            if word == "JOINT":
                joint(take(), me)
            elif word == "End":
                expect("Site")
                expect("{")
                expect("OFFSET")
                joints[me].end_site = numbers(3)
                expect("}")
            elif word == "}":
                return
            else:
                raise fail(f"expected JOINT, End Site or '}}' in joint {name!r}, found {word!r}")

    expect("HIERARCHY")
    expect("ROOT")
    joint(take(), -1)
    expect("MOTION")
    expect("Frames:")
    try:
        n_frames = int(take())
        expect("Frame")
        expect("Time:")
        frame_time = float(take())
    except ValueError:
        raise fail("the MOTION header needs 'Frames: N' and 'Frame Time: seconds'") from None
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise fail(f"frame time {frame_time} s must be positive and finite")
    if n_frames < 0:
        raise fail(f"'Frames: {n_frames}' must not be negative")
    n_ch = sum(len(j.channels) for j in joints)
    body = tokens[pos:]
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
    return Bvh(joints, frames, frame_time)
