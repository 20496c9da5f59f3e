"""The mock trigger board's clock: a 64-bit µs counter paced by the host's monotonic clock.

board_us = start_us + floor(elapsed_host_ns * (1 + ppm * 1e-6) / 1000)

The rate is held as an integer parts-per-billion correction so the arithmetic is exact,
monotonic and free of float rounding however long the board runs.
"""

from __future__ import annotations

import time
from typing import Callable

# Non-zero by default so that host code which assumes a board clock starting at 0 shows up.
DEFAULT_START_US = 1_000_000_000
# One second before the 32-bit µs counter wraps, for tests that must cross the wrap.
NEAR_WRAP32_START_US = (1 << 32) - 1_000_000
U64 = (1 << 64) - 1


class SimClock:
    """Board time in integer µs (and ns) from host monotonic time with a ppm rate error.

    Calling the clock returns ``now_us()``, so it can be passed to ``BoardCore(clock=...)``.
    ``time_ns`` is the host clock source (``time.monotonic_ns``; tests may inject a fake).
    """

    def __init__(self, ppm: float = 0.0, start_us: int = DEFAULT_START_US,
                 time_ns: Callable[[], int] = time.monotonic_ns) -> None:
        if not 0 <= start_us <= U64:
            raise ValueError(f"start_us {start_us} is not a 64-bit µs count")
        if not -1e5 < ppm < 1e5:
            raise ValueError(f"ppm {ppm} is outside ±100000 (a ±10% rate error)")
        self.ppm = float(ppm)
        self.start_us = int(start_us)
        self._time_ns = time_ns
        self._ppb = round(ppm * 1000)
        self.epoch_host_ns = time_ns()  # host monotonic ns at board time start_us

    # ------------------------------------------------------------ host -> board

    def board_ns_at(self, host_ns: int) -> int:
        """Board time in ns (start_us * 1000 + scaled elapsed) at host monotonic ns."""
        elapsed = host_ns - self.epoch_host_ns
        return self.start_us * 1000 + elapsed + (elapsed * self._ppb) // 1_000_000_000

    def board_us_at(self, host_ns: int) -> int:
        """Board µs at host monotonic ns (``time.monotonic_ns()`` scale)."""
        return self.board_ns_at(host_ns) // 1000

    def now_ns(self) -> int:
        return self.board_ns_at(self._time_ns())

    def now_us(self) -> int:
        return self.board_us_at(self._time_ns())

    __call__ = now_us

    # ------------------------------------------------------------ board -> host

    def host_ns_at(self, board_us: int) -> int:
        """Host monotonic ns at which the board clock reads board_us (inverse of board_us_at)."""
        board_ns = board_us * 1000 - self.start_us * 1000
        # elapsed * (1e9 + ppb) / 1e9 = board_ns  ->  elapsed = board_ns * 1e9 / (1e9 + ppb), rounded up
        # so that board_us_at(host_ns_at(t)) == t.
        scale = 1_000_000_000 + self._ppb
        elapsed = -((-board_ns * 1_000_000_000) // scale)
        while self.board_ns_at(self.epoch_host_ns + elapsed) < board_ns:
            elapsed += 1
        return self.epoch_host_ns + elapsed

    def host_ns_at_board_ns(self, board_ns: int) -> int:
        """Host monotonic ns at which the board clock reads board_ns (nearest ns)."""
        scale = 1_000_000_000 + self._ppb
        return self.epoch_host_ns + ((board_ns - self.start_us * 1000) * 1_000_000_000 + scale // 2) // scale

    def host_time(self, board_us: int) -> float:
        """Host ``time.monotonic()`` seconds at which the board clock reads board_us."""
        return self.host_ns_at(board_us) / 1e9

    def host_wait_s(self, board_us: int) -> float:
        """Seconds of host time from now until the board clock reads board_us (<= 0 if past)."""
        return (self.host_ns_at(board_us) - self._time_ns()) / 1e9

    def __repr__(self) -> str:
        return f"SimClock(ppm={self.ppm}, start_us={self.start_us})"
