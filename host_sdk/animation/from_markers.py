"""Labelled markers to a BVH-ready ``Motion``: the skeleton and marker set named, then the solve.

What ``mocap-rig convert MARKERS OUT.bvh`` runs. The subject comes either from a recon marker set
alone (``host_sdk.recon.markerset``: built-in ``plug-in-gait-39`` or a TOML with segments,
joints and marker positions; ``subject`` turns it into a skeleton and a solve marker set), or
from a skeleton (a BVH's rest pose, or a TOML definition, ``skeleton``) with a solve marker set
bound to it (``solve.load_markerset_toml``: label, segment, offset). Markers arrive in the rig's
world (Z up, metres); a Y-up skeleton gets them turned.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from host_sdk.io.bvh import WORLD_TO_BVH, read_bvh
from host_sdk.io.units import bvh_units, parse_units
from host_sdk.markers import Markers3D

from .errors import AnimationError
from .motion import Motion
from .skeleton import Skeleton, load_skeleton_toml
from .solve import MarkerSet, load_markerset_toml, solve

__all__ = ["Subject", "load_subject", "solve_markers", "world_to_skeleton", "DEFAULT_BVH_UNIT"]

log = logging.getLogger(__name__)

DEFAULT_BVH_UNIT = "cm"  # what most BVH readers expect when the subject brings no unit of its own


@dataclass
class Subject:
    """A skeleton, the solve marker set bound to it, and the unit its BVH is written in (metres per unit)."""

    skeleton: Skeleton
    markerset: MarkerSet
    unit_m: float
    notes: list[str] = field(default_factory=list)


def load_subject(markerset: str | Path, skeleton: str | Path | None = None, units: str | None = None) -> Subject:
    """markerset: a recon marker set (name or TOML) when skeleton is None, else a solve marker set
    TOML bound to skeleton (.bvh: its rest pose; .toml: a skeleton definition).
    units: the BVH's length unit (a .bvh skeleton's, and the one written); a .bvh skeleton's is
    otherwise inferred (and said in notes), else centimetres."""
    notes: list[str] = []
    said = [] if units else [f"the BVH is written in {DEFAULT_BVH_UNIT}; pass --units for another unit"]
    if skeleton is None:
        from host_sdk.recon.markerset import load_markerset

        from .subject import subject_from_markerset

        sk, ms = subject_from_markerset(load_markerset(markerset))
        return Subject(sk, ms, parse_units(units or DEFAULT_BVH_UNIT), said)
    path = Path(skeleton)
    ext = path.suffix.lower()
    if ext == ".bvh":
        bvh = read_bvh(path)
        unit_m, inferred = bvh_units(bvh, units)
        notes += [f"{path}: {inferred}"] if inferred else []
        sk = Skeleton.from_bvh(bvh, unit_m)
    elif ext == ".toml":
        sk = load_skeleton_toml(path)
        unit_m = parse_units(units or DEFAULT_BVH_UNIT)
        notes = said
    else:
        raise AnimationError(f"skeleton {path}: give a .bvh (its rest pose) or a .toml skeleton definition")
    if Path(markerset).suffix.lower() != ".toml":
        raise AnimationError(f"marker set {markerset}: with --skeleton, give a .toml binding markers to its "
                             "segments ([[markers]] label, segment, offset); a built-in set brings its own subject")
    return Subject(sk, load_markerset_toml(markerset, sk), unit_m, notes)


def world_to_skeleton(skeleton: Skeleton) -> np.ndarray | None:
    """The turn (3, 3) from the rig's world (Z up) into the skeleton's axes: a Y-up skeleton's, or
    None for a Z-up one; AnimationError for another up axis."""
    up = skeleton.up
    if up not in (1, 2):
        raise AnimationError(f"skeleton up axis {'XYZ'[up]}: the solve takes a Y-up or Z-up skeleton")
    return WORLD_TO_BVH if up == 1 else None


def solve_markers(markers: Markers3D, subject: Subject) -> tuple[Motion, np.ndarray]:
    """Markers3D (F, M) in the rig's world -> (Motion of the subject's skeleton, marker RMS (F,) m)."""
    motion, rms = solve(subject.skeleton, subject.markerset, markers, world_to_skeleton(subject.skeleton))
    if not np.isfinite(rms).any():
        raise AnimationError(f"none of the {markers.n_frames} frames shows 3 or more of the marker set's markers: "
                             "nothing to solve; give markers labelled as the marker set names them")
    log.info("solved %d frames: marker RMS median %.2f mm, worst %.2f mm", motion.n_frames,
             1e3 * np.nanmedian(rms), 1e3 * np.nanmax(rms))
    return motion, rms
