"""One OAK device shared by the cameras on its sockets: one dai.Device and one pipeline per MXID.

Why shared: depthai lists a device only while nothing has it open (DeviceBase::
getAllAvailableDevices skips X_LINK_BOOTED devices), so a second `oak://SAME?socket=CAM_C`
could never find the device that `?socket=CAM_B` opened. Each MXID gets one OakDevice; each
socket a camera starts becomes a Camera node in that device's pipeline (the OAK-D mono pair,
an OAK-FFC-4P's four sockets).

Why restarts reopen: depthai v3's Pipeline.stop() closes the device it runs on
(PipelineImpl::stop closes defaultDevice), so a pipeline built after a stop would land on a
closed device and raise RuntimeError. A closed device is opened again from its DeviceInfo.

A pipeline is fixed once started, so a socket starting or stopping while others run restarts
the pipeline with the new set: the running sockets' queues are replaced (their cameras read
on from the new ones) and they miss the frames of the restart, which falls before the board
strobes when a rig starts its cameras first.
"""

from __future__ import annotations

import logging
import threading
from typing import Callable

import depthai as dai

from .base import CameraError
from .oak import OakSettings

log = logging.getLogger(__name__)


class OakStream:
    """The queues of one running socket; OakDevice replaces them when it restarts the pipeline."""

    def __init__(self, queue: dai.MessageQueue | None, control: dai.MessageQueue | None, stop: Callable[[], None]):
        self.queue = queue  # ImgFrames out of the camera
        self.control = control  # CameraControl into the running camera
        self.stop = stop


# build(device, settings) -> (pipeline, {socket: (frames queue, control queue)}): the device-only part.
Builder = Callable[[object, "list[OakSettings]"], "tuple[object, dict[str, tuple]]"]


def sensor_resolution(features, s: OakSettings) -> tuple[int, int] | None:
    """The sensor mode to build a socket with; None lets depthai pick it from the output size.

    features: the device's getConnectedCameraFeatures(). With an external trigger, a
    binned mode (the OV9282's 640x400) delivers no frames (depthai-core issue 897, open), so
    a triggered socket is built at the sensor's full resolution and the ISP scales down.
    """
    if s.trigger == "off":
        return None
    for f in features:
        if f.socket.name == s.socket and (f.width, f.height) != tuple(s.size) and f.width > 0:
            return (f.width, f.height)
    return None


def build_pipeline(device, sockets: list[OakSettings]):
    """A started-later pipeline with one Camera node -> GRAY8 output per socket (device only)."""
    from .oak_convert import apply_controls, iso_of

    pipeline = dai.Pipeline(device)
    features = device.getConnectedCameraFeatures()
    queues = {}
    for s in sockets:
        socket = getattr(dai.CameraBoardSocket, s.socket, None)
        if socket is None:
            raise CameraError(f"socket={s.socket!r} is not a board socket; use CAM_A, CAM_B, ...")
        cam = pipeline.create(dai.node.Camera).build(socket, sensorResolution=sensor_resolution(features, s),
                                                     sensorFps=s.fps)
        apply_controls(cam.initialControl, exposure_us=s.exposure_us, iso=iso_of(s.gain), trigger=s.trigger)
        out = cam.requestOutput(s.size, dai.ImgFrame.Type.GRAY8, fps=s.fps)
        queue = out.createOutputQueue(maxSize=s.queue_size, blocking=False)  # full: the oldest goes
        queues[s.socket] = (queue, cam.inputControl.createInputQueue())
    return pipeline, queues


class OakDevice:
    """One OAK by MXID: its device, its pipeline, the sockets started on it."""

    _open: dict[str, "OakDevice"] = {}
    _open_lock = threading.Lock()

    def __init__(self, url: str, info, open_device: Callable, build: Builder):
        self.url = url
        self.info = info  # dai.DeviceInfo: what a closed device is opened again from
        self._open_device = open_device
        self._build = build
        self._device = self._connect()
        self._pipeline = None
        self._running: dict[str, tuple[OakSettings, OakStream]] = {}
        self._users = 0
        self._lock = threading.RLock()

    @classmethod
    def acquire(cls, url: str, device_id: str, *, find: Callable | None = None, open_device: Callable | None = None,
                build: Builder = build_pipeline) -> "OakDevice":
        """The OakDevice for device_id, opened on first use; release() it when done."""
        with cls._open_lock:
            dev = cls._open.get(device_id)
            if dev is None:
                found = (find or dai.Device.getAllAvailableDevices)()
                match = [d for d in found if d.getDeviceId() == device_id]
                if not match:
                    ids = ", ".join(d.getDeviceId() for d in found) or "none"
                    raise CameraError(f"{url}: no OAK device {device_id} on this host (found: {ids}); "
                                      f"see 'mocap-rig devices'")
                dev = cls(url, match[0], open_device or dai.Device, build)
                cls._open[device_id] = dev
            dev._users += 1
            return dev

    def _connect(self):
        try:
            return self._open_device(self.info)
        except RuntimeError as exc:
            raise CameraError(f"{self.url}: cannot open the device ({str(exc).splitlines()[0]}); "
                              f"is another program using it?") from None

    def start(self, s: OakSettings) -> OakStream:
        """Add socket s.socket to the pipeline (restarting it) and return its stream."""
        with self._lock:
            if s.socket in self._running:
                raise CameraError(f"{self.url}: socket {s.socket} is already streaming; open it once")
            stream = OakStream(None, None, lambda: self.stop(s.socket))
            self._running[s.socket] = (s, stream)
            try:
                self._restart()
            except BaseException:
                del self._running[s.socket]
                raise
            return stream

    def stop(self, socket: str) -> None:
        with self._lock:
            if self._running.pop(socket, None) is None:
                return
            if self._running:
                self._restart()
            else:
                self._halt()

    def _halt(self) -> None:
        if self._pipeline is not None:
            pipeline, self._pipeline = self._pipeline, None
            pipeline.stop()  # closes its output queues, and the device

    def _restart(self) -> None:
        self._halt()
        if self._device.isClosed():
            log.info("%s: reopening the device (a stopped pipeline closes it)", self.url)
            self._device = self._connect()
        try:
            pipeline, queues = self._build(self._device, [s for s, _ in self._running.values()])
        except RuntimeError as exc:
            raise CameraError(f"{self.url}: cannot build the camera pipeline ({str(exc).splitlines()[0]})") from None
        for name, (s, stream) in self._running.items():
            stream.queue, stream.control = queues[name]
        pipeline.start()
        self._pipeline = pipeline
        log.info("%s: pipeline started with sockets %s", self.url, ", ".join(self._running))

    def release(self) -> None:
        """One user fewer; the last one closes the device."""
        with OakDevice._open_lock:
            self._users -= 1
            if self._users > 0:
                return
            if OakDevice._open.get(self.info.getDeviceId()) is self:
                del OakDevice._open[self.info.getDeviceId()]
        with self._lock:
            self._running.clear()
            self._halt()
            if not self._device.isClosed():
                self._device.close()


class OakSocket:
    """OakCamera's connect for one socket of a shared device: connect(settings) -> OakStream."""

    def __init__(self, device: OakDevice):
        self.device = device

    def __call__(self, s: OakSettings) -> OakStream:
        return self.device.start(s)

    def close(self) -> None:
        self.device.release()
