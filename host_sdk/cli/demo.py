"""`mocap-rig demo`: the whole rig on simulated hardware, from sync-test to exported C3D, TRC and BVH.

    mocap-rig demo [--out DIR] [--cameras N] [--rate HZ] [--seconds S] [--motion BVH] [--json]

The stages are host_sdk.demo's (each a library call); this module draws a bar per stage on a
terminal, prints the summary table (or one JSON object) and writes DIR/report.html.
"""

from __future__ import annotations

import json
from contextlib import ExitStack
from pathlib import Path

from host_sdk.errors import UsageError

from .common import check_positive

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="run the whole rig on simulated hardware: sync, calibration, capture, "
                                    "reconstruction, skeleton, cleanup, export, and a report")
    p.add_argument("--out", default="mocap-demo", metavar="DIR", help="output folder (default ./mocap-demo)")
    p.add_argument("--cameras", type=int, default=8, help="simulated cameras (default 8)")
    p.add_argument("--rate", type=float, default=120.0, help="the actor take's strobe rate, Hz (default 120)")
    p.add_argument("--seconds", type=float, default=3.0, help="the actor take's length, s (default 3)")
    p.add_argument("--motion", metavar="BVH", help="a BVH clip the actor performs (default: a procedural walk)")
    p.add_argument("--wand-seconds", type=float, default=20.0, help="the wand take's length, s (default 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated rig (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object of the figures and files")
    p.set_defaults(func=run)


def run(args) -> int:
    from host_sdk.demo import DemoOptions, run_demo
    from host_sdk.demo.report import summary_lines, write_report

    from .progress import progress_bar

    for name, v in (("--rate", args.rate), ("--seconds", args.seconds), ("--wand-seconds", args.wand_seconds)):
        check_positive(name, v, "positive number")
    if not 2 <= args.cameras <= 64:
        raise UsageError(f"--cameras must be 2..64 (a calibration needs two cameras at least), got {args.cameras}")
    if args.motion is not None:
        if not args.motion.lower().endswith(".bvh"):
            raise UsageError(f"--motion {args.motion}: give a .bvh file")
        if not Path(args.motion).is_file():
            raise UsageError(f"--motion {args.motion}: no such file")
        args.motion = str(Path(args.motion).resolve())
    opts = DemoOptions(out=Path(args.out), cameras=args.cameras, rate_hz=args.rate, seconds=args.seconds,
                       motion=args.motion, wand_seconds=args.wand_seconds, seed=args.seed)
    stream = _NotATty() if args.json else None
    current: dict = {}  # the stage whose bar is drawn, its ExitStack and update callback

    def progress(stage: str, done: int, total: int) -> None:
        if current.get("stage") != stage:
            if current:
                current["stack"].close()
            stack = ExitStack()
            current.update(stage=stage, stack=stack, update=stack.enter_context(progress_bar(stage, stream=stream)))
        current["update"](stage, done, total)

    try:
        result = run_demo(opts, progress)
    finally:
        if current:
            current["stack"].close()
    report = write_report(result, opts.out)
    result.files["report"] = str(report)
    doc = {**result.figures, "files": result.files, "stage_s": result.stage_s}
    (opts.out / "summary.json").write_text(json.dumps(doc, indent=2), encoding="utf-8")
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        print("\n".join(summary_lines(result)))
    return 0 if result.figures.get("sync_verdict") == "PASS" else 1


class _NotATty:
    """--json: no bars (the output is for a program)."""

    def isatty(self) -> bool:
        return False
