"""Footskate cleanup after Kovar, Schreiner and Gleicher (2002): plants, constraints, two-bone IK.

1. Plants: per foot, the heel (the ankle joint) and the toe (the toe joint, the ball of the
   foot) are each planted while near their own floor level and slow, with hysteresis (enter
   below the lower thresholds, leave above the higher ones). Thresholds are in the body's own
   measure — leg lengths above the point's floor level, leg lengths per second — so that one
   set fits any performer, unit and frame rate.
2. One constraint position per plant: near where the point was, on average, during the plant,
   the plants fitted together so that edges close in time (one foot lifting as the other lands)
   ask the root for nearly the same offset (``_place``).
3. Ankle targets: the heel's constraint when the heel is planted; else the ankle moved with the
   toe's offset (the foot translated rigidly, kept one foot-length from the toe), the foot
   turned about the ankle so that the toe meets its constraint whenever the toe is planted.
   Heel and toe constraints held together are made one foot-length apart first.
4. Root adjustment, which also does the blending: the root moves along a C¹ curve (PCHIP)
   that, at each plant's first and last frame, equals that leg's offset (constraint − original
   position) and settles to zero away from plants. A leg off the floor rides the root with its
   angles untouched, so it leaves and meets its constraint with no jump and no pop; inside
   plants the root also moves, smoothly, so that each held leg keeps its own extension (a
   nearly straight knee cannot give length without turning far); where it cannot (the other
   leg's plant edge fixes the root), a held toe's foot turns about the toe instead.
5. Analytic two-bone IK on each planted leg (``twobone``), the foot keeping its world
   orientation but for the toe's turn.

Thresholds and blend length are in the body's measure and in seconds, never tuned per clip.
Positions in metres in the motion's own axes (``skeleton.up`` is vertical).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.ndimage import gaussian_filter1d

from .errors import AnimationError
from .motion import Motion
from .skeleton import Skeleton
from .twobone import rotation_between, two_bone, within_reach_on_sphere

__all__ = ["Foot", "Plant", "PlantThresholds", "FootskateResult", "find_feet", "detect_plants",
           "cleanup_footskate", "rotation_change_deg"]

log = logging.getLogger(__name__)

_REACH_MARGIN = 1e-4  # m short of a straight knee: the furthest an IK'd ankle is sent from its hip


@dataclass(frozen=True)
class PlantThresholds:
    """Plant detection and blending; lengths in leg lengths (hip to ankle), times in seconds."""

    height_enter: float = 0.08   # above the point's floor level
    height_exit: float = 0.12
    speed_enter: float = 0.20    # leg lengths per second
    speed_exit: float = 0.40
    min_duration: float = 0.05   # shorter plants are ignored
    smooth: float = 0.015        # Gaussian sigma on positions before the speed is taken
    blend: float = 0.10          # heel-toe hand-overs and the root's return to zero take this long

    def check(self) -> None:
        if not (0 < self.height_enter <= self.height_exit and 0 < self.speed_enter <= self.speed_exit):
            raise AnimationError("plant thresholds: need 0 < enter <= exit for height and speed")
        if not (self.min_duration >= 0 and self.smooth >= 0 and self.blend > 0):
            raise AnimationError("plant thresholds: min_duration and smooth must be >= 0, blend > 0")


@dataclass(frozen=True)
class Foot:
    """A leg's joints: hip (moves the thigh), knee, ankle (the heel point), toe (the toe point)."""

    name: str
    hip: int
    knee: int
    ankle: int
    toe: int


@dataclass
class Plant:
    """A point held on the floor over frames start..stop-1 at one constraint position (3,) m."""

    foot: str
    point: str  # "heel" | "toe"
    start: int
    stop: int
    position: np.ndarray


@dataclass
class FootskateResult:
    motion: Motion
    plants: list[Plant]
    report: dict = field(default_factory=dict)


