"""`mocap-rig cleanup footskate` and `mocap-rig splice`: BVH clips in, cleaned or spliced BVH out."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from host_sdk.animation.footskate import cleanup_footskate
from host_sdk.animation.motion import Motion
from host_sdk.errors import UsageError
from host_sdk.io.atomic import check_writable
from host_sdk.io.bvh import Bvh, read_bvh
from host_sdk.io.bvh_write import write_bvh
from host_sdk.io.units import UnitsError, infer_bvh_units, parse_units

from .common import emit

log = logging.getLogger(__name__)

UNITS_HELP = ("length unit of the BVH files: m, cm, mm, in, cmu (CMU's 1/0.45 inch) or metres per unit; "
              "BVH does not say, so by default it is inferred from the skeleton's size (and said)")


def add_cleanup_parser(sub) -> None:
    p = sub.add_parser("cleanup", help="clean up motion: footskate")
    csub = p.add_subparsers(dest="cleanup_command", metavar="ACTION")
    csub.required = True
    f = csub.add_parser("footskate", help="hold planted feet still (Kovar et al. 2002: plants, two-bone IK, "
                                          "root adjustment, smooth blending)")
    f.add_argument("input", metavar="IN.bvh")
    f.add_argument("--out", required=True, metavar="OUT.bvh", help="the cleaned clip (never the input)")
    f.add_argument("--units", help=UNITS_HELP)
    f.add_argument("--json", action="store_true", help="print one JSON object: per foot the plants, the slide "
                                                       "during them before and after, the largest angle change "
                                                       "outside them")
    f.set_defaults(func=run_footskate)


def output_path(out: str, inputs: list[str]) -> Path:
    """--out checked before any work: writable, and none of the inputs."""
    path = check_writable(out, "--out")
    for i in inputs:
        if Path(i).exists() and path.exists() and path.resolve() == Path(i).resolve():
            raise UsageError(f"--out {out} is the input file {i}; give another name (the input is never overwritten)")
    return path


def load_clip(path: str, units: str | None) -> tuple[Bvh, float, str]:
    """-> (bvh, metres per unit, where the unit came from)."""
    bvh = read_bvh(path)
    try:
        if units is not None:
            return bvh, parse_units(units), f"--units {units}"
        scale, msg = infer_bvh_units(bvh)
    except UnitsError as e:
        raise UsageError(f"{path}: {e}") from None
    print(f"mocap-rig: {path}: {msg}", file=sys.stderr)
    return bvh, scale, msg


def run_footskate(args) -> int:
    out = output_path(args.out, [args.input])
    bvh, unit_m, units = load_clip(args.input, args.units)
    motion = Motion.from_bvh(bvh, unit_m)
    result = cleanup_footskate(motion)
    write_bvh(result.motion.to_bvh(unit_m, reference=bvh), out)
    report = {"input": args.input, "output": str(out), "units_m": unit_m, "units_from": units, **result.report}
    lines = [f"{args.input} -> {out}: {report['frames']} frames, units {unit_m:g} m ({units})"]
    for name, foot in report["feet"].items():
        b, a = foot["slide_before"], foot["slide_after"]
        lines.append(f"{name}: {foot['plants']['heel']} heel and {foot['plants']['toe']} toe plants; "
                     f"slide {b['mean_mm']:.2f} mm mean, {b['max_mm']:.2f} max -> {a['mean_mm']:.2f} mean, "
                     f"{a['max_mm']:.2f} max; largest angle change outside plants "
                     f"{foot['max_angle_change_outside_plants_deg']:.2f} deg")
    lines.append(f"largest frame-to-frame joint move {report['max_joint_step_before_mm']:.1f} mm -> "
                 f"{report['max_joint_step_after_mm']:.1f} mm; root moved up to {report['root_shift_max_mm']:.1f} mm")
    emit(report, args.json, lines)
    return 0
