"""Types that cross package lines (see DESIGN.md)."""

from typing import NamedTuple


class Strobe(NamedTuple):
    """One trigger edge as the board reported it.

    seq: strobe number in its run (0 at START), extended past the board's u32 wrap.
    t_board_us: board time of the edge, 64-bit µs since the board's epoch.
    """

    seq: int
    t_board_us: int
