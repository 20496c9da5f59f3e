"""`mocap-rig calibrate`: the calibration command group; `intrinsics` lives here, `wand` and
`ground` in calibrate_extrinsics.py, `dlt` in calibrate_dlt.py.
"""

from __future__ import annotations

import glob
import logging
import math
import time
from pathlib import Path

from host_sdk.errors import UsageError
from host_sdk.geometry.calibration import QualityGates
from host_sdk.geometry.errors import CalibrationError

from . import calibrate_dlt, calibrate_extrinsics
from .common import add_subcommands, emit

__all__ = ["add_parser", "add_force_arg", "expand_images", "gates_from_args", "check_number", "check_outputs"]

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


def add_parser(sub) -> None:
    p = sub.add_parser("calibrate", help="calibrate cameras: intrinsics (chessboard/ChArUco), wand extrinsics, "
                                         "ground plane, DLT from surveyed points")
    csub = p.add_subparsers(dest="calibrate_command", metavar="SUBCOMMAND")
    csub.required = True
    _add_intrinsics(csub)
    calibrate_extrinsics.add_commands(csub)
    calibrate_dlt.add_commands(csub)
    add_subcommands(csub, "calibrate")  # a package's own calibrate subcommands


def add_force_arg(p) -> None:
    p.add_argument("--force", action="store_true", help="replace --out / --report if they exist (never an input)")


def add_gate_args(p, min_coverage: float | None = None) -> None:
    """The quality-gate thresholds as options (shared by every calibrate subcommand)."""
    g = QualityGates()
    cover = g.min_coverage if min_coverage is None else min_coverage
    p.add_argument("--max-rms", type=float, default=g.max_rms_px, metavar="PX",
                   help=f"warn above this reprojection RMS, px (default {g.max_rms_px:g})")
    p.add_argument("--min-coverage", type=float, default=cover, metavar="FRACTION",
                   help=f"warn below this fraction of the image covered (default {cover:g})")


def check_number(option: str, value: float, low: float | None = None, high: float | None = None,
                 low_open: bool = False) -> float:
    """value if finite and within [low, high] ((low, high] with low_open); else UsageError naming option."""
    if value is None:
        return value
    ok = math.isfinite(value) and (low is None or (value > low if low_open else value >= low)) and (
        high is None or value <= high)
    if not ok:
        rule = ("above " if low_open else "at least ") + f"{low:g}" if low is not None else ""
        if high is not None:
            rule = f"from {low:g} to {high:g}" if low is not None and not low_open else rule + f" and at most {high:g}"
        raise UsageError(f"{option} must be a finite number{' ' + rule if rule else ''}, got {value:g}")
    return value


def check_outputs(out: str | None = None, report: str | None = None, inputs=(), force: bool = False) -> None:
    """Check --out and --report before any work (io.atomic.check_output): writable, none of the inputs,
    not an existing file unless --force, not each other; and the report is a PNG."""
    from host_sdk.io.atomic import check_output

    if out:
        check_output(out, "--out", inputs, force)
    if report:
        check_output(report, "--report", [*inputs, out], force)
        if Path(report).suffix.lower() != ".png":
            raise UsageError(f"--report {report}: the quality report is a PNG image; give a name ending in .png")


def gates_from_args(args) -> QualityGates:
    """--max-rms and --min-coverage, checked -> QualityGates."""
    check_number("--max-rms", args.max_rms, 0, low_open=True)
    check_number("--min-coverage", args.min_coverage, 0, 1)
    return QualityGates(max_rms_px=args.max_rms, min_coverage=args.min_coverage)


def _add_intrinsics(csub) -> None:
    p = csub.add_parser("intrinsics", help="focal length, principal point and distortion of one camera from "
                                           "images (or live frames) of a chessboard or ChArUco board",
                        description="Calibrate one camera's intrinsics. Pattern: chessboard:COLSxROWS:SQUARE "
                                    "(inner corners, square side in metres) or charuco:COLSxROWS:SQUARE:MARKER:DICT "
                                    "(squares, metres, aruco dictionary such as 4X4_50).")
    p.add_argument("images", nargs="*", metavar="IMAGES",
                   help="image files, folders of images, or quoted glob patterns")
    p.add_argument("--pattern", required=True, help="chessboard:9x6:0.025 or charuco:7x5:0.04:0.03:4X4_50")
    p.add_argument("--live", metavar="URL",
                   help="take the views from a camera this command opens instead (uvc://0, oak://MXID, a plugin's "
                        "scheme); the simulated rig's cameras film no board: `mocap-rig sim intrinsics` writes theirs")
    p.add_argument("--views", type=int, default=20, help="with --live: stop after this many distinct views (default 20)")
    p.add_argument("--seconds", type=float, default=60.0, help="with --live: give up after this long (default 60)")
    p.add_argument("--min-shift", type=float, default=20.0, metavar="PX",
                   help="with --live: keep a view only if its corners moved this far from every kept view (default 20)")
    p.add_argument("--name", default="cam0", help="camera name in the calibration (default cam0)")
    p.add_argument("--fix-k3", action="store_true", help="fix k3 at 0 (advised for narrow lenses or few views)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", metavar="TOML", help="write the calibration file")
    p.add_argument("--report", metavar="PNG", help="write a PNG quality report")
    add_force_arg(p)
    add_gate_args(p)
    p.set_defaults(func=run_intrinsics)


