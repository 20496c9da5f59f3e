"""Is the capture keeping up? Per camera, the framesets of the last half second of strobes.

A camera whose frames mostly miss their framesets (the deadline passed, or the host's grab
ring was full) is falling behind: the host (a slow detector, an overloaded machine) or the
camera's own link. The capture loop feeds every frameset it hands out and every frame it
drains; this says so in a warning with the figures, at most once a ``repeat_s`` per camera,
and the stats carry it (``timing``: "ok" or "late", never quietly "ok").

A camera that lags real time (a rendered scene) is waited for, but only as far as the online
associator keeps strobes (``memory_s``): a frame that reaches the loop further behind the
newest strobe than that may find its strobe forgotten, and the camera's lock is then lost (its
framesets go out unsynced, not late). Such frames are counted (``beyond_memory``) and make the
camera "late" with a warning of their own: the host, not the camera, fell behind.
"""

from __future__ import annotations

import collections
import logging
import math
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
    behind_s_max: float = 0.0        # furthest a frame's host stamp fell behind the newest strobe
    beyond_memory: int = 0           # frames further behind than the associator keeps strobes


class TimingMonitor:
    """Frameset outcomes in, warnings and ``CameraTiming`` out. Single-threaded (the capture loop).

    window: framesets per judgement (half a second of strobes); fraction: the share of a
    window missed by timeout or host buffer that counts as falling behind.
    """

    def __init__(self, cameras: list[str], rate_hz: float, deadline_s: float, *, fraction: float = 0.5,
                 repeat_s: float = 5.0, memory_s: float = math.inf):
        self.window = max(8, round(rate_hz / 2))
        self.memory_s = memory_s
        self.fraction = fraction
        self.deadline_s = deadline_s
        self.repeat_s = repeat_s
        self.cameras = {c: CameraTiming() for c in cameras}
        self._recent = {c: collections.deque(maxlen=self.window) for c in cameras}
        self._missed = {c: 0 for c in cameras}  # behind in the window, kept as it slides
        self._lag_now = {c: 0.0 for c in cameras}
        self._next_warn = {c: 0.0 for c in cameras}
        self._next_memory_warn = {c: 0.0 for c in cameras}

    def frames_drained(self, camera: str, host_ns: list[int], now_ns: int, rig_ns: int | None = None) -> None:
        """A batch the loop drained from the camera's grab ring: its frames' host stamps (oldest
        first), the wall clock, and how far the associator's time has gone (the newest strobe's
        host ns, or the clock framesets are judged at; None: now_ns)."""
        lag = max(0.0, (now_ns - host_ns[0]) / 1e9)
        self._lag_now[camera] = lag
        t = self.cameras[camera]
        t.lag_s_max = max(t.lag_s_max, lag)
        rig_ns = now_ns if rig_ns is None else rig_ns
        behind = max(0.0, (rig_ns - host_ns[0]) / 1e9)
        t.behind_s_max = max(t.behind_s_max, behind)
        if behind <= self.memory_s:
            return
        beyond = sum((rig_ns - h) / 1e9 > self.memory_s for h in host_ns)
        t.beyond_memory += beyond
        if t.timing == "ok":
            t.timing = "late"
        if not self._may_warn(self._next_memory_warn, camera):
            return
        log.warning("camera %s is %.1f s behind the strobes, beyond the %.1f s the capture keeps strobes for late "
                    "frames: %d of its frames so far may not find their strobe (its lock is then lost and its "
                    "framesets go out unsynced). The host cannot render or read the cameras at this rate: lower "
                    "the rate or the camera count, or record fewer seconds per take",
                    camera, behind, self.memory_s, t.beyond_memory)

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
            if not self._may_warn(self._next_warn, camera):
                continue
            log.warning("camera %s is falling behind: %d of the last %d framesets (to strobe %d) went out without its "
                        "frame (deadline %.2f s passed or the grab ring was full); %d of its frames came late so far, "
                        "and its latest frames reached the capture loop %.2f s after the camera delivered them "
                        "(a detector or the machine too slow for the rate, or a slow camera link)",
                        camera, self._missed[camera], self.window, seq, self.deadline_s, late.get(camera, 0),
                        self._lag_now[camera])

    def _may_warn(self, next_at: dict, camera: str) -> bool:
        """At most one warning of a kind per repeat_s per camera (each counted in late_windows)."""
        now = time.monotonic()
        if now < next_at[camera]:
            return False
        next_at[camera] = now + self.repeat_s
        self.cameras[camera].late_windows += 1
        return True

    def stats(self) -> dict:
        return {c: {"timing": t.timing, "late_windows": t.late_windows, "worst_fraction": round(t.worst_fraction, 3),
                    "lag_s_max": round(t.lag_s_max, 4), "first_late_seq": t.first_late_seq,
                    "behind_s_max": round(t.behind_s_max, 4), "beyond_memory": t.beyond_memory}
                for c, t in self.cameras.items()}
