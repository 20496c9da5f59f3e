"""Types that cross package lines (see DESIGN.md). Plain and serialisable: no host state."""

from __future__ import annotations

from typing import Any, NamedTuple


class Strobe(NamedTuple):
    """One trigger edge as the board reported it.

    seq: strobe number in its run (0 at START), extended past the board's u32 wrap.
    t_board_us: board time of the edge, 64-bit µs since the board's epoch.
    """

    seq: int
    t_board_us: int


class Frame(NamedTuple):
    """One image as a camera delivered it, before association with a strobe.

    seq: the camera's own frame counter (as the device reports it).
    t_device_us: the device's timestamp of the exposure in µs on the device's clock, raw
        (it may wrap; sync.clock unwraps it).
    t_host_ns: host time.monotonic_ns() when the frame reached the host.
    image: (H, W) uint8, or None when only metadata is kept.
    """

    camera: str
    seq: int
    t_device_us: int
    t_host_ns: int
    image: Any = None
