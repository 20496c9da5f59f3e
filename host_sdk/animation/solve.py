"""Skeleton solve: labelled 3D markers (``Markers3D``) -> ``Motion``, by per-frame inverse kinematics.

A ``MarkerSet`` binds each marker label to a segment (the joint whose rotation moves it) and an
offset in that segment's frame (metres, the skeleton's rest axes). ``scale_to_static`` fits
one size factor for the performer from a static trial; ``solve`` then finds, frame by frame,
the root translation and every joint's Euler angles (in the joint's own channel order, within
its limits) that put the model's markers on the measured ones, with
``scipy.optimize.least_squares`` and an analytic Jacobian: d marker / d angle = ω × (marker −
joint), ω the angle's axis in the world. Each frame starts from the one before; a small pull
towards it holds joints no marker sees. Missing markers (NaN) are left out of that frame.

Markers arrive in the rig's world (Z up); ``to_skeleton`` turns them into the skeleton's axes
(for a BVH skeleton, Y up: ``Z_UP_TO_Y_UP``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation
from threadpoolctl import threadpool_limits

from host_sdk.io.bvh import WORLD_TO_BVH
from host_sdk.markers import Markers3D

from .errors import AnimationError
from .motion import Motion
from .skeleton import Skeleton, read_toml

__all__ = ["MarkerSet", "SkeletonSolver", "Z_UP_TO_Y_UP", "solve", "scale_to_static", "model_markers", "load_markerset_toml"]

log = logging.getLogger(__name__)

Z_UP_TO_Y_UP = WORLD_TO_BVH  # markers arrive Z up, a BVH skeleton is Y up: (x, y, z) -> (x, z, -y)
_E = np.eye(3)
_AXIS = {"X": 0, "Y": 1, "Z": 2}


@dataclass
class MarkerSet:
    """labels (M,), segments (M,) joint indices, offsets (M, 3) m in each segment's frame."""

    labels: list[str]
    segments: np.ndarray
    offsets: np.ndarray

    def scaled(self, factor: float) -> "MarkerSet":
        return MarkerSet(list(self.labels), self.segments.copy(), self.offsets * factor)


def load_markerset_toml(path: str | Path, skeleton: Skeleton) -> MarkerSet:
    """``[[markers]] label, segment, offset = [x, y, z]`` (metres, the segment's rest axes) -> MarkerSet."""
    path = Path(path)
    doc = read_toml(path, "marker set")
    labels, segs, offs = [], [], []
    for i, row in enumerate(doc.get("markers", [])):
        try:
            labels.append(str(row["label"]))
            segs.append(skeleton.index(str(row["segment"])))
            offs.append(np.array(row["offset"], dtype=float).reshape(3))
        except (KeyError, ValueError, TypeError, AnimationError) as e:
            raise AnimationError(f"marker set {path} marker {i + 1}: needs label, a segment of the skeleton "
                                 f"and offset = [x, y, z] ({e})") from None
    if not labels:
        raise AnimationError(f"marker set {path} has no [[markers]]")
    return MarkerSet(labels, np.array(segs), np.array(offs))


