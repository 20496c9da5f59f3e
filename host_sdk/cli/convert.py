"""`mocap-rig convert IN OUT`: marker files from one format to another, by extension."""

from __future__ import annotations

import sys

from host_sdk.io.markerfile import READ_EXTENSIONS, WRITE_EXTENSIONS, convert


def add_parser(sub) -> None:
    p = sub.add_parser(
        "convert", help="convert marker files: .c3d .trc .csv (and .bvh in, as its joints' paths)",
        description="Converts marker files by extension. Reads " + ", ".join(READ_EXTENSIONS)
                    + "; writes " + ", ".join(WRITE_EXTENSIONS) + ". C3D and TRC are written in mm, "
                    "CSV in metres. A BVH is read as its joints' and End Sites' paths (metres, Z up).")
    p.add_argument("input", metavar="IN", help="the file to read (never written to)")
    p.add_argument("output", metavar="OUT", help="the file to write")
    p.add_argument("--units", metavar="U",
                   help="length unit of IN when it does not say (BVH) or says wrongly: m, cm, mm, in, cmu "
                        "(CMU's 1/0.45 inch) or metres per unit; a BVH's is otherwise inferred from its skeleton")
    p.add_argument("--force", action="store_true", help="replace OUT if it exists")
    p.set_defaults(func=run)


def run(args) -> int:
    from host_sdk.io.atomic import check_output

    check_output(args.output, "OUT", [args.input], args.force)
    done = convert(args.input, args.output, units=args.units, force=args.force)
    for note in done.notes:
        print(f"mocap-rig: {note}", file=sys.stderr)
    m = done.markers
    gaps = int((~m.visible()).sum())
    print(f"wrote {args.output}: {m.n_markers} markers, {m.n_frames} frames at {m.rate_hz:g} Hz "
          f"from frame {m.first_frame}, {gaps} missing samples")
    return 0
