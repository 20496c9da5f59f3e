"""The 3D components' 2D figures: camera frames lost, and frames not following the strobes, per
thousand over the last second of framesets (the protocol asks for the last 0.5 to 1.0 s).

    rates = FrameRates(cameras=4, window=round(rate_hz))
    drop, out_of_sync = rates.add(capture.missing_reasons(fs.strobe.seq))

From the capture's reason for each camera a frameset went out without (sync.types.MISSING_*):
a camera that does not follow the strobes (free-running, another rate) is out of sync; any
other reason (dropped by the device or link, shed by the host, gone, past its deadline) is a
frame lost.
"""

from __future__ import annotations

import collections

from sync.types import MISSING_UNSYNCED

__all__ = ["FrameRates"]


class FrameRates:
    """Per-frameset missing reasons in, (drop, out-of-sync) per thousand camera frames out.
    cameras: the rig's camera count; window: framesets judged (one second's worth)."""

    def __init__(self, cameras: int, window: int):
        self.cameras = max(1, int(cameras))
        self._recent: collections.deque = collections.deque(maxlen=max(1, int(window)))
        self._drop = 0
        self._unsynced = 0

    def add(self, reasons: dict) -> tuple[int, int]:
        """reasons: camera -> MISSING_* of one frameset -> the rates with it, 0..1000 each."""
        unsynced = sum(r == MISSING_UNSYNCED for r in reasons.values())
        drop = len(reasons) - unsynced
        if len(self._recent) == self._recent.maxlen:
            old_drop, old_unsynced = self._recent[0]
            self._drop -= old_drop
            self._unsynced -= old_unsynced
        self._recent.append((drop, unsynced))
        self._drop += drop
        self._unsynced += unsynced
        frames = self.cameras * len(self._recent)
        return round(1000 * self._drop / frames), round(1000 * self._unsynced / frames)
