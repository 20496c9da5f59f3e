"""Marker-set definitions: the markers' names, the segment each rides on, rigid clusters (TOML).

    ms = load_markerset("plug-in-gait-39")        # a built-in set, or a path to a .toml file
    ms.labels, ms.segment_of (M,), ms.position (M, 3) m, ms.clusters [(name, (K,) marker indices)]

The file (see ``markersets/plug_in_gait_39.toml``): ``version = 1``, ``name``, then
``[[segments]]`` (name, parent ("" for the root), joint [x, y, z] m), ``[[markers]]`` (name,
segment, position [x, y, z] m) and ``[[clusters]]`` (name, markers: names). Positions are a
reference pose relative to the root segment's joint, Z up, the subject facing -Y.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from host_sdk.io.inputs import check_input

from .errors import ReconError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["MarkerSet", "load_markerset", "BUILT_IN", "MARKERSET_VERSION"]

MARKERSET_VERSION = 1
BUILT_IN = {"plug-in-gait-39": "plug_in_gait_39.toml"}


@dataclass(frozen=True)
class MarkerSet:
    """name; labels (M,); segment_of (M,) index into segments; position (M, 3) m (reference pose);
    segments (S,) names in tree order (a parent before its children); parent (S,) index, -1 for
    the root; joint (S, 3) m; clusters: (name, (K,) marker indices) rigid groups of >= 3."""

    name: str
    labels: tuple[str, ...]
    segment_of: np.ndarray
    position: np.ndarray
    segments: tuple[str, ...]
    parent: np.ndarray
    joint: np.ndarray
    clusters: tuple[tuple[str, np.ndarray], ...]

    @property
    def n_markers(self) -> int:
        return len(self.labels)

    def mates(self, m: int) -> np.ndarray:
        """Indices of the other markers on marker m's segment."""
        same = np.flatnonzero(self.segment_of == self.segment_of[m])
        return same[same != m]

    def cluster_of(self, m: int) -> np.ndarray | None:
        """The other markers of the first rigid cluster holding marker m, or None."""
        for _, idx in self.clusters:
            if m in idx:
                return idx[idx != m]
        return None


def _fail(source: str, what: str) -> ReconError:
    return ReconError(f"marker set {source}: {what}")


def _vec(source: str, entry: dict, key: str, where: str) -> np.ndarray:
    v = entry.get(key)
    try:
        a = np.asarray(v, float)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise _fail(source, f"{where}: {key} must be [x, y, z] in metres, got {v!r}")
    return a


def markerset_from_dict(doc: dict, source: str = "<marker set>") -> MarkerSet:
    """A parsed TOML document -> MarkerSet; ReconError naming what is wrong."""
    version = doc.get("version")
    if version != MARKERSET_VERSION:
        raise _fail(source, f"version {version!r} is not one this mocap-rig reads ({MARKERSET_VERSION}); "
                            "add 'version = 1' or convert the file")
    segs, marks, clus = doc.get("segments", []), doc.get("markers", []), doc.get("clusters", [])
    if not segs or not marks:
        raise _fail(source, "needs [[segments]] and [[markers]] tables; see host_sdk/recon/markersets/")
    names = []
    parent, joint = [], []
    for k, s in enumerate(segs):
        n = s.get("name")
        if not isinstance(n, str) or not n or n in names:
            raise _fail(source, f"segment {k + 1}: a unique non-empty name is needed, got {n!r}")
        p = s.get("parent", "")
        if p and p not in names:
            raise _fail(source, f"segment {n}: parent {p!r} must be a segment listed before it")
        names.append(n)
        parent.append(names.index(p) if p else -1)
        joint.append(_vec(source, s, "joint", f"segment {n}"))
    if sum(p < 0 for p in parent) != 1:
        raise _fail(source, f"exactly one segment must have no parent (the root); found {sum(p < 0 for p in parent)}")
    labels, seg_of, pos = [], [], []
    for k, m in enumerate(marks):
        n = m.get("name")
        if not isinstance(n, str) or not n or n in labels:
            raise _fail(source, f"marker {k + 1}: a unique non-empty name is needed, got {n!r}")
        if m.get("segment") not in names:
            raise _fail(source, f"marker {n}: segment {m.get('segment')!r} is not one of {', '.join(names)}")
        labels.append(n)
        seg_of.append(names.index(m["segment"]))
        pos.append(_vec(source, m, "position", f"marker {n}"))
    clusters = []
    for k, c in enumerate(clus):
        members = c.get("markers", [])
        unknown = [x for x in members if x not in labels]
        if unknown or len(members) < 3:
            raise _fail(source, f"cluster {c.get('name', k + 1)!r}: needs at least 3 of the set's markers"
                                + (f"; unknown: {', '.join(map(str, unknown))}" if unknown else ""))
        clusters.append((str(c.get("name", f"cluster{k + 1}")), np.array([labels.index(x) for x in members])))
    return MarkerSet(str(doc.get("name", Path(source).stem)), tuple(labels), np.array(seg_of), np.array(pos),
                     tuple(names), np.array(parent), np.array(joint), tuple(clusters))


def load_markerset(source: str | Path = "plug-in-gait-39") -> MarkerSet:
    """A built-in marker set by name (BUILT_IN) or a TOML file by path -> MarkerSet."""
    if str(source) in BUILT_IN:
        text = resources.files("host_sdk.recon").joinpath("markersets", BUILT_IN[str(source)]).read_text()
        where = str(source)
    else:
        p = Path(source)
        check_input(p, "marker set", ReconError)
        try:
            text = p.read_text()
        except FileNotFoundError:
            raise ReconError(f"marker set {p}: no such file; give a .toml marker set or one of the built-in "
                             f"sets ({', '.join(BUILT_IN)})") from None
        except OSError as exc:
            raise ReconError(f"marker set {p}: cannot read it ({exc.strerror})") from None
        where = str(p)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ReconError(f"marker set {where}: not valid TOML ({exc}); fix the file") from None
    return markerset_from_dict(doc, where)