def find_feet(skeleton: Skeleton) -> list[Foot]:
    """The two legs: the two lowest chains ending in a toe (a leaf) under ankle, knee and hip.

    Found by the rest pose's geometry, not by names, so any skeleton with legs of at least
    four joints works; named from the joints' side (the sign of the rest offset across the body
    is not known, so the names are the toe joints' own).
    """
    rest = skeleton.rest_positions()
    tips = rest + np.nan_to_num(skeleton.end_sites)
    leaves = [j for j in range(skeleton.n_joints) if not skeleton.children[j] and len(skeleton.chain(j)) >= 5]
    leaves.sort(key=lambda j: tips[j, skeleton.up])
    feet: list[Foot] = []
    for toe in leaves:
        ankle = int(skeleton.parents[toe])
        knee = int(skeleton.parents[ankle])
        hip = int(skeleton.parents[knee])
        if any(f.ankle == ankle for f in feet):
            continue
        if np.linalg.norm(skeleton.offsets[knee]) < 1e-6 or np.linalg.norm(skeleton.offsets[ankle]) < 1e-6:
            continue  # a zero-length thigh or shin is no leg
        feet.append(Foot(skeleton.names[toe], hip, knee, ankle, toe))
        if len(feet) == 2:
            break
    if len(feet) < 2:
        raise AnimationError("cannot find two legs (hip, knee, ankle, toe chains at the bottom of the rest pose) "
                             "in this skeleton")
    return feet


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(F,) bool -> [(start, stop)] of its True runs."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def detect_plants(points: np.ndarray, up: int, leg: float, frame_time: float,
                  th: PlantThresholds = PlantThresholds()) -> list[tuple[int, int]]:
    """(F, 3) m positions of one contact point -> [(start, stop)] frame ranges where it is planted."""
    F = len(points)
    if F < 3:
        return []
    smooth = gaussian_filter1d(points, th.smooth / frame_time, axis=0, mode="nearest") if th.smooth > 0 else points
    speed = np.linalg.norm(np.gradient(smooth, frame_time, axis=0), axis=1) / leg
    height = (smooth[:, up] - np.percentile(smooth[:, up], 5)) / leg
    enter = (speed < th.speed_enter) & (height < th.height_enter)
    stay = (speed < th.speed_exit) & (height < th.height_exit)
    planted = np.zeros(F, bool)
    on = False
    for f in range(F):  # hysteresis: one pass, the state carried
        on = stay[f] if on else enter[f]
        planted[f] = on
    # A run that reached the enter thresholds may also reach back over frames that only stay.
    for s, _ in _runs(planted):
        while s > 0 and stay[s - 1] and not planted[s - 1]:
            s -= 1
            planted[s] = True
    n_min = max(1, int(np.ceil(th.min_duration / frame_time)))
    return [(int(s), int(e)) for s, e in _runs(planted) if e - s >= n_min]


def _agree(heels: list[Plant], toes: list[Plant], foot_len: float) -> None:
    """Makes heel and toe constraints held at the same time one foot-length apart, so that both
    can be met: a toe plant sharing frames with one heel plant moves onto that heel's sphere;
    one spanning several heel plants stays, and they move onto its sphere."""

    def onto(p: Plant, centre: np.ndarray) -> None:
        v = p.position - centre
        p.position = centre + foot_len * v / max(float(np.linalg.norm(v)), 1e-12)

    for toe in toes:
        shared = [h for h in heels if min(toe.stop, h.stop) > max(toe.start, h.start)]
        if len(shared) == 1:
            onto(toe, shared[0].position)
        for h in shared if len(shared) > 1 else []:
            onto(h, toe.position)


def _place(found_by_foot: list[dict[str, list[Plant]]], targets: list[tuple[np.ndarray, np.ndarray]],
           n: int) -> bool:
    """Moves the plants' constraint positions so that the root's move stays slow; -> whether any moved.

    At every plant's edge the root carries that leg's ankle offset (``_carry``); when one foot's
    plant ends a frame or two before the other's begins, two different offsets a frame apart
    would make the body jump. Each run of a foot's overlapping plants (a heel and a toe held
    together, already made one foot-length apart) moves as one, by a translation that adds to
    the offsets at its edges; the translations are fitted together (linear least squares, each
    axis alike): each small, and consecutive edges closer than n frames given alike offsets,
    weighted n / frames apart.
    targets: per leg (ankle offset (F, 3), planted (F,)) as the plants stand.
    """
    groups: list[list[Plant]] = []
    knots = []  # (frame, group, ankle offset there)
    for found, (offset, planted) in zip(found_by_foot, targets):
        mine = sorted(found["heel"] + found["toe"], key=lambda p: p.start)
        first = len(groups)
        for p in mine:  # runs of overlapping plants
            if len(groups) > first and p.start < max(q.stop for q in groups[-1]):
                groups[-1].append(p)
            else:
                groups.append([p])
        for f in _edges(planted):
            g = next(k for k in range(first, len(groups)) if any(q.start <= f < q.stop for q in groups[k]))
            knots.append((f, g, offset[f]))
    knots.sort(key=lambda k: k[0])
    rows = [({g: 1.0}, np.zeros(3)) for g in range(len(groups))]
    for (fa, a, va), (fb, b, vb) in zip(knots, knots[1:]):
        gap = max(fb - fa, 0.5)
        if gap < n and a != b:
            w = n / gap
            rows.append(({a: w, b: -w}, w * (vb - va)))
    if len(rows) == len(groups):
        return False
    A = np.zeros((len(rows), len(groups)))
    y = np.zeros((len(rows), 3))
    for r, (coef, rhs) in enumerate(rows):
        for k, c in coef.items():
            A[r, k] = c
        y[r] = rhs
    moves = np.linalg.lstsq(A, y, rcond=None)[0]
    for group, move in zip(groups, moves):
        for p in group:
            p.position = p.position + move
    return True