def expand_images(items: list[str]) -> list[Path]:
    """Files, folders and glob patterns -> image paths (sorted within each item). None found: UsageError."""
    out: list[Path] = []
    for item in items:
        if any(ch in item for ch in "*?["):
            out += [Path(p) for p in sorted(glob.glob(item)) if Path(p).suffix.lower() in IMAGE_SUFFIXES]
        elif Path(item).is_dir():
            out += sorted(p for p in Path(item).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        elif Path(item).is_file():
            out.append(Path(item))
        else:
            raise UsageError(f"image {item!r} does not exist; give image files, folders or glob patterns")
    if not out:
        raise UsageError(f"no images found in {' '.join(items) or '(nothing given)'}; give image files "
                         f"({', '.join(IMAGE_SUFFIXES)}), folders or glob patterns, or --live URL")
    return out


def _collect_live(url: str, pattern, name: str, views: int, seconds: float, min_shift_px: float):
    from host_sdk.cameras.base import open_camera
    from host_sdk.geometry.intrinsics import IntrinsicsCollector

    collector = IntrinsicsCollector(pattern, camera=name, min_shift_px=min_shift_px, max_views=views)
    cam = open_camera(url)
    try:
        cam.start()
        end = time.monotonic() + seconds
        while len(collector.views) < views and time.monotonic() < end:
            frame = cam.read(timeout=min(1.0, max(end - time.monotonic(), 0.01)))
            if frame is not None and collector.add(frame) is not None:
                log.info("view %d/%d kept (coverage %.0f%%)", len(collector.views), views, 100 * collector.coverage)
        cam.stop()
    finally:
        cam.close()
    if not collector.views:
        raise CalibrationError(f"pattern {pattern} was not seen in {collector.seen} frames from {url} within "
                               f"{seconds:g} s; check the pattern and that the board is in view")
    return collector


def run_intrinsics(args) -> int:
    import cv2

    from host_sdk.geometry.intrinsics import calibrate_intrinsics, parse_pattern, why_summary

    gates = gates_from_args(args)
    pattern = parse_pattern(args.pattern)
    images = [] if args.live else expand_images(args.images)
    check_outputs(args.out, args.report, images, args.force)
    flags = cv2.CALIB_FIX_K3 if args.fix_k3 else 0
    if args.live:
        if args.images:
            raise UsageError("give either IMAGES or --live URL, not both")
        if args.views < 3:
            raise UsageError(f"--views must be at least 3 (calibration needs 3 views, 10 or more is better), "
                             f"got {args.views}")
        check_number("--seconds", args.seconds, 0, low_open=True)
        check_number("--min-shift", args.min_shift, 0)
        result = _collect_live(args.live, pattern, args.name, args.views, args.seconds, args.min_shift).calibrate(flags)
    else:
        result = calibrate_intrinsics(images, pattern, camera=args.name, flags=flags)
    cal = result.to_calibration()
    warnings = cal.quality_warnings(gates)
    if args.out:
        from host_sdk.io.calibfile import save_calibration

        save_calibration(cal, args.out)
    if args.report:
        from host_sdk.geometry.report import plot_intrinsics_report

        plot_intrinsics_report(result, args.report, gates)
    K, d = result.camera.K, result.camera.dist
    rejected = f" ({why_summary(result.rejected)})" if result.rejected else ""
    lines = [f"{result.camera.name}: {pattern}, {len(result.images_used)} images used, {len(result.rejected)} "
             f"rejected{rejected}",
             f"  RMS {result.rms_px:.4f} px",
             f"  fx {K[0, 0]:.3f}  fy {K[1, 1]:.3f}  cx {K[0, 2]:.3f}  cy {K[1, 2]:.3f}",
             "  dist k1 k2 p1 p2 k3: " + " ".join(f"{x:.6g}" for x in d)]
    lines += [f"  {Path(v).name}: {e:.4f} px" for v, e in result.per_image_rms_px.items()]
    lines += [f"  rejected {Path(v).name}: {why}" for v, why in result.rejected.items()]
    lines += cal.summary_lines()[1:]
    lines += [f"warning: {w}" for w in warnings]
    if args.out:
        lines.append(f"calibration written to {args.out}")
    if args.report:
        lines.append(f"report written to {args.report}")
    emit({**result.to_json(), "warnings": warnings, "out": args.out, "report": args.report}, args.json, lines)
    return 0
