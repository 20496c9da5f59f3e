"""`mocap-rig process`: a take recorded with --detect to labelled 3D markers.

    mocap-rig process walk.take --calibration world.toml [--markerset SET] --out walk.c3d
                      [--outlier-px PX] [--cutoff HZ] [--max-gap FRAMES] [--json]

Correspondence, triangulation, 3D tracks, labels from the marker set, gap filling and optional
smoothing (host_sdk.recon). The output's extension picks its format: .c3d, .trc or .csv
(host_sdk.io.markerfile), or .npz for the Markers3D arrays themselves, filled flags and camera
masks included (host_sdk.recon.offline.save_markers_npz documents its fields).
"""

from __future__ import annotations

import sys

from .common import check_positive, emit

__all__ = ["add_parser", "run_process"]

# The leave-one-out threshold's sane range: below a sharp centroid's own error (about 0.05 px)
# every view looks like an outlier; above the gate a view must pass to join a point (2.5 px)
# nothing more is ever dropped.
OUTLIER_PX = (0.05, 2.5)


def add_parser(sub) -> None:
    p = sub.add_parser("process", help="reconstruct labelled 3D markers from a take recorded with --detect",
                       description="Correspondence and triangulation of the take's 2D detections, 3D tracks, "
                                   "labels from a marker set, gap filling; writes the labelled markers.")
    p.add_argument("take", metavar="TAKE", help="a take recorded with `mocap-rig record --detect`")
    p.add_argument("--calibration", required=True, metavar="TOML",
                   help="the rig's calibration (after `calibrate wand` and `calibrate ground`)")
    p.add_argument("--markerset", default="plug-in-gait-39", metavar="SET",
                   help="marker set: a built-in name (plug-in-gait-39) or a .toml file (default plug-in-gait-39)")
    p.add_argument("--out", required=True, metavar="FILE",
                   help="write the labelled markers: .c3d, .trc, .csv, or .npz (every Markers3D array)")
    p.add_argument("--force", action="store_true", help="replace --out if it exists")
    p.add_argument("--max-gap", type=int, default=10, metavar="FRAMES",
                   help="longest gap a spline fills (default 10; rigid clusters fill longer ones)")
    p.add_argument("--outlier-px", type=float, default=0.25, metavar="PX",
                   help="triangulation drops a camera (leave one out) while its residual exceeds this many pixels "
                        f"(default 0.25, {OUTLIER_PX[0]} to {OUTLIER_PX[1]}); raise it for noisier cameras or a "
                        "calibration with a larger RMS")
    p.add_argument("--cutoff", "--cutoff-hz", dest="cutoff", type=float, metavar="HZ",
                   help="zero-phase low-pass cut-off, below half the frame rate (default: no smoothing)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run_process)


def run_process(args) -> int:
    from pathlib import Path

    from host_sdk.errors import UsageError
    from host_sdk.io.atomic import check_output
    from host_sdk.io.calibfile import load_calibration
    from host_sdk.io.markerfile import WRITE_EXTENSIONS, write_markers
    from host_sdk.io.take import Take
    from host_sdk.recon.correspondence import CorrespondParams
    from host_sdk.recon.markerset import load_markerset
    from host_sdk.recon.offline import process_take, save_markers_npz

    check_positive("--cutoff", args.cutoff, "frequency in Hz")
    lo, hi = OUTLIER_PX
    if not (lo <= args.outlier_px <= hi):  # NaN fails too
        raise UsageError(f"--outlier-px must be {lo} to {hi} pixels, got {args.outlier_px}: below that every view "
                         "looks like an outlier, above it no view is ever dropped")
    if args.max_gap < 0:
        raise UsageError(f"--max-gap must be a number of frames >= 0, got {args.max_gap}")
    ext = Path(args.out).suffix.lower()
    if ext not in (*WRITE_EXTENSIONS, ".npz"):
        raise UsageError(f"--out {args.out}: the labelled markers are written as {', '.join(WRITE_EXTENSIONS)} "
                         "or .npz; give a name with one of those extensions")
    check_output(args.out, "--out", [args.take, args.calibration, args.markerset], args.force)
    markerset = load_markerset(args.markerset)
    calibration = load_calibration(args.calibration)
    take = Take.open(args.take)
    bar = None
    if sys.stderr.isatty() and not args.json:
        from tqdm import tqdm

        bar = tqdm(total=len(take), unit="frameset", file=sys.stderr, leave=False)
    try:
        markers, summary = process_take(take, calibration, markerset, max_spline=args.max_gap,
                                        cutoff_hz=args.cutoff, correspond_params=CorrespondParams(max_px=args.outlier_px),
                                        progress=bar.update if bar else None)
    finally:
        if bar is not None:
            bar.close()
    if ext == ".npz":
        save_markers_npz(markers, args.out)
    else:
        write_markers(args.out, markers)
    d = summary.as_dict()
    d["out"] = str(args.out)
    emit(d, args.json, [
        f"{args.take}: {d['frames']} frames, {d['markers']} labelled markers, "
        f"{100 * d['labelled_fraction']:.2f} % of {d['points']} points labelled, {d['unlabelled_tracks']} unlabelled tracks",
        f"gaps filled: {d['gaps_filled']} ({d['samples_filled']} samples), left open: {d['gaps_left']}; "
        f"mean residual {d['mean_residual_mm']:.3f} mm; ghosts rejected: {d['ghosts']}",
        f"wrote {args.out}"])
    return 0
