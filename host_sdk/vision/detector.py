"""One camera's stateful detector for the capture pipeline: ``detector(frame) -> Detections``.

Full-frame detection (host_sdk.vision.blobs) runs when there are no tracks, when a track died
on the previous frame, and every ``full_every`` frames to pick up markers that came into view;
in between only windows around the tracks' predictions are searched (host_sdk.vision.windows),
and the 2D tracks (host_sdk.track.Tracker2D) are stepped with what was found, MERGED blobs
left out (their tracks coast on the prediction until the pair separates). The dark level
comes from the last full-frame run. ``tracks.detection`` indexes the returned Detections.

Making a detector loads the compiled kernels (host_sdk.vision.kernels.warm_up: well under a
second from numba's cache, some seconds the first time after an install or a change).
One CameraDetector per camera, called from that camera's grab thread (it keeps state between
frames; a lock keeps a stray second caller from interleaving). ``RigDetector`` is the single
callable that ``host_sdk.capture.Capture(detector=...)`` shares between all grab threads: it
keeps one CameraDetector per ``frame.camera``.
"""

from __future__ import annotations

import logging
import threading

import numpy as np

from host_sdk.track import TrackFrame, TrackParams, Tracker2D
from sync.types import Detections, Frame

from .blobs import detect_blobs, estimate_background
from .kernels import warm_up
from .params import MERGED, BlobParams, VisionError
from .windows import detect_in_windows

__all__ = ["CameraDetector", "RigDetector"]

log = logging.getLogger(__name__)


class CameraDetector:
    """``CameraDetector(camera, params, track, full_every)(frame) -> Detections``.

    frame: a ``sync.types.Frame`` with an image, or a bare (H, W) uint8 image (then seq counts
    calls). track: tracking settings, or None to run full-frame detection on every frame.
    After each call, ``tracks`` holds the TrackFrame (None without tracking) and ``mode`` is
    "full" or "windows".
    """

    def __init__(self, camera: str = "", params: BlobParams = BlobParams(),
                 track: TrackParams | None = TrackParams(), full_every: int = 30):
        if int(full_every) != full_every or full_every < 1:
            raise VisionError(f"full_every must be a whole number of frames >= 1, got {full_every!r}")
        warm_up()  # the compiled kernels load (or compile) now, not in a grab thread on the first frame
        self.camera = camera
        self.params = params
        self.full_every = int(full_every)
        self.tracker = Tracker2D(track) if track is not None else None
        self.tracks: TrackFrame | None = None
        self.mode = ""
        self.frames = 0
        self.full_frames = 0
        self._background: tuple[float, float] | None = None
        self._since_full = 0
        self._last_seq: int | None = None
        self._lock = threading.Lock()

    def _dt(self, seq: int) -> float | None:
        """Frame time from the camera's counter: a dropped frame doubles the step, not the error."""
        last, self._last_seq = self._last_seq, seq
        if last is None or seq <= last or self.tracker is None:
            return None
        return (seq - last) * self.tracker.params.model.dt

    def __call__(self, frame: Frame | np.ndarray) -> Detections:
        with self._lock:
            return self._detect(frame)

    def _detect(self, frame: Frame | np.ndarray) -> Detections:
        if isinstance(frame, Frame):
            image, seq = frame.image, frame.seq
            if image is None:
                raise VisionError(f"frame {frame.seq} of camera {frame.camera!r} has no image to detect markers in; "
                                  "keep images in the capture loop when detection runs")
        else:
            image, seq = frame, self.frames
        self.frames += 1
        dt = self._dt(seq)
        tr = self.tracker
        full = (tr is None or not len(tr) or self._background is None or self._since_full + 1 >= self.full_every
                or (self.tracks is not None and len(self.tracks.died)))
        if full:
            self._background = estimate_background(image)
            det = detect_blobs(image, self.params, self.camera, seq, background=self._background)
            self._since_full = 0
            self.full_frames += 1
        else:
            _, pred = tr.predicted(dt)
            det, _ = detect_in_windows(image, pred, *self._background, params=self.params, camera=self.camera,
                                       seq=seq)
            self._since_full += 1
        self.mode = "full" if full else "windows"
        if tr is not None:
            # A merged blob's centroid is no marker's position: its tracks coast on their predictions.
            use = np.flatnonzero((det.flags & MERGED) == 0)
            t = tr.step(det.xy[use], dt)
            # Map tracker indices (into det.xy[use]) back to det; none matched when use is empty.
            back = np.append(use, -1)
            self.tracks = t._replace(detection=back[np.where(t.detection >= 0, t.detection, len(use))])
        return det


class RigDetector:
    """``RigDetector(params, track, full_every)(frame) -> Detections`` for every camera of a rig.

    Keeps one CameraDetector per ``frame.camera`` (made on its first frame), so one object can be
    handed to the capture loop for all grab threads; ``cameras`` maps names to them.
    """

    def __init__(self, params: BlobParams = BlobParams(), track: TrackParams | None = TrackParams(),
                 full_every: int = 30):
        CameraDetector("", params, track, full_every)  # settings errors now, not on the first frame
        self._settings = (params, track, full_every)
        self.cameras: dict[str, CameraDetector] = {}
        self._lock = threading.Lock()

    def __call__(self, frame: Frame) -> Detections:
        if not isinstance(frame, Frame):
            raise VisionError(f"RigDetector needs sync.types.Frame (it picks the camera by frame.camera), "
                              f"got {type(frame).__name__}; use CameraDetector for bare images")
        det = self.cameras.get(frame.camera)
        if det is None:
            with self._lock:
                det = self.cameras.setdefault(frame.camera, CameraDetector(frame.camera, *self._settings))
        return det(frame)
