"""Marker trajectories as plain CSV, for spreadsheets, pandas and scripts.

The layout (RFC 4180 quoting; one line a frame):

    # mocap-rig markers v1; rate_hz=240; first_frame=0; units=m
    frame,time_s,LFHD:x,LFHD:y,LFHD:z,LFHD:residual,LFHD:cameras,LFHD:filled,RFHD:x,...
    0,0,0.1234,-0.5,1.62,0.0004,5,0,...

- the first line, a comment, gives the frame rate, the number of the first frame (counted
  from 0, as ``Markers3D.first_frame``) and the length unit of x, y, z and residual;
  ``pandas.read_csv(path, comment="#")`` skips it;
- ``frame`` is the frame number, ``time_s`` = frame / rate_hz;
- six columns per marker, named ``LABEL:field`` (the label is everything before the last
  colon): position, reconstruction residual, the bit mask of the cameras that saw it, and 1
  where a gap filler made the sample;
- an empty cell is a missing value (a gap, or a residual not measured).

A file without the comment line reads too: the rate then comes from ``time_s``, the unit
from ``units=`` (metres by default), and only the ``:x :y :z`` columns are required.
"""

from __future__ import annotations

import csv as _csv
import io
import logging
import math
import re
import warnings
from pathlib import Path

import numpy as np

from ..errors import MocapRigError
from ..markers import Markers3D
from .atomic import atomic_write_text
from .textfile import read_text
from .units import UNITS, UnitsError, parse_units

__all__ = ["CsvError", "read_csv", "write_csv"]

log = logging.getLogger(__name__)

_MAGIC = "# mocap-rig markers v1"
_FIELDS = ("x", "y", "z", "residual", "cameras", "filled")


class CsvError(MocapRigError, ValueError):
    """A marker CSV that cannot be read or written; the message names the file, the line and the problem."""


def write_csv(path: str | Path, markers: Markers3D, units: str = "m") -> None:
    """Markers3D -> the CSV layout above, lengths in ``units`` (m, cm, mm, in), written atomically."""
    path = Path(path)
    if units not in UNITS or units == "cmu":
        raise CsvError(f"{path}: CSV units must be one of m, cm, mm, in; got {units!r}")
    scale = UNITS[units]
    out = io.StringIO()
    out.write(f"{_MAGIC}; rate_hz={markers.rate_hz!r}; first_frame={markers.first_frame}; units={units}\n")
    w = _csv.writer(out, lineterminator="\n")
    w.writerow(["frame", "time_s"] + [f"{s}:{f}" for s in markers.labels for f in _FIELDS])
    F, M = markers.n_frames, markers.n_markers
    frames = markers.first_frame + np.arange(F)
    columns = [frames.tolist(), (frames / markers.rate_hz).tolist()]
    xyz, res = markers.xyz / scale, markers.residual / scale
    for m in range(M):
        columns += [xyz[:, m, 0].tolist(), xyz[:, m, 1].tolist(), xyz[:, m, 2].tolist(), res[:, m].tolist(),
                    markers.cameras[:, m].tolist(), markers.filled[:, m].astype(int).tolist()]
    # 12 significant digits: a picometre at a metre, and three times faster to print than repr.
    # "nan" (in no number's text) becomes the empty cell of a gap.
    row = ",".join(["%d", "%.12g"] + ["%.12g", "%.12g", "%.12g", "%.12g", "%d", "%d"] * M) + "\n"
    out.write("".join(row % r for r in zip(*columns)).replace("nan", ""))
    atomic_write_text(path, out.getvalue())
    log.debug("wrote %s: %d markers, %d frames", path, markers.n_markers, markers.n_frames)


