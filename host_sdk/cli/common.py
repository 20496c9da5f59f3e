"""Small helpers shared by the command modules."""

from __future__ import annotations

import json
import math
import os
import sys
from typing import Any

from host_sdk.errors import UsageError
from host_sdk.plugins import COMMANDS, Registry

DEFAULT_BOARD = "sim://"


def add_board_arg(p) -> None:
    p.add_argument("--board", default=os.environ.get("MOCAP_RIG_BOARD", DEFAULT_BOARD),
                   help="board URL: serial:///dev/ttyACM0, usb://VID:PID[/SERIAL] or sim:// "
                        "(default: $MOCAP_RIG_BOARD, else sim://)")


def emit(obj: Any, as_json: bool, lines: list[str]) -> None:
    """Print one JSON object, or human-readable lines."""
    if as_json:
        json.dump(obj, sys.stdout, indent=2, sort_keys=False)
        sys.stdout.write("\n")
    else:
        for line in lines:
            print(line)
    sys.stdout.flush()


def check_positive(option: str, value: float | None, what: str) -> None:
    """A positive, finite option value (None: not given); else a one-line UsageError naming the option."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise UsageError(f"{option} must be a positive, finite {what}, got {value}")


def add_subcommands(subparsers, command: str) -> None:
    """Let plugins add subcommands to `mocap-rig COMMAND`: entry points of group ``mocap_rig.commands.COMMAND``,
    each a function add_parser(subparsers) as for a top-level command."""
    group = Registry(f"{COMMANDS.group}.{command}", f"{command} subcommand")
    for name in group.names():
        group.load(name)(subparsers)