def _fade(F: int, plants: list[Plant], values: list[np.ndarray], n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame weight (F,) and blended offset (F, 3): each plant's own offsets inside it, its edge
    offsets fading out over n frames either side (smoothstep, so the blend is C¹)."""
    weight = np.zeros(F)
    offset = np.zeros((F, 3))
    u = np.arange(1, n + 1) / (n + 1)
    fade = 1 - (3 * u ** 2 - 2 * u ** 3)  # 1 at the plant's edge, 0 beyond, flat at both ends
    for plant, d in zip(plants, values):
        s, e = plant.start, plant.stop
        weight[s:e] = 1.0
        offset[s:e] = d
        before = np.arange(s - 1, s - 1 - n, -1)
        after = np.arange(e, e + n)
        for idx, edge in ((before, d[0]), (after, d[-1])):
            keep = (idx >= 0) & (idx < F)
            idx, w = idx[keep], fade[keep]
            free = weight[idx] < 1.0  # frames inside another plant keep that plant's offset
            idx, w = idx[free], w[free]
            offset[idx] += w[:, None] * edge
            weight[idx] += w
    over = weight > 1.0  # two fades overlap in a short gap: share, never add up past one plant's
    offset[over] /= weight[over, None]
    weight = np.minimum(weight, 1.0)
    return weight, offset


def _hinge(world: np.ndarray, thigh: np.ndarray, shin: np.ndarray, hip_rot: np.ndarray) -> np.ndarray:
    """(F, 3) world knee axis from the frames where the leg is bent, carried in the thigh's frame."""
    n = np.cross(thigh, shin)
    nn = np.linalg.norm(n, axis=1)
    good = nn > 0.05 * np.linalg.norm(thigh, axis=1) * np.linalg.norm(shin, axis=1)
    if not good.any():
        local = np.array([1.0, 0.0, 0.0])
    else:
        local = np.einsum("fba,fb->fa", hip_rot[good], n[good] / nn[good, None]).mean(axis=0)
        local /= np.linalg.norm(local)
    return np.einsum("fab,b->fa", hip_rot, local)


def _edges(planted: np.ndarray) -> list[int]:
    """The first and last frames of each run of planted (F,), but for the clip's own ends: a
    plant cut by the clip's start or end hands over to nothing there."""
    F = len(planted)
    out = []
    for s, e in _runs(planted):
        out += ([int(s)] if s > 0 else []) + ([int(e - 1)] if e < F else [])
    return out


def _carry(targets: list[tuple[np.ndarray, np.ndarray]], F: int, n: int) -> np.ndarray:
    """The root's move δ (F, 3): a C¹ curve (PCHIP) through each plant's edge offsets.

    targets: per leg (ankle offset (F, 3), planted (F,) bool). At the first and last frame of
    every plant δ equals that leg's offset, so that a leg leaving or meeting the floor rides the
    root with its angles untouched and no jump; between plants δ runs smoothly from one edge to
    the next (the planted leg's IK absorbs it), and it settles to zero n frames beyond the first
    and last edges and across long stretches with no plant.
    """
    knots: dict[int, list[np.ndarray]] = {}
    for offset, planted in targets:
        for f in _edges(planted):
            knots.setdefault(f, []).append(offset[f])
    if not knots:
        return np.zeros((F, 3))
    t = np.array(sorted(knots))
    v = np.array([np.mean(knots[k], axis=0) for k in t])
    zeros = [t[0] - n, t[-1] + n]
    gaps = np.flatnonzero(np.diff(t) > 4 * n)
    zeros += [t[i] + n for i in gaps] + [t[i + 1] - n for i in gaps]
    t = np.concatenate([t, zeros])
    v = np.concatenate([v, np.zeros((len(zeros), 3))])
    order = np.argsort(t)
    t, v = t[order], v[order]
    shift = PchipInterpolator(t, v, axis=0, extrapolate=False)(np.arange(F))
    return np.nan_to_num(shift)


def _root_shift(v: np.ndarray, alpha: np.ndarray, r: np.ndarray, iterations: int = 6,
                damping: float = 0.1) -> np.ndarray:
    """A small root move δ (F, 3) with |v_i − α_i δ| ≈ r_i for each leg i held (weight α_i).

    v (F, L, 3): from each hip to its ankle target; r (F, L): the leg's own extension. A leg
    held at weight α rides the root for the rest. Damped Gauss-Newton: two nearly parallel legs
    asking for different lengths (standing) would otherwise throw the root far sideways; what
    the root does not give, the knees do.
    """
    F, L, _ = v.shape
    delta = np.zeros((F, 3))
    for _ in range(iterations):
        w = v - alpha[..., None] * delta[:, None]
        n = np.linalg.norm(w, axis=2)
        g = alpha * (n - r)                                                    # (F, L)
        J = -(alpha ** 2)[..., None] * w / np.maximum(n, 1e-12)[..., None]    # (F, L, 3)
        A = J @ np.swapaxes(J, 1, 2) + damping * np.eye(L)
        delta = delta - np.einsum("fla,fl->fa", J, np.linalg.solve(A, g[..., None])[..., 0])
    return delta


def _edge_window(targets: list[tuple[np.ndarray, np.ndarray]], F: int, n: int) -> np.ndarray:
    """(F,) weight: 0 at every plant edge, rising smoothly (smoothstep) to 1 n frames away."""
    edges = sorted({f for _, planted in targets for f in _edges(planted)})
    if not edges:
        return np.ones(F)
    dist = np.abs(np.arange(F)[:, None] - np.array(edges)[None, :]).min(axis=1)
    u = np.clip(dist / n, 0.0, 1.0)
    return 3 * u ** 2 - 2 * u ** 3


def _ankle_targets(found_by_foot: list[dict[str, list[Plant]]], feet: list[Foot], lengths: list[float],
                   pos: np.ndarray, sk: Skeleton, n: int) -> tuple[list, list, list]:
    """Per leg: (foot, leg length, per point (fade weight (F,), offset (F, 3))), (ankle target
    offset (F, 3), planted (F,)), and (F,) the toe held with the heel free.

    The ankle's target offset is the heel's, else the toe's carried rigidly, the foot turned
    about the ankle so that a held toe meets its constraint."""
    F = len(pos)
    legs, targets, held_toe = [], [], []
    for foot, leg, found in zip(feet, lengths, found_by_foot):
        pp = {point: _fade(F, found[point], [p.position - pos[p.start:p.stop, j] for p in found[point]], n)
              for point, j in (("heel", foot.ankle), ("toe", foot.toe))}
        legs.append((foot, leg, pp))
        (wh, dh), (wt, dtoe) = pp["heel"], pp["toe"]
        ankle = pos[:, foot.ankle] + dh + (1 - wh)[:, None] * dtoe
        # A held toe keeps the ankle one foot-length away from it, unless the heel is held at that frame
        # (then the heel's constraint stands and the foot turns to the toe's, which _agree made
        # one foot-length away).
        toe = pos[:, foot.toe] + dtoe
        away = ankle - toe
        foot_len = np.linalg.norm(sk.offsets[foot.toe])
        on_sphere = toe + foot_len * away / np.maximum(np.linalg.norm(away, axis=1), 1e-12)[:, None]
        heel_held, toe_held = np.zeros(F, bool), np.zeros(F, bool)
        for p in found["heel"]:
            heel_held[p.start:p.stop] = True
        for p in found["toe"]:
            toe_held[p.start:p.stop] = True
        ankle += np.where(heel_held, 0.0, wt)[:, None] * (on_sphere - ankle)
        targets.append((ankle - pos[:, foot.ankle], heel_held | toe_held))
        held_toe.append(toe_held & ~heel_held)
    return legs, targets, held_toe


def rotation_change_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3, 3), (..., 3, 3) -> (...,) degrees of the rotation taking a to b."""
    c = (np.einsum("...ij,...ij->...", a, b) - 1) / 2  # trace(a^T b) = 1 + 2 cos
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def cleanup_footskate(motion: Motion, thresholds: PlantThresholds = PlantThresholds(),
                      feet: list[Foot] | None = None) -> FootskateResult:
    """Motion -> the same motion with its planted feet held still (see the module docstring)."""
    thresholds.check()
    sk = motion.skeleton
    feet = find_feet(sk) if feet is None else feet
    F, dt, up = motion.n_frames, motion.frame_time, sk.up
    pos, world = motion.forward()
    n_blend = max(1, int(round(thresholds.blend / dt)))
    lengths = [float(np.linalg.norm(sk.offsets[f.knee]) + np.linalg.norm(sk.offsets[f.ankle])) for f in feet]
    found_by_foot = [{point: [Plant(foot.name, point, s, e, pos[s:e, j].mean(axis=0))
                              for s, e in detect_plants(pos[:, j], up, leg, dt, thresholds)]
                      for point, j in (("heel", foot.ankle), ("toe", foot.toe))}
                     for foot, leg in zip(feet, lengths)]
    for foot, found in zip(feet, found_by_foot):
        _agree(found["heel"], found["toe"], float(np.linalg.norm(sk.offsets[foot.toe])))
    plants = [p for found in found_by_foot for pt in ("heel", "toe") for p in found[pt]]
    legs, targets, held_toe = _ankle_targets(found_by_foot, feet, lengths, pos, sk, n_blend)
    if _place(found_by_foot, targets, n_blend):
        legs, targets, held_toe = _ankle_targets(found_by_foot, feet, lengths, pos, sk, n_blend)
    shift = _carry(targets, F, n_blend)
    # Where legs are held, also move the root so that each keeps the extension (hip to ankle) it
    # had: a nearly straight knee cannot give a millimetre of length without turning far, or at
    # all. Zero at the plants' edges, where the carry alone holds.
    hips = np.stack([pos[:, f.hip] for f, _, _ in legs], axis=1) + shift[:, None]
    want = np.stack([pos[:, f.ankle] + d for (f, _, _), (d, _) in zip(legs, targets)], axis=1)
    held = np.stack([pl for _, pl in targets], axis=1).astype(float)
    reach = np.linalg.norm(np.stack([pos[:, f.ankle] - pos[:, f.hip] for f, _, _ in legs], axis=1), axis=2)
    shift += _edge_window(targets, F, max(1, n_blend // 3))[:, None] * _root_shift(want - hips, held, reach)
    if np.any(shift):
        log.info("footskate: root moved by up to %.1f mm", 1e3 * np.linalg.norm(shift, axis=1).max())
    rotations = motion.rotations.copy()
    for (foot, _, pp), (d_ankle, planted), toe_only in zip(legs, targets, held_toe):
        hip, knee, ankle = pos[:, foot.hip] + shift, pos[:, foot.knee] + shift, pos[:, foot.ankle] + shift
        # A planted foot reaches for its constraint; a free one rides with the root, unchanged.
        offset = np.where(planted[:, None], d_ankle, shift)
        target = pos[:, foot.ankle] + offset
        # Where the root cannot give a held toe's leg its length (the other leg's plant begins or
        # ends at the same moment and fixes the root), the foot turns about the toe instead.
        wt, dtoe = pp["toe"]
        bones = np.linalg.norm(sk.offsets[foot.knee]) + np.linalg.norm(sk.offsets[foot.ankle])
        turned = within_reach_on_sphere(target, pos[:, foot.toe] + dtoe, np.linalg.norm(sk.offsets[foot.toe]),
                                        hip, bones - _REACH_MARGIN)
        target = np.where(toe_only[:, None], turned, target)
        hinge = _hinge(world, pos[:, foot.knee] - pos[:, foot.hip], pos[:, foot.ankle] - pos[:, foot.knee],
                       world[:, foot.hip])
        swing, bend = two_bone(hip, knee, ankle, target, hinge, margin=_REACH_MARGIN)
        w_hip = swing @ world[:, foot.hip]
        w_knee = swing @ bend @ world[:, foot.knee]
        # The foot keeps its world orientation, turned about the ankle where its toe is held.
        toe_now = np.einsum("fab,b->fa", world[:, foot.ankle], sk.offsets[foot.toe])
        toe_want = pos[:, foot.toe] + np.where(planted[:, None], dtoe, shift) - target
        w_ankle = rotation_between(toe_now, toe_want, np.where(planted, wt, 0.0)) @ world[:, foot.ankle]
        parent = world[:, sk.parents[foot.hip]]
        rotations[:, foot.hip] = np.swapaxes(parent, 1, 2) @ w_hip
        rotations[:, foot.knee] = np.swapaxes(w_hip, 1, 2) @ w_knee
        rotations[:, foot.ankle] = np.swapaxes(w_knee, 1, 2) @ w_ankle
    cleaned = Motion(sk, motion.root + shift, rotations, dt)
    result = FootskateResult(cleaned, plants)
    result.report = footskate_report(motion, cleaned, plants, feet)
    return result


def footskate_report(original: Motion, cleaned: Motion, plants: list[Plant], feet: list[Foot]) -> dict:
    """Per foot: plants, slide during plants before and after (mean, max mm; before: distance
    from where the point was on average during the plant, after: from the plant's constraint), the largest joint-angle change outside its plants (degrees);
    for the clip: the largest frame-to-frame joint move before and after (mm), and the largest of
    any joint's after over its own before."""
    sk = original.skeleton
    p0, _ = original.forward()
    p1, _ = cleaned.forward()
    change = rotation_change_deg(original.rotations, cleaned.rotations)  # (F, J)
    out: dict = {"frames": original.n_frames, "feet": {}}
    in_any = np.zeros(original.n_frames, bool)
    leg_joints: set[int] = set()
    worst_outside = 0.0
    for foot in feet:
        mine = [p for p in plants if p.foot == foot.name]
        planted = np.zeros(original.n_frames, bool)
        before, after = [], []
        for p in mine:
            j = foot.ankle if p.point == "heel" else foot.toe
            planted[p.start:p.stop] = True
            held = p0[p.start:p.stop, j]
            before.append(np.linalg.norm(held - held.mean(axis=0), axis=1))
            after.append(np.linalg.norm(p1[p.start:p.stop, j] - p.position, axis=1))
        in_any |= planted
        joints = [foot.hip, foot.knee, foot.ankle]
        leg_joints.update(joints)
        outside = float(change[~planted][:, joints].max()) if (~planted).any() else 0.0
        worst_outside = max(worst_outside, outside)

        def stats(parts: list[np.ndarray]) -> dict:
            if not parts:
                return {"mean_mm": 0.0, "max_mm": 0.0}
            v = np.concatenate(parts)
            return {"mean_mm": 1e3 * float(v.mean()), "max_mm": 1e3 * float(v.max())}

        out["feet"][foot.name] = {
            "plants": {pt: sum(p.point == pt for p in mine) for pt in ("heel", "toe")},
            "planted_frames": int(planted.sum()),
            "slide_before": stats(before), "slide_after": stats(after),
            "max_angle_change_outside_plants_deg": outside}
    others = [j for j in range(sk.n_joints) if j not in leg_joints]
    out["max_angle_change_other_joints_deg"] = float(change[:, others].max()) if others else 0.0
    out["max_angle_change_outside_plants_deg"] = max(worst_outside, out["max_angle_change_other_joints_deg"])
    step0 = np.linalg.norm(np.diff(p0, axis=0), axis=2)
    step1 = np.linalg.norm(np.diff(p1, axis=0), axis=2)
    out["max_joint_step_before_mm"] = 1e3 * float(step0.max()) if step0.size else 0.0
    out["max_joint_step_after_mm"] = 1e3 * float(step1.max()) if step1.size else 0.0
    # Per joint, its largest move after over its largest in the clip: a pop shows here even where
    # the clip's fastest joint (a hand) dwarfs it.
    own = step0.max(axis=0) if step0.size else np.zeros(0)
    out["max_joint_step_ratio"] = float((step1.max(axis=0)[own > 0] / own[own > 0]).max()) if (own > 0).any() else 1.0
    out["root_shift_max_mm"] = 1e3 * float(np.linalg.norm(cleaned.root - original.root, axis=1).max())
    return out
