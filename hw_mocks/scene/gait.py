"""The procedural walk's gait: feet placed on the floor, a smooth root, legs solved to reach.

A walk built the way animation rigs build one, not from joint-angle sinusoids: the root glides
along the path on a smooth curve (speed lowest and hips highest at mid-stance, a sway over the
stance foot, a lean into the turn); each foot is set down at its own footfall and stays there
through its stance, rolling over the heel after heel strike and over the ball of the foot before
toe off, creeping by a few millimetres as a captured foot does (soft tissue and marker wobble
show up as slide in a real capture, and footskate cleanup is there to take it out); in swing it
moves to the next footfall on a C¹ curve lifted clear of the floor. Hips and knees then come
from analytic two-bone IK of each leg towards its ankle, the knee pointing the way the body and
foot face, so the knee flexes through stance because the hips ride lower than a straight leg.

Everything here is in the BVH frame of ``motion._WALKER``: metres, Y up, the body facing +Z at
zero yaw, its left towards +X; the path is a circle round the Y axis walked anticlockwise seen
from below (the subject's left towards the centre), the floor at y = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["Gait", "walk_channels"]

G = 9.81  # m/s², for the lean into the turn


@dataclass(frozen=True)
class Gait:
    """The walk's shape; lengths in metres, angles in degrees, phases in strides (0..1).

    Each foot's heel strikes at phase 0 (the right's at 0.5) and its toe leaves at ``stance``;
    ``flat`` and ``heel_off`` are the phases at which the foot lies flat and begins to roll over
    its ball.
    """

    cadence: float = 0.95      # strides per second, as people walk at ~1.1 m/s (steps of ~0.58 m)
    stance: float = 0.60        # a stride's share on the floor per foot, as in real walks
    flat: float = 0.10
    heel_off: float = 0.34
    strike_pitch: float = 12.0  # toe up at heel strike
    off_pitch: float = 30.0     # heel up at toe off
    step_width: float = 0.11    # between the ankles, across the path
    toe_out: float = 5.0
    ankle_height: float = 0.06  # with the foot flat (the toe joint on the floor)
    heel_back: float = 0.05     # the heel's contact behind the ankle
    hip_height: float = 0.925   # the root's mean height
    bob: float = 0.025          # half the root's rise and fall, twice a stride
    surge: float = 0.07         # m/s: half the forward speed's swing, twice a stride
    sway: float = 0.018         # towards the stance foot, once a stride
    pelvis_turn: float = 4.0    # the pelvis turning with the forward leg
    pelvis_list: float = 2.5    # the swing side's hip lower
    lean: float = 0.5           # of the physical lean into the turn, atan(v² / g r)
    ankle_ahead: float = -0.02  # the flat foot's ankle ahead of the root at mid-stance (behind: < 0)
    clearance: float = 0.045    # extra lift of the ankle at mid-swing
    slide: float = 0.006        # a stance foot's creep over the whole stance
    knee_margin: float = 0.002  # how far short of straight a reaching leg stays (m); eased over 3x this


def _smooth(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _rx(a: np.ndarray) -> np.ndarray:
    """(...,) radians -> (..., 3, 3) turns about X."""
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _ry(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rz(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


class _Path:
    """The circle: arc length s (m) and a leftward offset l (m) -> points and headings."""

    def __init__(self, radius: float):
        self.radius = radius

    def point(self, s: np.ndarray, left: np.ndarray | float, y: np.ndarray | float = 0.0) -> np.ndarray:
        th = s / self.radius
        r = self.radius - left
        return np.stack([r * np.cos(th), np.broadcast_to(y, np.shape(th)), -r * np.sin(th)], axis=-1)

    def polar(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) points -> (N, 3) (angle round the centre rad, radius m, height m)."""
        return np.stack([np.arctan2(-p[:, 2], p[:, 0]), np.hypot(p[:, 0], p[:, 2]), p[:, 1]], axis=1)

    def cartesian(self, q: np.ndarray) -> np.ndarray:
        """The inverse of ``polar``."""
        return np.stack([q[:, 1] * np.cos(q[:, 0]), q[:, 2], -q[:, 1] * np.sin(q[:, 0])], axis=1)

    def yaw(self, s: np.ndarray) -> np.ndarray:
        """radians about Y turning +Z (the rest pose's forward) to the direction of travel."""
        return s / self.radius + np.pi


