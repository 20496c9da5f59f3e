"""`mocap-rig calibrate dlt`: cameras from surveyed 3D points and their pixels (the seed paper's DLT).

    mocap-rig calibrate dlt points.csv --size 1280x800 [--units mm] [--out calibration.toml] [--json]

The points file is CSV with a header naming the columns x, y, z (the surveyed point, metres or
--units), u, v (its image, pixels) and optionally camera (one file for several cameras; without it
every row is --name's). Each camera needs at least 6 points not all on one plane: 11 unknowns
(focal lengths, principal point, skew, rotation, translation) plus radial k1, k2
(host_sdk.geometry.dlt). The result passes the same quality gates as every calibration.
"""

from __future__ import annotations

import csv
import logging
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from host_sdk.errors import UsageError
from host_sdk.io.inputs import check_input

from .common import emit
from .progress import progress_bar

__all__ = ["add_commands", "read_points", "run_dlt"]

log = logging.getLogger(__name__)

UNITS = {"m": 1.0, "mm": 1e-3}
MAX_EXTENT_M = 100.0   # a DLT target larger than this is a file in millimetres read as metres


def add_commands(csub) -> None:
    """Add `dlt` to the `calibrate` group's subparsers."""
    from .calibrate import add_force_arg, add_gate_args

    p = csub.add_parser("dlt", help="cameras from surveyed 3D points and their pixels (DLT, >= 6 points each)",
                        description="Solve each camera from known 3D points and their image positions by the "
                                    "direct linear transform (11 unknowns) refined with radial distortion k1, k2. "
                                    "POINTS is CSV with columns x, y, z, u, v and optionally camera.")
    p.add_argument("points", metavar="POINTS", help="CSV file: x, y, z (surveyed), u, v (pixels)[, camera]")
    p.add_argument("--size", required=True, metavar="WxH", help="image size in pixels, e.g. 1280x800")
    p.add_argument("--units", choices=sorted(UNITS), default="m", help="units of x, y, z (default m)")
    p.add_argument("--name", default="cam0", help="camera name for rows without a camera column (default cam0)")
    p.add_argument("--out", metavar="TOML", help="write the calibration file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_force_arg(p)
    add_gate_args(p)
    p.set_defaults(func=run_dlt)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size {text!r}: give the image size as WIDTHxHEIGHT in pixels, e.g. 1280x800") from None
    if w <= 0 or h <= 0:
        raise UsageError(f"--size {text!r}: width and height must be positive")
    return w, h


def read_points(path: str, units: str = "m", default_camera: str = "cam0") -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """CSV file -> {camera: ((N, 3) points in metres, (N, 2) pixels)}, cameras in the file's order.

    UsageError (one line, naming the file and line) for a missing file, missing columns, a value that
    is not a finite number, or coordinates too large for the units given."""
    p = Path(path)
    check_input(p, "points", UsageError)
    if not p.is_file():
        raise UsageError(f"{path}: no such points file; give the CSV of surveyed points (x, y, z, u, v)")
    try:
        with p.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
            header = [h.strip().lower() for h in (rows[0].keys() if rows else [])]
    except (UnicodeDecodeError, csv.Error) as exc:
        raise UsageError(f"{path}: not a readable CSV file ({exc}); give x, y, z, u, v columns with a header") from None
    need = ["x", "y", "z", "u", "v"]
    if not rows or any(c not in header for c in need):
        raise UsageError(f"{path}: needs a header with columns {', '.join(need)} (and optionally camera), "
                         f"found {', '.join(header) or 'no rows'}")
    out: dict[str, tuple[list, list]] = {}
    for i, row in enumerate(rows, start=2):
        row = {k.strip().lower(): (v or "").strip() for k, v in row.items() if k is not None}
        vals = []
        for c in need:
            try:
                vals.append(float(row[c]))
            except ValueError:           # not a number: reported below with the line
                vals.append(math.nan)
            if not math.isfinite(vals[-1]):
                raise UsageError(f"{path} line {i}: {c} = {row[c]!r} is not a finite number")
        name = row.get("camera") or default_camera
        xyz, uv = out.setdefault(name, ([], []))
        xyz.append([v * UNITS[units] for v in vals[:3]])
        uv.append(vals[3:])
    result = {n: (np.array(xyz), np.array(uv)) for n, (xyz, uv) in out.items()}
    extent = max(float(np.ptp(xyz, axis=0).max()) for xyz, _ in result.values())
    if extent > MAX_EXTENT_M:
        raise UsageError(f"{path}: the points span {extent:.0f} m, more than any capture volume; if x, y, z are "
                         f"in millimetres, give --units mm")
    return result


def run_dlt(args) -> int:
    from host_sdk.geometry.calibration import Calibration, QualityGates
    from host_sdk.geometry.dlt import dlt_camera
    from host_sdk.geometry.errors import CalibrationError
    from host_sdk.io.calibfile import save_calibration

    from .calibrate import check_outputs, gates_from_args

    given = gates_from_args(args)
    gates = replace(QualityGates.for_method("dlt"), max_rms_px=given.max_rms_px, min_coverage=given.min_coverage)
    size = _size(args.size)
    check_outputs(args.out, None, [args.points], args.force)
    points = read_points(args.points, args.units, args.name)
    results = {}
    with progress_bar("dlt", total=len(points)) as progress:
        for i, (name, (X, uv)) in enumerate(points.items()):
            outside = ~((uv[:, 0] >= -0.5) & (uv[:, 0] <= size[0] - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= size[1] - 0.5))
            if outside.any():
                raise UsageError(f"{args.points}: camera {name}: {int(outside.sum())} image point(s) lie outside the "
                                 f"{size[0]}x{size[1]} image (first: u, v = {uv[outside][0].tolist()}); check --size "
                                 f"and that u, v are pixels")
            try:
                results[name] = dlt_camera(X, uv, size, name=name)
            except CalibrationError as exc:
                raise CalibrationError(f"camera {name}: {exc}") from None
            progress(name, i + 1, len(points))
    cal = Calibration({n: r.camera for n, r in results.items()}, {n: r.residuals() for n, r in results.items()},
                      method="dlt")
    warnings = cal.quality_warnings(gates)
    if args.out:
        save_calibration(cal, args.out)
    lines = [f"DLT calibration of {len(results)} camera(s) from {args.points}"]
    for n, r in results.items():
        K, d = r.camera.K, r.camera.dist
        lines.append(f"  {n}: {len(r.residuals_uv)} points, RMS {r.rms_px:.4f} px (linear {r.rms_linear_px:.4f} px), "
                     f"f {K[0, 0]:.2f}/{K[1, 1]:.2f} px, centre {np.round(r.camera.center, 4).tolist()} m, "
                     f"k1 {d[0]:.4f} k2 {d[1]:.4f}, coverage {100 * r.coverage:.0f}%")
    lines += [f"warning: {w}" for w in warnings]
    if args.out:
        lines.append(f"calibration written to {args.out}")
    emit({"cameras": {n: {"rms_px": r.rms_px, "rms_linear_px": r.rms_linear_px, "points": len(r.residuals_uv),
                          "fx": float(r.camera.K[0, 0]), "fy": float(r.camera.K[1, 1]),
                          "cx": float(r.camera.K[0, 2]), "cy": float(r.camera.K[1, 2]),
                          "k1": float(r.camera.dist[0]), "k2": float(r.camera.dist[1]),
                          "centre_m": r.camera.center.tolist(), "coverage": r.coverage}
                      for n, r in results.items()},
          "warnings": warnings, "out": args.out}, args.json, lines)
    return 0
