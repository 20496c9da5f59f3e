"""uvc://INDEX: a UVC camera through OpenCV's VideoCapture. Free-running, software sync only.

    uvc://0                      /dev/video0 (V4L2 on Linux, the OS default elsewhere)
    uvc:///dev/video2            a device node by path
    uvc://file/PATH              a video file or image pattern (tests, replays): PATH is absolute
    uvc://0?width=1280&height=720&fps=60

A grab thread reads frames as fast as the camera makes them into a small bounded buffer; when
the host does not keep up the oldest frames go (counted in ``overflowed``), as a USB camera's
own buffers would.

t_device_us is the best clock the backend has: V4L2's buffer timestamp (the kernel's capture
stamp, CLOCK_MONOTONIC), a file's stream position, and the host's arrival time for image
sequences and backends without one. seq counts the frames the host received: OpenCV does not
expose V4L2's buffer sequence, so frames the driver drops are not seen in it.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import sys
import threading
import time
from urllib.parse import parse_qs, urlsplit

import cv2
import numpy as np

from sync.types import Frame

from .base import CameraDisconnected, CameraError, CameraInfo

log = logging.getLogger(__name__)

_QUERY = {"width": int, "height": int, "fps": float, "buffer": int}


def to_gray8(image: np.ndarray) -> np.ndarray:
    """A frame as OpenCV delivers it -> (H, W) uint8.

    (H, W) or (H, W, 1) uint8 pass through; (H, W, 3) BGR and (H, W, 4) BGRA go through
    cv2.cvtColor (ITU-R BT.601 luma); 16-bit frames keep their top 8 bits.
    """
    a = np.asarray(image)
    if a.dtype == np.uint16:
        a = (a >> 8).astype(np.uint8)
    if a.dtype != np.uint8:
        raise CameraError(f"frame of dtype {a.dtype} cannot be made GRAY8; the camera should deliver 8- or 16-bit pixels")
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim == 2:
        return np.ascontiguousarray(a)
    if a.ndim == 3 and a.shape[2] == 3:
        return cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)
    if a.ndim == 3 and a.shape[2] == 4:
        return cv2.cvtColor(a, cv2.COLOR_BGRA2GRAY)
    raise CameraError(f"frame of shape {a.shape} is not an image; expected (H, W), (H, W, 3) or (H, W, 4)")


@contextlib.contextmanager
def quiet_opencv():
    """Silence OpenCV's own log while probing: a missing index is our error to report, once."""
    old = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(old)


def camera_api() -> int:
    """The VideoCapture backend for camera indices on this OS (V4L2 on Linux: no FFMPEG/OBSENSOR tries)."""
    return cv2.CAP_V4L2 if sys.platform.startswith("linux") else cv2.CAP_ANY


def manual_exposure_values(backend: str) -> tuple[float, ...]:
    """CAP_PROP_AUTO_EXPOSURE values that mean "manual" on a backend, in the order to try.

    V4L2 hands the value to V4L2_CID_EXPOSURE_AUTO rounded to an integer (cap_v4l.cpp,
    setProperty: cvRound), where 1 is V4L2_EXPOSURE_MANUAL and 0 V4L2_EXPOSURE_AUTO: 0.25 would
    turn auto exposure on. Elsewhere 0.25 is OpenCV's "manual" convention, tried after 1.
    """
    return (1.0,) if backend == "V4L2" else (1.0, 0.25)


def exposure_value(backend: str, exposure_us: float) -> float:
    """Exposure in µs -> the CAP_PROP_EXPOSURE value of a backend.

    V4L2 (exposure_time_absolute) counts 100 µs; DirectShow and Media Foundation take
    log2 of seconds (-7 is 1/128 s); others are passed µs and may refuse.
    """
    if backend == "V4L2":
        return exposure_us / 100.0
    if backend in ("DSHOW", "MSMF"):
        return float(np.round(np.log2(exposure_us * 1e-6)))
    return float(exposure_us)


