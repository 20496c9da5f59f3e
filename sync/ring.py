"""A fixed-capacity ring of numeric rows whose contents are always one contiguous array.

The online associator keeps each camera's recent (device, board) pairs for its clock fit
and its arrival-drift check, refitting every few dozen frames.  A deque of tuples turned
into an array at every refit costs more than the fit itself; this ring writes rows into a
buffer of twice its capacity and, when the write position reaches the end, moves the
newest rows back to the front (one copy per ``capacity`` rows), so the contents, oldest
first, are always a view ``buf[end - n:end]``: no copy, no per-row Python objects.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Ring"]


class Ring:
    """The last ``capacity`` rows of ``width`` values each, of one dtype, oldest first.

    append(*row) adds one row (dropping the oldest when full); extend(a) adds an (m, width)
    array; view() is the (n, width) contents, a view valid until the next append.
    """

    __slots__ = ("capacity", "_buf", "_end", "_n")

    def __init__(self, capacity: int, width: int, dtype=np.float64):
        if capacity < 1 or width < 1:
            raise ValueError(f"Ring needs capacity and width >= 1, got {capacity} and {width}")
        self.capacity = int(capacity)
        self._buf = np.zeros((2 * self.capacity, int(width)), dtype=dtype)
        self._end = 0
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def clear(self) -> None:
        self._end = 0
        self._n = 0

    def append(self, *row) -> None:
        if self._end == len(self._buf):
            keep = self.capacity - 1
            self._buf[:keep] = self._buf[self._end - keep:self._end]
            self._end = keep
            self._n = min(self._n, keep)
        self._buf[self._end] = row
        self._end += 1
        if self._n < self.capacity:
            self._n += 1

    def extend(self, rows) -> None:
        """Add an (m, width) array (or a sequence of rows), oldest first."""
        for row in np.asarray(rows, dtype=self._buf.dtype).reshape(-1, self._buf.shape[1])[-self.capacity:]:
            self.append(*row)

    def view(self) -> np.ndarray:
        """(n, width) rows, oldest first: a view into the ring (copy it to keep it past the next append)."""
        return self._buf[self._end - self._n:self._end]
