"""The online associator's events and per-camera state (see ``sync.online``)."""

from __future__ import annotations

import collections
import math

import numpy as np
from typing import NamedTuple

from firmware_proto.core import WrapExtender

from .associate import CameraSummary
from .camclock import CameraClockFit
from .camlock import rate_verdict, unlocked_status
from .camrate import line_fit, slope_sigma, stamp_quantum_us
from .numbering import Numbering
from .params import SyncParams
from .ring import Ring

__all__ = ["Assignment", "Dropped", "CameraEvent", "FrameRecord", "CameraState"]

# Frames of a lock the free-running check looks back over.
ENV_WINDOW = 4096


class Assignment(NamedTuple):
    frame_id: int
    camera: object
    strobe_seq: int
    flags: int
    confidence: float
    t_board_us: float
    residual_us: float


class Dropped(NamedTuple):
    camera: object
    strobe_seq: int


class CameraEvent(NamedTuple):
    camera: object
    kind: str
    strobe_seq: int
    value: object = None


def _unwrapper(bits: int | None):
    """Raw reading -> unwrapped int, in arrival order: the board's own counter extension; None or 0 bits: no wrap."""
    return WrapExtender(bits).extend if bits else int


class FrameRecord:
    """One frame inside the online associator.

    fid: the caller's frame id; x: device µs from the camera's first frame (the unwrapped
    raw stamp until released); arr: host arrival on the board clock, µs from the strobe
    table's reference; host_ns: that arrival as the host stamped it; su: unwrapped camera
    counter; seq, res, ts, seg: the strobe it maps to, the residual, the strobe's time and
    the lock (segment) it was tracked in, once tracked.
    """

    __slots__ = ("fid", "x", "arr", "host_ns", "su", "seq", "res", "ts", "seg")

    def __init__(self, fid: int, x: float, arr: float, host_ns: int, su: int):
        self.fid, self.x, self.arr, self.host_ns, self.su = fid, x, arr, host_ns, su
        self.seq, self.res, self.ts, self.seg = -1, math.nan, math.nan, -1


class CameraState:
    """What the online associator knows of one camera: its lock, fit, pending strobes and counts."""

    def __init__(self, cid, params: SyncParams):
        self.cid = cid
        self.ut = _unwrapper(params.device_bits)     # raw device stamp -> unwrapped
        self.us = _unwrapper(params.seq_bits)        # raw frame counter -> unwrapped
        self.dev_ref = None
        self.locked = False
        self.free = False            # the current lock drifts against the strobes
        self.block: list = []
        self.a0 = 0.0
        self.c = 0.0
        self.r = 1.0
        self.hist = Ring(params.fit_window, 2)      # (device x, strobe time) pairs of the tracking fit
        self.since_fit = 0
        self.env = Ring(ENV_WINDOW, 2)               # (device x, mapped board time) of the free-run check
        self.env_host = Ring(ENV_WINDOW, 1, np.int64)   # and those frames' host arrival ns
        self.since_env = 0
        self.misses: list = []
        self.second: list = []
        self.seg = -1                # lock (segment) counter
        self.segs: dict = {}         # segment -> (c, r, anchor margin), the last few
        self.last = None
        self.wm = -math.inf          # newest arrival of this camera's frames (board µs from ref)
        self.ended = False           # no more frames will come: decide on the rig's time
        self.top = -1                # highest strobe a tracked frame of it maps to
        self.pending: dict = {}
        self.late_pending: dict = {}
        self.next_fin = None
        self.first_seq = None
        self.has_primary: set = set()
        self.dropped_set: set = set()
        self.dropped_log: list = []
        self.numbering = Numbering(params.slip_confirm)
        self.margins: list = []
        self.margin = math.nan
        self.failures: list = []
        self.n_failures = 0
        self.rate_hz = math.nan
        self.clock_rate = math.nan      # device clock rate against the board's − 1, of a block that failed
        self.drift_ppm_env = math.nan
        self.env_limit_ppm = math.inf   # the arrival drift beyond which its last check found it free-running
        self.ever_locked = False
        self.slips: list = []
        self.n = collections.Counter()

    def summary(self, table, params: SyncParams, clock_rate: float, board_ppm: float,
                board_verdict: str | None) -> CameraSummary:
        """This camera's CameraSummary; clock_rate: its device clock against the board's − 1,
        board_ppm: the board's against the host (NaN: not measured), board_verdict: why the
        board's clock stopped association, if it did."""
        n = self.n
        if n["frames"] == 0:
            status, reason = "no_frames", "no frames from this camera"
        elif board_verdict is not None:
            status, reason = "clock_drift", board_verdict
        elif self.free:
            status, reason = "free_running", "arrivals drift %.0f ppm against the strobes" % self.drift_ppm_env
        elif n["assigned"] == 0:
            status = unlocked_status(clock_rate, params)
            reason = rate_verdict(clock_rate, params.max_rate_ppm, board_ppm) if status == "clock_drift" \
                else (self.failures[0] if self.failures else "no frame matches a strobe") + \
                (" (%d blocks)" % self.n_failures if self.n_failures > 1 else "")
        else:
            status, reason = "locked", ""
        fit = None
        if self.ever_locked and len(self.hist) >= 2:
            h = self.hist.view()
            x, y = h[:, 0], h[:, 1]
            c, r = line_fit(x, y, self.r)
            rms = float(np.sqrt(np.mean((y - (c + r * x)) ** 2)))
            fit = CameraClockFit(int(self.dev_ref), int(table.ref_us), c, r - 1, params.device_ticks_per_us, rms,
                                 len(x), float(np.ptp(x)) / 1e6,
                                 slope_sigma(x, y, c, r, stamp_quantum_us(params.device_ticks_per_us)))
        return CameraSummary(
            self.cid, status, n_frames=n["frames"], n_assigned=n["assigned"],
            n_dropped=len(self.dropped_log) + len(self.dropped_set),
            n_duplicate=n["dup"], n_late=n["late"], n_unexpected=n["unexpected"],
            n_seq_mismatch=n["mismatch"], slips=list(self.slips), counter_offset=self.numbering.k0,
            first_seq=self.first_seq, dropped=np.array(self.dropped_log + sorted(self.dropped_set), dtype=np.int64),
            clock=fit, frame_rate_hz=self.rate_hz,
            anchor_margin_us=float(min(self.margins)) if self.margins else math.nan,
            arrival_drift_ppm=self.drift_ppm_env, reason=reason)
