"""The online associator's events and per-camera state (see ``sync.online``)."""

from __future__ import annotations

import collections
import math
from typing import NamedTuple

from .associate import DUPLICATE, SEQ_MISMATCH, STROBE_MISSING, UNEXPECTED
from .camclock import SyncParams
from .clock import Unwrapper
from .numbering import Numbering

__all__ = ["Assignment", "Dropped", "CameraEvent"]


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


def _confidence1(res: float, tol: float, margin: float, full: float, flags: int) -> float:
    """Scalar twin of associate.confidence."""
    if flags & UNEXPECTED or not math.isfinite(res):
        return 0.0
    c = max(0.0, 1.0 - (abs(res) / tol) ** 2) * (0.5 + 0.5 * min(1.0, max(0.0, margin / full)))
    if flags & DUPLICATE:
        c *= 0.5
    if flags & SEQ_MISMATCH:
        c *= 0.4
    if flags & STROBE_MISSING:
        c *= 0.9
    return c if math.isfinite(c) else 0.0


class _Rec:
    __slots__ = ("fid", "x", "arr", "su", "seq", "res", "ts", "seg")

    def __init__(self, fid, x, arr, su):
        self.fid, self.x, self.arr, self.su = fid, x, arr, su
        self.seq, self.res, self.ts, self.seg = -1, math.nan, math.nan, -1


class _Cam:
    def __init__(self, cid, params: SyncParams):
        self.cid = cid
        self.ut = Unwrapper(params.device_bits)
        self.us = Unwrapper(params.seq_bits)
        self.dev_ref = None
        self.locked = False
        self.free = False            # the current lock drifts against the strobes
        self.block: list = []
        self.a0 = 0.0
        self.c = 0.0
        self.r = 1.0
        self.hist: collections.deque = collections.deque(maxlen=params.fit_window)
        self.since_fit = 0
        self.env: collections.deque = collections.deque(maxlen=4096)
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
        self.drift_ppm_env = math.nan
        self.ever_locked = False
        self.slips: list = []
        self.n = collections.Counter()
