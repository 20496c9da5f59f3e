"""`mocap-rig convert IN OUT`: marker files from one format to another, by extension; BVH out
through the skeleton solve."""

from __future__ import annotations

import sys
from pathlib import Path

from host_sdk.errors import UsageError
from host_sdk.io.markerfile import READ_EXTENSIONS, WRITE_EXTENSIONS, convert


def add_parser(sub) -> None:
    p = sub.add_parser(
        "convert", help="convert marker files: .c3d .trc .csv (and .bvh in, as its joints' paths; .bvh out, solved)",
        description="Converts marker files by extension. Reads " + ", ".join(READ_EXTENSIONS)
                    + "; writes " + ", ".join(WRITE_EXTENSIONS) + ", and .bvh. C3D and TRC are written in mm, "
                    "CSV in metres. A BVH is read as its joints' and End Sites' paths (metres, Z up). A BVH is "
                    "written by solving a skeleton to the markers: --markerset alone (the subject it describes), "
                    "or --skeleton with a --markerset bound to it.")
    p.add_argument("input", metavar="IN", help="the file to read (never written to)")
    p.add_argument("output", metavar="OUT", help="the file to write")
    p.add_argument("--units", metavar="U",
                   help="length unit of a BVH (IN.bvh; for OUT.bvh, the --skeleton BVH's and OUT's), or of a marker "
                        "file IN that does not say it or says it wrongly: m, cm, mm, in, cmu (CMU's 1/0.45 inch) "
                        "or metres per unit; a BVH's is otherwise inferred from its skeleton, OUT.bvh's is cm")
    p.add_argument("--markerset", metavar="SET",
                   help="for OUT.bvh: a recon marker set (plug-in-gait-39 or a .toml with segments and marker "
                        "positions), whose subject is solved; with --skeleton, a .toml binding markers to its "
                        "segments ([[markers]] label, segment, offset)")
    p.add_argument("--skeleton", metavar="BVH|TOML",
                   help="for OUT.bvh: the skeleton to solve, a BVH's rest pose or a .toml definition")
    p.add_argument("--force", action="store_true", help="replace OUT if it exists")
    p.set_defaults(func=run)


def run(args) -> int:
    from host_sdk.io.atomic import check_output

    check_output(args.output, "OUT", [args.input, args.markerset, args.skeleton], args.force)
    if Path(args.output).suffix.lower() == ".bvh":
        return _to_bvh(args)
    if args.markerset or args.skeleton:
        raise UsageError("--markerset and --skeleton are for writing a BVH; OUT is a marker file")
    done = convert(args.input, args.output, units=args.units, force=args.force)
    for note in done.notes:
        print(f"mocap-rig: {note}", file=sys.stderr)
    m = done.markers
    gaps = int((~m.visible()).sum())
    print(f"wrote {args.output}: {m.n_markers} markers, {m.n_frames} frames at {m.rate_hz:g} Hz "
          f"from frame {m.first_frame}, {gaps} missing samples")
    return 0


def _to_bvh(args) -> int:
    import numpy as np

    from host_sdk.animation.from_markers import load_subject, solve_markers
    from host_sdk.io.bvh_write import write_bvh
    from host_sdk.io.markerfile import read_markers

    if Path(args.input).suffix.lower() == ".bvh":
        raise UsageError(f"{args.input} is a BVH already; convert reads markers (.c3d .trc .csv) to write a BVH")
    if not args.markerset:
        raise UsageError("writing a BVH solves a skeleton to the markers: give --markerset SET (plug-in-gait-39, or a "
                     ".toml), and --skeleton BVH|TOML for a skeleton of your own")
    subject = load_subject(args.markerset, args.skeleton, args.units)
    # --units is the BVH's here; the marker file says its own unit.
    markers, notes = read_markers(args.input)
    motion, rms = solve_markers(markers, subject)
    for note in subject.notes + notes:  # once solved: a refusal stays one line
        print(f"mocap-rig: {note}", file=sys.stderr)
    write_bvh(motion.to_bvh(subject.unit_m), args.output)
    print(f"wrote {args.output}: {motion.skeleton.n_joints} joints, {motion.n_frames} frames at "
          f"{motion.rate_hz:g} Hz; marker RMS median {1e3 * np.nanmedian(rms):.3f} mm, worst "
          f"{1e3 * np.nanmax(rms):.3f} mm")
    return 0
