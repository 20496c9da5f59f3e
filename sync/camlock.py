"""Lattice lock and anchor of one block of a camera's frames, and the verdicts when it fails.

See ``sync.camclock`` for the method: the block's stamps must sit on a strobe lattice
(``sync.camrate``) within ``max_rate_ppm`` of the strobe period; the anchor (which strobe
the block starts at) comes from causality against the frames' host arrivals.  A lattice
just too far off is a clock that drifts, named by ``rate_verdict``; one far off, a camera
at a rate of its own.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from .camrate import lattice_step, line_fit
from .params import MIN_LOCK_FRAMES, SyncParams
from .strobes import StrobeTable

log = logging.getLogger(__name__)

__all__ = ["Acquisition", "CLOCK_RATE_SPAN", "rate_verdict", "unlocked_status", "acquire"]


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
    pd = lattice_step(d, P, tol, params.min_lock_fraction * 0.75 * (m - 1))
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
