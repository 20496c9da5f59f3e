"""`mocap-rig live`: capture with reconstruction running live, and serve the labelled 3D markers
and the solved skeleton in the QTM RT protocol so that Qualisys clients read the rig unchanged.

    mocap-rig live --rig RIG [--calibration CAL] [--markerset SET] [--skeleton auto|none|FILE]
                   [--serve 127.0.0.1:PORT] [--seconds S]

Each frameset's markers (host_sdk.recon.Reconstructor inside host_sdk.capture.Capture) go to
host_sdk.stream.RTServer, stamped with the strobe's mid-exposure time on the host clock, with
the capture's 2D drop and out-of-sync rates, and (host_sdk.stream.live) the skeleton solved
from them.
Ctrl-C or SIGTERM ends it: the board is stopped, queued frames are sent, clients are let go.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import signal
import sys
import threading
import time

import numpy as np

from host_sdk.errors import UsageError

from .common import RIG_EPILOG, check_positive, emit

__all__ = ["add_parser", "run", "LiveMarkers", "mid_exposure_us"]

log = logging.getLogger(__name__)


def add_parser(sub) -> None:
    p = sub.add_parser("live", help="capture, reconstruct and stream labelled 3D markers (QTM RT protocol 1.25)",
                       epilog=RIG_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rig", required=True, help="a rig file (TOML), or sim / sim:cameras=N,rate=HZ (the walk scene "
                                                "unless scene= says otherwise)")
    p.add_argument("--calibration", metavar="TOML", help="the rig's calibration (default: the rig's own camera "
                                                          "models, which only the simulated rig has)")
    p.add_argument("--markerset", default="plug-in-gait-39", metavar="SET",
                   help="marker set: a built-in name or a .toml file (default plug-in-gait-39)")
    p.add_argument("--skeleton", default="auto", metavar="auto|none|FILE",
                   help="the skeleton streamed (Skeleton component): auto, the marker set's own subject (default); "
                        "none; or a skeleton .bvh/.toml with --skeleton-markers binding the markers to it")
    p.add_argument("--skeleton-markers", metavar="TOML", help="with --skeleton FILE: the solve marker set "
                                                               "([[markers]] label, segment, offset)")
    p.add_argument("--serve", default="127.0.0.1:22223", metavar="HOST:PORT",
                   help="where QTM RT clients connect (default 127.0.0.1:22223, QTM's little-endian port; "
                        "port 0: any free port, printed)")
    p.add_argument("--seconds", type=float, default=None, help="stop after this long (default: until Ctrl-C)")
    p.add_argument("--rate", type=float, default=None, help="strobe rate, Hz (default: the rig's)")
    p.add_argument("--cameras", type=int, default=None, help="simulated rig: number of cameras")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="simulated rig: inject a fault, e.g. drop:cam=2,rate=0.05 (repeatable; the 3D component's "
                        "2D drop rate shows it)")
    p.add_argument("--seed", type=int, default=None, help="simulated rig: seed")
    p.add_argument("--wait-clients", type=int, default=0, metavar="N",
                   help="start capturing once N clients stream (so that they get the take from its first frame)")
    p.add_argument("--queue", type=int, default=256, metavar="FRAMES",
                   help="frames held per client before a slow one loses its oldest (default 256)")
    p.add_argument("--take", metavar="FILE", help="also record the take (strobes, frame metadata, detections) "
                                                  "into FILE, which must not exist")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    p.set_defaults(func=run)


class LiveMarkers:
    """Capture's reconstructor hook: a frameset -> a one-frame Markers3D of the marker set's labels,
    then every unlabelled track as a column ``*ID`` (what the 3DNoLabels component sends)."""

    def __init__(self, recon):
        self.recon = recon

    def __call__(self, frameset):
        from host_sdk.markers import Markers3D

        r = self.recon.step(frameset)
        m = self.recon.to_markers(r)
        free = r.label < 0
        if not free.any():
            return m
        labels = m.labels + [f"*{int(t)}" for t in r.track[free]]
        return Markers3D(labels, np.concatenate([m.xyz, r.points[free][None]], axis=1), m.rate_hz, m.first_frame,
                         np.concatenate([m.residual, r.residual_m[free][None]], axis=1),
                         np.concatenate([m.cameras, r.cameras[free][None].astype(np.uint64)], axis=1), t_s=m.t_s)


def mid_exposure_us(clock, t_board_us: int, exposure_us: float) -> int:
    """A strobe's board time -> the middle of its exposure on the host clock (monotonic), µs."""
    return int(round(float(clock.board_to_host_ns(t_board_us + exposure_us / 2.0)) / 1e3))


