"""Reading the text formats (TRC, CSV, BVH): one place for what a missing or binary file says."""

from __future__ import annotations

from pathlib import Path

from .inputs import read_input

__all__ = ["read_text"]


def read_text(path: Path, kind: str, error: type[ValueError]) -> str:
    """path's UTF-8 text, or ``error`` with one line naming the file: unreadable, or not text."""
    raw = read_input(path, kind, error)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise error(f"{path} line {line}: byte {e.start} (0x{raw[e.start]:02x}) is not UTF-8 text; "
                    f"is this a {kind} file?") from None
