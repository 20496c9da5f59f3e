"""`mocap-rig board info|ping|status|strobe`: talk to one trigger board."""

from __future__ import annotations

import statistics
import sys
from dataclasses import asdict

from host_sdk.board import TriggerBoard
from host_sdk.board.errors import BoardDisconnected, BoardTimeout
from host_sdk.errors import UsageError
from sync.clock import fit_board_clock
from sync.report import clock_figure

from .common import add_board_arg, emit


def add_parser(sub) -> None:
    p = sub.add_parser("board", help="talk to a trigger board")
    bsub = p.add_subparsers(dest="board_command", metavar="ACTION")
    bsub.required = True
    for name, func, help_ in (("info", run_info, "firmware and protocol version, board id, channels"),
                              ("status", run_status, "state and counters"),
                              ("ping", run_ping, "round trip and clock offset"),
                              ("stop", run_stop, "stop a board left strobing (e.g. by a client that was killed)")):
        q = bsub.add_parser(name, help=help_)
        add_board_arg(q)
        q.add_argument("--json", action="store_true", help="print JSON")
        if name == "ping":
            q.add_argument("--count", type=int, default=10, help="number of pings (default 10)")
        q.set_defaults(func=func)
    s = bsub.add_parser("strobe", help="run N strobes and report what arrived")
    add_board_arg(s)
    s.add_argument("--rate", type=float, required=True, help="strobe rate, Hz")
    s.add_argument("--count", type=int, required=True, help="number of strobes")
    s.add_argument("--pulse-us", type=float, default=None, help="pulse width, µs (default min(100, period/2))")
    s.add_argument("--stop-first", action="store_true", help="stop a run left going on the board before starting")
    s.add_argument("--json", action="store_true", help="print JSON")
    s.set_defaults(func=run_strobe)


def run_info(args) -> int:
    with TriggerBoard.open(args.board) as board:
        info = board.info
    d = asdict(info)
    emit(d, args.json, [f"board     {info.board_id}",
                        f"protocol  {info.protocol[0]}.{info.protocol[1]}",
                        f"firmware  {'.'.join(map(str, info.firmware))}",
                        f"channels  {info.channels}",
                        f"clock     {info.clock_hz / 1e6:g} MHz"])
    return 0


def run_status(args) -> int:
    with TriggerBoard.open(args.board) as board:
        st = board.status()
    d = asdict(st)
    emit(d, args.json, [f"{k:12s} {v}" for k, v in d.items()])
    return 0


def run_stop(args) -> int:
    with TriggerBoard.open(args.board) as board:
        was = board.status().state
        board.stop()
        st = board.status()
    emit({"was": was, "state": st.state, "strobes": st.strobes}, args.json,
         [f"board was {was}, now {st.state}" + (f" after {st.strobes} strobes" if was != "IDLE" else "")])
    return 0


def run_ping(args) -> int:
    if args.count < 1:
        raise UsageError(f"--count must be at least 1, got {args.count}")
    with TriggerBoard.open(args.board) as board:
        pongs = [board.ping() for _ in range(args.count)]
    rtts = [p.rtt_us for p in pongs]
    best = min(pongs, key=lambda p: p.rtt_us)
    clock = clock_figure(fit_board_clock(pongs))
    d = {"count": len(pongs), "rtt_us": {"min": min(rtts), "median": statistics.median(rtts), "max": max(rtts)},
         "offset_us": best.offset_us, "clock": clock}
    bound = clock["offset_asymmetry_bound_us"]
    emit(d, args.json, [f"{len(pongs)} pings: rtt min {min(rtts):.0f} µs, median {statistics.median(rtts):.0f} µs, "
                        f"max {max(rtts):.0f} µs; board − host offset {best.offset_us:.0f} µs (min-rtt ping)",
                        "offset error: ±%s µs (1σ) on a symmetric link, and up to %s µs more from a difference "
                        "between the request and reply delays, which pings cannot see"
                        % (_num(clock["offset_uncertainty_us"]), _num(bound))])
    return 0


def _num(x) -> str:
    return "-" if x is None else f"{x:.1f}"


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="strobe", file=sys.stderr, leave=False)


def run_strobe(args) -> int:
    from host_sdk.board.limits import check_strobe_timing

    check_strobe_timing(args.rate, args.count, None if args.pulse_us is None else args.pulse_us * 1e-6,
                        rate_name="--rate", count_name="--count", pulse_name="--pulse-us", pulse_scale=1e6)
    received = []
    error = None
    timeout = max(1.0, 5.0 / args.rate)
    with TriggerBoard.open(args.board) as board:
        if args.stop_first:
            board.stop()
            for _ in board.strobes():  # the old run's last strobes, up to the STOP: not this run's
                pass
        cfg = board.configure(rate_hz=args.rate, count=args.count,
                              pulse_s=args.pulse_us * 1e-6 if args.pulse_us is not None else None)
        bar = _progress(args.count, sys.stderr.isatty() and not args.json)
        board.start()
        try:
            for s in board.strobes(timeout=timeout):
                received.append(s)
                if bar is not None:
                    bar.update(1)
        except (BoardTimeout, BoardDisconnected) as exc:
            error = str(exc)  # report what did arrive before failing
        finally:
            if bar is not None:
                bar.close()
        stats = board.stats
    period_us = cfg["period_ns"] / 1e3
    deltas = [b.t_board_us - a.t_board_us for a, b in zip(received, received[1:]) if b.seq == a.seq + 1]
    errors = [d - period_us for d in deltas]
    seqs = [s.seq for s in received]
    report = {
        "board": args.board,
        "rate_hz": args.rate,
        "requested": args.count,
        "received": len(received),
        "lost": args.count - len(set(seqs)),
        "duplicates": len(seqs) - len(set(seqs)),
        "contiguous": seqs == list(range(len(seqs))),
        "period_us": {
            "requested": period_us,
            "mean": statistics.fmean(deltas) if deltas else None,
            "mean_error": statistics.fmean(errors) if errors else None,
            "worst_abs_error": max(abs(e) for e in errors) if errors else None,
        },
        "bad_frames": stats.bad_frames,
        "error": error,
    }
    p = report["period_us"]
    lines = [f"{report['received']} of {args.count} strobes received, {report['lost']} lost"]
    if deltas:
        lines.append(f"period {p['mean']:.3f} µs (requested {period_us:.3f}), mean error {p['mean_error']:+.3f} µs, "
                     f"worst {p['worst_abs_error']:.1f} µs")
    if error:
        lines.append(f"stopped early: {error}")
    emit(report, args.json, lines)
    return 0 if report["lost"] == 0 and not error else 1
