"""`mocap-rig devices`: what is plugged in."""

from __future__ import annotations

from host_sdk.board.discovery import find_boards

from .common import emit


def add_parser(sub) -> None:
    p = sub.add_parser("devices", help="list trigger boards attached to this host")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    boards = find_boards()
    lines = [f"{b.url:40s} {b.description}" for b in boards] or ["no trigger boards found (try sim:// for the simulated board)"]
    emit({"boards": [b.as_dict() for b in boards]}, args.json, lines)
    return 0
