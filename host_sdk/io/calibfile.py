"""Calibration files: versioned, human-readable TOML (written with tomli_w, read with tomllib).

Layout (version 1)::

    version = 1
    kind = "mocap-rig calibration"
    date = 2026-12-15T11:32:14Z
    method = "intrinsics/chessboard"

    [[camera]]
    name = "cam0"
    size = [640, 480]             # width, height (px)
    K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    dist = [k1, k2, p1, p2, k3]   # OpenCV's model
    R = [[...], [...], [...]]     # world -> camera rotation
    rvec = [rx, ry, rz]           # the same rotation as a Rodrigues vector (rad), for humans
    t = [tx, ty, tz]              # metres
    [camera.residuals]
    rms_px = ...  max_px = ...  samples = ...  views = ...  coverage = ...

    [wand]                        # only after a wand calibration
    length_mean_m = ...  length_sd_m = ...  samples = ...  nominal_m = ...

Floats are written with Python's repr, so a save/load round trip is bit-exact. R is what the
rig uses; a user who edits the rotation by hand may edit `rvec` and delete `R`.
"""

from __future__ import annotations

import logging
import math
import tomllib
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from host_sdk.geometry.calibration import (CALIBRATION_VERSION, Calibration, CameraResiduals, QualityGates,
                                           WandStats)
from host_sdk.geometry.camera import CameraModel
from host_sdk.geometry.errors import CalibrationError
from host_sdk.io.atomic import atomic_write_text
from host_sdk.io.fields import Fields
from host_sdk.io.inputs import check_nesting, read_input

__all__ = ["CalibrationFileError", "KIND", "calibration_to_dict", "calibration_from_dict", "dumps_calibration", "save_calibration",
           "load_calibration"]

log = logging.getLogger(__name__)

KIND = "mocap-rig calibration"
_ROT_TOL = 1e-6  # R must be orthonormal to this; R and rvec must agree to this (rad)


class CalibrationFileError(CalibrationError):
    """A calibration file that cannot be read: the message names the file and the key."""


def _rodrigues(R: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.asarray(R, float))[0].ravel()


def _rotation_from_rvec(rvec: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))[0]


def _floats(a: np.ndarray) -> list:
    """numpy array -> nested lists of Python floats (tomli_w writes them with repr)."""
    return np.asarray(a, float).tolist()


def calibration_to_dict(cal: Calibration) -> dict[str, Any]:
    """Calibration -> the TOML document as plain Python values."""
    doc: dict[str, Any] = {"version": int(cal.version), "kind": KIND,
                           "date": cal.date.astimezone(timezone.utc), "method": cal.method}
    cams = []
    for name, cam in cal.cameras.items():
        entry: dict[str, Any] = {"name": name, "size": [int(cam.size[0]), int(cam.size[1])],
                                 "K": _floats(cam.K), "dist": _floats(cam.dist), "R": _floats(cam.R),
                                 "rvec": _floats(_rodrigues(cam.R)), "t": _floats(cam.t)}
        r = cal.residuals.get(name)
        if r is not None:
            entry["residuals"] = {"rms_px": float(r.rms_px), "max_px": float(r.max_px), "samples": int(r.samples),
                                  "views": int(r.views), "coverage": float(r.coverage)}
        cams.append(entry)
    doc["camera"] = cams
    if cal.wand is not None:
        w = cal.wand
        doc["wand"] = {"length_mean_m": float(w.length_mean_m), "length_sd_m": float(w.length_sd_m),
                       "samples": int(w.samples), "nominal_m": float(w.nominal_m)}
    return doc


def _rotation(rd: Fields, entry: dict, where: str) -> np.ndarray:
    has_R, has_rvec = "R" in entry, "rvec" in entry
    if not (has_R or has_rvec):
        raise rd.fail(f"{where}R", "missing (give R as 3x3, or rvec as a Rodrigues vector)")
    rvec = rd.array(entry, "rvec", where, (3,)) if has_rvec else None
    if not has_R:
        return _rotation_from_rvec(rvec)
    R = rd.array(entry, "R", where, (3, 3))
    err = float(np.abs(R @ R.T - np.eye(3)).max())
    if err > _ROT_TOL or np.linalg.det(R) < 0:
        raise rd.fail(f"{where}R", f"is not a rotation (|R R^T - I| = {err:.2g}, det {np.linalg.det(R):.6f}); "
                                   "fix it or delete R and give rvec")
    if rvec is not None:
        gap = float(np.abs(_rotation_from_rvec(rvec) - R).max())
        if gap > _ROT_TOL:
            raise rd.fail(f"{where}rvec", f"disagrees with R by {gap:.2g}; after editing one, delete the other")
    return R


