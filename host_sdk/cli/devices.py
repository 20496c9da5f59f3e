"""`mocap-rig devices`: what is plugged in: trigger boards and cameras."""

from __future__ import annotations

from host_sdk.board.discovery import find_boards
from host_sdk.cameras.discovery import find_cameras

from .common import emit


def add_parser(sub) -> None:
    p = sub.add_parser("devices", help="list trigger boards and cameras attached to this host")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    boards = find_boards()
    cameras = find_cameras()
    lines = [f"{b.url:40s} {b.description}" for b in boards] or ["no trigger boards found (try sim:// for the simulated board)"]
    lines += [f"{c.url:40s} {c.description}" for c in cameras] or ["no cameras found (try sim://cam0 on the simulated rig)"]
    emit({"boards": [b.as_dict() for b in boards], "cameras": [c.as_dict() for c in cameras]}, args.json, lines)
    return 0
