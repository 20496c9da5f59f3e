"""What every reader of a user's file checks before it parses: a regular file, not nested too deep.

A FIFO, a device or a socket given as an input would block the reader forever (or feed it
without end), so each is refused by name before it is opened for reading. A value nested
thousands deep in TOML or JSON would exhaust the parser's recursion, so the depth is counted
(outside strings and comments) before the parser sees the text.
"""

from __future__ import annotations

import os
import re
import stat

import numpy as np

__all__ = ["MAX_NESTING", "check_input", "read_input", "check_nesting"]

MAX_NESTING = 64  # no rig, calibration or take record nests beyond 4; a parser's recursion copes with far more

_SPECIAL = ((stat.S_ISFIFO, "a named pipe (FIFO)"), (stat.S_ISCHR, "a character device"),
            (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))
_FOLDER = ((stat.S_ISDIR, "a folder"),)


def _refuse(mode: int, path: str | os.PathLike, kind: str, error: type[Exception], folders: bool = True) -> None:
    for test, what in _SPECIAL + (_FOLDER if folders else ()):
        if test(mode):
            a = "an" if kind[:1].lower() in "aeiou" else "a"
            raise error(f"{os.fspath(path)} is {what}, not {a} {kind} file; give the path of a regular {kind} file")


def check_input(path: str | os.PathLike, kind: str, error: type[Exception]) -> None:
    """Raise error (one line) when path is a FIFO, device or socket; a missing or unreadable path,
    or a folder, is left to the reader, which says so in its own words."""
    try:
        mode = os.stat(path).st_mode  # stat never blocks, where open() on a FIFO waits for a writer
    except (OSError, ValueError):
        return
    _refuse(mode, path, kind, error, folders=False)


def read_input(path: str | os.PathLike, kind: str, error: type[Exception]) -> bytes:
    """The whole of a regular file; a special file refused without blocking, any OSError as error."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
    except FileNotFoundError:
        raise error(f"cannot read {kind} file {os.fspath(path)}: no such file; check the path") from None
    except OSError as exc:
        raise error(f"cannot read {kind} file {os.fspath(path)}: {exc.strerror}") from None
    with os.fdopen(fd, "rb") as f:
        _refuse(os.fstat(fd).st_mode, path, kind, error)
        try:
            return f.read()
        except OSError as exc:
            raise error(f"cannot read {kind} file {os.fspath(path)}: {exc.strerror}") from None


# Strings and comments, whose brackets do not nest: TOML's four string forms and # comments, JSON's "...".
_TOML_OPAQUE = re.compile(r'"""(?:[^\\]|\\[\s\S])*?"""|\'\'\'[\s\S]*?\'\'\'|"(?:[^"\\\n]|\\.)*"|\'[^\'\n]*\'|#[^\n]*')
_JSON_OPAQUE = re.compile(r'"(?:[^"\\]|\\.)*"')


def check_nesting(text: str | bytes, source: str, error: type[Exception], *, toml: bool,
                  limit: int = MAX_NESTING, advice: str = "; the file is damaged or not one mocap-rig wrote") -> None:
    """Raise error (one line) when arrays and tables in text nest deeper than limit."""
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    if text.count("[") + text.count("{") <= limit:
        return  # cannot nest deeper than it has brackets
    bare = (_TOML_OPAQUE if toml else _JSON_OPAQUE).sub("", text).encode("utf-8", "replace")
    b = np.frombuffer(bare, np.uint8)
    step = (np.isin(b, (0x5B, 0x7B)).astype(np.int32) - np.isin(b, (0x5D, 0x7D)))
    depth = int(np.cumsum(step).max(initial=0))
    if depth > limit:
        raise error(f"{source}: values nest {depth} deep, beyond the {limit} levels a mocap-rig "
                    f"{'TOML' if toml else 'JSON'} value may have{advice}")
