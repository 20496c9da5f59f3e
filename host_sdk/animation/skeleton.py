"""``Skeleton``: a joint hierarchy with rest offsets in metres, from a BVH or a TOML definition.

Joints come parents first. Each joint's rest offset is its position relative to its parent in
the parent's frame (the root's is its rest position), in metres, in the skeleton's own axes
(``up`` names the vertical one: BVH files are Y up). A joint's rotation is given by Euler
angles in its channel order, intrinsic, as BVH has them (``ZYX`` is R = Rz @ Ry @ Rx), and
may carry limits per angle for the solver.

A TOML definition (lengths in its ``units``; angles in degrees)::

    version = 1
    units = "m"                 # as host_sdk.io.units.parse_units takes: m, cm, mm, in, cmu or a number
    up = "y"
    [[joints]]
    name = "pelvis"             # the first joint is the root; it has 6 channels by default
    offset = [0.0, 0.95, 0.0]
    [[joints]]
    name = "thigh_l"
    parent = "pelvis"
    offset = [0.09, -0.08, 0.0]
    order = "ZYX"               # default ZYX
    limits = { X = [-120, 30] } # degrees per axis; unlisted axes are free
    end_site = [0.0, -0.4, 0.0] # optional
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from host_sdk.io.bvh import Bvh, BvhJoint
from host_sdk.io.inputs import check_input
from host_sdk.io.units import UnitsError, parse_units

from .errors import AnimationError

__all__ = ["Skeleton", "load_skeleton_toml"]

_AXES = "XYZ"
_ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition")


@dataclass
class Skeleton:
    """names (J,), parents (J,) int (-1 root), offsets (J, 3) m, orders: Euler order per joint
    ('' for a joint without rotation channels), end_sites (J, 3) m (NaN where none),
    limits (J, 3, 2) radians per Euler angle in the joint's order (±inf where free), up axis."""

    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    orders: list[str]
    end_sites: np.ndarray
    limits: np.ndarray = None  # type: ignore[assignment]
    up: int = 1
    children: list[list[int]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        J = len(self.names)
        self.parents = np.asarray(self.parents, dtype=int)
        self.offsets = np.asarray(self.offsets, dtype=float).reshape(J, 3)
        self.end_sites = np.asarray(self.end_sites, dtype=float).reshape(J, 3)
        if self.limits is None:
            self.limits = np.tile(np.array([-np.inf, np.inf]), (J, 3, 1))
        self.limits = np.asarray(self.limits, dtype=float).reshape(J, 3, 2)
        if len(set(self.names)) != J:
            raise AnimationError("skeleton joint names must be unique")
        if J == 0 or self.parents[0] != -1 or np.any(self.parents[1:] < 0) or \
                np.any(self.parents[1:] >= np.arange(1, J)):
            raise AnimationError("skeleton joints must come parents first, with one root at index 0")
        for name, order in zip(self.names, self.orders):
            if len(order) not in (0, 3) or set(order) - set(_AXES) or len(set(order)) != len(order):
                raise AnimationError(f"joint {name!r}: rotation order {order!r} must be three of X, Y, Z, "
                                     "each once (or none)")
        self.children = [[] for _ in range(J)]
        for j in range(1, J):
            self.children[self.parents[j]].append(j)

    @property
    def n_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise AnimationError(f"the skeleton has no joint {name!r}; it has {', '.join(self.names)}") from None

    def chain(self, j: int) -> list[int]:
        """Joint j and its ancestors, root last."""
        out = []
        while j >= 0:
            out.append(j)
            j = int(self.parents[j])
        return out

    def rest_positions(self) -> np.ndarray:
        """(J, 3) m: every joint with all rotations zero, the root at its offset."""
        rest = np.zeros((self.n_joints, 3))
        for j in range(self.n_joints):
            p = self.parents[j]
            rest[j] = self.offsets[j] + (rest[p] if p >= 0 else 0.0)
        return rest

    def height(self) -> float:
        """m: extent of the rest pose (joints and end sites) along the up axis."""
        rest = self.rest_positions()
        ends = rest + np.nan_to_num(self.end_sites)
        h = np.concatenate([rest[:, self.up], ends[:, self.up]])
        return float(h.max() - h.min())

    def scaled(self, factor: float) -> "Skeleton":
        """The same hierarchy with every length times factor."""
        return replace(self, offsets=self.offsets * factor, end_sites=self.end_sites * factor)

    @classmethod
    def from_bvh(cls, bvh: Bvh, unit_m: float) -> "Skeleton":
        """A BVH's hierarchy, lengths in metres (unit_m: metres per file unit), its own axes (Y up)."""
        names, parents, offsets, orders, ends = [], [], [], [], []
        for j in bvh.joints:
            names.append(j.name)
            parents.append(j.parent)
            offsets.append(j.offset * unit_m)
            orders.append("".join(c[0] for c in j.channels if c.endswith("rotation")))
            ends.append(np.full(3, np.nan) if j.end_site is None else j.end_site * unit_m)
        return cls(names, np.array(parents), np.array(offsets), orders, np.array(ends), up=1)

    def bvh_joints(self, unit_m: float) -> list[BvhJoint]:
        """The hierarchy as BVH joints in file units: the root with position channels, all with rotations."""
        out = []
        for j, name in enumerate(self.names):
            rot = tuple(f"{a}rotation" for a in self.orders[j])
            ch = (_ROOT_CHANNELS + rot) if j == 0 else rot
            end = None if np.isnan(self.end_sites[j]).any() else self.end_sites[j] / unit_m
            out.append(BvhJoint(name, int(self.parents[j]), self.offsets[j] / unit_m, ch, end))
        return out


def read_toml(path: Path, what: str) -> dict:
    """A TOML file -> dict; AnimationError naming the file (as `what`) when unreadable or not TOML."""
    check_input(path, what, AnimationError)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise AnimationError(f"cannot read {what} {path}: {e.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise AnimationError(f"{what} {path} is not valid TOML: {e}") from None


def load_skeleton_toml(path: str | Path) -> Skeleton:
    """A skeleton definition file (see the module docstring) -> Skeleton in metres."""
    path = Path(path)
    doc = read_toml(path, "skeleton file")
    if doc.get("version") != 1:
        raise AnimationError(f"skeleton file {path}: version {doc.get('version')!r} is not 1; "
                             "this reader knows version 1")
    try:
        scale = parse_units(str(doc.get("units", "m")))
    except UnitsError as e:
        raise AnimationError(f"skeleton file {path}: {e}") from None
    up = str(doc.get("up", "y")).upper()
    if up not in _AXES:
        raise AnimationError(f"skeleton file {path}: up = {up!r} must be x, y or z")
    rows = doc.get("joints")
    if not isinstance(rows, list) or not rows:
        raise AnimationError(f"skeleton file {path} has no [[joints]]")
    names: list[str] = []
    parents, offsets, orders, ends, limits = [], [], [], [], []
    for i, row in enumerate(rows):
        where = f"skeleton file {path} joint {i + 1}"
        try:
            name = str(row["name"])
            offset = np.array(row["offset"], dtype=float).reshape(3) * scale
        except (KeyError, ValueError, TypeError):
            raise AnimationError(f"{where}: needs name and offset = [x, y, z]") from None
        parent = row.get("parent")
        if (parent is None) != (i == 0):
            raise AnimationError(f"{where} ({name}): only the first joint, the root, has no parent")
        if parent is not None and parent not in names:
            raise AnimationError(f"{where} ({name}): parent {parent!r} must be a joint listed before it")
        order = str(row.get("order", "ZYX")).upper()
        lim = np.tile(np.array([-np.inf, np.inf]), (3, 1))
        for axis, (lo, hi) in dict(row.get("limits", {})).items():
            if axis.upper() not in order or not lo < hi:
                raise AnimationError(f"{where} ({name}): limit on {axis!r} needs an axis of order {order} "
                                     "and [low, high] degrees with low < high")
            lim[order.index(axis.upper())] = np.radians([lo, hi])
        end = row.get("end_site")
        names.append(name)
        parents.append(-1 if parent is None else names.index(parent))
        offsets.append(offset)
        orders.append(order)
        ends.append(np.full(3, np.nan) if end is None else np.array(end, dtype=float).reshape(3) * scale)
        limits.append(lim)
    return Skeleton(names, np.array(parents), np.array(offsets), orders, np.array(ends), np.array(limits),
                    up=_AXES.index(up))
