"""Camera device clock → board clock, per camera, without knowing which frame is which.

A triggered camera stamps each exposure with its own clock (µs, wrapping at
2**device_bits).  Its timestamps therefore sit on a lattice whose step is one
strobe period (times the device/board rate ratio), with holes where frames were
lost.  The fit has three steps:

1. **Lattice lock** (``acquire``) on a small block of frames (the first
   ``acquire_frames`` by host arrival): intervals must be whole multiples of one
   device step, estimated from the intervals themselves (so a device clock far
   off the board's locks as well as a true one); the step is refined by least
   squares on the integer lattice indices, at least ``min_lock_fraction`` of the
   frames must sit on the lattice, and the step must be within ``max_rate_ppm``
   of the strobe period.  A free-running camera, one at another rate, or one whose
   clock runs further off (``rate_verdict``: the board's or the camera's) fails here.
2. **Anchor**: the lattice fixes frames relative to each other; which strobe the
   block starts at comes from causality — a frame cannot reach the host before it
   was exposed, nor sooner than ``min_latency_us`` after.  The anchor is the
   *latest* strobe sequence consistent with that for (nearly) all frames of the
   block, i.e. it assumes the camera's fastest exposure→host delivery is below
   ``min_latency_us`` + one strobe period (at high strobe rates, set
   ``min_latency_us``, or ``counter_offset`` when counters are known to start
   aligned).  Frames whose own counter disagrees with the block's majority are
   left out of the anchor (corrupt stamps).
3. **Tracking**: board ≈ c + r·device is fitted by least squares on the pairs
   (device stamp, strobe time) of the last ``fit_window`` matched frames; each
   further frame maps to the nearest strobe and is matched if within
   ``match_tol_us``.  ``lost_after`` consecutive misses end the lock and the
   camera is re-acquired (those misses get one more try against the new lock);
   a stamp jumping against the host arrivals by ``clock_jump_s`` (a reboot)
   starts a new clock epoch.  This follows slow drift changes and counter wraps
   (stamps are unwrapped first), and tolerates drops and corrupt stamps.

A free-running camera at the *nominal* rate also sits on a lattice; it is told
apart by the frames' host arrival times, whose lower envelope drifts against
the lattice fit by the camera-vs-board rate difference (``free_run_ppm``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from .clock import envelope_line
from .errors import SyncError
from .strobes import StrobeTable

log = logging.getLogger(__name__)

__all__ = ["SyncParams", "StrobeTable", "CameraClockFit", "Acquisition", "acquire", "CameraTrack",
           "track_camera", "fit_camera_clock", "line_fit", "lattice_rate", "rate_verdict", "unlocked_status",
           "MIN_LOCK_FRAMES"]


MIN_LOCK_FRAMES = 8  # frames (so strobes) a camera's lock needs: fewer fix no period and phase


@dataclass(frozen=True)
class SyncParams:
    """Knobs shared by the camera clock fit, batch and online association.

    device_bits, seq_bits: wrap width of the device timestamp and frame counter
        (None: already unwrapped).
    device_ticks_per_us: device timestamp units per µs.
    match_tol_us: a frame matches a strobe within this (default min(P/8, 500 µs)).
    max_rate_ppm: largest device-vs-board rate difference accepted for a lock (the rate itself is
        estimated from the frames): a board up to ±1000 ppm off the host and a camera up
        to ±500 ppm off either; beyond it the camera's clock is named as off the board's.
    min_latency_us: smallest possible exposure→host latency of a camera (the
        anchor assumes the true floor is below this plus one strobe period).
    counter_offset: if the rig guarantees it (cameras armed before START, counters
        from 0), the camera counter − strobe seq at a lock; anchors by the counter
        instead of by the latency floor (still checked against causality).
    causal_slack_us: a frame mapped to a strobe later than its host arrival −
        min_latency_us + this is impossible (a corrupt stamp) and stays unmatched.
    late_us: a frame whose host arrival is later than this after its strobe is LATE.
    acquire_frames, acquire_window_s: acquisition block: that many frames, or the
        frames arriving within that window of the block's first.
    min_lock_fraction: fraction of a block that must sit on the lattice.
    lost_after: consecutive unmatched frames that end a lock.
    fit_window: matched frames in the tracking fit (a pair enters it only within
        min(match_tol/4, 100 µs) of the prediction and not LATE, which keeps
        corrupt stamps out); block: batch tracking step.
    slip_confirm: frames a new counter offset must hold to count as a slip.
    anchor_margin_us: causality slack at which anchor confidence reaches 1
        (default min(P/4, 1000 µs)).
    free_run_ppm: arrival-vs-lattice rate difference that marks a free-running camera.
    free_run_min_span_s: shortest locked span on which that check is made.
    clock_jump_s: a device stamp jumping this far against the host arrivals (a
        camera reboot) starts a new device clock epoch, locked afresh.
    reorder_us: online: how far out of arrival order input may come.
    strobe_memory_s: online: how long strobes are kept for late frames.
    max_fill: largest gap in strobe sequence numbers filled by interpolation.
    """

    device_bits: int | None = 32
    seq_bits: int | None = 32
    device_ticks_per_us: float = 1.0
    match_tol_us: float | None = None
    max_rate_ppm: float = 1500.0
    min_latency_us: float = 0.0
    counter_offset: int | None = None
    causal_slack_us: float = 500.0
    late_us: float = 50_000.0
    acquire_frames: int = 64
    acquire_window_s: float = 2.0
    min_lock_fraction: float = 0.8
    lost_after: int = 16
    fit_window: int = 2048
    block: int = 256
    slip_confirm: int = 3
    anchor_margin_us: float | None = None
    free_run_ppm: float = 20.0
    free_run_min_span_s: float = 10.0
    clock_jump_s: float = 5.0
    reorder_us: float = 50_000.0
    strobe_memory_s: float = 10.0
    max_fill: int = 10_000

    def tol_us(self, period_us: float) -> float:
        return float(self.match_tol_us) if self.match_tol_us is not None else min(period_us / 8, 500.0)

    def gate_us(self, period_us: float) -> float:
        """Largest prediction residual of a pair admitted to the tracking fit."""
        return min(self.tol_us(period_us) / 4, 100.0)

    def margin_us(self, period_us: float) -> float:
        return float(self.anchor_margin_us) if self.anchor_margin_us is not None else min(period_us / 4, 1000.0)

    def check(self) -> "SyncParams":
        if self.acquire_frames < MIN_LOCK_FRAMES:
            raise SyncError("acquire_frames=%d is below %d; a lock needs at least %d frames"
                            % (self.acquire_frames, MIN_LOCK_FRAMES, MIN_LOCK_FRAMES))
        if not 0 < self.min_lock_fraction <= 1:
            raise SyncError("min_lock_fraction=%r must be in (0, 1]" % self.min_lock_fraction)
        if self.slip_confirm < 1 or self.lost_after < 1:
            raise SyncError("slip_confirm and lost_after must be at least 1")
        return self


# --------------------------------------------------------------------------- the model

@dataclass(frozen=True)
class CameraClockFit:
    """board_us ≈ board_ref_us + offset_us + (1 + drift)·(t_device − device_ref)/ticks_per_us.

    device_ref: integer unwrapped device reading used as origin.
    drift: board rate / device rate − 1; drift_ppm in ppm.
    residual_rms_us: RMS of matched frames about the fit; n_used: frames fitted.
    span_s: device time covered.  The fit includes the camera's constant
    trigger→timestamp latency (it is indistinguishable from an offset).
    """

    device_ref: int
    board_ref_us: int
    offset_us: float
    drift: float
    ticks_per_us: float = 1.0
    residual_rms_us: float = math.nan
    n_used: int = 0
    span_s: float = 0.0

    @property
    def drift_ppm(self) -> float:
        return self.drift * 1e6

    def device_to_board_us(self, t_device):
        """Unwrapped device stamps (scalar or (N,)) -> board µs, float64."""
        d = np.asarray(t_device)
        x = ((d.astype(np.int64) - np.int64(self.device_ref)).astype(np.float64) if np.issubdtype(d.dtype, np.integer)
             else d.astype(np.float64) - self.device_ref) / self.ticks_per_us
        out = float(self.board_ref_us) + self.offset_us + (1 + self.drift) * x
        return float(out) if np.ndim(out) == 0 else out

    def board_to_device(self, board_us):
        """Board µs (scalar or (N,)) -> unwrapped device stamps, float64."""
        b = np.asarray(board_us, dtype=np.float64) - float(self.board_ref_us)
        out = self.device_ref + (b - self.offset_us) / (1 + self.drift) * self.ticks_per_us
        return float(out) if np.ndim(out) == 0 else out


def line_fit(x: np.ndarray, y: np.ndarray, r_prior: float | None = None, min_span: float = 0.0):
    """y ≈ c + r·x by least squares, (n,), (n,) -> (c, r); with too small an x span, r stays r_prior."""
    xm, ym = float(np.mean(x)), float(np.mean(y))
    dx = x - xm
    sxx = float(np.dot(dx, dx))
    if r_prior is not None and (len(x) < 3 or np.ptp(x) < min_span):
        r = r_prior
    else:
        r = float(np.dot(dx, y - ym) / sxx) if sxx > 0 else (1.0 if r_prior is None else r_prior)
    return ym - r * xm, r


@dataclass
class Acquisition:
    """A successful lattice lock of one block (arrays over the block's frames, in the given order)."""

    seq: np.ndarray         # (m,) int64 strobe seq per frame (all frames, even off-lattice)
    on_lattice: np.ndarray  # (m,) bool
    fit_mask: np.ndarray    # (m,) bool: on the lattice and consistent (counter, arrival): used for the fit
    c: float                # board_rel ≈ c + r·t_dev_rel
    r: float
    margin_us: float        # causality slack of the anchor (distance from a flip)
    seq_offset: int | None  # strobe seq − camera counter, majority of the block


# A device period within this of the strobe period, though beyond max_rate_ppm, is a
# triggered camera whose clock runs off (or a wrong device_ticks_per_us); further off, the
# camera runs at a rate of its own.
CLOCK_RATE_SPAN = 0.01


def rate_verdict(rate: float, limit_ppm: float, board_ppm: float = math.nan) -> str:
    """Why a lattice whose device period is (1 + rate) strobe periods was refused.

    board_ppm: the board's drift against the host (NaN: not known): if the board is the
    clock further off the host, the verdict names the board rather than the camera.
    """
    if not math.isfinite(rate) or abs(rate) >= CLOCK_RATE_SPAN:
        return "frame period is %+.2f%% off the strobe period" % (rate * 100)
    if not math.isfinite(board_ppm):
        return ("camera clock runs %+.0f ppm against the board's (beyond ±%g ppm; the board's own drift against "
                "the host is not measured yet): check the camera's clock, its timestamp unit (device_ticks_per_us) "
                "and the board's crystal" % (rate * 1e6, limit_ppm))
    cam_host_ppm = ((1 + rate) * (1 + board_ppm * 1e-6) - 1) * 1e6
    if abs(board_ppm) > abs(cam_host_ppm):
        return ("the board's clock runs %+.0f ppm against the host, so the camera's (%+.0f ppm against the host) "
                "runs %+.0f ppm against the board's, beyond ±%g ppm: check the board's crystal"
                % (board_ppm, cam_host_ppm, rate * 1e6, limit_ppm))
    return ("camera clock runs %+.0f ppm against the board's (beyond ±%g ppm): check the camera's clock "
            "and its timestamp unit (device_ticks_per_us)" % (rate * 1e6, limit_ppm))


def unlocked_status(rate: float, params: SyncParams) -> str:
    """Status of a camera whose frames never locked, from its frame rate's offset against the
    strobe rate (rate = frame rate / strobe rate − 1): "clock_drift" when its frames sit on a
    lattice just too far off (``rate_verdict``), "other_rate" far off, else "free_running"."""
    if not math.isfinite(rate) or abs(rate) >= CLOCK_RATE_SPAN:
        return "other_rate"
    return "clock_drift" if abs(rate) * 1e6 > params.max_rate_ppm else "free_running"


def lattice_rate(t: np.ndarray, period_us: float, tol_us: float) -> float:
    """Device clock rate against the board's − 1, from a camera's stamps t (m,) device µs (any order).

    The step per strobe is fitted by least squares over the whole lattice (a median of
    intervals only resolves the stamps' µs, 240 ppm at 240 Hz); NaN when the stamps do
    not sit on a lattice near the strobe period.
    """
    ts = np.sort(np.asarray(t, dtype=np.float64))
    if len(ts) < 4:
        return math.nan
    step = _lattice_step(np.diff(ts), period_us, tol_us, 0.5 * (len(ts) - 1))
    if step is None:
        return math.nan
    n = np.rint((ts - ts[0]) / step)
    on = np.abs(ts - ts[0] - n * step) <= tol_us / 2
    _, r = line_fit(n[on], ts[on])
    return r / period_us - 1


def _lattice_step(d: np.ndarray, P: float, tol: float, need: float) -> float | None:
    """The device clock's step per strobe, estimated from the intervals d (device µs) themselves.

    d: (m−1,) intervals between consecutive stamps.  Whole strobe counts come from the
    board's period P (right while the rate error stays under 1/128: a gap of up to 64
    strobes rounds true); the step is then their median per-strobe interval, so a
    clock hundreds of ppm off the board's locks as well as a true one.  None when fewer
    than `need` (and 3) intervals sit on that step within tol/2.
    """
    k = np.rint(d / P)
    cand = (k >= 1) & (k <= 64)
    if cand.sum() < 3:
        return None
    step = float(np.median(d[cand] / k[cand]))
    k = np.rint(d / step)
    ok = (k >= 1) & (k <= 64) & (np.abs(d - k * step) <= tol / 2)
    if ok.sum() < max(3, need):
        return None
    return float(np.median(d[ok] / k[ok]))


def acquire(t: np.ndarray, arrival: np.ndarray, cam_seq: np.ndarray | None, table: StrobeTable,
            params: SyncParams, min_latency_us: float | None = None):
    """Lock one block of frames onto the strobe lattice and anchor it.

    t: (m,) device µs (relative, unwrapped, float); arrival: (m,) host arrival on the
    board clock (µs rel to table.ref_us); cam_seq: (m,) unwrapped counter or None.
    Returns (Acquisition, "") or (None, reason) where reason says why it failed.
    """
    m = len(t)
    if m < MIN_LOCK_FRAMES:
        return None, "only %d frames" % m
    P = table.period_us
    tol = params.tol_us(P)
    rho = params.max_rate_ppm * 1e-6
    o = np.argsort(t, kind="stable")
    ts = t[o]
    d = np.diff(ts)
    pd = _lattice_step(d, P, tol, params.min_lock_fraction * 0.75 * (m - 1))
    if pd is None:
        return None, "frame intervals do not lock to the %.1f µs strobe period" % P
    u = (t - ts[0]) / pd
    phase = float(np.angle(np.mean(np.exp(2j * np.pi * u))) / (2 * np.pi))
    n = np.rint(u - phase).astype(np.int64)
    res = t - (ts[0] + (n + phase) * pd)
    good = np.abs(res) <= tol

    def consistent(good):
        """Frames fit to use: on the lattice, counter agreeing with the majority, arrival in line."""
        use = good.copy()
        if cam_seq is not None and good.any():
            vals, cnt = np.unique(n[good] - cam_seq[good], return_counts=True)
            use &= (n - cam_seq) == int(vals[np.argmax(cnt)])
        if use.any():
            lag = arrival - n * P
            use &= np.abs(lag - np.median(lag[use])) <= params.late_us
        return use

    use = consistent(good)
    for _ in range(2):
        if use.sum() < 3:
            break
        a, b = line_fit(n[use].astype(np.float64), t[use])
        n = np.rint((t - a) / b).astype(np.int64)
        res = t - (a + b * n)
        good = np.abs(res) <= tol
        use = consistent(good)
        pd = b
    if abs(pd / P - 1) > rho:
        return None, rate_verdict(pd / P - 1, params.max_rate_ppm)
    if good.mean() < params.min_lock_fraction or use.sum() < 3:
        return None, "only %.0f%% of frames sit on the strobe lattice" % (100 * good.mean())
    seq_offset = None
    min_lat = params.min_latency_us if min_latency_us is None else min_latency_us
    lim = table.seq_floor(arrival[use] - min_lat) - n[use]
    kth = len(lim) // 100
    N = int(np.partition(lim, kth)[kth])
    seq = N + n
    slack = np.partition(arrival[use] - min_lat - table.time_of(seq[use]), kth)[kth]
    margin = float(min(slack, P - slack))
    if params.counter_offset is not None and cam_seq is not None:
        # counters known to be aligned: counter − seq = counter_offset fixes N, if causality allows it
        n_ctr = int(np.median(cam_seq[use] - n[use])) - int(params.counter_offset)
        if n_ctr <= N:
            N, seq, margin = n_ctr, n_ctr + n, params.margin_us(P)
        else:
            log.warning("counter_offset=%d would put exposures %d strobes after their frames reached the host; "
                        "anchoring by arrival instead", params.counter_offset, n_ctr - N)
    if cam_seq is not None:
        seq_offset = int(seq[use][0] - cam_seq[use][0])
    c, r = line_fit(t[use], table.time_of(seq[use]))
    if abs(r - 1) > rho:
        return None, rate_verdict(1 / r - 1, params.max_rate_ppm)
    return Acquisition(seq, good, use, c, r, margin, seq_offset), ""


# --------------------------------------------------------------------------- batch tracking

@dataclass
class CameraTrack:
    """Batch result for one camera (arrays in the camera's own frame order)."""

    seq: np.ndarray            # (F,) int64 nearest-strobe seq of locked frames, −1 otherwise
    residual_us: np.ndarray    # (F,) mapped − strobe time, NaN when unlocked
    t_board_rel: np.ndarray    # (F,) device stamp mapped to the board (µs rel), NaN when unlocked
    matched: np.ndarray        # (F,) bool within match_tol_us of a reported or filled strobe
    reported: np.ndarray       # (F,) bool the matched strobe was reported by the board
    segment: np.ndarray        # (F,) int segment index, −1 when unlocked
    margins_us: list = field(default_factory=list)   # per segment
    seg_free_run: list = field(default_factory=list)  # per segment: arrival-rate mismatch (ppm) or None
    seg_fits: list = field(default_factory=list)     # per segment: (c, r, rms, n, span_us)
    failures: list = field(default_factory=list)     # reasons of the first failed acquisitions
    n_failures: int = 0
    frame_rate_hz: float = math.nan
    dev_ref: int = 0
    t_dev_rel: np.ndarray | None = None   # (F,) device µs relative to dev_ref


def _run_fails(ok: np.ndarray, carry: int) -> np.ndarray:
    """Consecutive-miss counts ending at each position, continuing `carry` misses."""
    n = len(ok)
    idx = np.arange(n)
    last_ok = np.maximum.accumulate(np.where(ok, idx, -1))
    run = idx - last_ok
    return np.where(last_ok < 0, run + carry, run)


def track_camera(t_dev_u: np.ndarray, arrival: np.ndarray, cam_seq_u: np.ndarray | None, table: StrobeTable,
                 params: SyncParams, min_latency_us: float | None = None) -> CameraTrack:
    """Lock, anchor and track one camera over a whole take (vectorised in blocks).

    t_dev_u: (F,) unwrapped int device stamps; arrival: (F,) host arrival on the board
    clock, µs relative to table.ref_us; cam_seq_u: (F,) unwrapped counter or None.
    """
    F = len(t_dev_u)
    P = table.period_us
    tol = params.tol_us(P)
    out = CameraTrack(np.full(F, -1, np.int64), np.full(F, np.nan), np.full(F, np.nan), np.zeros(F, bool),
                      np.zeros(F, bool), np.full(F, -1, np.int64))
    if F == 0:
        out.t_dev_rel = np.empty(0)
        return out
    arr_order = np.argsort(arrival, kind="stable")
    dev_ref = int(t_dev_u[arr_order[0]])
    out.dev_ref = dev_ref
    t = (t_dev_u - np.int64(dev_ref)).astype(np.float64) / params.device_ticks_per_us
    out.t_dev_rel = t
    dev_order = np.argsort(t, kind="stable")
    dd = np.diff(t[dev_order])
    dd = dd[dd > 0]
    if len(dd):
        out.frame_rate_hz = 1e6 / float(np.median(dd))
    processed = np.zeros(F, bool)
    second = np.zeros(F, bool)   # the misses that ended a lock: retried once against the next lock
    # device clock epochs: a jump of the stamps against the arrivals (a camera reboot) starts a new one
    jump = np.abs(np.diff(t[arr_order]) - np.diff(arrival[arr_order])) > params.clock_jump_s * 1e6
    epoch = np.empty(F, np.int64)
    epoch[arr_order] = np.concatenate([[0], np.cumsum(jump)])
    W = params.fit_window
    nseg = 0
    min_lat = (params.min_latency_us if min_latency_us is None else min_latency_us) - params.causal_slack_us
    for ep in range(int(epoch.max()) + 1):
        if ep:
            processed[second] = True
            second[:] = False
        nseg = _track_epoch(out, epoch == ep, t, arrival, cam_seq_u, table, params, min_latency_us, arr_order,
                            dev_order, processed, second, nseg, tol, W, min_lat)
    return out


def _track_epoch(out: CameraTrack, active: np.ndarray, t, arrival, cam_seq_u, table: StrobeTable,
                 params: SyncParams, min_latency_us, arr_order, dev_order, processed, second, nseg: int, tol: float,
                 W: int, min_lat: float) -> int:
    """Segments of one device clock epoch; updates `out`, `processed`, `second`; returns the segment count.

    Blocks are taken in arrival order among the frames not yet processed: one that does
    not lock is given up (its frames stay unlocked); one that locks starts a segment,
    tracked over every unprocessed frame of the epoch until the lock is lost.
    """
    arr_order = arr_order[active[arr_order]]
    dev_order = dev_order[active[dev_order]]
    queue = arr_order
    qpos = 0
    while qpos < len(queue):
        a0 = arrival[queue[qpos]]
        end = min(qpos + params.acquire_frames, len(queue))
        end = qpos + int(np.searchsorted(arrival[queue[qpos:end]], a0 + params.acquire_window_s * 1e6, side="right"))
        blk = queue[qpos:end]
        qpos = end
        acq, why = acquire(t[blk], arrival[blk], None if cam_seq_u is None else cam_seq_u[blk], table, params,
                           min_latency_us)
        if acq is None:
            processed[blk] = True
            processed[second] = True
            second[:] = False
            out.n_failures += 1
            if len(out.failures) < 4:
                out.failures.append(why)
            continue
        seg = nseg
        nseg += 1
        fit_x, fit_y, c, r = _track_segment(out, seg, acq, t[blk], t, arrival, table, params, dev_order,
                                            processed, second, tol, W, min_lat)
        out.margins_us.append(acq.margin_us)
        out.seg_fits.append(_segment_fit(fit_x, fit_y, c, r))
        out.seg_free_run.append(_arrival_rate_ppm(out, seg, t, arrival, params))
        queue = arr_order[~processed[arr_order] & ~second[arr_order]]
        qpos = 0
    return nseg


def _track_segment(out: CameraTrack, seg: int, acq: Acquisition, t_blk, t, arrival, table: StrobeTable,
                   params: SyncParams, dev_order, processed, second, tol: float, W: int, min_lat: float):
    """Track every unprocessed frame in device order from a block's lock, refitting as it goes.

    Fills `out` for the frames it reaches; stops at ``lost_after`` misses in a row, whose run
    gets one more try against the next lock (`second`).  Returns the (x, y) pairs it fitted
    and the tracking fit's last (c, r).
    """
    P = table.period_us
    gate = params.gate_us(P)
    c, r = acq.c, acq.r
    hx = [t_blk[acq.fit_mask]]
    hy = [table.time_of(acq.seq[acq.fit_mask])]
    cand = dev_order[~processed[dev_order]]
    carry = 0
    all_x, all_y = [], []
    s0, n_fit = 0, len(hx[0])
    while s0 < len(cand):
        step = int(min(params.block, max(32, n_fit)))   # short steps while the fit is young
        idx = cand[s0:s0 + step]
        b = c + r * t[idx]
        sq, rs, rep = table.nearest(b)
        ok = (np.abs(rs) <= tol) & (arrival[idx] - (b - rs) >= min_lat)
        runs = _run_fails(ok | second[idx], carry)
        lost = np.flatnonzero(runs >= params.lost_after)
        if len(lost):
            p = int(lost[0])
            idx, b, sq, rs, rep, ok = idx[:p + 1], b[:p + 1], sq[:p + 1], rs[:p + 1], rep[:p + 1], ok[:p + 1]
        carry = int(runs[len(idx) - 1])
        s0 += len(idx)
        processed[idx] = True
        second[idx] = False
        out.seq[idx] = sq
        out.residual_us[idx] = rs
        out.t_board_rel[idx] = b
        out.matched[idx] = ok
        out.reported[idx] = rep & ok
        out.segment[idx] = seg
        # stamps far off the prediction, or far behind their arrival (jumped stamps), stay out of the fit
        fit_ok = ok & (np.abs(rs) <= gate) & (arrival[idx] - (b - rs) <= params.late_us)
        if fit_ok.any():
            xs, ys = t[idx[fit_ok]], b[fit_ok] - rs[fit_ok]
            hx.append(xs)
            hy.append(ys)
            all_x.append(xs)
            all_y.append(ys)
            xw = np.concatenate(hx)[-W:]
            yw = np.concatenate(hy)[-W:]
            hx, hy = [xw], [yw]
            n_fit = len(xw)
            c, r = line_fit(xw, yw, r, min_span=50 * P)
        if len(lost):
            # the run of misses that ended the lock gets one more try, against the next lock
            run_idx = cand[max(0, s0 - params.lost_after):s0]
            processed[run_idx] = False
            second[run_idx] = True
            out.seq[run_idx], out.segment[run_idx] = -1, -1
            out.residual_us[run_idx] = out.t_board_rel[run_idx] = np.nan
            log.info("camera lock lost after %d misses at device t=%.0f µs", params.lost_after, t[idx[-1]])
            break
    return all_x, all_y, c, r


def _segment_fit(all_x: list, all_y: list, c: float, r: float) -> tuple:
    """(c, r, rms, n, span_us) of a segment's pairs, corrupt stamps that landed near a strobe left out;
    c, r: the tracking fit, kept when there are no pairs."""
    if not all_x:
        return c, r, math.nan, 0, 0.0
    x = np.concatenate(all_x)
    y = np.concatenate(all_y)
    cg, rg = line_fit(x, y, r)
    e = y - (cg + rg * x)
    sig = 1.4826 * float(np.median(np.abs(e))) + 1e-3
    keep = np.abs(e) <= 6 * sig
    if keep.sum() >= 3 and not keep.all():
        x, y = x[keep], y[keep]
        cg, rg = line_fit(x, y, rg)
    rms = float(np.sqrt(np.mean((y - (cg + rg * x)) ** 2)))
    return cg, rg, rms, len(x), float(np.ptp(x))


def _arrival_rate_ppm(tr: CameraTrack, seg: int, t: np.ndarray, arrival: np.ndarray, params: SyncParams):
    """Drift (ppm) of the arrival floor against the lattice fit over one segment, or None if too short."""
    sel = (tr.segment == seg) & tr.matched
    if sel.sum() < 32:
        return None
    x = t[sel]
    if np.ptp(x) < params.free_run_min_span_s * 1e6:
        return None
    e = arrival[sel] - tr.t_board_rel[sel]
    xm = float(np.mean(x))
    _, slope, spread = envelope_line(x - xm, e)
    noise = 6 * max(spread, 1.0) / (np.ptp(x) / 2)
    return float(slope * 1e6), float(noise * 1e6)


def fit_camera_clock(t_device, strobe_seq, strobe_t_board_us, t_arrival_board_us, *, frame_seq=None,
                     params: SyncParams | None = None) -> CameraClockFit:
    """Fit one camera's device clock to the board clock from unassociated frames.

    t_device: (F,) device stamps (wrapping at 2**params.device_bits unless None).
    strobe_seq, strobe_t_board_us: (S,) the run's strobes.
    t_arrival_board_us: (F,) each frame's host arrival mapped to the board clock
        (``ClockFit.host_to_board_us(t_host_ns)``); only its floor matters.
    frame_seq: (F,) the camera's own counter (optional, excludes corrupt stamps).
    Returns the CameraClockFit of the longest locked segment; SyncError if none locks.
    """
    from .clock import unwrap
    params = (params or SyncParams()).check()
    table = StrobeTable.from_arrays(strobe_seq, strobe_t_board_us, params.max_fill)
    td = np.asarray(t_device)
    arr = np.asarray(t_arrival_board_us, dtype=np.float64) - table.ref_us
    if td.shape != arr.shape:
        raise SyncError("t_device %s and t_arrival_board_us %s differ in shape" % (td.shape, arr.shape))
    o = np.argsort(arr, kind="stable")
    tu = np.empty(len(td), np.int64)
    tu[o] = unwrap(td[o], params.device_bits) if params.device_bits else td[o].astype(np.int64)
    su = None
    if frame_seq is not None:
        fs = np.asarray(frame_seq)
        su = np.empty(len(fs), np.int64)
        su[o] = unwrap(fs[o], params.seq_bits) if params.seq_bits else fs[o].astype(np.int64)
    tr = track_camera(tu, arr, su, table, params)
    return camera_fit_from_track(tr, table, params)


def camera_fit_from_track(tr: CameraTrack, table: StrobeTable, params: SyncParams) -> CameraClockFit:
    """The CameraClockFit of a track's longest locked segment (SyncError if none)."""
    if not tr.seg_fits or max(f[3] for f in tr.seg_fits) == 0:
        why = "; ".join(sorted(set(tr.failures))) or "no frames"
        raise SyncError("camera clock does not lock to the strobes (%s); check the trigger wiring and that "
                        "the camera is in external-trigger mode" % why)
    i = int(np.argmax([f[3] for f in tr.seg_fits]))
    c, r, rms, n, span = tr.seg_fits[i]
    return CameraClockFit(tr.dev_ref, int(table.ref_us), float(c), float(r - 1), params.device_ticks_per_us,
                          rms, int(n), span / 1e6)
