"""Ctrl-C held off while the capture loop changes state, then raised where nothing is in hand.

A KeyboardInterrupt lands wherever the main thread is. Inside the loop's work it left what
was taken from the grab rings and the strobe queue, or a frame the associator had just
released, in no one's hands: a frame lost and then reported as the camera's drop, or
framesets never written. Inside ``deferred_interrupt()`` a SIGINT is only noted, and raised
as KeyboardInterrupt when the block ends; outside, Ctrl-C acts at once, as before.
"""

from __future__ import annotations

import signal
import threading

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class DeferredInterrupt:
    """Re-entrant; a no-op off the main thread, or for a signal someone else handles."""

    def __init__(self) -> None:
        self._depth = 0
        self._pending = False
        self._installed: list = []
        self.noted = 0  # signals held off so far

    def _note(self, signum, frame) -> None:
        self._pending = True
        self.noted += 1

    def __enter__(self) -> "DeferredInterrupt":
        if self._depth == 0 and threading.current_thread() is threading.main_thread():
            # SIGTERM too, where the CLI made it raise KeyboardInterrupt as SIGINT does
            self._installed = [s for s in _SIGNALS if signal.getsignal(s) is signal.default_int_handler]
            for s in self._installed:
                signal.signal(s, self._note)
        self._depth += 1
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self._depth -= 1
        if self._depth or not self._installed:
            return
        for s in self._installed:
            signal.signal(s, signal.default_int_handler)
        self._installed = []
        if self._pending:
            self._pending = False
            if exc_type is None:
                raise KeyboardInterrupt