def _exposure_us(rig) -> float:
    if rig.exposure_us is not None:
        return float(rig.exposure_us)
    known = [c.get("exposure_us") for c in rig.description.get("cameras", []) if c.get("exposure_us") is not None]
    if known:
        return float(known[0])
    log.info("the rig states no exposure: frames are stamped at the strobe's edge, not mid-exposure")
    return 0.0


def _with_scene(spec: str) -> str:
    """The simulated rig films nothing unless told a scene; live needs markers, so the walk by default."""
    head, sep, opts = spec.partition(":")
    if head != "sim" or "scene=" in opts:
        return spec
    log.info("--rig %s: filming the walk scene (give sim:scene=... for another)", spec)
    return f"{spec}{',' if opts else ':'}scene=walk" if sep else "sim:scene=walk"


def _cameras(rig, calibration_path: str | None):
    from host_sdk.recon.reconstruct import check_cameras

    if calibration_path is not None:
        from host_sdk.io.calibfile import load_calibration

        cal = load_calibration(calibration_path)
        check_cameras(rig.camera_names, list(cal.cameras), "the rig")
        return [cal.cameras[n] for n in rig.camera_names], cal.date.isoformat()
    models = getattr(rig.backend, "camera_models", None)
    if models is None:
        raise UsageError("--calibration is needed: this rig has no camera models of its own; give the calibration "
                         "made for it (mocap-rig calibrate wand, then ground)")
    log.warning("no --calibration: using the simulated rig's own camera models (its cameras' true poses)")
    by_name = {m.name: m for m in models}
    return [by_name[n] for n in rig.camera_names], ""


def _live_skeleton(args, markerset):
    """--skeleton -> host_sdk.stream.live.LiveSkeleton, or None (--skeleton none)."""
    from host_sdk.animation.from_markers import load_subject, world_to_skeleton
    from host_sdk.errors import MocapRigError
    from host_sdk.stream.live import LiveSkeleton

    if args.skeleton == "none":
        if args.skeleton_markers:
            raise UsageError("--skeleton-markers binds markers to a --skeleton FILE; drop it with --skeleton none")
        return None
    try:
        if args.skeleton == "auto":
            if args.skeleton_markers:
                raise UsageError("--skeleton-markers needs --skeleton FILE (the skeleton it binds the markers to)")
            subject = load_subject(args.markerset)
        else:
            if not args.skeleton_markers:
                raise UsageError(f"--skeleton {args.skeleton}: give --skeleton-markers TOML binding the marker set's "
                                 "labels to its segments, or --skeleton auto for the marker set's own subject")
            subject = load_subject(args.skeleton_markers, args.skeleton)
        lacking = [lab for lab in subject.markerset.labels if lab not in markerset.labels]
        if lacking:
            raise UsageError(f"the skeleton's markers {', '.join(lacking[:5])} are not labels of marker set "
                             f"{args.markerset}; bind the skeleton to its labels, or give --skeleton none")
        name = getattr(markerset, "name", None) or "subject"
        return LiveSkeleton(str(name), subject.skeleton, subject.markerset, world_to_skeleton(subject.skeleton))
    except UsageError:
        raise
    except MocapRigError as exc:
        raise UsageError(f"--skeleton {args.skeleton}: {exc}") from None


