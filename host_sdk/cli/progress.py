"""Progress bars for long CLI work, on a terminal only.

The library's long functions take ``progress=``, a callable ``progress(what, done, total)``: what
is being done, and how far through it (``done`` of ``total`` steps of that stage). ``progress_bar``
gives one that draws a tqdm bar on stderr when stderr is a terminal, and does nothing otherwise
(pipes, files, --json output read by a program, tests).
"""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager
from typing import Callable, Iterator, TextIO

__all__ = ["Progress", "progress_bar"]

Progress = Callable[[str, int, int], None]


def _quiet(what: str, done: int, total: int) -> None:
    return None


@contextmanager
def progress_bar(title: str, total: int | None = None, stream: TextIO | None = None) -> Iterator[Progress]:
    """-> a progress(what, done, total) callback drawing one bar titled title; the bar is removed on exit."""
    stream = stream if stream is not None else sys.stderr
    if not getattr(stream, "isatty", lambda: False)():
        yield _quiet
        return
    from tqdm import tqdm

    # A terminal that reports no size (some pseudo-terminals do) would get an empty bar from
    # tqdm's dynamic width: give it a fixed one.
    try:
        sized = os.get_terminal_size(stream.fileno()).columns > 0
    except (AttributeError, OSError, ValueError):
        sized = False
    bar = tqdm(total=total, desc=title, file=stream, leave=False, dynamic_ncols=sized, ncols=None if sized else 80)

    def update(what: str, done: int, total: int) -> None:
        if bar.total != total:
            bar.reset(total=total)
        bar.set_description_str(f"{title}: {what}", refresh=False)
        bar.n = done
        bar.refresh()

    try:
        yield update
    finally:
        bar.close()