def _arc(g: np.ndarray, speed: float, cadence: float, gait: Gait) -> np.ndarray:
    """phase (strides) -> arc length (m): the speed lowest at each mid-stance."""
    mid = gait.stance / 2
    return speed * g / cadence - gait.surge / (4 * np.pi * cadence) * np.sin(4 * np.pi * (g - mid))


def _lean(path: _Path, speed: float, gait: Gait) -> float:
    return gait.lean * float(np.arctan(speed ** 2 / (G * path.radius)))


def _root(g: np.ndarray, path: _Path, speed: float, cadence: float, gait: Gait) -> tuple[np.ndarray, np.ndarray]:
    """phase (F,) -> (root position (F, 3), root rotation (F, 3, 3)): every term smooth and periodic."""
    mid = gait.stance / 2
    s = _arc(g, speed, cadence, gait)
    sway = gait.sway * np.cos(2 * np.pi * (g - mid))  # over the left foot at its mid-stance
    y = gait.hip_height + gait.bob * np.cos(4 * np.pi * (g - mid))
    pos = path.point(s, sway, y)
    lean = _lean(path, speed, gait)  # towards the centre (+X, the left)
    turn = -np.radians(gait.pelvis_turn) * np.cos(2 * np.pi * g)  # left hip forward as the left heel strikes
    roll = np.radians(gait.pelvis_list) * np.cos(2 * np.pi * (g - mid))  # left hip higher in its stance
    rot = _ry(path.yaw(s) + turn) @ _rz(-lean + roll)
    return pos, rot


def _stance(plant: np.ndarray, yaw: np.ndarray, q: np.ndarray, gait: Gait) -> tuple[np.ndarray, np.ndarray]:
    """Flat-foot ankle positions (N, 3), foot yaws (N,), stance phase (N,) -> (ankle (N, 3), pitch (N,) rad).

    Pitch > 0: heel up (about the ball), < 0: toe up (about the heel)."""
    rock = np.clip(1 - q / gait.flat, 0, 1) ** 2
    roll = np.clip((q - gait.heel_off) / (gait.stance - gait.heel_off), 0, 1) ** 2
    pitch = np.radians(-gait.strike_pitch * rock + gait.off_pitch * roll)
    heel = np.array([0.0, -gait.ankle_height, -gait.heel_back])
    ball = np.array([0.0, -gait.ankle_height, 0.13])
    pivot = np.where((pitch < 0)[:, None], heel, ball)  # in the flat foot's frame, from the ankle
    # the ankle turned about the pivot: pivot + Rx(pitch) (-pivot), then the foot's yaw
    local = pivot + np.einsum("nab,nb->na", _rx(pitch), -pivot)
    return plant + np.einsum("nab,nb->na", _ry(yaw), local), pitch


def _hermite(x: np.ndarray, p0, v0, p1, v1) -> np.ndarray:
    """x (N,) in 0..1, ends (N, ...) and their derivatives in x -> (N, ...) cubic."""
    x = x.reshape(x.shape + (1,) * (np.ndim(p0) - 1))
    h00, h10 = 2 * x ** 3 - 3 * x ** 2 + 1, x ** 3 - 2 * x ** 2 + x
    h01, h11 = -2 * x ** 3 + 3 * x ** 2, x ** 3 - x ** 2
    return h00 * p0 + h10 * v0 + h01 * p1 + h11 * v1


