"""Marker files by extension (.c3d .trc .csv, and .bvh read as its joints' paths) and conversion.

``read_markers`` and ``write_markers`` pick the format from the file name. A BVH holds a
skeleton's motion, not markers: read as markers it gives every joint's (and End Site's) world
path by forward kinematics, in metres, turned from BVH's Y up to the rig's Z up
((x, y, z)_bvh -> (x, -z, y)_world), named as its joints (End Sites ``<joint>_end``). Writing a
BVH needs a skeleton solve from markers against a skeleton and a marker set
(``host_sdk.animation.from_markers``, which ``mocap-rig convert`` runs), not done here.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import MocapRigError
from ..markers import Markers3D
from .bvh import BVH_TO_WORLD, Bvh, read_bvh
from .c3d import read_c3d, write_c3d
from .csv import read_csv, write_csv
from .trc import read_trc, write_trc
from .units import bvh_units

__all__ = ["MarkerFileError", "READ_EXTENSIONS", "WRITE_EXTENSIONS", "Converted", "bvh_markers",
           "convert", "read_markers", "write_markers"]

log = logging.getLogger(__name__)

READ_EXTENSIONS = (".c3d", ".trc", ".csv", ".bvh")
WRITE_EXTENSIONS = (".c3d", ".trc", ".csv")


class MarkerFileError(MocapRigError, ValueError):
    """A marker file request that cannot be met (extension, overwriting); the message says what to do."""


@dataclass
class Converted:
    """What ``convert`` did: the markers it wrote and the notes worth telling the user."""

    markers: Markers3D
    notes: list[str]


def bvh_markers(bvh: Bvh, metres_per_unit: float) -> Markers3D:
    """A BVH motion -> Markers3D of its joints and End Sites: (F, J + E, 3) metres, Z up."""
    pos, rot = bvh.forward_kinematics()
    ends = bvh.end_site_positions(pos, rot)
    labels = bvh.names + [f"{name}_end" for name in ends]
    paths = np.concatenate([pos, np.stack(list(ends.values()), axis=1)], axis=1) if ends else pos
    xyz = paths @ BVH_TO_WORLD.T * metres_per_unit
    return Markers3D(labels, xyz, 1.0 / bvh.frame_time, 0, meta={"units_m": metres_per_unit})


def read_markers(path: str | Path, units: str | None = None) -> tuple[Markers3D, list[str]]:
    """Any readable marker file -> (Markers3D in metres, notes such as an inferred BVH unit).

    units: the file's length unit when it does not say (BVH, a CSV without its comment line)
    or says wrongly; m, cm, mm, in, cmu or metres per unit.
    """
    path = Path(path)
    ext = path.suffix.lower()
    notes: list[str] = []
    if ext == ".c3d":
        if units is not None:
            notes.append("--units ignored: a C3D says its unit in POINT:UNITS")
        return read_c3d(path), notes
    if ext == ".trc":
        return read_trc(path, units), notes
    if ext == ".csv":
        return read_csv(path, units), notes
    if ext == ".bvh":
        bvh = read_bvh(path)
        scale, inferred = bvh_units(bvh, units)
        return bvh_markers(bvh, scale), [f"{path}: {inferred}"] if inferred else []
    raise _unknown(path, "readable", READ_EXTENSIONS)


def write_markers(path: str | Path, markers: Markers3D) -> None:
    """Markers3D -> the format of path's extension (C3D and TRC in mm, CSV in metres)."""
    path = Path(path)
    writer = _writer(path)
    writer(path, markers)


def _writer(path: Path):
    ext = path.suffix.lower()
    if ext in _WRITERS:
        return _WRITERS[ext]
    if ext == ".bvh":
        raise MarkerFileError(f"{path}: writing BVH needs a skeleton solve from the markers against a skeleton and "
                              "a marker set (host_sdk.animation.from_markers, or mocap-rig convert IN OUT.bvh "
                              f"--markerset SET); write {', '.join(WRITE_EXTENSIONS)} here")
    raise _unknown(path, "writable", WRITE_EXTENSIONS)


_WRITERS = {".c3d": write_c3d, ".trc": write_trc, ".csv": write_csv}


def _unknown(path: Path, verb: str, extensions: tuple[str, ...]) -> MarkerFileError:
    return MarkerFileError(f"{path}: unknown marker file type {path.suffix or '(no extension)'!r}; "
                           f"{verb}: {', '.join(extensions)}")


def convert(src: str | Path, dst: str | Path, units: str | None = None, force: bool = False) -> Converted:
    """Reads src and writes dst by their extensions; never writes over src, nor over an existing
    dst unless force. Everything is checked before src is read, so a refusal costs nothing."""
    src, dst = Path(src), Path(dst)
    _writer(dst)
    if src.suffix.lower() not in READ_EXTENSIONS:
        raise _unknown(src, "readable", READ_EXTENSIONS)
    if not src.is_file():
        raise MarkerFileError(f"{src}: no such file")
    if _same_file(src, dst):
        raise MarkerFileError(f"{dst} is the input file; give the output another name")
    if dst.exists() and not force:
        raise MarkerFileError(f"{dst} exists; pass --force to replace it")
    if dst.is_dir():
        raise MarkerFileError(f"{dst} is a folder; give a file name")
    if not dst.parent.is_dir():
        raise MarkerFileError(f"{dst}: folder {dst.parent} does not exist; create it first")
    markers, notes = read_markers(src, units)
    write_markers(dst, markers)
    log.info("converted %s -> %s", src, dst)
    return Converted(markers, notes)


def _same_file(a: Path, b: Path) -> bool:
    if b.exists():
        try:
            return os.path.samefile(a, b)
        except OSError:
            return False
    return a.resolve() == b.resolve()
