"""Capture for sync diagnostics: every strobe, every frame's metadata, and pings, for a fixed run.

Images are kept (the LED panel's region only is small) and their timecode decoded in one
vectorised pass after the run, so the grab threads keep up at any rate. The result is plain
numpy arrays that ``sync.report`` turns into verdicts.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from host_sdk.board import Pong, TriggerBoard
from host_sdk.board.errors import BoardError
from host_sdk.cameras.base import Camera, CameraError
from sync.report import CameraRecord
from sync.types import Frame, Strobe

log = logging.getLogger(__name__)

# decode(images (F, H, W) uint8) -> (code (F,), valid (F,), exposure_start_us (F,), exposure_end_us (F,)),
# codes and times relative to the strobe edge whose code the LEDs showed.
BatchDecoder = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]


@dataclass
class RawCamera:
    """What one camera delivered: metadata arrays (F,) in arrival order and the images."""

    name: str
    hardware_sync: bool
    seq: np.ndarray
    t_device_us: np.ndarray
    t_host_ns: np.ndarray
    images: list
    error: str | None = None

    def record(self, decode: BatchDecoder | None) -> CameraRecord:
        """Decode the LED timecode of every image (all at once, vectorised) -> CameraRecord."""
        n = len(self.seq)
        have = [i for i, im in enumerate(self.images) if im is not None]
        code = np.full(n, -1, np.int64)
        valid = np.zeros(n, bool)
        a = np.full(n, np.nan)
        b = np.full(n, np.nan)
        if decode is not None and have:
            c, v, s, e = decode(np.stack([self.images[i] for i in have]))
            code[have], valid[have], a[have], b[have] = c, v, s, e
        return CameraRecord(self.name, self.hardware_sync, self.seq, self.t_device_us, self.t_host_ns,
                            code, valid, a, b, self.error)


@dataclass
class SyncCapture:
    rate_hz: float
    period_ns: int
    strobes: np.ndarray  # (S, 2) int64: seq, t_board_us
    pongs: list[Pong]
    cameras: list[RawCamera]
    expected: int  # strobes requested
    board_error: str | None = None
    notes: list[str] = field(default_factory=list)


class _Grabber(threading.Thread):
    def __init__(self, cam: Camera, stop: threading.Event):
        super().__init__(name=f"sync-grab {cam.info.name}", daemon=True)
        self.cam = cam
        self.stop_event = stop
        self.rows: list[tuple[int, int, int]] = []
        self.images: list = []
        self.error: str | None = None

    def run(self) -> None:
        while not self.stop_event.is_set():
            try:
                f: Frame | None = self.cam.read(0.05)
            except CameraError as exc:
                self.error = str(exc)  # keep what arrived; report the camera as failed
                return
            if f is not None:
                self.rows.append((f.seq, f.t_device_us, f.t_host_ns))
                self.images.append(f.image)

    def result(self) -> RawCamera:
        r = np.array(self.rows, dtype=np.int64).reshape(-1, 3)
        return RawCamera(self.cam.info.name, self.cam.info.hardware_sync, r[:, 0], r[:, 1], r[:, 2],
                         self.images, self.error)


def capture(board: TriggerBoard, cameras: list[Camera], *, rate_hz: float, seconds: float,
            ping_interval_s: float = 0.05, settle_s: float = 0.3,
            progress: Callable[[int, int], None] | None = None) -> SyncCapture:
    """Run the board for rate·seconds strobes with timecode on; collect everything."""
    count = max(2, round(rate_hz * seconds))
    strobes: list[Strobe] = []
    board.on_strobe(strobes.append)
    stop = threading.Event()
    grabbers = [_Grabber(c, stop) for c in cameras]
    pongs: list[Pong] = []
    board_error = None
    try:
        board.configure(rate_hz=rate_hz, count=count, timecode=True)
        for c in cameras:
            c.start()
        for g in grabbers:
            g.start()
        for _ in range(10):  # a clock model before the run starts
            pongs.append(board.ping())
        board.start()
        deadline = time.monotonic() + count / rate_hz + 5.0
        next_ping = time.monotonic()
        while len(strobes) < count and time.monotonic() < deadline:
            if time.monotonic() >= next_ping:
                pongs.append(board.ping())
                next_ping += ping_interval_s
            if progress is not None:
                progress(len(strobes), count)
            time.sleep(min(ping_interval_s, 0.02))
        for _ in range(10):
            pongs.append(board.ping())
        time.sleep(settle_s)  # the last frames are still on their way
    except BoardError as exc:
        board_error = str(exc)
        log.error("board failed during sync capture: %s", exc)
    finally:
        board.on_strobe(None)
        stop.set()
        for g in grabbers:
            g.join(timeout=2.0)
        for c in cameras:
            try:
                c.stop()
            except CameraError as exc:
                log.warning("stopping %s: %s", c.info.name, exc)
    arr = np.array([(s.seq, s.t_board_us) for s in strobes], dtype=np.int64).reshape(-1, 2)
    period_ns = board.config["period_ns"] if board.config else round(1e9 / rate_hz)
    return SyncCapture(rate_hz, period_ns, arr, pongs, [g.result() for g in grabbers], count, board_error)
