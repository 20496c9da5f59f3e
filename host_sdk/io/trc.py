"""TRC (Track Row Column) marker files in the layout OpenSim's TRCFileAdapter reads.

Tab-separated text (OpenSim documentation, "Marker (.trc) Files"):

    PathFileType  4  (X/Y/Z)  NAME.trc
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
    240  240  600  39  mm  240  1  600
    Frame#  Time  LFHD      RFHD ...        (each name over its three columns)
                  X1  Y1  Z1  X2  Y2  Z2 ...
    (a blank line)
    1  0.000000  x  y  z  x  y  z ...     (an empty cell where a marker was not seen)

OpenSim takes exactly those eight header keys in that order, the ``Xn Yn Zn`` labels, and a
row of 2 + 3 x NumMarkers cells; every cell is followed by a tab, as OpenSim's own writer
does, so that a marker missing at the end of a row still counts its cells.

Frame numbers are 1-based as in C3D: ``Frame# = Markers3D.first_frame + 1 + row``, and
``Time = (Frame# - 1) / DataRate``, so a cropped trial keeps its time base
(``OrigDataStartFrame`` is the first row's frame number). Coordinates are the world frame's,
in ``Units`` (mm unless asked otherwise); metres inside. TRC holds no residuals, camera masks
or fill flags.
"""

from __future__ import annotations

import io
import logging
import math
from pathlib import Path

import numpy as np

from ..errors import MocapRigError
from ..markers import Markers3D
from .atomic import atomic_write_text
from .textfile import read_text
from .units import UNITS, UnitsError, parse_units

__all__ = ["TrcError", "read_trc", "write_trc"]

log = logging.getLogger(__name__)

_KEYS = ("DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
         "OrigDataStartFrame", "OrigNumFrames")


class TrcError(MocapRigError, ValueError):
    """A TRC file that cannot be read or written; the message names the file, the line and the problem."""


def write_trc(path: str | Path, markers: Markers3D, units: str = "mm") -> None:
    """Markers3D -> a TRC file (OpenSim's layout) in ``units`` (m, cm, mm or in), written atomically."""
    path = Path(path)
    if units not in UNITS or units == "cmu":
        raise TrcError(f"{path}: TRC units must be one of m, cm, mm, in; got {units!r}")
    bad = [s for s in markers.labels if "\t" in s or "\n" in s or not s.strip()]
    if bad:
        raise TrcError(f"{path}: marker label {bad[0]!r} cannot stand in a TRC column (tab, newline or blank)")
    F, M = markers.n_frames, markers.n_markers
    rate = f"{markers.rate_hz:.10g}"
    first = markers.first_frame + 1
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "\t".join(_KEYS),
        "\t".join([rate, rate, str(F), str(M), units, rate, str(first), str(F)]),
        "Frame#\tTime\t" + "".join(f"{s}\t\t\t" for s in markers.labels),
        "\t\t" + "".join(f"X{i}\tY{i}\tZ{i}\t" for i in range(1, M + 1)),
        "",
    ]
    values = np.where(markers.visible()[..., None], markers.xyz / UNITS[units], np.nan).reshape(F, 3 * M)
    frames = first + np.arange(F)
    table = np.column_stack([frames, (frames - 1) / markers.rate_hz, values])
    body = io.StringIO()
    # Every cell tab-terminated; "nan" (no number's text contains it) becomes the empty cell of a gap.
    np.savetxt(body, table, fmt=["%d"] + ["%.10g"] * (1 + 3 * M), delimiter="\t", newline="\t\n")
    atomic_write_text(path, "\n".join(lines) + "\n" + body.getvalue().replace("nan", ""))
    log.debug("wrote %s: %d markers, %d frames in %s", path, M, F, units)


