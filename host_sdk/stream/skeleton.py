"""The QTM RT protocol's skeleton: segment definitions (``GetParameters Skeleton``) and poses
(the Skeleton data component, type 18), in the rig's world (Z up, millimetres on the wire).

    rig = SkeletonDef.from_subject("actor", skeleton, markerset, to_skeleton=Z_UP_TO_Y_UP)
    poses = rig.poses(joint_positions, world_rotations)   # one solved frame, skeleton axes
    StreamFrame(..., skeleton=poses)

A segment is a joint of ``host_sdk.animation.Skeleton``. Its frame is the world's axes at the
rest pose (so a segment at rest has the identity rotation), turned by the joint's world
rotation: R_segment = T' R_joint T, T the world -> skeleton turn. ``Skeleton`` data is local
(each segment relative to its parent, the root relative to the world), ``Skeleton:global`` is
in the world, as QTM has them. Quaternions are (x, y, z, w).
"""

from __future__ import annotations

import struct
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["SkeletonDef", "SegmentPoses", "skeleton_component", "skeletons_xml"]

_COUNT = struct.Struct("<i")
_SEGMENT = np.dtype([("id", "<i4"), ("pos", "<f4", 3), ("rot", "<f4", 4)])  # 32 bytes, as the protocol has it


@dataclass(frozen=True)
class SegmentPoses:
    """One frame of one skeleton. global_xyz (S, 3) m, global_quat (S, 4) (x, y, z, w) in the
    world; local_xyz, local_quat relative to each segment's parent (the root's: the world)."""

    global_xyz: np.ndarray
    global_quat: np.ndarray
    local_xyz: np.ndarray
    local_quat: np.ndarray


@dataclass(frozen=True)
class SkeletonDef:
    """name; segments (S,) names, ids (S,), parents (S,) indices (-1 root, parents first);
    rest_offsets (S, 3) m: each segment's rest position in its parent's frame (the root's in the
    world); markers: per segment a list of (label, offset (3,) m in the segment's frame);
    end_sites (S, 3) m (NaN where none); to_skeleton (3, 3): the world -> skeleton axes turn."""

    name: str
    segments: tuple
    ids: np.ndarray
    parents: np.ndarray
    rest_offsets: np.ndarray
    markers: tuple
    end_sites: np.ndarray
    to_skeleton: np.ndarray

    @classmethod
    def from_subject(cls, name: str, skeleton, markerset, to_skeleton: np.ndarray | None = None) -> "SkeletonDef":
        """host_sdk.animation Skeleton and solve MarkerSet (in the skeleton's axes) -> the stream's
        definition in the world. to_skeleton: world -> skeleton axes (None: the same axes)."""
        T = np.eye(3) if to_skeleton is None else np.asarray(to_skeleton, float)
        J = skeleton.n_joints
        marks: list[list] = [[] for _ in range(J)]
        for label, seg, off in zip(markerset.labels, markerset.segments, markerset.offsets):
            marks[int(seg)].append((str(label), np.asarray(off, float) @ T))  # T' off: back to world axes
        return cls(name, tuple(skeleton.names), np.arange(1, J + 1), np.asarray(skeleton.parents, int),
                   skeleton.offsets @ T, tuple(tuple(m) for m in marks), skeleton.end_sites @ T, T)

    @property
    def n_segments(self) -> int:
        return len(self.segments)

    def poses(self, positions: np.ndarray, rotations: np.ndarray) -> SegmentPoses:
        """Joint positions (S, 3) m and world rotations (S, 3, 3), in the skeleton's axes (what
        SkeletonSolver.pose gives) -> SegmentPoses in the world."""
        T = self.to_skeleton
        g_pos = np.asarray(positions, float) @ T                           # T' p
        g_rot = np.einsum("ba,sbc,cd->sad", T, np.asarray(rotations, float), T)  # T' R T
        par = self.parents
        l_pos, l_rot = g_pos.copy(), g_rot.copy()
        child = par >= 0
        p_rot = g_rot[par[child]]
        l_pos[child] = np.einsum("sba,sb->sa", p_rot, g_pos[child] - g_pos[par[child]])
        l_rot[child] = np.einsum("sba,sbc->sac", p_rot, g_rot[child])
        return SegmentPoses(g_pos, Rotation.from_matrix(g_rot).as_quat(), l_pos, Rotation.from_matrix(l_rot).as_quat())

    def rest_global(self) -> np.ndarray:
        """(S, 3) m: every segment's rest position in the world."""
        out = np.zeros((self.n_segments, 3))
        for s, p in enumerate(self.parents):
            out[s] = self.rest_offsets[s] + (out[p] if p >= 0 else 0.0)
        return out


