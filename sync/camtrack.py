"""Batch placement of one camera's frames: lock, anchor and track over a whole take.

Blocks are taken in arrival order and locked (``sync.camlock``); a lock is tracked frame
by frame in device order, each frame mapped to the nearest strobe through a sliding
least-squares fit of board ≈ c + r·device, until ``lost_after`` misses in a row end it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from .camlock import Acquisition, acquire
from .camrate import line_fit, slope_sigma, stamp_quantum_us
from .clock import envelope_line
from .params import SyncParams
from .strobes import StrobeTable

log = logging.getLogger(__name__)

__all__ = ["CameraTrack", "track_camera"]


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
    seg_fits: list = field(default_factory=list)     # per segment: (c, r, rms, n, span_us, σ of r)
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
        out.seg_fits.append(_segment_fit(fit_x, fit_y, c, r, stamp_quantum_us(params.device_ticks_per_us)))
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


def _segment_fit(all_x: list, all_y: list, c: float, r: float, quantum: float) -> tuple:
    """(c, r, rms, n, span_us, σ of r) of a segment's pairs, corrupt stamps that landed near a strobe
    left out; c, r: the tracking fit, kept when there are no pairs."""
    if not all_x:
        return c, r, math.nan, 0, 0.0, math.nan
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
    return cg, rg, rms, len(x), float(np.ptp(x)), slope_sigma(x, y, cg, rg, quantum)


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
