"""`mocap-rig sync-test`: is every camera exposing on the trigger, and how well?"""

from __future__ import annotations

import argparse

import sys

from host_sdk.board.limits import check_strobe_timing
from host_sdk.capture.rig import open_rig
from host_sdk.errors import UsageError
from host_sdk.sync_capture import capture
from sync.report import Thresholds, analyze
from sync.timecode import TimecodeDecoder

from .common import RIG_EPILOG, check_positive, emit


def add_parser(sub) -> None:
    p = sub.add_parser("sync-test", help="measure per camera whether and how well the rig is in sync",
                       epilog=RIG_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rig", required=True, help="a rig file (TOML), or sim / sim:cameras=N,rate=HZ (a simulated rig)")
    p.add_argument("--cameras", type=int, default=None, help="number of simulated cameras (default 4)")
    p.add_argument("--rate", type=float, default=None, help="strobe rate, Hz (default 240)")
    p.add_argument("--seconds", type=float, default=5.0, help="length of the test run, s (default 5)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault into the simulated rig, e.g. drop:cam=2,rate=0.05 (repeatable)")
    p.add_argument("--seed", type=int, default=None, help="seed of the simulated rig (default 0)")
    p.add_argument("--max-skew-us", type=float, default=Thresholds.max_skew_us, help="skew limit, µs")
    p.add_argument("--max-drift-ppm", type=float, default=Thresholds.max_board_drift_ppm,
                   help="board clock drift limit against the host, ppm")
    p.add_argument("--max-latency-ms", type=float, default=Thresholds.max_latency_ms,
                   help="limit on the p99 of frame arrival after its strobe, ms")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="PNG", help="write a PNG of skew and residual per camera over time")
    p.add_argument("--force", action="store_true", help="replace --plot if it exists")
    p.set_defaults(func=run)


def _open_rig(args):
    # panel: the cameras see the LED timecode panel (a simulated rig renders it)
    return open_rig(args.rig, rate_hz=args.rate, cameras=args.cameras, faults=args.fault, seed=args.seed, panel=True)


def run(args) -> int:
    check_positive("--seconds", args.seconds, "number of seconds")
    if args.plot:  # before the run, not after it: a bad path must not cost the results
        from host_sdk.io.atomic import check_output

        check_output(args.plot, "--plot", [args.rig], args.force)
        if not args.plot.lower().endswith(".png"):
            raise UsageError(f"--plot {args.plot}: the plot is a PNG image; give a name ending in .png")
    if args.rate is not None:  # before the rig is built at that rate
        check_strobe_timing(args.rate, rate_name="--rate")
    with _open_rig(args) as rig:
        check_strobe_timing(rig.rate_hz, max(1, round(rig.rate_hz * args.seconds)),
                            rate_name="--rate" if args.rate is not None else f"{args.rig}: rate",
                            count_name=f"--seconds {args.seconds:g} at {rig.rate_hz:g} Hz: strobes")
        bar = None
        if sys.stderr.isatty() and not args.json:
            from tqdm import tqdm

            bar = tqdm(total=round(rig.rate_hz * args.seconds), unit="strobe", file=sys.stderr, leave=False)

        def progress(done: int, total: int) -> None:
            if bar is not None:
                bar.update(done - bar.n)

        try:
            # A diagnostic waits for late frames rather than call them dropped (sync_capture's deadline).
            cap = capture(rig.board, rig.cameras, rate_hz=rig.rate_hz, seconds=args.seconds, progress=progress)
        finally:
            if bar is not None:
                bar.close()
    decoder = TimecodeDecoder(cap.period_ns)
    records = [raw.record(decoder) for raw in cap.cameras]
    th = Thresholds(max_skew_us=args.max_skew_us, max_board_drift_ppm=args.max_drift_ppm,
                    max_latency_ms=args.max_latency_ms)
    report = analyze(cap.strobes, cap.pongs, records, rate_hz=cap.rate_hz, expected=cap.expected,
                     thresholds=th, board_error=cap.board_error, association=cap.association)
    if args.plot:
        from host_sdk.plots import plot_sync_report

        plot_sync_report(report, args.plot)
    emit(report.as_dict(), args.json, _lines(report))
    return 0 if report.verdict == "PASS" else 1


def _fmt(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def _rate(ppm, sigma) -> str:
    """A clock's rate estimate with its standard error: "+500.3 ± 2.1"."""
    if ppm is None:
        return "-"
    return format(ppm, "+.1f") + ("" if sigma is None else " ± " + format(sigma, ".2g" if sigma < 1 else ".1f"))


def _lines(report) -> list[str]:
    out = [f"{'camera':8s} {'verdict':8s} {'recv':>6s} {'drop':>5s} {'dup':>4s} {'tc err':>6s} "
           f"{'res p50':>8s} {'res p99':>8s} {'offset':>8s} {'skew':>7s} {'drift ppm ± σ':>17s}"]
    for v in report.cameras:
        out.append(f"{v.name:8s} {v.verdict:8s} {v.received:6d} {v.dropped:5d} {v.duplicated:4d} "
                   f"{v.timecode_mismatches:6d} {_fmt(v.residual_us_p50, '8.1f')} {_fmt(v.residual_us_p99, '8.1f')} "
                   f"{_fmt(v.exposure_offset_us, '8.1f')} {_fmt(v.skew_us, '+7.1f')} "
                   f"{_rate(v.drift_ppm, v.drift_sigma_ppm):>17s}")
    out.append(f"board drift {_rate(report.board_drift_ppm, report.board_drift_sigma_ppm)} ppm (1 σ), host latency p99 "
               f"{_fmt(report.host_latency_ms_p99, '.1f')} ms; {report.strobes_received} of "
               f"{report.strobes_expected} strobes")
    out.append(f"{report.verdict}" + ("" if not report.reasons else ": " + "; ".join(report.reasons)))
    return out