def read_csv(path: str | Path, units: str | None = None) -> Markers3D:
    """A marker CSV -> Markers3D (metres). units overrides the comment line's unit.

    Raises CsvError naming the file and line for what does not fit the layout.
    """
    path = Path(path)
    text = read_text(path, "CSV", CsvError)
    lines = text.splitlines()
    meta: dict[str, str] = {}
    skip = 0
    if lines and lines[0].startswith("#"):
        meta = dict(re.findall(r"(\w+)=([^;\s]+)", lines[0]))
        skip = 1
    if len(lines) <= skip:
        raise CsvError(f"{path}: no header row; a marker CSV starts 'frame,time_s,LABEL:x,...'")
    head = next(_csv.reader(lines[skip:skip + 1]))
    if head[:2] != ["frame", "time_s"]:
        raise CsvError(f"{path} line {skip + 1}: the header must start with 'frame,time_s', found {','.join(head[:2])!r}")
    columns: dict[str, dict[str, int]] = {}
    for j, name in enumerate(head[2:], start=2):
        label, sep, field = name.rpartition(":")
        if not sep or field not in _FIELDS or not label:
            raise CsvError(f"{path} line {skip + 1}: column {name!r} is not LABEL:x|y|z|residual|cameras|filled")
        columns.setdefault(label, {})[field] = j
    labels = list(columns)
    lacking = [s for s in labels if not {"x", "y", "z"} <= set(columns[s])]
    if lacking:
        raise CsvError(f"{path} line {skip + 1}: marker {lacking[0]!r} lacks an x, y or z column")
    try:
        metres = parse_units(units if units is not None else meta.get("units", "m"))
    except UnitsError as e:
        raise CsvError(f"{path}: {e}") from None

    body_lines = lines[skip + 1:]
    F, M = len(body_lines), len(labels)
    cells = _fast_table(body_lines, F, len(head))
    if cells is None:  # something numpy's parser refuses: the csv module's rows name the line
        body = list(_csv.reader(body_lines))
        for i, row in enumerate(body):
            if len(row) != len(head):
                raise CsvError(f"{path} line {skip + 2 + i}: {len(row)} cells, the header has {len(head)}"
                               + ("; the file is truncated" if i == F - 1 else ""))
        cells = np.array(body, dtype=str).reshape(F, len(head))
        cells[np.char.str_len(cells) == 0] = "nan"

    def numbers(block: np.ndarray, dtype) -> np.ndarray:
        """(F, k) cells -> numbers; a CsvError naming the line of the first cell that is not one."""
        try:
            out = block.astype(dtype)
        except (ValueError, OverflowError):
            for i, row in enumerate(block):
                try:
                    row.astype(dtype)
                except (ValueError, OverflowError):
                    raise CsvError(f"{path} line {skip + 2 + i}: a cell is not a number") from None
            raise
        if out.dtype.kind == "f" and np.isinf(out).any():
            raise CsvError(f"{path} line {skip + 2 + int(np.argwhere(np.isinf(out))[0][0])}: a cell is infinite")
        return out
    frames = numbers(cells[:, 0], float)
    times = numbers(cells[:, 1], float)
    if F and not (np.isfinite(frames).all() and (frames == np.rint(frames)).all()):
        raise CsvError(f"{path}: the frame column must hold whole numbers")
    frames = frames.astype(np.int64)
    xyz = numbers(cells[:, [columns[s][a] for s in labels for a in "xyz"]], float).reshape(F, M, 3)
    residual = np.full((F, M), np.nan)
    cameras = np.zeros((F, M), dtype=np.uint64)
    filled = np.zeros((F, M), dtype=bool)
    for m, s in enumerate(labels):
        col = columns[s]
        if "residual" in col:
            residual[:, m] = numbers(cells[:, col["residual"]], float)
        if "cameras" in col:
            cam = cells[:, col["cameras"]]
            if cam.dtype.kind == "f" and np.nanmax(cam, initial=0) < 2.0**53:  # exact in a float64
                cameras[:, m] = np.nan_to_num(cam).astype(np.uint64)
            else:
                cam = np.array([r[col["cameras"]] or "0" for r in _csv.reader(body_lines)])
                cameras[:, m] = numbers(cam, np.uint64)
        if "filled" in col:
            flag = cells[:, col["filled"]]
            filled[:, m] = flag == 1 if flag.dtype.kind == "f" else np.isin(flag, ("1", "true", "True"))
    if not text.endswith("\n") and F:
        raise CsvError(f"{path} line {skip + 1 + F}: the last line has no end; the file is truncated")
    rate = _rate(path, meta, frames, times)
    first = int(meta["first_frame"]) if "first_frame" in meta else (int(frames[0]) if F else 0)
    if F and np.any(frames != first + np.arange(F)):
        bad = int(np.argmax(frames != first + np.arange(F)))
        raise CsvError(f"{path} line {skip + 2 + bad}: frame {frames[bad]} where {first + bad} was due; "
                       "rows must be consecutive frames")
    partial = np.isnan(xyz).any(axis=2) & ~np.isnan(xyz).all(axis=2)
    if partial.any():
        f, m = np.argwhere(partial)[0]
        raise CsvError(f"{path} line {skip + 2 + f}: marker {labels[m]!r} has some but not all of x, y, z")
    return Markers3D(labels, xyz * metres, rate, first, residual * metres, cameras, filled,
                     meta={"source": str(path)})


def _rate(path: Path, meta: dict, frames: np.ndarray, times: np.ndarray) -> float:
    try:
        if "rate_hz" in meta:
            rate = float(meta["rate_hz"])
        elif len(frames) >= 2 and times[-1] > times[0]:
            rate = float((frames[-1] - frames[0]) / (times[-1] - times[0]))
        else:
            raise CsvError(f"{path}: no rate_hz on the first line and too few frames to tell the rate from time_s")
    except ValueError:
        raise CsvError(f"{path} line 1: rate_hz {meta.get('rate_hz')!r} is not a number") from None
    if not (math.isfinite(rate) and rate > 0):
        raise CsvError(f"{path}: frame rate {rate} Hz must be positive")
    return rate


def _fast_table(lines: list[str], rows: int, width: int) -> np.ndarray | None:
    """The body's cells as (rows, width) float64 through numpy's C parser, empty cells NaN; None
    when it refuses them (the caller's string table then finds the bad cell)."""
    text = "\n".join(lines)
    # Empty cells, at a line's start, middle (twice: ",,," holds two) or end.
    text = text.replace(",,", ",nan,").replace(",,", ",nan,")
    text = re.sub(r"(?m)^,", "nan,", text)
    text = re.sub(r"(?m),$", ",nan", text)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an empty body
            table = np.loadtxt(io.StringIO(text), delimiter=",", dtype=np.float64, ndmin=2)
    except ValueError:
        return None
    return table if table.shape == (rows, width) else None
