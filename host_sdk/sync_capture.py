"""Capture for sync diagnostics, through the same capture loop and online associator as `record`.

A fixed run with the board's LED timecode on: every strobe, every ping, and every frame with
the decision the online associator made for it (host_sdk.capture.Capture's observers), the LED
panel's crop of each image riding along. The panels' timecode is decoded in one vectorised pass
after the run. The result is plain numpy arrays and the associator's own per-frame decisions
and per-camera summaries, which ``sync.report`` turns into verdicts: sync-test judges the path
that records takes, not a second one.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from host_sdk.board import Pong, TriggerBoard
from host_sdk.cameras.base import Camera
from host_sdk.capture import Capture
from sync.associate import Association
from sync.online import Assignment
from sync.panel import PixelLayout
from sync.report import CameraRecord
from sync.types import Frame, Strobe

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
    shed_by_host: int = 0     # the capture's dropped_host: frames the host could not keep
    timing: str = "ok"        # the capture's timing verdict for this camera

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
                            code, valid, a, b, self.error, self.shed_by_host, self.timing)


@dataclass
class SyncCapture:
    rate_hz: float
    period_ns: int
    strobes: np.ndarray  # (S, 2) int64: seq, t_board_us, as the board reported them
    pongs: list[Pong]
    cameras: list[RawCamera]
    expected: int  # strobes requested
    association: Association  # the online associator's decisions, aligned with cameras' frames in order
    board_error: str | None = None


class _Decisions:
    """Every frame and what the online associator decided for it, per camera (Capture's on_frame)."""

    def __init__(self, names: list[str]):
        self.rows: dict[str, list] = {n: [] for n in names}

    def add(self, camera: str, frame: Frame, a: Assignment) -> None:
        self.rows[camera].append((frame, a))

    def cameras(self, cameras: list[Camera], errors: dict) -> tuple[list[RawCamera], dict]:
        """-> RawCameras (frames in arrival order) and the per-frame decision arrays in the same order."""
        out, cols = [], {k: [] for k in ("strobe_seq", "flags", "confidence", "t_board_us", "residual_us")}
        for cam in cameras:
            rows = sorted(self.rows[cam.info.name], key=lambda r: (r[0].t_host_ns, r[1].frame_id))
            meta = np.array([(f.seq, f.t_device_us, f.t_host_ns) for f, _ in rows], np.int64).reshape(-1, 3)
            out.append(RawCamera(cam.info.name, cam.info.hardware_sync, meta[:, 0], meta[:, 1], meta[:, 2],
                                 [f.image for f, _ in rows], errors.get(cam.info.name)))
            for key in cols:
                cols[key].extend(getattr(a, key) for _, a in rows)
        return out, cols


def capture(board: TriggerBoard, cameras: list[Camera], *, rate_hz: float, seconds: float,
            ping_interval_s: float = 0.005, panel: PixelLayout = PixelLayout(), deadline_s: float | None = None,
            progress: Callable[[int, int], None] | None = None) -> SyncCapture:
    """Run the board for rate·seconds strobes with timecode on, through Capture; keep everything.

    Pings go every ping_interval_s through the run: the clock fit's drift needs many of
    them over a short test, and each costs a few bytes each way. panel: where the LED panel
    is in each image (its top-left region of the layout's size is kept). deadline_s: how long
    a frameset waits for a late frame (Capture's); generous, since a diagnostic run has nobody
    waiting on its framesets and a frame decided after its frameset went out still counts here,
    but a frame that has not come when the run's last frameset goes out is lost to the report.
    None: as long as the run again (software cameras on a loaded host fall behind by a share of
    it), ten seconds more for cameras whose info says they lag real time (a rendered scene).
    """
    if deadline_s is None:
        lagging = any(getattr(c.info, "lags_real_time", False) for c in cameras)
        deadline_s = (10.0 if lagging else 2.0) + seconds
    count = max(2, round(rate_hz * seconds))
    strobes: list[Strobe] = []
    pongs: list[Pong] = []
    decisions = _Decisions([c.info.name for c in cameras])
    cap = Capture(board, cameras, rate_hz=rate_hz, count=count, ping_interval_s=ping_interval_s, timecode=True,
                  deadline_s=deadline_s,
                  crop=(0, 0, panel.width, panel.height), on_strobes=strobes.extend, on_pong=pongs.append,
                  on_frame=decisions.add)
    with cap:
        for _ in cap.framesets():
            if progress is not None:
                progress(cap.strobes_received, count)
    errors = {g.camera_name: g.error for g in cap.grabbers if g.error is not None}
    raw, cols = decisions.cameras(cameras, errors)
    stats = cap.stats()["cameras"]
    for r in raw:
        r.shed_by_host, r.timing = int(stats[r.name]["dropped_host"]), str(stats[r.name]["timing"])
    summary = cap.assoc.summary()
    assoc = Association(np.array(cols["strobe_seq"], np.int64), np.array(cols["flags"], np.uint16),
                        np.array(cols["confidence"], float), np.array(cols["t_board_us"], float),
                        np.array(cols["residual_us"], float), summary)
    arr = np.array([(s.seq, s.t_board_us) for s in strobes], dtype=np.int64).reshape(-1, 2)
    period_ns = board.config["period_ns"] if board.config else round(1e9 / rate_hz)
    return SyncCapture(rate_hz, period_ns, arr, pongs, raw, count, assoc, cap.board_error)
