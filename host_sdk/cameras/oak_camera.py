"""The OAK camera behind the Camera interface, and the thin device-only part that feeds it.

OakCamera reads a depthai MessageQueue of GRAY8 ImgFrames; where that queue comes from is a
`connect(settings, on_arrival) -> OakStream` callable, which registers on_arrival as the
queue's callback before the first frame can land. DeviceLink is the real one (boot the device, build
Camera node -> GRAY8 output on the board socket, start); everything else runs without a device.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import threading
import time
from dataclasses import dataclass
from typing import Callable

import depthai as dai

from sync.types import Frame

from .base import CameraDisconnected, CameraError, CameraInfo
from .oak import OakSettings
from .oak_convert import ArrivalStamps, apply_controls, iso_of, read_frame, to_frame

log = logging.getLogger(__name__)


@dataclass
class OakStream:
    queue: dai.MessageQueue  # ImgFrames out of the camera
    control: dai.MessageQueue | None  # CameraControl into the running camera
    stop: Callable[[], None]
    callback: int | None = None  # id of the arrival-stamping callback on queue


class DeviceLink:
    """One booted OAK device: builds and starts the camera pipeline on it. Device-only, kept thin."""

    def __init__(self, url: str, device: dai.Device):
        self.url = url
        self.device = device

    @classmethod
    def open(cls, url: str, device_id: str) -> "DeviceLink":
        found = dai.Device.getAllAvailableDevices()
        match = [d for d in found if d.getDeviceId() == device_id]
        if not match:
            ids = ", ".join(d.getDeviceId() for d in found) or "none"
            raise CameraError(f"{url}: no OAK device {device_id} on this host (found: {ids}); see 'mocap-rig devices'")
        try:
            return cls(url, dai.Device(match[0]))
        except RuntimeError as exc:
            raise CameraError(f"{url}: cannot open the device ({str(exc).splitlines()[0]}); "
                              f"is another program using it?") from None

    def __call__(self, s: OakSettings, on_arrival: Callable) -> OakStream:
        socket = getattr(dai.CameraBoardSocket, s.socket, None)
        if socket is None:
            raise CameraError(f"{self.url}: socket={s.socket!r} is not a board socket; use CAM_A, CAM_B, ...")
        pipeline = dai.Pipeline(self.device)
        cam = pipeline.create(dai.node.Camera).build(socket, sensorFps=s.fps)
        apply_controls(cam.initialControl, exposure_us=s.exposure_us, iso=iso_of(s.gain), trigger=s.trigger)
        out = cam.requestOutput(s.size, dai.ImgFrame.Type.GRAY8, fps=s.fps)
        queue = out.createOutputQueue(maxSize=s.queue_size, blocking=False)  # full: the oldest goes
        callback = queue.addCallback(on_arrival)
        control = cam.inputControl.createInputQueue()
        pipeline.start()
        return OakStream(queue, control, pipeline.stop, callback)

    def close(self) -> None:
        self.device.close()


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
        self._arrivals = ArrivalStamps()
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
            self._stream = self._connect(self._settings, self._arrivals)
        log.info("%s streaming %dx%d GRAY8, trigger %s", self._url, *self._settings.size, self._settings.trigger)

    def stop(self) -> None:
        with self._lock:
            stream, self._stream = self._stream, None
        if stream is None:
            return
        try:
            for msg in stream.queue.tryGetAll():  # delivered before stop: still readable
                if isinstance(msg, dai.ImgFrame):
                    self._pending.append(to_frame(msg, self.info.name, self._arrivals.pop(msg.getSequenceNum())))
            if stream.callback is not None:
                stream.queue.removeCallback(stream.callback)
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
        try:
            return read_frame(stream.queue, timeout, self.info.name, self._url, self._arrivals)
        except CameraDisconnected:
            if self._stream is stream or self._closed:
                raise
            # stop() on another thread closed the queue under us: a stop, not a disconnect.
            return self._pending.popleft() if self._pending else None

    def close(self) -> None:
        if self._closed:
            return
        self.stop()
        self._closed = True
        close = getattr(self._connect, "close", None)
        if close is not None:
            close()
