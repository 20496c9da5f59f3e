"""Analytic two-bone IK (hip-knee-ankle) and the small rotation helpers footskate cleanup uses.

Pure functions over arrays of frames; positions in metres, rotations as (..., 3, 3) matrices.
"""

from __future__ import annotations

import numpy as np

__all__ = ["rotation_between", "axis_angle", "two_bone", "within_reach_on_sphere"]


_NEAR_STRAIGHT = np.radians(3.0)  # a knee bent backwards by less than this counts as straight


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(..., 3) unit axes, (...,) radians -> (..., 3, 3) rotations (Rodrigues)."""
    x, y, z = np.moveaxis(axis, -1, 0)
    c, s = np.cos(angle), np.sin(angle)
    C = 1 - c
    return np.stack([np.stack([c + x * x * C, x * y * C - z * s, x * z * C + y * s], -1),
                     np.stack([y * x * C + z * s, c + y * y * C, y * z * C - x * s], -1),
                     np.stack([z * x * C - y * s, z * y * C + x * s, c + z * z * C], -1)], -2)


def rotation_between(a: np.ndarray, b: np.ndarray, weight: np.ndarray | float = 1.0) -> np.ndarray:
    """(..., 3), (..., 3) -> (..., 3, 3): weight times the smallest rotation turning direction a onto b."""
    a, b = _unit(a), _unit(b)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1)
    angle = np.arctan2(s, np.sum(a * b, axis=-1))
    # Parallel (or antiparallel, which never arises for small corrections): no turn.
    axis = np.where((s > 1e-12)[..., None], axis / np.where(s > 1e-12, s, 1.0)[..., None], [1.0, 0.0, 0.0])
    return axis_angle(axis, angle * weight)


def two_bone(hip: np.ndarray, knee: np.ndarray, ankle: np.ndarray, target: np.ndarray,
             hinge: np.ndarray, bend_weight: np.ndarray | float = 1.0,
             margin: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """Bend the knee, then swing the leg about the hip, so that the ankle reaches the target.

    hip, knee, ankle, target (F, 3) m; hinge (F, 3) the knee's bending axis in the world, used
    where thigh and shin are too near parallel to give one. Bones keep their lengths; a target
    beyond reach (less margin m) is approached along its direction. bend_weight (F,) in [0, 1]
    takes only that part of the knee's turn (the rest of the distance is left unreached).
    -> (R_swing (F, 3, 3), R_bend (F, 3, 3)): the thigh's new world rotation is R_swing @ old,
    the shin's is R_swing @ R_bend @ old (R_bend turns about the knee).
    """
    thigh, shin = knee - hip, ankle - knee
    l1, l2 = np.linalg.norm(thigh, axis=-1), np.linalg.norm(shin, axis=-1)
    # A leg already straighter than the margin allows is not bent to honour it.
    top = np.maximum(l1 + l2 - margin, np.linalg.norm(ankle - hip, axis=-1))
    d = np.clip(np.linalg.norm(target - hip, axis=-1), np.abs(l1 - l2) + margin, top)
    # Interior angle at the knee, now and as wanted (law of cosines).
    now = np.arccos(np.clip(np.sum(-thigh * shin, axis=-1) / (l1 * l2), -1.0, 1.0))
    want = np.arccos(np.clip((l1 ** 2 + l2 ** 2 - d ** 2) / (2 * l1 * l2), -1.0, 1.0))
    n = np.cross(thigh, shin)
    nn = np.linalg.norm(n, axis=-1)
    ok = nn > 1e-6 * l1 * l2
    axis = np.where(ok[..., None], n / np.where(ok, nn, 1.0)[..., None], _unit(hinge))
    # Turning the shin by +x about thigh x shin closes the interior angle by x. A knee a little
    # past straight (its bend against the hinge, as noise near full extension makes it) that
    # must bend bends forwards, through straight, as a knee does: else the knee would flip
    # sides between frames as the noise does.
    turn = now - want
    back = ok & (np.sum(n * hinge, axis=-1) < 0) & (want < now - 1e-6) & (now > np.pi - _NEAR_STRAIGHT)
    axis = np.where(back[..., None], -axis, axis)
    turn = np.where(back, 2 * np.pi - now - want, turn)
    bend = axis_angle(axis, turn * bend_weight)
    new_ankle = knee + np.einsum("fab,fb->fa", bend, shin)
    swing = rotation_between(new_ankle - hip, target - hip)
    return swing, bend


def within_reach_on_sphere(point: np.ndarray, centre: np.ndarray, radius: np.ndarray | float,
                           hip: np.ndarray, reach: np.ndarray | float) -> np.ndarray:
    """The point of the sphere (centre, radius) nearest point that lies within reach of hip.

    point, centre, hip (F, 3) m, point on the sphere; radius, reach m (scalars or (F,)).
    A toe held with its heel free lets the ankle go anywhere one foot-length from the toe:
    where the ankle is out of the leg's reach, the foot turns about the toe (the heel rises)
    just far enough. Points already within reach come back unchanged; where the sphere lies
    wholly beyond reach, its point nearest the hip.
    -> (F, 3) m
    """
    radius = np.broadcast_to(np.asarray(radius, float), point.shape[:-1])
    reach = np.broadcast_to(np.asarray(reach, float), point.shape[:-1])
    to_hip = hip - centre
    D = np.linalg.norm(to_hip, axis=-1)
    u = _unit(to_hip)
    away = point - centre
    w = away - np.sum(away * u, axis=-1, keepdims=True) * u
    # No way round (the point straight behind the toe, seen from the hip): any perpendicular.
    w = np.where(np.linalg.norm(w, axis=-1, keepdims=True) > 1e-12, w, np.cross(u, [0.0, 0.0, 1.0]))
    w = _unit(w)
    # The cap's rim: |c + r(cos θ u + sin θ w) − hip| = reach, by the law of cosines.
    cos = np.clip((radius ** 2 + D ** 2 - reach ** 2) / np.maximum(2 * radius * D, 1e-12), -1.0, 1.0)
    rim = centre + radius[..., None] * (cos[..., None] * u + np.sqrt(1 - cos ** 2)[..., None] * w)
    out = np.linalg.norm(point - hip, axis=-1) > reach
    return np.where(out[..., None], rim, point)