def skeleton_component(skeletons: list[tuple[SkeletonDef, SegmentPoses | None]], global_: bool) -> bytes:
    """The Skeleton component's data after its header: skeleton count, then per skeleton its
    segment count and segments (id, x, y, z mm, qx, qy, qz, qw). A skeleton not solved yet
    (poses None) has 0 segments, as the protocol says of one not visible."""
    parts = [_COUNT.pack(len(skeletons))]
    for d, p in skeletons:
        if p is None:
            parts.append(_COUNT.pack(0))
            continue
        rec = np.zeros(d.n_segments, _SEGMENT)
        rec["id"] = d.ids
        rec["pos"] = 1e3 * (p.global_xyz if global_ else p.local_xyz)
        rec["rot"] = p.global_quat if global_ else p.local_quat
        parts.append(_COUNT.pack(d.n_segments) + rec.tobytes())
    return b"".join(parts)


def _xyz(parent: ET.Element, tag: str, v_m: np.ndarray) -> None:
    mm = 1e3 * np.asarray(v_m, float)
    ET.SubElement(parent, tag, {"X": f"{mm[0]:.6f}", "Y": f"{mm[1]:.6f}", "Z": f"{mm[2]:.6f}"})


def _transform(parent: ET.Element, tag: str, pos_m: np.ndarray) -> None:
    t = ET.SubElement(parent, tag)
    _xyz(t, "Position", pos_m)
    ET.SubElement(t, "Rotation", {"X": "0.000000", "Y": "0.000000", "Z": "0.000000", "W": "1.000000"})


def skeletons_xml(root: ET.Element, skeletons: list[SkeletonDef], global_: bool) -> None:
    """``Skeletons`` under root, in the hierarchical form of protocol 1.21 and later: per skeleton
    its Solver, Scale and nested Segments, each with its rest Transform (= DefaultTransform; local
    to its parent, or in the world with Skeleton:global), Endpoint and Markers (mm, the segment's frame)."""
    el = ET.SubElement(root, "Skeletons")
    for d in skeletons:
        sk = ET.SubElement(el, "Skeleton", {"Name": d.name})
        ET.SubElement(sk, "Solver").text = "Global Optimization"
        ET.SubElement(sk, "Scale").text = "1.000000"
        segs = ET.SubElement(sk, "Segments")
        rest = d.rest_global() if global_ else d.rest_offsets
        made: dict[int, ET.Element] = {}
        for s, name in enumerate(d.segments):
            p = int(d.parents[s])
            seg = ET.SubElement(segs if p < 0 else made[p], "Segment", {"Name": name, "ID": str(int(d.ids[s]))})
            made[s] = seg
            ET.SubElement(seg, "Solver").text = "Global Optimization"
            _transform(seg, "Transform", rest[s])
            _transform(seg, "DefaultTransform", rest[s])
            ET.SubElement(seg, "DegreesOfFreedom")
            _xyz(seg, "Endpoint", np.nan_to_num(d.end_sites[s]))
            marks = ET.SubElement(seg, "Markers")
            for label, off in d.markers[s]:
                m = ET.SubElement(marks, "Marker", {"Name": label})
                _xyz(m, "Position", off)
                ET.SubElement(m, "Weight").text = "1.000000"
            ET.SubElement(seg, "RigidBodies")