def parse_uvc_url(url: str) -> tuple[int | str, dict]:
    """'uvc://0?fps=60' -> (0, {'fps': 60.0}); 'uvc://file/tmp/a.avi' -> ('/tmp/a.avi', {})."""
    parts = urlsplit(url)
    opts = {}
    for key, values in parse_qs(parts.query).items():
        if key not in _QUERY:
            raise CameraError(f"{url}: unknown option {key!r}; uvc:// takes {', '.join(_QUERY)}")
        try:
            opts[key] = _QUERY[key](values[-1])
        except ValueError:
            raise CameraError(f"{url}: {key}={values[-1]!r} is not a number") from None
    if parts.netloc == "file":
        if not parts.path or parts.path == "/":
            raise CameraError(f"{url} names no file; use uvc://file/ABSOLUTE/PATH")
        return parts.path, opts
    if not parts.netloc and parts.path.startswith("/dev/"):
        return parts.path, opts
    try:
        index = int(parts.netloc)
    except ValueError:
        raise CameraError(f"{url}: {parts.netloc!r} is not a camera index; use uvc://0, uvc:///dev/video0 "
                          f"or uvc://file/PATH") from None
    if index < 0:
        raise CameraError(f"{url}: camera index {index} is negative; indices start at 0")
    return index, opts


