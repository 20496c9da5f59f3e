"""Capture for sync diagnostics: every strobe, every frame's metadata, and pings, for a fixed run.

Images are kept (the LED panel's region only is small) and their timecode decoded in one
vectorised pass after the run, so the grab threads keep up at any rate. The result is plain
numpy arrays that ``sync.report`` turns into verdicts.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from host_sdk.board import Pong, TriggerBoard
from host_sdk.board.errors import BoardError
from host_sdk.cameras.base import Camera, CameraError
from sync.report import CameraRecord
from sync.types import Strobe

log = logging.getLogger(__name__)

class PanelDecoder(Protocol):
    """What RawCamera.record needs of an LED timecode decoder (sync.timecode.TimecodeDecoder)."""

    def read_codes_batch(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def read_batch(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]: ...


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

    def record(self, decoder: PanelDecoder | None, phase_samples: int = 200) -> CameraRecord:
        """Decode the LED timecode -> CameraRecord.

        Every frame's code is read (vectorised, cheap); the exposure window, a fit per frame,
        only on phase_samples frames spread over the run, which pins a camera's offset to
        well under a µs.
        """
        n = len(self.seq)
        have = np.array([i for i, im in enumerate(self.images) if im is not None], dtype=np.int64)
        code = np.full(n, -1, np.int64)
        valid = np.zeros(n, bool)
        a = np.full(n, np.nan)
        b = np.full(n, np.nan)
        if decoder is not None and len(have):
            code[have], valid[have] = decoder.read_codes_batch(np.stack([self.images[i] for i in have]))
            ok = have[valid[have]]
            pick = ok[np.linspace(0, len(ok) - 1, min(phase_samples, len(ok))).astype(int)] if len(ok) else ok
            if len(pick):
                c, v, s, e = decoder.read_batch(np.stack([self.images[i] for i in pick]))
                keep = v & (c == code[pick])
                a[pick[keep]], b[pick[keep]] = s[keep], e[keep]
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


class _Collector(threading.Thread):
    """One thread drains every camera in turn.

    Sync diagnostics keep frames, they do not process them, so one polling thread does;
    a thread per camera only adds wake-ups that delay the simulated devices sharing this
    process.
    """

    def __init__(self, cameras: list[Camera], stop: threading.Event, poll_s: float = 0.002):
        super().__init__(name="sync-collect", daemon=True)
        self.cameras = cameras
        self.stop_event = stop
        self.poll_s = poll_s
        self.rows: list[list[tuple[int, int, int]]] = [[] for _ in cameras]
        self.images: list[list] = [[] for _ in cameras]
        self.errors: list[str | None] = [None] * len(cameras)

    def run(self) -> None:
        while not self.stop_event.is_set():
            if not self._drain():
                self.stop_event.wait(self.poll_s)
        self._drain()  # what arrived while stopping is kept too

    def _drain(self) -> int:
        got = 0
        for i, cam in enumerate(self.cameras):
            if self.errors[i] is not None:
                continue
            try:
                while (f := cam.read(0.0)) is not None:
                    self.rows[i].append((f.seq, f.t_device_us, f.t_host_ns))
                    self.images[i].append(f.image)
                    got += 1
            except CameraError as exc:
                self.errors[i] = str(exc)  # keep what arrived; report the camera as failed
        return got

    def results(self) -> list[RawCamera]:
        out = []
        for cam, rows, images, error in zip(self.cameras, self.rows, self.images, self.errors):
            r = np.array(rows, dtype=np.int64).reshape(-1, 3)
            out.append(RawCamera(cam.info.name, cam.info.hardware_sync, r[:, 0], r[:, 1], r[:, 2], images, error))
        return out


def capture(board: TriggerBoard, cameras: list[Camera], *, rate_hz: float, seconds: float,
            ping_interval_s: float = 0.005, settle_s: float = 0.3,
            progress: Callable[[int, int], None] | None = None) -> SyncCapture:
    """Run the board for rate·seconds strobes with timecode on; collect everything.

    Pings go every ping_interval_s through the run: the clock fit's drift needs many of
    them over a short test, and each costs a few bytes each way.
    """
    count = max(2, round(rate_hz * seconds))
    strobes: list[Strobe] = []
    board.on_strobe(strobes.append)
    stop = threading.Event()
    collector = _Collector(cameras, stop)
    pongs: list[Pong] = []
    board_error = None
    try:
        board.configure(rate_hz=rate_hz, count=count, timecode=True)
        for c in cameras:
            c.start()
        collector.start()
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
        collector.join(timeout=2.0)
        for c in cameras:
            try:
                c.stop()
            except CameraError as exc:
                log.warning("stopping %s: %s", c.info.name, exc)
    arr = np.array([(s.seq, s.t_board_us) for s in strobes], dtype=np.int64).reshape(-1, 2)
    period_ns = board.config["period_ns"] if board.config else round(1e9 / rate_hz)
    return SyncCapture(rate_hz, period_ns, arr, pongs, collector.results(), count, board_error)