def run(args) -> int:
    from host_sdk.board.limits import check_strobe_timing
    from host_sdk.capture import Capture, CaptureError
    from host_sdk.capture.rig import open_rig
    from host_sdk.recon import Reconstructor
    from host_sdk.recon.markerset import load_markerset
    from host_sdk.stream import RigParameters, RTServer, StreamFrame, frame_from_markers, parse_address
    from host_sdk.stream.live import SkeletonPublisher
    from host_sdk.stream.rates import FrameRates
    from host_sdk.track import KalmanModel, TrackParams
    from host_sdk.vision import RigDetector

    check_positive("--seconds", args.seconds, "number of seconds")
    if args.wait_clients < 0:
        raise UsageError(f"--wait-clients must be a number of clients >= 0, got {args.wait_clients}")
    if args.queue < 1:
        raise UsageError(f"--queue must be at least 1 frame, got {args.queue}")
    if args.rate is not None:
        check_strobe_timing(args.rate, rate_name="--rate")
    if args.take is not None:
        from host_sdk.io.atomic import check_output

        import os

        check_output(args.take, "--take", [args.rig, args.calibration], force=True)  # writable, not an input
        if os.path.lexists(args.take):
            raise UsageError(f"--take {args.take} already exists; a take is never overwritten: choose another path")
    host, port = parse_address(args.serve)
    markerset = load_markerset(args.markerset)
    skeleton = _live_skeleton(args, markerset)
    params = RigParameters(list(markerset.labels), rate_hz=1.0,
                           skeletons=() if skeleton is None else (skeleton.definition,))
    server = RTServer(params, host, port, queue_frames=args.queue).start()  # a port in use fails before the rig opens
    interrupted = False
    cap = publisher = None
    try:
        print(f"mocap-rig live: serving QTM RT protocol 1.25 on {server.address[0]}:{server.address[1]}",
              file=sys.stderr, flush=True)
        with open_rig(_with_scene(args.rig), rate_hz=args.rate, cameras=args.cameras, faults=args.fault,
                      seed=args.seed) as rig:
            cams, cal_time = _cameras(rig, args.calibration)
            count = None if args.seconds is None else max(1, round(rig.rate_hz * args.seconds))
            params.rate_hz, params.cameras, params.calibration_time = rig.rate_hz, rig.camera_names, cal_time
            params.capture_s = args.seconds
            recon = Reconstructor(cams, markerset, rate_hz=rig.rate_hz)
            exposure = _exposure_us(rig)
            detector = RigDetector(track=TrackParams(model=KalmanModel(dt=1.0 / rig.rate_hz)))
            _wait_for_clients(server, args.wait_clients)
            writer = None
            if args.take is not None:
                from host_sdk.io.take import TakeWriter

                writer = TakeWriter(args.take, rig=rig.description, cameras=rig.camera_names)
            cap = Capture(rig.board, rig.cameras, rate_hz=rig.rate_hz, count=count, take=writer, detector=detector,
                          reconstructor=LiveMarkers(recon))
            rates = FrameRates(len(rig.camera_names), window=max(1, round(rig.rate_hz)))  # the last second
            if skeleton is not None:
                publisher = SkeletonPublisher(server, skeleton, rig.rate_hz)
            try:
                with cap, _stop_on_signal(cap) as signalled:
                    for fs in cap.framesets():
                        t_us = mid_exposure_us(cap.clock, fs.strobe.t_board_us, exposure)
                        if fs.markers is None:  # reconstruction failed on it (logged): the frame goes out empty
                            frame = StreamFrame(fs.strobe.seq, t_us, np.full((len(params.labels), 3), np.nan))
                        else:
                            frame = frame_from_markers(fs.markers, params.labels, t_us)
                        drop, unsynced = rates.add(cap.missing_reasons(fs.strobe.seq))
                        frame = dataclasses.replace(frame, drop_rate=drop, out_of_sync_rate=unsynced)
                        if publisher is None:
                            server.publish(frame)
                        else:
                            publisher.put(frame, fs.markers)
                interrupted = bool(signalled)
            except KeyboardInterrupt:
                interrupted = True  # Ctrl-C or SIGTERM: the capture stopped the board on the way out
            except CaptureError as exc:
                raise UsageError(str(exc)) from None
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if publisher is not None:
            publisher.close()  # every frameset put goes out before NoMoreData
        server.end()
        server.close()
    s = server.stats()
    out = {"framesets": 0 if cap is None else cap.framesets_out, "published": s["published"], "clients": s["clients"],
           "interrupted": interrupted, "take": args.take}
    if publisher is not None:
        out["skeleton"] = publisher.stats()
    if cap is not None:
        st = cap.stats()
        out.update(strobes=st["strobes"], complete_framesets=st["complete_framesets"], timing=st["timing"],
                   board_error=st["board_error"])
    lines = [f"streamed {out['published']} framesets of {out['framesets']}"
             + (" -- stopped by interrupt, board stopped" if interrupted else "")]
    if publisher is not None:
        k = out["skeleton"]
        lines.append(f"skeleton: {k['solved']} framesets solved ({k['solve_ms_median']:.1f} ms median, "
                     f"{k['solve_ms_p95']:.1f} ms p95 of a {k['period_ms']:.1f} ms period), {k['carried']} sent with "
                     "the latest solved pose (the solve fell behind)")
    lines += [f"client {c['client']}: {c['sent']} frames sent, {c['dropped']} lost (read too slowly)"
              for c in s["clients"]]
    emit(out, args.json, lines)
    return 1 if out.get("board_error") else 0


@contextlib.contextmanager
def _stop_on_signal(cap):
    """Ctrl-C or SIGTERM stops the board and lets every frameset in flight out to the clients; a
    second one ends at once (the capture still stops the board on its way out)."""
    seen: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield seen
        return

    def handler(signum, frame):
        if seen:
            raise KeyboardInterrupt
        seen.append(signum)
        log.warning("stopping: the board stops, the framesets in flight go out (again to end at once)")
        cap.request_stop()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield seen
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _wait_for_clients(server, n: int) -> None:
    if n <= 0:
        return
    log.warning("waiting for %d QTM RT client(s) to stream before capturing", n)
    while server.streaming_clients() < n:
        time.sleep(0.05)