def read_trc(path: str | Path, units: str | None = None) -> Markers3D:
    """A TRC file -> Markers3D (metres).

    units: overrides the file's ``Units`` (for a file that has none or a wrong one). Raises
    TrcError naming the file and line for a malformed, inconsistent or truncated file.
    """
    path = Path(path)
    text = read_text(path, "TRC", TrcError)
    lines = text.split("\n")

    def fail(n: int, msg: str) -> TrcError:
        return TrcError(f"{path} line {n}: {msg}")

    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise TrcError(f"{path}: not a TRC file (it must begin with 'PathFileType' and five header lines)")
    keys = [k for k in _cells(lines[1]) if k]
    values = [v for v in _cells(lines[2]) if v]
    header = dict(zip(keys, values))
    missing = [k for k in ("DataRate", "NumFrames", "NumMarkers", "Units") if k not in header]
    if missing or len(keys) != len(values):
        raise fail(2, f"header keys and values do not pair up (missing {', '.join(missing) or 'values'})")
    try:
        rate = float(header["DataRate"])
        n_frames, n_markers = int(header["NumFrames"]), int(header["NumMarkers"])
    except ValueError:
        raise fail(3, "DataRate, NumFrames and NumMarkers must be numbers") from None
    if not (math.isfinite(rate) and rate > 0) or n_frames < 0 or n_markers < 0:
        raise fail(3, f"DataRate {rate}, NumFrames {n_frames}, NumMarkers {n_markers} are not a usable header")
    try:
        metres = parse_units(units if units is not None else header["Units"])
    except UnitsError as e:
        raise fail(3, f"{e}; pass --units to say what the file's unit is") from None

    labels = [s for s in _cells(lines[3]) if s]
    if labels[:2] != ["Frame#", "Time"] or len(labels) != n_markers + 2:
        raise fail(4, f"expected 'Frame#', 'Time' and {n_markers} marker names, found {len(labels)} names")
    labels = labels[2:]
    if len(set(labels)) != len(labels):
        dup = sorted({s for s in labels if labels.count(s) > 1})
        raise fail(4, f"marker names repeat: {', '.join(dup)}")

    rows = []
    width = 2 + 3 * n_markers
    n = 5
    while n < len(lines) and not lines[n].strip():
        n += 1
    for n in range(n, len(lines)):
        line = lines[n].rstrip("\r")
        if not line.strip():
            if any(s.strip() for s in lines[n + 1:]):
                raise fail(n + 1, "a blank line inside the data")
            break
        cells = line.split("\t")
        if len(cells) == width + 1 and cells[-1] == "":
            cells.pop()  # the trailing tab every cell carries
        if len(cells) != width:
            raise fail(n + 1, f"{len(cells)} cells, a row needs {width} (Frame#, Time, X Y Z of {n_markers} markers)"
                       + ("; the file is truncated" if n == len(lines) - 1 or not any(lines[n + 1:]) else ""))
        rows.append((n + 1, cells))
    if len(rows) != n_frames:
        raise TrcError(f"{path}: NumFrames says {n_frames}, the file has {len(rows)} rows"
                       + ("; it is truncated" if len(rows) < n_frames else ""))

    xyz = np.full((n_frames, n_markers, 3), np.nan)
    first = 0
    for i, (line_no, cells) in enumerate(rows):
        try:
            frame = int(float(cells[0]))
            float(cells[1])
            vals = [float(c) if c.strip() else math.nan for c in cells[2:]]
        except ValueError:
            raise fail(line_no, "a cell is not a number") from None
        if i == 0:
            first = frame - 1
        elif frame != first + 1 + i:
            log.warning("%s line %d: frame %d where %d was due; rows are taken in order", path, line_no,
                        frame, first + 1 + i)
        xyz[i] = np.asarray(vals).reshape(n_markers, 3)
    partial = np.isnan(xyz).any(axis=2) & ~np.isnan(xyz).all(axis=2)
    if partial.any():
        f, m = np.argwhere(partial)[0]
        raise fail(rows[f][0], f"marker {labels[m]!r} has some but not all of X, Y, Z")
    log.debug("read %s: %d markers, %d frames at %g Hz", path, n_markers, n_frames, rate)
    return Markers3D(labels, xyz * metres, rate, first, meta={"source": str(path)})


def _cells(line: str) -> list[str]:
    """A header line's cells: tab-separated, or space-separated in a file written without tabs."""
    line = line.rstrip("\r\n")
    parts = line.split("\t") if "\t" in line else line.split()
    return [p.strip() for p in parts]
