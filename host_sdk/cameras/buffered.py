"""The buffering every camera backend needs, for a backend of your own.

    class MyCamera(BufferedCamera):
        def __init__(self, url):
            super().__init__(CameraInfo("cam0", url, 1280, 800, hardware_sync=True))
            self.device = my_sdk.open(url)
            self.device.on_frame(lambda f: self.deliver(Frame(self.info.name, f.counter, f.t_us,
                                                              time.monotonic_ns(), f.pixels)))

``deliver(frame)`` from the device's own thread; ``read(timeout)`` (the grab thread's) waits
on a bounded queue. Frames beyond ``max_frames`` unread are dropped oldest-first and counted
(``dropped``), as a device's own buffer would. ``disconnect(why)`` marks the device gone:
frames already delivered are still read, then ``read`` raises CameraDisconnected. Override
``configure``, and ``on_start``/``on_stop``/``on_close`` for the device's own calls. A backend
the trigger board drives in software defines ``attach_board(board)`` and listens to the
board's strobes (``TriggerBoard.add_strobe_listener``); a rig file's cameras get it called.
"""

from __future__ import annotations

import collections
import logging
import threading

from sync.types import Frame

from .base import CameraDisconnected, CameraError, CameraInfo

log = logging.getLogger(__name__)


class BufferedCamera:
    """A Camera (host_sdk.cameras.base) whose frames come in through deliver(); see the module doc."""

    def __init__(self, info: CameraInfo, *, max_frames: int = 1024):
        if max_frames < 1:
            raise CameraError(f"max_frames must be at least 1, got {max_frames}")
        self.info = info
        self.max_frames = max_frames
        self.delivered = 0   # frames handed to deliver() while running
        self.dropped = 0     # delivered but pushed out unread (the queue was full)
        self._q: collections.deque[Frame] = collections.deque()
        self._cv = threading.Condition()
        self._running = False
        self._closed = False
        self._gone: str | None = None

    # ---------------------------------------------------------------- for the backend
    def deliver(self, frame: Frame) -> bool:
        """Queue a frame the device produced (any thread). False when not running: it is discarded."""
        with self._cv:
            if not self._running or self._gone is not None:
                return False
            if len(self._q) >= self.max_frames:
                self._q.popleft()
                self.dropped += 1
            self._q.append(frame)
            self.delivered += 1
            self._cv.notify()
        return True

    def disconnect(self, why: str) -> None:
        """The device went away: read() hands out what is queued, then raises CameraDisconnected(why)."""
        with self._cv:
            if self._gone is None:
                self._gone = why
                log.warning("camera %s: %s", self.info.name, why)
            self._cv.notify_all()

    def on_start(self) -> None:
        """Start the device's stream (override)."""

    def on_stop(self) -> None:
        """Stop the device's stream (override)."""

    def on_close(self) -> None:
        """Release the device (override)."""

    # ---------------------------------------------------------------- the Camera interface
    def configure(self, *, exposure_us: float | None = None, gain: float | None = None,
                  external_trigger: bool = True) -> None:
        """Nothing to set by default; a backend with settings overrides this."""

    def start(self) -> None:
        if self._closed:
            raise CameraDisconnected(f"camera {self.info.name} is closed")
        with self._cv:
            self._running = True
        self.on_start()

    def stop(self) -> None:
        with self._cv:
            if not self._running:
                return
            self._running = False
        self.on_stop()

    def read(self, timeout: float) -> Frame | None:
        with self._cv:
            if not self._q and self._gone is None and timeout > 0:
                self._cv.wait_for(lambda: self._q or self._gone is not None, timeout)
            if self._q:
                return self._q.popleft()
            if self._gone is not None:
                raise CameraDisconnected(self._gone)
            return None

    def close(self) -> None:
        if self._closed:
            return
        self.stop()
        self._closed = True
        self.on_close()
