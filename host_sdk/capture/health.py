"""Is the capture keeping up? Per camera, the framesets of the last half second of strobes.

A camera whose frames mostly miss their framesets (the deadline passed, or the host's grab
ring was full) is falling behind: the host (a slow detector, an overloaded machine) or the
camera's own link. The capture loop feeds every frameset it hands out and every frame it
drains; this says so in a warning with the figures, at most once a ``repeat_s`` per camera,
and the stats carry it (``timing``: "ok" or "late", never quietly "ok").
"""

from __future__ import annotations

import collections
import logging
import time
from dataclasses import dataclass

from sync.types import MISSING_HOST_BUFFER, MISSING_TIMEOUT

log = logging.getLogger("host_sdk.capture")

BEHIND_REASONS = (MISSING_TIMEOUT, MISSING_HOST_BUFFER)


@dataclass
class CameraTiming:
    """One camera's timing over the capture."""

    timing: str = "ok"               # "late" once its frames mostly missed their framesets
    late_windows: int = 0            # warnings given (one per repeat_s at most)
    worst_fraction: float = 0.0      # the largest share of a window missed by timeout or host buffer
    lag_s_max: float = 0.0           # longest a frame waited between its host stamp and the capture loop
    first_late_seq: int | None = None  # strobe of the frameset that tipped the first window


class TimingMonitor:
    """Frameset outcomes in, warnings and ``CameraTiming`` out. Single-threaded (the capture loop).

    window: framesets per judgement (half a second of strobes); fraction: the share of a
    window missed by timeout or host buffer that counts as falling behind.
    """

    def __init__(self, cameras: list[str], rate_hz: float, deadline_s: float, *, fraction: float = 0.5,
                 repeat_s: float = 5.0):
        self.window = max(8, round(rate_hz / 2))
        self.fraction = fraction
        self.deadline_s = deadline_s
        self.repeat_s = repeat_s
        self.cameras = {c: CameraTiming() for c in cameras}
        self._recent = {c: collections.deque(maxlen=self.window) for c in cameras}
        self._missed = {c: 0 for c in cameras}  # behind in the window, kept as it slides
        self._lag_now = {c: 0.0 for c in cameras}
        self._next_warn = {c: 0.0 for c in cameras}

    def frames_drained(self, camera: str, oldest_host_ns: int, now_ns: int) -> None:
        """The oldest frame of a batch the loop drained from the camera's grab ring."""
        lag = max(0.0, (now_ns - oldest_host_ns) / 1e9)
        self._lag_now[camera] = lag
        t = self.cameras[camera]
        t.lag_s_max = max(t.lag_s_max, lag)

    def frameset_out(self, seq: int, reasons: dict, late: dict) -> None:
        """A frameset went out: reasons (missing camera -> MISSING_*); late: camera -> LATE frames so far."""
        for camera, recent in self._recent.items():
            missed = reasons.get(camera) in BEHIND_REASONS
            if len(recent) == self.window:
                self._missed[camera] -= recent[0]  # the one the append pushes out
            recent.append(missed)
            self._missed[camera] += missed
            if len(recent) < self.window:
                continue
            share = self._missed[camera] / self.window
            t = self.cameras[camera]
            t.worst_fraction = max(t.worst_fraction, share)
            if share <= self.fraction:
                continue
            if t.timing == "ok":
                t.timing, t.first_late_seq = "late", seq
            now = time.monotonic()
            if now < self._next_warn[camera]:
                continue
            self._next_warn[camera] = now + self.repeat_s
            t.late_windows += 1
            log.warning("camera %s is falling behind: %d of the last %d framesets (to strobe %d) went out without its "
                        "frame (deadline %.2f s passed or the grab ring was full); %d of its frames came late so far, "
                        "and its latest frames reached the capture loop %.2f s after the camera delivered them "
                        "(a detector or the machine too slow for the rate, or a slow camera link)",
                        camera, self._missed[camera], self.window, seq, self.deadline_s, late.get(camera, 0),
                        self._lag_now[camera])

    def stats(self) -> dict:
        return {c: {"timing": t.timing, "late_windows": t.late_windows, "worst_fraction": round(t.worst_fraction, 3),
                    "lag_s_max": round(t.lag_s_max, 4), "first_late_seq": t.first_late_seq}
                for c, t in self.cameras.items()}
