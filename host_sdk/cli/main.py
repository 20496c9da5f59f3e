"""`mocap-rig`: the command line. Each command group lives in its own module.

Command groups are plugins: each is an entry point of group ``mocap_rig.commands`` (this
distribution's own ones in pyproject.toml, the simulated rig's ``sim``, any other package's
alike) naming a function ``add_parser(subparsers)`` that adds its command with
``set_defaults(func=run)``; ``run(args)`` returns the exit code. A group with subcommands
takes more from group ``mocap_rig.commands.<command>`` (``common.add_subcommands``), as
``calibrate`` does.

A ``MocapRigError`` (bad input, a device that went away) and the OS errors a user causes
(a missing file, no permission) end the command with one line on stderr and exit code 1.
Anything else is a bug: its traceback is shown, with a line saying so, and exit code 70.
"""

from __future__ import annotations

import argparse
import errno
import logging
import os
import signal
import sys
import threading
import traceback

from host_sdk.errors import MocapRigError
from host_sdk.plugins import COMMANDS, PluginError

log = logging.getLogger("mocap_rig")

EXIT_USER_ERROR = 1
EXIT_BUG = 70  # sysexits' EX_SOFTWARE: an internal error
EXIT_INTERRUPTED = 130

# The OS errors a user causes and can fix: a path that is not there, not theirs, of the wrong kind, or a full disk.
USER_OS_ERRORS = (FileNotFoundError, FileExistsError, PermissionError, IsADirectoryError, NotADirectoryError)
_USER_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.ENAMETOOLONG}


# The calibration chain, on the simulated rig (with hardware: --rig studio.toml, and
# `calibrate intrinsics` on board images instead of `sim intrinsics`).
EPILOG = """\
calibrate a rig, then capture (on the simulated rig; with hardware, give your rig file as --rig):
  mocap-rig record --rig sim:scene=wand,cameras=8,rate=10 --seconds 30 --detect --out wand.take
  mocap-rig sim intrinsics --take wand.take --out intrinsics.toml
  mocap-rig calibrate wand --take wand.take --intrinsics intrinsics.toml --wand-length 500 \\
      --wand-middle 200 --out calibration.toml
  mocap-rig calibrate ground --take wand.take --calibration calibration.toml --out world.toml
  mocap-rig record --rig sim:scene=walk,cameras=8,rate=60 --seconds 5 --detect --out walk.take
  mocap-rig process walk.take --calibration world.toml --out walk.c3d

`mocap-rig COMMAND --help` for each command; `mocap-rig demo` runs the whole chain."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mocap-rig", description="Synchronized optical motion capture rig",
                                     epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    names = COMMANDS.names()
    if not names:
        raise PluginError("no mocap-rig commands are installed; reinstall mocap-rig (pip install -e .)")
    for name in names:
        COMMANDS.load(name)(sub)
    return parser


def is_user_error(exc: BaseException) -> bool:
    """An error the user caused and can fix (one line), as opposed to a bug (a traceback)."""
    if isinstance(exc, (MocapRigError, *USER_OS_ERRORS)):
        return True
    return isinstance(exc, OSError) and exc.errno in _USER_ERRNOS


def _terminate_like_interrupt() -> None:
    """SIGTERM (a service manager, `timeout`, CI) ends a command as Ctrl-C does: the board is
    stopped and a take is closed with its END record, instead of the process dying mid-write."""
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, signal.default_int_handler)


def main(argv: list[str] | None = None) -> int:
    _terminate_like_interrupt()
    try:
        parser = build_parser()  # imports every command's module: Ctrl-C often lands here
    except MocapRigError as exc:
        print(f"mocap-rig: error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("mocap-rig: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * args.verbose
    logging.basicConfig(level=max(level, logging.DEBUG), format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:
        # The reader went away (`| head`): not an error of ours; keep Python from complaining at exit.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        print("mocap-rig: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:
        if is_user_error(exc):
            print(f"mocap-rig: error: {exc}", file=sys.stderr)
            return EXIT_USER_ERROR
        traceback.print_exc()
        print(f"mocap-rig: internal error ({type(exc).__name__}): this is a bug in mocap-rig, not in your input; "
              "please report it with the traceback above", file=sys.stderr)
        return EXIT_BUG


if __name__ == "__main__":  # python -m host_sdk.cli.main
    sys.exit(main())
