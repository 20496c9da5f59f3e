"""Atomic file replacement for the files a user keeps (calibration, rig).

The new content goes to a temporary file in the target's own directory (so the rename stays on
one file system), is fsynced, then renamed over the target with os.replace, and the directory is
fsynced so that the rename itself survives a power loss. A crash at any point leaves either the
old file or the new one, never a half-written file.
"""

from __future__ import annotations

import logging
import os
import secrets
from pathlib import Path

from host_sdk.errors import UsageError

__all__ = ["atomic_write_bytes", "atomic_write_text", "check_output", "check_writable", "fsync_dir", "same_file"]

log = logging.getLogger(__name__)


def check_writable(path: str | Path, what: str = "output file") -> Path:
    """Check before any long work that path can be written: its folder exists and it is not a folder.

    Raises ValueError with a one-line message saying what to do.
    """
    path = Path(path)
    parent = path.parent
    if path.is_dir():
        raise UsageError(f"{what} {path} is a folder; give a file name")
    above = next((p for p in (parent, *parent.parents) if os.path.lexists(p)), None)  # the nearest that is there
    if above is not None and not above.is_dir():
        raise UsageError(f"{what} {path}: {above} is a file, not a folder; give a path inside a folder")
    if not parent.is_dir():
        raise UsageError(f"{what} {path}: folder {parent} does not exist; create it first")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{what} {path}: folder {parent} is not writable; choose another place")
    return path


def same_file(a: str | Path, b: str | Path) -> bool:
    """a and b name one file: the same inode (hard links, symlinks) or, if either is missing, one resolved path."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return Path(a).resolve() == Path(b).resolve()


def check_output(path: str | Path, what: str = "--out", inputs=(), force: bool = False) -> Path:
    """The one check every writing command makes before any work: path is writable (check_writable),
    is none of the command's inputs (never, even with force), and does not exist unless force.

    inputs: the paths the command reads (files only; expand folders first). Raises UsageError.
    """
    path = check_writable(path, what)
    for src in inputs:
        if src is not None and same_file(path, src):
            raise UsageError(f"{what} {path} is the input file {src}; give the output another name "
                             "(an input is never overwritten)")
    if (path.exists() or path.is_symlink()) and not force:
        raise UsageError(f"{what} {path} already exists; pass --force to replace it, or choose another name")
    if path.exists() and not path.is_file():
        raise UsageError(f"{what} {path} is not a regular file; give a file name")
    return path


def fsync_dir(folder: str | Path) -> None:
    """fsync a folder, so a file just created or renamed in it survives a power cut (best effort)."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:  # e.g. Windows cannot open a folder; the rename is still atomic there
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems refuse fsync on a folder
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Replace path's content with data atomically (see the module docstring). Returns the path.

    An existing file's permission bits are kept. OSError propagates; no temporary file is left.
    """
    path = Path(path)
    folder = path.parent
    # mode 0o666 through the umask, as open() would give a new file
    tmp = folder / f".{path.name}.{secrets.token_hex(4)}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        try:
            os.chmod(tmp, path.stat().st_mode & 0o7777)
        except FileNotFoundError:
            pass
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    fsync_dir(folder)
    log.debug("wrote %s atomically (%d bytes)", path, len(data))
    return path


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """atomic_write_bytes for text."""
    return atomic_write_bytes(path, text.encode(encoding))