def _foot(g: np.ndarray, side: int, path: _Path, speed: float, cadence: float, gait: Gait,
          rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """phase (F,), side (0 left, 1 right) -> (ankle (F, 3), foot rotation (F, 3, 3), toe bend (F,) rad)."""
    g = g - 0.5 * side
    k = np.floor(g).astype(int)
    q = g - k
    ks = np.arange(k.min() - 1, k.max() + 2)
    # the body leans into the turn about its feet: the feet's path runs outside the root's
    left = (0.5 if side == 0 else -0.5) * gait.step_width - gait.hip_height * np.tan(_lean(path, speed, gait))
    s_foot = _arc(ks + gait.stance / 2 + 0.5 * side, speed, cadence, gait) + gait.ankle_ahead
    plants = path.point(s_foot, left, gait.ankle_height)  # (K, 3) each footfall's flat ankle
    yaws = path.yaw(s_foot) + np.radians(gait.toe_out) * (1 if side == 0 else -1)
    creep = rng.normal(size=(len(ks), 3)) * np.array([1.0, 0.0, 1.0])
    creep = gait.slide * creep / np.linalg.norm(creep, axis=1, keepdims=True)  # along the floor
    i = k - ks[0]

    def stance(j: np.ndarray, qq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return _stance(plants[j] + creep[j] * _smooth(qq / gait.stance)[:, None], yaws[j], qq, gait)

    ankle, pitch = stance(i, np.minimum(q, gait.stance))
    yaw = yaws[i].copy()
    bend = -np.maximum(pitch, 0.0)  # the toes stay flat on the floor as the heel rises
    sw = q >= gait.stance
    if sw.any():
        j = i[sw]
        x = (q[sw] - gait.stance) / (1 - gait.stance)
        span = 1 - gait.stance  # swing length in phase; derivatives are taken per unit of x
        e = 1e-5
        a0, p0 = stance(j, np.full(len(j), gait.stance - e))
        a0e, p0e = stance(j, np.full(len(j), gait.stance))
        a1, p1 = stance(j + 1, np.zeros(len(j)))
        a1e, p1e = stance(j + 1, np.full(len(j), e))
        # The ankle swings along the path, not across its chord (which on the circle would cut
        # inside by L² / 8r, ~0.13 m, through the other leg): in (angle, radius, height).
        a0, a0e, a1, a1e = (path.polar(v) for v in (a0, a0e, a1, a1e))
        for v in (a0e, a1, a1e):
            v[:, 0] = a0[:, 0] + np.angle(np.exp(1j * (v[:, 0] - a0[:, 0])))
        va0, vp0 = (a0e - a0) / e * span, (p0e - p0) / e * span
        va1, vp1 = (a1e - a1) / e * span, (p1e - p1) / e * span
        swing = _hermite(x, a0e, va0, a1, va1)
        swing[:, 2] += gait.clearance * np.sin(np.pi * x) ** 2
        ankle[sw] = path.cartesian(swing)
        pitch[sw] = _hermite(x, p0e, vp0, p1, vp1)
        yaw[sw] = _hermite(x, yaws[j], 0.0, yaws[j + 1], 0.0)
        bend[sw] = _hermite(x, -p0e, -vp0, np.zeros(len(j)), np.zeros(len(j)))
    return ankle, _ry(yaw) @ _rx(pitch), bend


def _soft_reach(c: np.ndarray, most: float, knee: float) -> np.ndarray:
    """Hip-ankle distances (F,) -> the same, eased onto most over the last ``knee`` m before it.

    A hard limit would snap a reaching knee straight (its position goes as the square root of
    what is left of the reach, so its acceleration spikes); eased, the foot falls short smoothly."""
    start = most - knee
    over = np.maximum(c - start, 0.0)
    return np.where(c > start, most - knee * np.exp(-over / knee), c)


def _leg(hip: np.ndarray, ankle: np.ndarray, pole: np.ndarray, thigh: np.ndarray, shin: np.ndarray,
         margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Two-bone IK: hip, ankle targets, knee pole direction (F, 3); rest thigh and shin offsets (3,)
    lying in the rest YZ plane, the knee a hinge about the thigh's X -> (thigh world rotation
    (F, 3, 3), knee angle (F,) rad about X)."""
    a, b = np.linalg.norm(thigh), np.linalg.norm(shin)
    u = ankle - hip
    c = _soft_reach(np.linalg.norm(u, axis=1), a + b - margin, 3 * margin)
    u = _unit(u)
    p = _unit(pole - np.sum(pole * u, axis=1, keepdims=True) * u)
    cos_a = (a * a + c * c - b * b) / (2 * a * c)
    knee = hip + a * (cos_a[:, None] * u + np.sqrt(1 - cos_a ** 2)[:, None] * p)
    d = (knee - hip) / a
    x = _unit(np.cross(p, u))
    d0 = thigh / a  # the rest thigh's direction, its hinge +X: the rest frame (X, -d0) maps onto (x, -d)
    R0 = np.stack([np.array([1.0, 0, 0]), -d0, np.cross([1.0, 0, 0], -d0)], axis=1)
    R = np.stack([x, -d, np.cross(x, -d)], axis=2) @ R0.T
    v = np.einsum("fba,fb->fa", R, hip + c[:, None] * u - knee)  # the shin in the thigh's frame
    beta = np.arctan2(v[:, 2], v[:, 1]) - np.arctan2(shin[2], shin[1])
    return R, beta


def walk_channels(names: list[str], offsets: dict[str, np.ndarray], t: np.ndarray, radius: float, speed: float,
                  cadence: float, rng: np.random.Generator, gait: Gait = Gait()) -> dict[str, np.ndarray]:
    """Times (F,) s -> {joint: (F, 3) degrees (Z, Y, X) — the root: (F, 6) X, Y, Z position m then
    Y, X, Z degrees}; offsets: each joint's rest offset (3,) m in the BVH frame."""
    F = len(t)
    g = cadence * t
    path = _Path(radius)
    root, R_root = _root(g, path, speed, cadence, gait)
    out = {n: np.zeros((F, 3)) for n in names}
    yxz = Rotation.from_matrix(R_root).as_euler("YXZ", degrees=True)
    yxz[:, 0] = np.degrees(np.unwrap(np.radians(yxz[:, 0])))
    out["Hips"] = np.concatenate([root, yxz], axis=1)
    for side, s in ((0, "Left"), (1, "Right")):
        ankle, R_foot, bend = _foot(g, side, path, speed, cadence, gait, rng)
        hip = root + R_root @ offsets[f"{s}Hip"]
        pole = R_root[:, :, 2] + R_foot[:, :, 2]  # the knee points where pelvis and foot face
        R_thigh, beta = _leg(hip, ankle, pole, offsets[f"{s}Knee"], offsets[f"{s}Ankle"], gait.knee_margin)
        R_shin = R_thigh @ _rx(beta)
        local = {f"{s}Hip": np.swapaxes(R_root, 1, 2) @ R_thigh, f"{s}Knee": _rx(beta),
                 f"{s}Ankle": np.swapaxes(R_shin, 1, 2) @ R_foot, f"{s}Toe": _rx(bend)}
        for n, R in local.items():
            out[n] = Rotation.from_matrix(R).as_euler("ZYX", degrees=True)
    # Upper body: the chest turns against the pelvis, the arms swing against their own side's leg.
    ph = 2 * np.pi * g
    for side, sign, lag in (("Left", 1.0, 0.0), ("Right", -1.0, np.pi)):
        p = ph + lag
        out[f"{side}Shoulder"][:, 2] = 18 * np.cos(p - 0.3) - 2  # + is back: most back as this side's heel strikes
        out[f"{side}Shoulder"][:, 0] = sign * 8.0  # held a little away from the body
        out[f"{side}Elbow"][:, 2] = -22 + 10 * np.cos(p - 0.3)  # more bent when swung forward
    out["Chest"][:, 1] = 1.5 * gait.pelvis_turn * np.cos(ph)
    out["Chest"][:, 2] = 4.0  # a little forward lean
    out["Neck"][:, 1] = -0.5 * gait.pelvis_turn * np.cos(ph)
    out["Head"][:, 2] = -4.0 + 2 * np.sin(2 * ph) + rng.normal(0, 0.3, F)
    return out
