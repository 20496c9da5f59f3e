"""A full-body marker set (Plug-in-Gait-like, 39 markers) and the body's capsules, on a motion.

Each marker is placed in the rest pose at a point between two anchor joints plus an offset
in body axes (out to the marker's side, up, forward; metres) and rides on one bone (the
joint whose rotation moves it), so it keeps its place on the segment as the body moves.
The same definitions fit CMU's skeleton and the procedural walker: both use CMU joint names;
where the skeletons differ (CMU's hand bone 'lhand'), a marker names candidate bones in order.

Capsules (two joints and a radius) stand for the body's volume when hiding markers from a
camera (``hw_mocks.scene.occlusion``). Marker offsets put every marker outside every capsule
in the rest pose, at least a few millimetres above the surface it sits on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .motion import SceneError, SkeletonMotion

__all__ = ["MarkerDef", "CapsuleDef", "PLUG_IN_GAIT", "BODY_CAPSULES", "BodyMarkers"]


@dataclass(frozen=True)
class MarkerDef:
    """label; bones: joints that may carry it, first present wins; at fraction f from joint a to b,
    plus offset (out to its side, up, forward) m in rest-pose body axes."""

    label: str
    bones: tuple[str, ...]
    a: str
    b: str
    f: float
    offset: tuple[float, float, float]


@dataclass(frozen=True)
class CapsuleDef:
    name: str
    a: str
    b: str
    radius: float


def _mirror(name: str) -> str:
    for left, right in (("Left", "Right"), ("LFingers", "RFingers"), ("lhand", "rhand")):
        if name.startswith(left):
            return right + name[len(left):]
    return name


def _sided(label, bones, a, b, f, offset, right=None):
    """A left marker and its mirror image; right=(f, offset) overrides the right one (asymmetry)."""
    rf, roff = right if right is not None else (f, offset)
    return [MarkerDef("L" + label, bones, a, b, f, offset),
            MarkerDef("R" + label, tuple(_mirror(x) for x in bones), _mirror(a), _mirror(b), rf,
                      (-roff[0], roff[1], roff[2]))]


# Offsets are (out to the side, up, forward); for right markers 'out' is negated by _sided.
PLUG_IN_GAIT: tuple[MarkerDef, ...] = tuple(
    _sided("FHD", ("Head",), "Head", "Head_end", 0.45, (0.065, 0.0, 0.085))
    + _sided("BHD", ("Head",), "Head", "Head_end", 0.45, (0.065, 0.0, -0.085))
    + [MarkerDef("C7", ("Chest2",), "Chest2", "Chest2", 0.0, (0.0, 0.02, -0.095)),
       MarkerDef("T10", ("Chest",), "Chest", "Chest2", 0.3, (0.0, 0.0, -0.11)),
       MarkerDef("CLAV", ("Chest2",), "Chest2", "Chest2", 0.0, (0.0, -0.02, 0.10)),
       MarkerDef("STRN", ("Chest",), "Chest", "Chest2", 0.45, (0.0, 0.0, 0.12)),
       MarkerDef("RBAK", ("Chest2",), "Chest", "Chest2", 0.7, (-0.07, 0.0, -0.11))]
    + _sided("SHO", ("LeftCollar", "Chest2"), "LeftShoulder", "LeftShoulder", 0.0, (0.0, 0.055, 0.0))
    + _sided("UPA", ("LeftShoulder",), "LeftShoulder", "LeftElbow", 0.55, (0.052, 0.0, -0.01))
    + _sided("ELB", ("LeftShoulder",), "LeftElbow", "LeftElbow", 0.0, (0.048, 0.0, -0.02))
    + _sided("FRM", ("LeftElbow",), "LeftElbow", "LeftWrist", 0.5, (0.047, 0.0, 0.0))
    + _sided("WRA", ("LeftElbow",), "LeftWrist", "LeftWrist", 0.0, (0.0, 0.0, 0.042))
    + _sided("WRB", ("LeftElbow",), "LeftWrist", "LeftWrist", 0.0, (0.0, 0.0, -0.042))
    + _sided("FIN", ("lhand", "LeftWrist"), "LFingers", "LFingers", 0.0, (0.038, 0.0, 0.0))
    + _sided("ASI", ("Hips",), "Hips", "Hips", 0.0, (0.12, 0.0, 0.10))
    + _sided("PSI", ("Hips",), "Hips", "Hips", 0.0, (0.05, 0.03, -0.10))
    + _sided("THI", ("LeftHip",), "LeftHip", "LeftKnee", 0.6, (0.075, 0.0, 0.0), right=(0.45, (0.075, 0.0, 0.0)))
    + _sided("KNE", ("LeftHip",), "LeftKnee", "LeftKnee", 0.0, (0.068, 0.0, 0.0))
    + _sided("TIB", ("LeftKnee",), "LeftKnee", "LeftAnkle", 0.6, (0.06, 0.0, 0.0), right=(0.45, (0.06, 0.0, 0.0)))
    + _sided("ANK", ("LeftKnee",), "LeftAnkle", "LeftAnkle", 0.0, (0.056, 0.0, 0.0))
    + _sided("HEE", ("LeftAnkle",), "LeftAnkle", "LeftAnkle", 0.0, (0.0, -0.03, -0.07))
    + _sided("TOE", ("LeftAnkle",), "LeftToe", "LeftToe", 0.0, (0.0, 0.04, 0.01))
)

BODY_CAPSULES: tuple[CapsuleDef, ...] = (
    CapsuleDef("head", "Head", "Head_end", 0.075),
    CapsuleDef("neck", "Neck", "Head", 0.045),
    CapsuleDef("torso", "Hips", "Chest2", 0.085),
    CapsuleDef("pelvis", "LeftHip", "RightHip", 0.075),
    *(CapsuleDef(f"{s.lower()}_{part}", f"{s}{a}", f"{s}{b}", r)
      for s in ("Left", "Right")
      for part, a, b, r in (("thigh", "Hip", "Knee", 0.06), ("shank", "Knee", "Ankle", 0.045),
                            ("foot", "Ankle", "Toe", 0.03), ("upper_arm", "Shoulder", "Elbow", 0.04),
                            ("forearm", "Elbow", "Wrist", 0.035))),
    CapsuleDef("left_hand", "LeftWrist", "LFingers_end", 0.025),
    CapsuleDef("right_hand", "RightWrist", "RFingers_end", 0.025),
)


def _body_to_world(offset: np.ndarray) -> np.ndarray:
    """(..., 3) (out, up, forward) with out already signed to +X = left -> rest-pose world axes.

    The rest pose faces -Y with its left towards +X, Z up (hw_mocks.scene.motion).
    """
    offset = np.asarray(offset, float)
    return np.stack([offset[..., 0], -offset[..., 2], offset[..., 1]], axis=-1)


class BodyMarkers:
    """A scene part: a marker set on a motion. Positions are computed at every frame once."""

    kind = "body"

    def __init__(self, motion: SkeletonMotion, markers: tuple[MarkerDef, ...] = PLUG_IN_GAIT,
                 capsules: tuple[CapsuleDef, ...] = BODY_CAPSULES, marker_radius: float = 0.007):
        self.motion = motion
        self.labels = [m.label for m in markers]
        names = set(motion.names)
        bones, offsets = [], []
        rest = motion.rest_positions
        for m in markers:
            bone = next((b for b in m.bones if b in names), None)
            if bone is None:
                raise SceneError(f"marker {m.label}: the motion has none of its bones {', '.join(m.bones)}")
            at = (1 - m.f) * rest[motion.index(m.a)] + m.f * rest[motion.index(m.b)]
            bones.append(motion.index(bone))
            offsets.append(at + _body_to_world(m.offset) - rest[motion.index(bone)])
        self.bones = np.array(bones)
        self.offsets = np.array(offsets)  # (M, 3) rest-frame offsets from each marker's bone
        self.radius = np.full(len(markers), float(marker_radius))
        self._track = motion.attach(self.bones, self.offsets)  # (F, M, 3)
        self.capsule_names = [c.name for c in capsules]
        ia = np.array([motion.index(c.a) for c in capsules])
        ib = np.array([motion.index(c.b) for c in capsules])
        self.capsule_radius = np.array([c.radius for c in capsules])
        self._caps = np.stack([motion.positions[:, ia], motion.positions[:, ib]], axis=2)  # (F, B, 2, 3)

    @property
    def track(self) -> np.ndarray:
        """(F, M, 3) m: every marker at every frame of the motion."""
        return self._track

    def positions_at(self, t: np.ndarray) -> np.ndarray:
        """times (...,) s -> (..., M, 3) m."""
        return self.motion.sample(self._track, t)

    def capsules_at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """times (...,) s -> (ends a (..., B, 3), ends b (..., B, 3), radii (B,)) m."""
        c = self.motion.sample(self._caps, t)
        return c[..., 0, :], c[..., 1, :], self.capsule_radius
