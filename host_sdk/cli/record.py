"""`mocap-rig record`: capture a take from a rig into a crash-safe take file."""

from __future__ import annotations

import argparse
import errno
import importlib
import logging
import math
import os
import sys

from host_sdk.board.limits import check_strobe_timing
from host_sdk.capture import Capture, CaptureError, strobe_count
from host_sdk.capture.framesets import TOO_SHORT
from host_sdk.capture.rig import open_rig
from host_sdk.errors import UsageError
from host_sdk.io.atomic import check_output
from host_sdk.io.take import TakeWriter

from .common import RIG_EPILOG, check_positive, emit

log = logging.getLogger(__name__)

DISK_FULL = (errno.ENOSPC, errno.EDQUOT)

DEFAULT_DETECTOR = "tracked"  # host_sdk.vision.RigDetector: windows around each camera's 2D tracks


def add_parser(sub) -> None:
    p = sub.add_parser("record", help="record a take: strobes, frame metadata, detections, optionally raw frames",
                       epilog=RIG_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rig", required=True, help="a rig file (TOML), or sim / sim:cameras=N,rate=HZ")
    p.add_argument("--seconds", type=float, required=True, help="length of the take, s")
    p.add_argument("--out", required=True, metavar="TAKE", help="take file to write (must not exist)")
    p.add_argument("--raw", action="store_true", help="also store every raw frame (PNG)")
    p.add_argument("--detect", nargs="?", const=DEFAULT_DETECTOR, default=None, metavar="MODULE:FUNCTION",
                   help="detect markers on every frame: host_sdk.vision's tracked detector by default (search windows "
                        "around each camera's 2D tracks, the full frame when they are lost), or any "
                        "MODULE:FUNCTION taking a frame and returning Detections")
    p.add_argument("--rate", type=float, default=None, help="strobe rate, Hz (default: the rig's)")
    p.add_argument("--cameras", type=int, default=None, help="simulated rig: number of cameras")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="simulated rig: inject a fault, e.g. drop:cam=2,rate=0.05 (repeatable)")
    p.add_argument("--seed", type=int, default=None, help="simulated rig: seed")
    p.add_argument("--sync-every", type=int, default=256, help="fsync after this many records (default 256)")
    p.add_argument("--sync-ms", type=float, default=200.0, help="... or this many ms (default 200)")
    p.add_argument("--deadline", type=float, default=None, metavar="S",
                   help="longest a frameset waits for a late camera, s (default: from the rate; a simulated rig "
                        "that films a scene waits for its renderer)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def load_detector(spec: str, rate_hz: float):
    """'tracked' or 'module:function' -> frame -> Detections; a clear error if it is not there."""
    if spec == DEFAULT_DETECTOR:
        from host_sdk.track import KalmanModel, TrackParams
        from host_sdk.vision import RigDetector

        # The Kalman model steps one strobe period per frame (a dropped frame counts twice).
        return RigDetector(track=TrackParams(model=KalmanModel(dt=1.0 / rate_hz)))
    mod, _, fn = spec.partition(":")
    if not mod or not fn:
        raise UsageError(f"--detect {spec!r}: give MODULE:FUNCTION (or no value, for host_sdk.vision's tracked detector)")
    try:
        f = getattr(importlib.import_module(mod), fn)
    except ImportError as exc:
        raise UsageError(f"--detect: cannot import {mod} ({exc}); give --detect MODULE:FUNCTION, "
                         "a function frame -> Detections") from None
    except AttributeError:
        raise UsageError(f"--detect: {mod} has no {fn}; give --detect MODULE:FUNCTION") from None
    if not callable(f):
        raise UsageError(f"--detect: {spec} is not callable")
    return f


def check_options(args) -> None:
    """Every option in range, before the rig opens; a one-line error says which and what to give."""
    check_positive("--seconds", args.seconds, "number of seconds")
    check_positive("--deadline", args.deadline, "number of seconds")
    if args.sync_every < 1:
        raise UsageError(f"--sync-every must be at least 1 record, got {args.sync_every}")
    if not (math.isfinite(args.sync_ms) and args.sync_ms >= 0):
        raise UsageError(f"--sync-ms must be a finite number of milliseconds >= 0, got {args.sync_ms}")
    check_output(args.out, "--out", [args.rig], force=True)  # writable and not the rig file; existence next
    if os.path.isfile(args.out) and not os.path.islink(args.out) and os.path.getsize(args.out) == 0:
        # an empty file (a start killed before it wrote the header) holds nothing to lose
        log.info("--out %s is empty: recording over it", args.out)
        os.unlink(args.out)
    if os.path.lexists(args.out):
        raise UsageError(f"--out {args.out} already exists; a take is never overwritten: choose another path")


def run(args) -> int:
    check_options(args)
    if args.detect and args.detect != DEFAULT_DETECTOR:
        load_detector(args.detect, 1.0)  # a bad MODULE:FUNCTION fails before the rig starts
    if args.rate is not None:  # before the rig is built at that rate
        check_strobe_timing(args.rate, rate_name="--rate")
    # With images to store or detect in, a simulated rig's cameras film the LED panel.
    rig = open_rig(args.rig, rate_hz=args.rate, cameras=args.cameras, faults=args.fault, seed=args.seed,
                   panel=bool(args.raw or args.detect))
    with rig:
        detector = load_detector(args.detect, rig.rate_hz) if args.detect else None

        def synced(state) -> None:
            log.info("take %s: %d records synced (%d bytes)", args.out, state.records, state.bytes)

        count = strobe_count(args.seconds, rig.rate_hz)  # before the take exists: nothing to leave behind
        check_strobe_timing(rig.rate_hz, count, rate_name="--rate" if args.rate is not None else f"{args.rig}: rate",
                            count_name=f"--seconds {args.seconds:g} at {rig.rate_hz:g} Hz: strobes")
        writer = TakeWriter(args.out, rig=rig.description, cameras=rig.camera_names, sync_every=args.sync_every,
                            sync_ms=args.sync_ms, on_sync=synced)
        bar = None
        if sys.stderr.isatty() and not args.json:
            from tqdm import tqdm

            bar = tqdm(total=count, unit="frameset", file=sys.stderr, leave=False)
        interrupted = False
        disk_error: OSError | None = None
        # deadline None: Capture's own (a rendered simulated scene's cameras get one that waits for them)
        cap = Capture(rig.board, rig.cameras, rate_hz=rig.rate_hz, count=count, take=writer, detector=detector,
                      raw=args.raw, on_event=_log_event, deadline_s=args.deadline)
        try:
            with cap:
                for _ in cap.framesets():
                    # in the OS once append() returned: a kill -9 from here on keeps these
                    log.debug("take %s: %d records appended", args.out, writer.records)
                    if bar is not None:
                        bar.update(1)
        except KeyboardInterrupt:
            interrupted = True  # the capture stopped its threads and flushed the take on the way out
        except CaptureError as exc:
            writer.abort()
            print(f"mocap-rig: error: {exc}", file=sys.stderr)
            return 1
        except OSError as exc:
            if exc.errno not in DISK_FULL:
                raise
            disk_error = exc  # the summary below still says what was captured, then what survived
            try:
                writer.abort()
            except OSError:
                pass
        finally:
            if bar is not None:
                bar.close()
    stats = cap.stats()
    stats["take"] = args.out
    emit(stats, args.json, _lines(stats, interrupted))
    if disk_error is not None:
        print(f"mocap-rig: error: {args.out}: {disk_error.strerror} while recording; {_survived(args.out)} "
              "(readable, without an END record): free some space and record again", file=sys.stderr)
        return 1
    short = [n for n, c in stats["cameras"].items() if c["status"] == TOO_SHORT]
    if short and not interrupted:
        frames = sum(stats["cameras"][n]["delivered"] for n in short)
        print(f"mocap-rig: error: {args.out}: {stats['strobes']} strobes, fewer than the {stats['min_strobes']} a "
              f"camera needs to lock, so none of the {frames} frames of {', '.join(short)} could be placed (the take "
              f"keeps them, unplaced): record for at least {stats['min_strobes'] / stats['rate_hz']:.3g} s",
              file=sys.stderr)
        return 1
    failed = [(n, c) for n, c in stats["cameras"].items() if c["detect_errors"] and c["detect_errors"] >= c["delivered"]]
    for n, c in failed:
        print(f"mocap-rig: error: --detect failed on every frame of {n} ({c['detect_error']}); "
              "the take has no detections for it: fix the detector", file=sys.stderr)
    return 130 if interrupted else (1 if stats["board_error"] or failed else 0)


def _survived(path: str) -> str:
    """What a take cut short by a full disk holds, read back."""
    from host_sdk.io.take import Take

    try:
        take = Take.open(path)
    except Exception as exc:  # the message must come out whatever state the file is in
        return f"the take cannot be read back ({exc})"
    return f"the take keeps {len(take)} framesets"


def _log_event(ev: dict) -> None:
    if ev["kind"] in ("disconnected", "lost", "free_running", "other_rate", "clock_drift", "slip", "board_error"):
        log.warning("%s: %s at strobe %s", ev.get("camera", "board"), ev["kind"], ev.get("strobe_seq"))


def _lines(s: dict, interrupted: bool) -> list[str]:
    out = [f"{s['take']}: {s['framesets']} framesets ({s['complete_framesets']} complete) of {s['strobes']} strobes"
           + (" -- interrupted, take flushed" if interrupted else "")]
    out.append(f"{'camera':10s} {'status':13s} {'recv':>6s} {'placed':>6s} {'drop dev':>8s} {'drop host':>9s} "
               f"{'late':>5s} {'missing':>7s}")
    for name, c in s["cameras"].items():
        out.append(f"{name:10s} {c['status'][:13]:13s} {c['delivered']:6d} {c['placed']:6d} {c['dropped_device']:8d} "
                   f"{c['dropped_host']:9d} {c['late']:5d} {c['missing']:7d}")
    if s["board_error"]:
        out.append(f"board failed: {s['board_error']}")
    return out
