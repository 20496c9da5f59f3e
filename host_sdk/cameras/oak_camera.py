"""The OAK camera behind the Camera interface.

OakCamera reads a depthai MessageQueue of GRAY8 ImgFrames; where that queue comes from is a
`connect(settings) -> OakStream` callable: oak_device.OakSocket on a real device (one shared
device and pipeline per MXID), or anything that hands over real depthai queues (the tests).
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import threading
import time
from typing import Callable

import depthai as dai

from sync.types import Frame

from .base import CameraDisconnected, CameraError, CameraInfo
from .oak import OakSettings
from .oak_convert import iso_of, read_frame, to_frame
from .oak_device import OakStream

log = logging.getLogger(__name__)


class OakCamera:
    """An OAK camera socket (see base.Camera). Pipeline built on start(), since depthai fixes
    the trigger mode and initial exposure when the pipeline starts."""

    def __init__(self, url: str, name: str, settings: OakSettings, connect: Callable[..., OakStream]):
        self._url = url
        self._settings = settings
        self._connect = connect
        self._trigger_mode = settings.trigger if settings.trigger != "off" else "snapshot"
        self.info = CameraInfo(name, url, settings.size[0], settings.size[1], hardware_sync=settings.trigger != "off",
                               model=f"Luxonis OAK {settings.socket} (depthai {dai.__version__})")
        self._lock = threading.Lock()
        self._stream: OakStream | None = None
        self._pending: collections.deque[Frame] = collections.deque()  # drained at stop()
        self._closed = False

    def configure(self, *, exposure_us: float | None = None, gain: float | None = None,
                  external_trigger: bool = True) -> None:
        """Manual exposure (µs), gain (linear, 1 = ISO 100) and FSIN trigger on or off.

        While running only exposure and gain change (a CameraControl sent to the camera);
        the trigger mode is part of the pipeline: stop() first.
        """
        s = self._settings
        if exposure_us is not None and not 1 <= exposure_us <= 1e6:
            raise CameraError(f"exposure {exposure_us} µs is outside 1..1e6 µs")
        iso = iso_of(gain if gain is not None else s.gain)
        trigger = self._trigger_mode if external_trigger else "off"
        stream = self._stream
        if stream is not None and trigger != s.trigger:
            raise CameraError(f"{self._url}: the trigger mode is fixed while running; stop() before changing it")
        s.exposure_us = exposure_us if exposure_us is not None else s.exposure_us
        s.gain = gain if gain is not None else s.gain
        s.trigger = trigger
        self.info = dataclasses.replace(self.info, hardware_sync=trigger != "off")
        if stream is not None and stream.control is not None and s.exposure_us is not None:
            ctrl = dai.CameraControl()
            ctrl.setManualExposure(int(round(s.exposure_us)), iso)
            stream.control.send(ctrl)

    def start(self) -> None:
        with self._lock:
            if self._closed:
                raise CameraDisconnected(f"{self._url} is closed")
            if self._stream is not None:
                return
            self._stream = self._connect(self._settings)
        log.info("%s streaming %dx%d GRAY8, trigger %s", self._url, *self._settings.size, self._settings.trigger)

    def stop(self) -> None:
        with self._lock:
            stream, self._stream = self._stream, None
        if stream is None:
            return
        try:
            for msg in stream.queue.tryGetAll():  # delivered before stop: still readable
                if isinstance(msg, dai.ImgFrame):
                    self._pending.append(to_frame(msg, self.info.name))
        except (dai.MessageQueue.QueueException, RuntimeError):
            pass  # already closed: nothing left to keep
        stream.stop()

    def read(self, timeout: float) -> Frame | None:
        if self._pending:
            return self._pending.popleft()
        stream = self._stream
        if stream is None:
            if self._closed:
                raise CameraDisconnected(f"{self._url} is closed")
            time.sleep(max(timeout, 0.0))  # stopped: nothing will come
            return None
        queue = stream.queue
        try:
            return read_frame(queue, timeout, self.info.name, self._url)
        except CameraDisconnected:
            if (self._stream is stream and stream.queue is queue) or self._closed:
                raise
            # stop() on another thread closed the queue under us (a stop, not a disconnect),
            # or another socket of the device restarted the pipeline and replaced the queue.
            return self._pending.popleft() if self._pending else None

    def close(self) -> None:
        if self._closed:
            return
        self.stop()
        self._closed = True
        close = getattr(self._connect, "close", None)
        if close is not None:
            close()