class UvcCamera:
    """A cv2.VideoCapture behind the Camera interface (see base.Camera)."""

    def __init__(self, url: str, cap: cv2.VideoCapture, name: str, *, clock: str, buffer: int = 8,
                 max_failures: int = 3):
        if buffer < 1:
            raise CameraError(f"{url}: buffer={buffer}; give at least 1 frame")
        self._cap = cap
        self._url = url
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self._backend = cap.getBackendName()
        self.info = CameraInfo(name, url, w, h, hardware_sync=False, model=f"UVC via OpenCV {self._backend}")
        self._clock = clock  # "buffer" (camera), "stream" (file) or "host" (none)
        self._max_failures = max_failures
        self._cond = threading.Condition()
        self._out: collections.deque[Frame] = collections.deque(maxlen=buffer)
        self._thread: threading.Thread | None = None
        self._running = False
        self._gone: str | None = None  # why the camera stopped delivering for good
        self._closed = False
        self._count = 0
        self.overflowed = 0

    # ------------------------------------------------------------ Camera interface

    def configure(self, *, exposure_us: float | None = None, gain: float | None = None,
                  external_trigger: bool = True) -> None:
        """Manual exposure (µs) and gain where the driver takes them.

        V4L2's exposure_time_absolute counts 100 µs; gain is the driver's own unit. A
        driver that refuses is logged, not fatal: a UVC camera is software-synced anyway.
        """
        if exposure_us is not None:
            if not 1 <= exposure_us <= 1e6:
                raise CameraError(f"exposure {exposure_us} µs is outside 1..1e6 µs")
            manual = any(self._cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, v) for v in manual_exposure_values(self._backend))
            value = exposure_value(self._backend, exposure_us)
            if not (manual and self._cap.set(cv2.CAP_PROP_EXPOSURE, value)):
                log.warning("%s did not take manual exposure %.0f µs; it keeps its own", self._url, exposure_us)
        if gain is not None and not self._cap.set(cv2.CAP_PROP_GAIN, float(gain)):
            log.warning("%s did not take gain %s", self._url, gain)
        if external_trigger:
            log.info("%s is free-running (UVC has no trigger input); sync-test reports it as software-synced",
                     self._url)

    def start(self) -> None:
        with self._cond:
            if self._closed:
                raise CameraDisconnected(f"{self._url} is closed")
            if self._running:
                return
            old = self._thread
        if old is not None:  # a read that outlived stop() must end before another thread reads
            old.join(timeout=5.0)
            if old.is_alive():
                raise CameraError(f"{self._url}: the previous grab is still stuck in the driver; try again")
        with self._cond:
            self._running = True
            self._thread = threading.Thread(target=self._grab_loop, name=f"uvc grab {self.info.name}", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        with self._cond:
            self._running = False
            thread = self._thread
        if thread is not None:
            thread.join(timeout=2.0)  # a read in flight finishes within one frame time
            if not thread.is_alive():
                self._thread = None

    def read(self, timeout: float) -> Frame | None:
        deadline = time.monotonic() + timeout
        with self._cond:
            while not self._out:
                if self._gone is not None:
                    raise CameraDisconnected(self._gone)
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            return self._out.popleft()

    def close(self) -> None:
        self.stop()
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._gone = self._gone or f"{self._url} is closed"
            self._cond.notify_all()
            # Never release under a read in flight: the grab thread releases as it leaves.
            if self._thread is None or not self._thread.is_alive():
                self._cap.release()

    # ------------------------------------------------------------ grab thread

    def _grab_loop(self) -> None:
        try:
            self._grab()
        finally:
            with self._cond:
                if self._closed:
                    self._cap.release()

    def _grab(self) -> None:
        failures = 0
        while True:
            with self._cond:
                if not self._running:
                    return
            ok, image = self._cap.read()
            t_host_ns = time.monotonic_ns()
            if not ok or image is None:
                failures += 1
                if failures >= self._max_failures:
                    self._vanish(f"{self._url} stopped delivering frames (unplugged or end of stream) "
                                 f"after {self._count} frames")
                    return
                continue
            failures = 0
            try:
                frame = self._frame(image, t_host_ns)
            except CameraError as exc:
                self._vanish(f"{self._url}: {exc}")
                return
            with self._cond:
                if len(self._out) == self._out.maxlen:
                    self.overflowed += 1  # deque drops the oldest
                self._out.append(frame)
                self._cond.notify_all()

    def _frame(self, image: np.ndarray, t_host_ns: int) -> Frame:
        # The backend's own position where it counts frames (files), else ours.
        pos = self._cap.get(cv2.CAP_PROP_POS_FRAMES)
        seq = int(pos) - 1 if pos >= 1 else self._count
        self._count += 1
        t_ms = self._cap.get(cv2.CAP_PROP_POS_MSEC) if self._clock != "host" else -1.0
        # A file's first frame is at 0 ms; a camera's 0 means "no stamp".
        ok = t_ms >= 0 if self._clock == "stream" else t_ms > 0
        t_device_us = round(t_ms * 1000) if ok else t_host_ns // 1000
        return Frame(self.info.name, seq, t_device_us, t_host_ns, to_gray8(image))

    def _vanish(self, why: str) -> None:
        log.warning("%s", why)
        with self._cond:
            self._gone = why
            self._running = False
            self._cond.notify_all()


def open_uvc(url: str, *, source: int | str | None = None, name: str | None = None,
             buffer: int | None = None) -> UvcCamera:
    """uvc://... -> an open UvcCamera; source= (index or path) overrides what the URL names."""
    target, opts = parse_uvc_url(url) if source is None else (source, {})
    if isinstance(target, int) or target.startswith("/dev/"):
        api, clock = camera_api(), "buffer"
    elif "%" in target:  # an image pattern: OpenCV's own sequence reader, not FFMPEG's made-up 25 fps clock
        api, clock = cv2.CAP_IMAGES, "host"
    else:
        api, clock = cv2.CAP_ANY, "stream"
    with quiet_opencv():
        cap = cv2.VideoCapture(target, api)
    if not cap.isOpened():
        what = f"camera index {target}" if isinstance(target, int) else repr(target)
        raise CameraError(f"{url}: cannot open {what}; list cameras with 'mocap-rig devices'")
    for key, prop in (("width", cv2.CAP_PROP_FRAME_WIDTH), ("height", cv2.CAP_PROP_FRAME_HEIGHT),
                      ("fps", cv2.CAP_PROP_FPS)):
        if key in opts and not cap.set(prop, opts[key]):
            log.warning("%s did not take %s=%s", url, key, opts[key])
    if name is None:
        name = f"uvc{target}" if isinstance(target, int) else f"uvc-{target.rstrip('/').rsplit('/', 1)[-1]}"
    return UvcCamera(url, cap, name, clock=clock, buffer=buffer or opts.get("buffer", 8))
