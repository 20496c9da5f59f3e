"""`mocap-rig take ...`: look into recorded takes."""

from __future__ import annotations

from host_sdk.io.take import Take

from .common import emit


def add_parser(sub) -> None:
    p = sub.add_parser("take", help="inspect recorded takes")
    tsub = p.add_subparsers(dest="take_command", metavar="ACTION")
    tsub.required = True
    i = tsub.add_parser("info", help="what a take holds: framesets, cameras, gaps, whether its tail was torn")
    i.add_argument("take", metavar="TAKE", help="a take file written by `mocap-rig record`")
    i.add_argument("--json", action="store_true", help="print one JSON object")
    i.set_defaults(func=run_info)


def run_info(args) -> int:
    info = Take.open(args.take).info()
    emit(info, args.json, _lines(info))
    return 0


def _lines(d: dict) -> list[str]:
    end = "ended cleanly" if d["ended_cleanly"] else \
        f"no end record: the capture failed ({d['capture_error']})" if d.get("capture_error") else \
        "no end record (the recording was cut off)"
    tail = f"; torn tail: {d['tail']}, {d['dropped_bytes']} bytes dropped" if d["truncated"] else ""
    if d["corrupt"]:
        spans = ", ".join(f"{c['start']}..{c['end']}" for c in d["corrupt"][:5]) + (" ..." if len(d["corrupt"]) > 5 else "")
        tail += (f"; corrupt: {d['corrupt_bytes']} damaged bytes skipped in {len(d['corrupt'])} range(s) "
                 f"(bytes {spans}), the records after them kept")
    rate = f" at {d['rate_hz']:.1f} Hz" if d["rate_hz"] else ""
    out = [f"{d['path']}: take format {d['version']}, {d['records']} records, {end}{tail}",
           f"{d['strobes']} strobes{rate} over {d['duration_s']:.3f} s; {d['framesets']} framesets, "
           f"{d['complete_framesets']} complete; raw frames: {'yes' if d['raw_frames'] else 'no'}",
           f"{'camera':10s} {'frames':>7s} {'missing':>7s} {'dropped':>7s} {'host':>5s} {'unplug':>6s} "
           f"{'timeout':>7s} {'unsync':>6s} {'gaps':>5s} {'longest':>7s} {'late':>5s} {'detected':>8s} {'markers':>8s}"]
    for name, c in d["cameras"].items():
        m = c["missing_by_reason"]
        out.append(f"{name:10s} {c['frames']:7d} {c['missing']:7d} {m['dropped']:7d} {m['host_buffer']:5d} "
                   f"{m['disconnected']:6d} {m['timeout']:7d} {m['unsynced']:6d} {c['gaps']:5d} {c['longest_gap']:7d} "
                   f"{c['extra_frames']['late']:5d} {c['detections']['frames']:8d} {c['detections']['markers']:8d}")
        for e in c["events"]:
            if e["kind"] == "disconnected":
                out.append(f"  {name} disconnected at strobe {e.get('strobe_seq')}: {e.get('error')}")
    detected = sum(c["detections"]["frames"] for c in d["cameras"].values())
    out.append(f"detections: {d['detections']} markers in {detected} frames" if detected else
               "detections: none (record with --detect to detect markers)")
    return out
