"""`mocap-rig cleanup footskate` and `mocap-rig splice`: BVH clips in, cleaned or spliced BVH out."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from host_sdk.animation.footskate import cleanup_footskate
from host_sdk.animation.motion import Motion
from host_sdk.animation.splice import channel_names, read_keys, splice
from host_sdk.errors import UsageError
from host_sdk.io.atomic import check_output
from host_sdk.io.bvh import Bvh, read_bvh
from host_sdk.io.bvh_write import write_bvh
from host_sdk.io.units import UnitsError, bvh_units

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
    f.add_argument("--force", action="store_true", help="replace --out if it exists")
    f.add_argument("--units", help=UNITS_HELP)
    f.add_argument("--json", action="store_true", help="print one JSON object: per foot the plants, the slide "
                                                       "during them before and after, the largest angle change "
                                                       "outside them")
    f.set_defaults(func=run_footskate)


def output_path(out: str, inputs: list[str], force: bool = False) -> Path:
    """--out checked before any work: writable, none of the inputs, not an existing file unless --force."""
    return check_output(out, "--out", inputs, force)


def load_clip(path: str, units: str | None) -> tuple[Bvh, float, str]:
    """-> (bvh, metres per unit, where the unit came from)."""
    bvh = read_bvh(path)
    try:
        scale, msg = bvh_units(bvh, units)
        if msg is None:
            return bvh, scale, f"--units {units}"
    except UnitsError as e:
        raise UsageError(f"{path}: {e}") from None
    print(f"mocap-rig: {path}: {msg}", file=sys.stderr)
    return bvh, scale, msg


def run_footskate(args) -> int:
    out = output_path(args.out, [args.input], args.force)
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


def add_splice_parser(sub) -> None:
    p = sub.add_parser("splice", help="cut a new clip from library clips to follow keyframed joint angles, "
                                      "joined with the seed's quadratic fit and cos² blend")
    p.add_argument("clips", nargs="+", metavar="CLIP.bvh", help="library clips with one hierarchy")
    p.add_argument("--target", required=True, metavar="KEYS",
                   help="keys file: a header 'time, Joint.Channel, ...' (e.g. time, LeftKnee.Xrotation), then one "
                        "line per key: seconds, then degrees per channel (an empty cell is no key there); '#' starts "
                        "a comment. Keyed channels follow a shape-preserving cubic between keys")
    p.add_argument("--out", required=True, metavar="OUT.bvh", help="the spliced clip (never one of the inputs)")
    p.add_argument("--force", action="store_true", help="replace --out if it exists")
    p.add_argument("--units", help=UNITS_HELP)
    p.add_argument("--json", action="store_true", help="print one JSON object: segments, joins, blend length, "
                                                       "how closely the target is followed")
    p.set_defaults(func=run_splice)


def run_splice(args) -> int:
    out = output_path(args.out, [*args.clips, args.target], args.force)
    keys = read_keys(args.target)
    first, unit_m, units = load_clip(args.clips[0], args.units)
    base = Motion.from_bvh(first, unit_m)
    library = [base.to_bvh(unit_m)]
    names = channel_names(library[0])
    for path in args.clips[1:]:
        bvh, scale, _ = load_clip(path, args.units)
        if channel_names(bvh) != channel_names(first):
            raise UsageError(f"{path}: its joints or channels differ from {args.clips[0]}'s; splice clips of one "
                             "skeleton")
        motion = Motion.from_bvh(bvh, scale)
        if abs(motion.frame_time - base.frame_time) > 1e-9:
            motion = motion.resampled(base.frame_time)
        # The first clip's bone lengths and units for all: only the angles and the root's path are spliced.
        library.append(Motion(base.skeleton, motion.root, motion.rotations, base.frame_time).to_bvh(unit_m))
    root = library[0].joints[0].channels
    horizontal = tuple(root.index(f"{a}position") for a in "XYZ" if a != "XYZ"[base.skeleton.up])
    result = splice([b.frames for b in library], names, base.frame_time, keys, root_xz=horizontal,
                    up=base.skeleton.up)
    write_bvh(Bvh(library[0].joints, result.frames, base.frame_time), out)
    report = {"clips": args.clips, "target": args.target, "output": str(out), "units_m": unit_m,
              "units_from": units, **result.report, "pieces": result.segments}
    lines = [f"{out}: {report['frames']} frames from {report['segments']} segments of {report['segment_frames']} "
             f"frames (period {report['period_s']:.2f} s), {len(report['joins'])} joins blended over "
             f"{report['blend_frames']} frames; target followed to {report['target_rms_deg']:.2f} deg RMS"]
    lines += [f"  frame {s['at']}: {args.clips[s['clip']]} frames {s['start']}..{s['start'] + s['frames'] - 1} "
              f"(match {s['match_rms_deg']:.2f} deg RMS)" for s in result.segments]
    emit(report, args.json, lines)
    return 0
