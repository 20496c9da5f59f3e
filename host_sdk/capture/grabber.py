"""One grab thread per camera: read, detect, and hand over through a bounded ring.

The seed's double buffer, generalised to a ring of ``ring_size`` frames: the grab thread
fills it while the capture loop drains it, so neither waits on the other. When the loop
falls behind and the ring is full, a new frame's payload (image, detections) is shed but
its metadata (seq, stamps: a few bytes) is still handed on, so association stays exact
and the loss is counted as the host's, not the device's. Only past ``meta_limit`` entries
is metadata lost too (counted as ``lost``). With ``crop``, only a region of each image is
handed on (sync-test keeps the LED panel's, not whole frames).

A camera that goes away (CameraDisconnected, or any error from read) ends its thread;
``error`` says why. No exception leaves the thread.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from typing import Callable, NamedTuple

import numpy as np

from host_sdk.cameras.base import Camera, CameraDisconnected, CameraError
from sync.types import Detections, Frame

log = logging.getLogger(__name__)

Detector = Callable[[Frame], Detections]


class Grabbed(NamedTuple):
    """One frame handed from a grab thread to the capture loop."""

    frame: Frame
    detections: Detections | None
    shed: bool  # the ring was full: image and detections were dropped, metadata kept


class Grabber(threading.Thread):
    """The grab thread of one camera. wake is set whenever something is handed over."""

    def __init__(self, camera: Camera, wake: threading.Event, *, ring_size: int = 256,
                 detector: Detector | None = None, read_timeout_s: float = 0.05, meta_limit: int = 1 << 16,
                 crop: tuple[int, int, int, int] | None = None):
        super().__init__(name=f"grab {camera.info.name}", daemon=True)
        if ring_size < 1:
            raise ValueError(f"ring_size must be at least 1, got {ring_size}")
        self.camera = camera
        self.camera_name = camera.info.name
        self.wake = wake
        self.ring_size = ring_size
        self.meta_limit = max(meta_limit, ring_size)
        self.detector = detector
        self.read_timeout_s = read_timeout_s
        self.crop = crop  # (x, y, width, height): only this region of each image is handed on
        self._ring: collections.deque[Grabbed] = collections.deque()
        self._full = 0  # entries in the ring that still carry their payload
        self._lock = threading.Lock()
        self._halt = threading.Event()
        self.delivered = 0     # frames read from the device
        self.shed = 0          # payload dropped, metadata kept (ring full)
        self.lost = 0          # nothing kept (metadata limit reached)
        self.detect_errors = 0
        self.detect_error: str | None = None  # the first failure
        self.error: str | None = None  # why the thread ended early (camera gone)
        self.ended_ns: int | None = None  # host time the camera went away

    def stop(self) -> None:
        self._halt.set()

    @property
    def gone(self) -> bool:
        return self.error is not None

    def drain(self) -> list[Grabbed]:
        """Everything handed over so far, oldest first (called by the capture loop)."""
        with self._lock:
            out = list(self._ring)
            self._ring.clear()
            self._full = 0
        return out

    def run(self) -> None:
        try:
            while not self._halt.is_set():
                try:
                    frame = self.camera.read(self.read_timeout_s)
                except CameraDisconnected as exc:
                    self._end(f"disconnected: {exc}")
                    return
                except CameraError as exc:
                    self._end(f"camera error: {exc}")
                    return
                if frame is not None:
                    self.delivered += 1
                    self._hand_over(frame)
            # stopping: what the device already delivered is still handed on
            while (frame := self.camera.read(0.0)) is not None:
                self.delivered += 1
                self._hand_over(frame)
        except CameraError as exc:
            if not self._halt.is_set():
                self._end(f"camera error: {exc}")
        except Exception as exc:  # a broken backend must not take the capture down
            log.exception("grab thread of %s failed", self.camera_name)
            self._end(f"grab thread failed: {type(exc).__name__}: {exc}")
        finally:
            self.wake.set()

    def _end(self, why: str) -> None:
        self.ended_ns = time.monotonic_ns()
        self.error = why
        log.warning("camera %s: %s; the capture goes on without it", self.camera_name, why)

    def _hand_over(self, frame: Frame) -> None:
        with self._lock:
            n, full = len(self._ring), self._full
        if n >= self.meta_limit:
            self.lost += 1
            return
        if full >= self.ring_size:
            item = Grabbed(frame._replace(image=None), None, True)
            self.shed += 1
        else:
            dets = self._detect(frame)
            if self.crop is not None and frame.image is not None:
                x, y, w, h = self.crop
                frame = frame._replace(image=frame.image[y:y + h, x:x + w].copy())  # the rest is freed now
            item = Grabbed(frame, dets, False)
        with self._lock:
            self._ring.append(item)
            if not item.shed:
                self._full += 1
        self.wake.set()

    def _detect(self, frame: Frame) -> Detections | None:
        if self.detector is None:
            return None
        try:
            return check_detections(self.detector(frame))
        except Exception as exc:  # one bad frame must not end the camera's capture
            self.detect_errors += 1
            if self.detect_errors == 1:
                self.detect_error = f"{type(exc).__name__}: {exc}"
                log.error("detector failed on %s frame %d: %s (further failures counted only)",
                          self.camera_name, frame.seq, exc)
            return None


def check_detections(d) -> Detections:
    """d if it is a well-formed Detections (xy (N, 2) finite-or-NaN floats, N of every column), else ValueError."""
    if not isinstance(d, Detections):
        raise ValueError(f"the detector returned {type(d).__name__}, not Detections")
    xy = np.asarray(d.xy, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"Detections.xy must be (N, 2), got shape {xy.shape}")
    for name in ("size", "peak", "roundness", "flags"):
        c = np.asarray(getattr(d, name))
        if c.shape != (len(xy),):
            raise ValueError(f"Detections.{name} must be ({len(xy)},) like xy, got shape {c.shape}")
    return d