class _Model:
    """The skeleton as a function of x = (root (3), angles of each rotating joint in its order)."""

    def __init__(self, skeleton: Skeleton, markerset: MarkerSet):
        self.sk, self.ms = skeleton, markerset
        self.rotating = [j for j in range(skeleton.n_joints) if skeleton.orders[j]]
        self.col = {j: 3 + 3 * k for k, j in enumerate(self.rotating)}
        self.n = 3 + 3 * len(self.rotating)
        self.groups: dict[str, list[int]] = {}
        for j in self.rotating:
            self.groups.setdefault(skeleton.orders[j], []).append(j)
        # ancestor[m, j]: joint j moves marker m
        M, J = len(markerset.labels), skeleton.n_joints
        self.ancestor = np.zeros((M, J), bool)
        for m, s in enumerate(markerset.segments):
            self.ancestor[m, skeleton.chain(int(s))] = True
        lo = np.full(self.n, -np.inf)
        hi = np.full(self.n, np.inf)
        for j in self.rotating:
            lo[self.col[j]:self.col[j] + 3] = skeleton.limits[j, :, 0]
            hi[self.col[j]:self.col[j] + 3] = skeleton.limits[j, :, 1]
        self.bounds = (lo, hi)

    def pose(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """-> (joint positions (J, 3), world rotations (J, 3, 3), angle axes in the world (J, 3, 3))."""
        sk = self.sk
        J = sk.n_joints
        local = np.tile(np.eye(3), (J, 1, 1))
        local_axes = np.zeros((J, 3, 3))  # each angle's axis in the parent's frame (intrinsic turns)
        for order, joints in self.groups.items():
            cols = np.array([[self.col[j] + k for k in range(3)] for j in joints])
            ang = x[cols]
            first = Rotation.from_euler(order[0], ang[:, :1]).as_matrix()
            two = Rotation.from_euler(order[:2], ang[:, :2]).as_matrix()
            local[joints] = Rotation.from_euler(order, ang).as_matrix()
            local_axes[joints, 0] = _E[_AXIS[order[0]]]
            local_axes[joints, 1] = first[:, :, _AXIS[order[1]]]
            local_axes[joints, 2] = two[:, :, _AXIS[order[2]]]
        pos = np.empty((J, 3))
        world = np.empty((J, 3, 3))
        pos[0], world[0] = x[:3], local[0]
        for j in range(1, J):
            p = sk.parents[j]
            pos[j] = pos[p] + world[p] @ sk.offsets[j]
            world[j] = world[p] @ local[j]
        parent_world = np.concatenate([np.eye(3)[None], world[sk.parents[1:]]])
        axes = np.einsum("jab,jkb->jka", parent_world, local_axes)
        return pos, world, axes

    def sparsity(self) -> np.ndarray:
        """(M, n) bool: which parameters move each marker (the root's always, a joint's if an ancestor)."""
        out = np.zeros((len(self.ms.labels), self.n), bool)
        out[:, :3] = True
        for j in self.rotating:
            out[:, self.col[j]:self.col[j] + 3] = self.ancestor[:, j, None]
        return out

    def markers(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pos, world, axes = self.pose(x)
        seg = self.ms.segments
        return pos[seg] + np.einsum("mab,mb->ma", world[seg], self.ms.offsets), pos, axes

    def jacobian(self, mk: np.ndarray, pos: np.ndarray, axes: np.ndarray) -> np.ndarray:
        """(M, 3) model markers -> (3M, n) d markers / d x."""
        M = len(mk)
        jac = np.zeros((M, 3, self.n))
        jac[:, :, :3] = _E
        lever = mk[:, None, :] - pos[None, :, :]                                  # (M, J, 3)
        d = np.cross(axes[None, :, :, :], lever[:, :, None, :])                   # (M, J, 3 angles, 3)
        d *= self.ancestor[:, :, None, None]
        for j in self.rotating:
            jac[:, :, self.col[j]:self.col[j] + 3] = np.swapaxes(d[:, j], 1, 2)
        return jac.reshape(3 * M, self.n)


def _initial(model: _Model, obs: np.ndarray) -> np.ndarray:
    """x for the first frame: the root placed and turned onto its own markers (Kabsch), joints at rest."""
    x = np.zeros(model.n)
    on_root = (model.ms.segments == 0) & np.all(np.isfinite(obs), axis=1)
    seen = np.all(np.isfinite(obs), axis=1)
    if on_root.sum() >= 3:
        a = model.ms.offsets[on_root]
        b = obs[on_root]
        R, _ = Rotation.align_vectors(b - b.mean(0), a - a.mean(0))
        x[:3] = b.mean(0) - R.apply(a.mean(0))
        if 0 in model.col:
            x[3:6] = R.as_euler(model.sk.orders[0], degrees=False)
    elif seen.any():
        x[:3] = obs[seen].mean(0)
    return np.clip(x, model.bounds[0] + 1e-9, model.bounds[1] - 1e-9)


def _frame(model: _Model, obs: np.ndarray, x0: np.ndarray, pull: float, max_nfev: int,
           jacobian: str = "analytic") -> np.ndarray:
    seen = np.all(np.isfinite(obs), axis=1)
    rows = np.repeat(seen, 3)
    target = obs[seen].ravel()
    w = np.sqrt(pull)
    reg = np.zeros(model.n, bool)
    reg[3:] = True

    def fun(x):
        mk, _, _ = model.markers(x)
        return np.concatenate([mk[seen].ravel() - target, w * (x[reg] - x0[reg])])

    def jac(x):
        mk, pos, axes = model.markers(x)
        J = model.jacobian(mk, pos, axes)[rows]
        return np.vstack([J, w * np.eye(model.n)[reg]])

    if jacobian == "sparse-fd":  # scipy's grouped finite differences over the known sparsity
        pattern = np.vstack([np.repeat(model.sparsity(), 3, axis=0)[rows], np.eye(model.n, dtype=bool)[reg]])
        r = least_squares(fun, x0, jac="2-point", jac_sparsity=pattern, bounds=model.bounds, method="trf",
                          tr_solver="lsmr", max_nfev=max_nfev, xtol=1e-9, ftol=1e-9)
    else:
        r = least_squares(fun, x0, jac=jac, bounds=model.bounds, method="trf", max_nfev=max_nfev,
                          xtol=1e-9, ftol=1e-9)
    return r.x


def model_markers(motion: Motion, markerset: MarkerSet) -> np.ndarray:
    """-> (F, M, 3) m: where the marker set's markers sit on the motion, in the skeleton's axes."""
    pos, world = motion.forward()
    seg = markerset.segments
    return pos[:, seg] + np.einsum("fmab,mb->fma", world[:, seg], markerset.offsets)


def _observations(markers: Markers3D, markerset: MarkerSet, to_skeleton: np.ndarray | None) -> np.ndarray:
    missing = [s for s in markerset.labels if s not in markers.labels]
    if missing:
        raise AnimationError(f"the markers lack {', '.join(missing)} of the marker set; label them or drop them "
                             "from the marker set")
    xyz = markers.select(markerset.labels).xyz
    return xyz if to_skeleton is None else xyz @ np.asarray(to_skeleton).T


class SkeletonSolver:
    """The per-frame solve of one subject, each frame starting from the one before: what ``solve``
    runs over a take, and what a live loop calls once per frameset.

    to_skeleton: (3, 3) turning the markers' world into the skeleton's axes (None: the same).
    A frame with fewer than 3 markers seen keeps the previous pose (``step`` says so).
    The caller limits BLAS to one thread around its loop (``threadpool_limits``): the per-frame
    matrices are small and threaded BLAS only spins on them.
    """

    def __init__(self, skeleton: Skeleton, markerset: MarkerSet, to_skeleton: np.ndarray | None = None,
                 pull: float = 1e-6, max_nfev: int = 30, jacobian: str = "analytic"):
        if jacobian not in ("analytic", "sparse-fd"):
            raise AnimationError(f"jacobian {jacobian!r}: use 'analytic' or 'sparse-fd'")
        self.skeleton, self.markerset = skeleton, markerset
        self.to_skeleton = None if to_skeleton is None else np.asarray(to_skeleton, float)
        self.pull, self.max_nfev, self.jacobian = pull, max_nfev, jacobian
        self.model = _Model(skeleton, markerset)
        self.x: np.ndarray | None = None  # the last solution; None until a frame showed 3 markers

    def observations(self, markers: Markers3D) -> np.ndarray:
        """Markers3D (F, M') holding the marker set's labels -> (F, M, 3) m in the skeleton's axes."""
        return _observations(markers, self.markerset, self.to_skeleton)

    def step(self, obs: np.ndarray) -> tuple[np.ndarray, float]:
        """One frame's observations (M, 3) m in the skeleton's axes (NaN unseen) -> (the pose x (n,),
        marker RMS m; NaN when fewer than 3 markers were seen and the previous pose is kept)."""
        seen = np.all(np.isfinite(obs), axis=1)
        if seen.sum() < 3:
            return (np.zeros(self.model.n) if self.x is None else self.x), float("nan")
        x = self.x
        if x is None:  # the first frame starts cold: more iterations
            x = _frame(self.model, obs, _initial(self.model, obs), self.pull, 10 * self.max_nfev, self.jacobian)
        self.x = x = _frame(self.model, obs, x, self.pull, self.max_nfev, self.jacobian)
        mk, _, _ = self.model.markers(x)
        return x, float(np.sqrt(np.mean(np.sum((mk[seen] - obs[seen]) ** 2, axis=1))))

    def pose(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A pose x -> (joint positions (J, 3) m, world rotations (J, 3, 3)), in the skeleton's axes."""
        pos, world, _ = self.model.pose(x)
        return pos, world

    def motion(self, xs: np.ndarray, frame_time: float) -> Motion:
        """Poses (F, n) -> Motion."""
        return _to_motion(self.model, np.asarray(xs, float).reshape(-1, self.model.n), frame_time)


def solve(skeleton: Skeleton, markerset: MarkerSet, markers: Markers3D, to_skeleton: np.ndarray | None = None,
          pull: float = 1e-6, max_nfev: int = 30, jacobian: str = "analytic") -> tuple[Motion, np.ndarray]:
    """Markers3D (F, M) -> (Motion at the markers' rate, per-frame marker RMS residual (F,) m).

    pull: weight (m² per rad²) of the pull towards the previous frame's angles.
    jacobian: "analytic", or "sparse-fd" (scipy's finite differences over the Jacobian's sparsity,
    the benchmark's peer).
    A frame with fewer than 3 markers seen keeps the previous frame's pose.
    """
    solver = SkeletonSolver(skeleton, markerset, to_skeleton, pull, max_nfev, jacobian)
    obs = solver.observations(markers)
    F = markers.n_frames
    xs = np.empty((F, solver.model.n))
    rms = np.full(F, np.nan)
    # The per-frame matrices are small: threaded BLAS only spins on them (several times slower on
    # a busy machine), so the solve runs it on one thread.
    with threadpool_limits(limits=1, user_api="blas"):
        for f in range(F):
            xs[f], rms[f] = solver.step(obs[f])
    return solver.motion(xs, 1.0 / markers.rate_hz), rms


def _to_motion(model: _Model, xs: np.ndarray, frame_time: float) -> Motion:
    sk = model.sk
    F = len(xs)
    rot = np.tile(np.eye(3), (F, sk.n_joints, 1, 1))
    for j in model.rotating:
        rot[:, j] = Rotation.from_euler(sk.orders[j], xs[:, model.col[j]:model.col[j] + 3]).as_matrix()
    return Motion(sk, xs[:, :3], rot, frame_time)


def scale_to_static(skeleton: Skeleton, markerset: MarkerSet, static: Markers3D,
                    to_skeleton: np.ndarray | None = None) -> tuple[Skeleton, MarkerSet, float]:
    """A static trial (any pose; its frames are averaged) -> (skeleton and marker set scaled to the
    performer, the factor).

    One factor s for every bone and marker offset, fitted jointly with the pose: the scaled
    model's markers are root + s · (the template's markers − root).
    """
    obs = np.nanmean(_observations(static, markerset, to_skeleton), axis=0)  # (M, 3)
    seen = np.all(np.isfinite(obs), axis=1)
    if seen.sum() < 4:
        raise AnimationError(f"static trial: only {int(seen.sum())} markers seen; scaling needs at least 4")
    model = _Model(skeleton, markerset)
    rows = np.repeat(seen, 3)
    target = obs[seen].ravel()

    def fun(p):
        x, s = p[:-1], p[-1]
        mk, _, _ = model.markers(x)
        return (x[:3] + s * (mk - x[:3]))[seen].ravel() - target

    def jac(p):
        x, s = p[:-1], p[-1]
        mk, pos, axes = model.markers(x)
        J = model.jacobian(mk, pos, axes)
        J[:, 3:] *= s
        return np.hstack([J, (mk - x[:3]).reshape(-1, 1)])[rows]

    x0 = _initial(model, obs)
    lo, hi = model.bounds
    with threadpool_limits(limits=1, user_api="blas"):
        r = least_squares(fun, np.append(x0, 1.0), jac=jac, bounds=(np.append(lo, 0.2), np.append(hi, 5.0)),
                          method="trf", max_nfev=500, xtol=1e-10, ftol=1e-10)
    s = float(r.x[-1])
    if not (0.3 < s < 3):
        raise AnimationError(f"static trial: fitted size factor {s:.3f} is implausible; check the marker labels "
                             "and units")
    log.info("static trial: performer is %.4f times the template (marker RMS %.2f mm)", s,
             1e3 * np.sqrt(np.mean(r.fun ** 2) * 3))
    return skeleton.scaled(s), markerset.scaled(s), s