def calibration_from_dict(doc: dict[str, Any], source: str = "<calibration>") -> Calibration:
    """The parsed TOML document -> Calibration. Errors are CalibrationFileError naming source and key."""
    rd = Fields(source, CalibrationFileError)
    need = "every calibration file has it (see host_sdk/io/calibfile.py)"
    version = rd.integer(doc, "version", "", hint=need)
    if version > CALIBRATION_VERSION:
        raise rd.fail("version", f"is {version}, newer than this mocap-rig reads ({CALIBRATION_VERSION}); "
                                 "upgrade mocap-rig")
    if version < 1:
        raise rd.fail("version", f"is {version}; calibration file versions start at 1")
    kind = rd.get(doc, "kind", "", KIND)
    if kind != KIND:
        raise rd.fail("kind", f"is {kind!r}, not {KIND!r}; is this a calibration file?")
    date = rd.get(doc, "date", "", hint=need)
    if not isinstance(date, datetime) or date.tzinfo is None:
        raise rd.fail("date", f"expected an ISO 8601 date-time in UTC such as 2026-01-31T12:00:00Z, got {date!r}")
    method = rd.string(doc, "method", "", "")
    entries = rd.tables(doc, "camera", "", hint=need)
    cameras: dict[str, CameraModel] = {}
    residuals: dict[str, CameraResiduals] = {}
    for i, entry in enumerate(entries):
        name = rd.string(entry, "name", f"camera[{i}].", hint=need, empty=False)
        where = f"camera[{i}] ({name})."
        if name in cameras:
            raise rd.fail(f"{where}name", "appears twice; camera names must be unique")
        size = rd.size(entry, "size", where)
        K = rd.array(entry, "K", where, (3, 3))
        if not (K[0, 0] > 0 and K[1, 1] > 0) or K[2, 2] != 1 or K[1, 0] or K[2, 0] or K[2, 1]:
            raise rd.fail(f"{where}K", "expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with positive fx, fy")
        dist = rd.array(entry, "dist", where, (5,))
        cameras[name] = CameraModel(name, size, K, dist, _rotation(rd, entry, where),
                                    rd.array(entry, "t", where, (3,)))
        if "residuals" in entry:
            rw = where + "residuals."
            res = rd.table(entry, "residuals", where)
            residuals[name] = CameraResiduals(rms_px=rd.number(res, "rms_px", rw),
                                              max_px=rd.number(res, "max_px", rw, math.nan),
                                              samples=rd.integer(res, "samples", rw, 0),
                                              views=rd.integer(res, "views", rw, 0),
                                              coverage=rd.number(res, "coverage", rw, math.nan))
    wand = None
    if "wand" in doc:
        wt = rd.table(doc, "wand", "")
        wand = WandStats(length_mean_m=rd.number(wt, "length_mean_m", "wand."),
                         length_sd_m=rd.number(wt, "length_sd_m", "wand."),
                         samples=rd.integer(wt, "samples", "wand."),
                         nominal_m=rd.number(wt, "nominal_m", "wand.", math.nan))
    return Calibration(cameras=cameras, residuals=residuals, wand=wand, date=date, method=method, version=version)


_COMMENTS = {"size": "width, height (px)", "dist": "k1 k2 p1 p2 k3 (OpenCV)", "R": "world -> camera",
             "rvec": "the same rotation as a Rodrigues vector (rad), for humans", "t": "metres"}


def _value(v: Any) -> str:
    """One TOML value; numeric arrays on one line (a matrix one row a line), floats by repr."""
    if isinstance(v, datetime):
        return v.astimezone(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    if isinstance(v, list) and v and all(isinstance(row, list) for row in v):
        return "[\n" + "".join(f"    {_value(row)},\n" for row in v) + "]"
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    # tomli_w's own quoting for strings; str() of a float is its repr (shortest exact form)
    return tomli_w.dumps({"v": v}).partition("=")[2].strip()


def _table(table: dict[str, Any]) -> list[str]:
    lines = []
    for key, v in table.items():
        if isinstance(v, dict) or (isinstance(v, list) and v and isinstance(v[0], dict)):
            continue  # sub-tables are written after the scalars
        note = _COMMENTS.get(key)
        lines.append(f"{key} = {_value(v)}" + (f"  # {note}" if note else ""))
    return lines


def dumps_calibration(cal: Calibration) -> str:
    """Calibration -> TOML text (what save_calibration writes)."""
    doc = calibration_to_dict(cal)
    lines = _table(doc)
    for cam in doc["camera"]:
        lines += ["", "[[camera]]"] + _table(cam)
        if "residuals" in cam:
            lines += ["[camera.residuals]"] + _table(cam["residuals"])
    if "wand" in doc:
        lines += ["", "[wand]"] + _table(doc["wand"])
    return "\n".join(lines) + "\n"


def save_calibration(cal: Calibration, path: str | Path) -> Path:
    """Write cal to path as TOML (parent folders must exist). Returns the path.

    The write is atomic (host_sdk.io.atomic): a crash or a full disk leaves the old file whole,
    so `calibrate ground` may write over its own input. Cannot write: CalibrationFileError.
    """
    path = Path(path)
    text = dumps_calibration(cal)
    try:
        atomic_write_text(path, text)
    except OSError as exc:
        raise CalibrationFileError(f"{path}: cannot write the calibration file ({exc.strerror or exc}); "
                                   "check that its folder exists and is writable") from None
    log.info("calibration (%d cameras) saved to %s", len(cal.cameras), path)
    return path


def load_calibration(path: str | Path, max_age_days: float | None = QualityGates.max_age_days,
                     now: datetime | None = None) -> Calibration:
    """Read a calibration file; logs a warning when it is older than max_age_days (None: never)."""
    path = Path(path)
    raw = read_input(path, "calibration", CalibrationFileError)
    check_nesting(raw, str(path), CalibrationFileError, toml=True)
    try:
        doc = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise CalibrationFileError(f"{path}: not valid TOML ({exc}); fix the file or recalibrate") from None
    cal = calibration_from_dict(doc, str(path))
    if max_age_days is not None:
        old = cal.age_warning(max_age_days, now)
        if old:
            log.warning("%s: %s", path, old)
    return cal
