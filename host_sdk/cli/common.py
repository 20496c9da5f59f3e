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


RIG_EPILOG = """\
--rig takes a rig file (TOML: its board, cameras and calibration; see README "Rig files") or a
rig spec NAME[:KEY=VALUE,...]. The simulated rig's keys, sim:KEY=VALUE,...:
  cameras=N        mock cameras (default 4)
  rate=HZ          strobe rate (default 240)
  seed=S           the layout's and noise's seed (sim intrinsics must be given the same)
  exposure_us=US   exposure of every camera (default 500)
  scene=NAME       what the cameras film: walk (a body with 39 markers), wand (a calibration
                   wand), sweep (a studio wand take) or FILE.bvh; without a scene they see
                   only the LED timecode panel: nothing to detect markers in or calibrate from
e.g. --rig sim:scene=wand,cameras=8,rate=10
"""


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
