"""`mocap-rig`: the command line. Each command group lives in its own module."""

from __future__ import annotations

import argparse
import logging
import os
import sys

from host_sdk.board.errors import BoardError
from host_sdk.cameras.base import CameraError
from sync.errors import SyncError

from . import board as board_cmds
from . import calibrate as calibrate_cmds
from . import devices as devices_cmds
from . import record as record_cmds
from . import sim as sim_cmds
from . import sync_test as sync_test_cmds
from . import take as take_cmds

log = logging.getLogger("mocap_rig")


class UserError(Exception):
    """Bad input on the command line: shown as one line, no traceback."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mocap-rig", description="Synchronized optical motion capture rig")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module in (sim_cmds, devices_cmds, board_cmds, sync_test_cmds, calibrate_cmds, record_cmds, take_cmds):
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * args.verbose
    logging.basicConfig(level=max(level, logging.DEBUG), format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:
        # The reader went away (`| head`): not an error of ours; keep Python from complaining at exit.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (BoardError, CameraError, SyncError, ValueError, OSError) as exc:
        print(f"mocap-rig: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("mocap-rig: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # python -m host_sdk.cli.main
    sys.exit(main())
