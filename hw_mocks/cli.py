"""`mocap-rig sim ...`: simulated hardware as its own process (the ``mocap_rig.commands`` entry point ``sim``)."""

from __future__ import annotations

import signal
import sys
import threading

from host_sdk.errors import UsageError


def add_parser(sub) -> None:
    p = sub.add_parser("sim", help="run simulated hardware")
    simsub = p.add_subparsers(dest="sim_command", metavar="DEVICE")
    simsub.required = True
    b = simsub.add_parser("board", help="serve a mock trigger board on a pseudo-terminal until stopped")
    b.add_argument("--link", metavar="PATH", help="also make PATH a symlink to the pty (e.g. /tmp/ttyMOCAP)")
    b.add_argument("--ppm", type=float, default=0.0, help="board clock drift against the host, ppm")
    b.add_argument("--jitter-us", type=float, default=0.0, help="strobe timestamp interrupt jitter, µs")
    b.add_argument("--seed", type=int, default=None, help="random seed for jitter and faults")
    b.add_argument("--board-id", default="sim-0001", help="board id reported in INFO")
    b.set_defaults(func=run_board)
    i = simsub.add_parser("intrinsics", help="write the simulated cameras' factory intrinsics (no poses) to a "
                                             "calibration file, as an OAK camera's own calibration is read off it")
    i.add_argument("--take", metavar="TAKE",
                   help="describe the simulated rig this take was recorded on (its cameras and seed): the "
                        "intrinsics then fit the take by construction")
    i.add_argument("--rig", default=None, help="sim:cameras=N[,seed=S] (the rig whose cameras to describe; "
                                               "default sim, or the take's)")
    i.add_argument("--cameras", type=int, default=None, help="number of cameras (overrides the spec)")
    i.add_argument("--seed", type=int, default=None,
                   help="the rig's seed (overrides the spec; give the one `record --seed` was given)")
    i.add_argument("--out", required=True, help="calibration file (TOML) to write")
    i.add_argument("--force", action="store_true", help="replace --out if it exists")
    i.add_argument("--poses", action="store_true",
                   help="write the cameras' true poses too: the calibration `calibrate wand` and `calibrate ground` "
                        "should find, for trying reconstruction without calibrating first")
    i.set_defaults(func=run_intrinsics)


def run_board(args) -> int:
    from .board import MockTriggerBoard

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with MockTriggerBoard(ppm=args.ppm, jitter_us=args.jitter_us, seed=args.seed, board_id=args.board_id) as board:
        path = board.open_pty(link=args.link)
        # The path on stdout is this command's output: scripts read its first line.
        print(path, flush=True)
        if args.link:
            print(f"linked at {args.link}", file=sys.stderr, flush=True)
        print("serving a mock trigger board; Ctrl-C to stop", file=sys.stderr, flush=True)
        stop.wait()
    return 0


def run_intrinsics(args) -> int:
    """The lens and sensor of each simulated camera, for `calibrate wand --intrinsics`."""
    from host_sdk.geometry.calibration import Calibration
    from host_sdk.geometry.camera import CameraModel
    from host_sdk.io.atomic import check_output
    from host_sdk.io.calibfile import save_calibration

    from .rig import camera_layout

    check_output(args.out, "--out", [args.take] if args.take else (), force=args.force)

    if args.cameras is not None and args.cameras < 1:
        raise UsageError(f"--cameras must be at least 1, got {args.cameras}")
    spec, cameras, seed = _rig_of(args)
    cams = camera_layout(spec, cameras=cameras, seed=seed)
    poses = getattr(args, "poses", False)
    cal = Calibration({c.name: c if poses else CameraModel(c.name, c.size, c.K, c.dist) for c in cams},
                      method="simulated truth" if poses else "factory")
    save_calibration(cal, args.out)
    what = "true poses and intrinsics" if poses else "factory intrinsics"
    print(f"wrote the {what} of {len(cams)} simulated cameras (seed {seed}) to {args.out}", file=sys.stderr)
    return 0


def _rig_of(args) -> tuple[str, int | None, int]:
    """(spec, cameras, seed) of the rig to describe: --rig, --cameras and --seed, or the take's rig.

    A simulated rig's lenses and poses follow its seed: intrinsics of one seed do not fit a take
    recorded with another, so an option that disagrees with the take is an error, not a choice.
    """
    from .rig import DEFAULT_SEED, parse_rig_spec

    spec = args.rig or "sim"
    given_seed = args.seed if args.seed is not None else parse_rig_spec(spec).get("seed")
    if not args.take:
        return spec, args.cameras, DEFAULT_SEED if given_seed is None else given_seed
    from host_sdk.io.take import Take

    take = Take.open(args.take)
    rig = take.rig
    if "sim" not in rig or not isinstance(rig.get("seed"), int):
        raise UsageError(f"--take {args.take} was not recorded on the simulated rig (its rig is "
                         f"{rig.get('name') or rig.get('path') or 'unnamed'}); calibrate its cameras with "
                         "`mocap-rig calibrate intrinsics` instead")
    seed, count = rig["seed"], len(take.cameras)
    if given_seed is not None and given_seed != seed:
        raise UsageError(f"--take {args.take} was recorded with seed {seed}, but seed {given_seed} was given: the "
                         "simulated cameras of another seed have other lenses and poses; drop --seed (or give "
                         f"--seed {seed})")
    wanted = args.cameras if args.cameras is not None else parse_rig_spec(spec).get("cameras")
    if wanted is not None and wanted != count:
        raise UsageError(f"--take {args.take} has {count} cameras, but {wanted} were asked for; drop --cameras "
                         "(the take's rig is described whole)")
    return spec, count, seed
