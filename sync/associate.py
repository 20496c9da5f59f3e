"""Frame ↔ strobe association: which strobe exposed each camera frame.

Method.  Matching is done on device timestamps mapped into the board clock, never
on host arrival times (they jitter by milliseconds).  Per camera, the device
clock is locked to the strobe lattice and anchored by causality (a frame cannot
reach the host before its exposure), then tracked with a sliding least-squares
fit (see ``sync.camclock``); each frame goes to the nearest strobe if within
``match_tol_us``, else it is UNEXPECTED.  Among frames claiming one strobe, the
primary is the on-time one nearest in time (ties: earliest arrival), the others
are DUPLICATE; a frame arriving more than ``late_us`` after its strobe is LATE
but still assigned.  A locked camera's strobes without a frame are dropped.
The camera's own counter is the cross-check: strobe seq − counter is constant
while numbering is sound; a new value held for ``slip_confirm`` frames is a
numbering slip of K (reported at the strobe where it starts; K > 0: the counter
jumped K ahead of the strobes, K < 0: it fell behind), shorter excursions flag
SEQ_MISMATCH.  A camera that never locks
is "free_running" (or "other_rate" when its frame rate is not the strobe rate);
one whose arrival floor drifts against its lattice lock by more than
``free_run_ppm`` is free-running at the nominal rate.

``associate`` is the batch form (whole take, arrays in and out, vectorised);
``sync.online.OnlineAssociator`` is the streaming form, with the same rules. The capture
(`record` and `sync-test` alike) decides with the streaming form; this batch form is the
offline re-check of a recorded run (``sync.report.analyze`` given no association), and the
two are tested against each other on the same frames.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from .camclock import CameraClockFit, camera_fit_from_track
from .camlock import rate_verdict, unlocked_status
from .camrate import lattice_rate
from .camtrack import CameraTrack, track_camera
from .clock import as_clock, measured_drift_ppm, unwrap
from .errors import SyncError
from .numbering import MISMATCH_FLAG, SLIP_FLAG, seq_runs
from .params import SyncParams
from .strobes import StrobeTable

log = logging.getLogger(__name__)

__all__ = ["OK", "LATE", "DUPLICATE", "UNEXPECTED", "SEQ_MISMATCH", "SLIP", "STROBE_MISSING", "flag_names",
           "CameraSummary", "Association", "associate", "associate_frames", "confidence", "frame_confidence",
           "FLAG_CONFIDENCE", "seq_runs"]

# Per-frame label codes: bit flags, 0 is a clean assignment.
OK = 0
LATE = 1             # arrived more than late_us after its strobe, still assigned
DUPLICATE = 2        # another frame of this camera holds the strobe
UNEXPECTED = 4       # matches no strobe (free-running camera, other rate, corrupt stamp); seq −1
SEQ_MISMATCH = 8     # the camera counter disagrees with its numbering here (a glitch, not a slip)
SLIP = 16            # first frame after a numbering slip
STROBE_MISSING = 32  # assigned to a strobe the board did not report (gap filled by interpolation)
assert SEQ_MISMATCH == MISMATCH_FLAG and SLIP == SLIP_FLAG

_NAMES = [(LATE, "late"), (DUPLICATE, "duplicate"), (UNEXPECTED, "unexpected"), (SEQ_MISMATCH, "seq_mismatch"),
          (SLIP, "slip"), (STROBE_MISSING, "strobe_missing")]


def flag_names(code: int) -> list[str]:
    """Names of the flags set in one label code ([] for OK)."""
    return [n for b, n in _NAMES if int(code) & b]


@dataclass
class CameraSummary:
    """What happened to one camera over the take.

    status: "locked", "free_running" (does not lock to the strobes, or drifts
        against them), "other_rate" (runs at a rate that is not the strobe rate),
        "clock_drift" (a clock runs too far off to follow: reason names it, with the
        figure) or "no_frames".
    slips: [(strobe_seq, K)]: from that strobe on, the camera counter runs K ahead
        of where it ran before (K < 0: behind).
    counter_offset: camera counter − strobe seq at the start (None without a lock).
    dropped: (n,) strobe seqs of this camera's locked span with no frame.
    clock: device → board fit of the longest locked segment (None if none).
    anchor_margin_us: smallest causality slack of the anchors (confidence).
    arrival_drift_ppm: drift of the arrival floor against the lock (free-run check).
    reason: why it did not lock, when it did not.
    """

    camera: object
    status: str
    n_frames: int = 0
    n_assigned: int = 0
    n_dropped: int = 0
    n_duplicate: int = 0
    n_late: int = 0
    n_unexpected: int = 0
    n_seq_mismatch: int = 0
    slips: list = field(default_factory=list)
    counter_offset: int | None = None
    first_seq: int | None = None
    dropped: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    clock: CameraClockFit | None = None
    frame_rate_hz: float = math.nan
    anchor_margin_us: float = math.nan
    arrival_drift_ppm: float = math.nan
    reason: str = ""


@dataclass
class Association:
    """Batch result; per-frame arrays are aligned with the input frames.

    strobe_seq: (F,) int64 board seq of the exposing strobe, −1 if none.
    flags: (F,) uint16 label codes (bit flags above).
    confidence: (F,) float64 in [0, 1]; 0 for unassigned frames.
    t_board_us: (F,) float64 the frame's device stamp on the board clock (NaN if unlocked).
    residual_us: (F,) float64 mapped stamp − strobe time (NaN if unlocked).
    cameras: camera id -> CameraSummary.
    """

    strobe_seq: np.ndarray
    flags: np.ndarray
    confidence: np.ndarray
    t_board_us: np.ndarray
    residual_us: np.ndarray
    cameras: dict

    def dropped(self, camera) -> np.ndarray:
        """Strobe seqs for which `camera` delivered no frame."""
        return self.cameras[camera].dropped


# What each flag leaves of a frame's confidence (an UNEXPECTED frame has none).
FLAG_CONFIDENCE = ((DUPLICATE, 0.5), (SEQ_MISMATCH, 0.4), (STROBE_MISSING, 0.9))


def confidence(residual_us, tol_us: float, margin_us, margin_full_us: float, flags) -> np.ndarray:
    """Confidence in [0, 1] of assignments, (F,) arrays (or scalars) -> (F,).

    time term 1 − (|residual|/tol)², anchor term 0.5 + 0.5·min(1, margin/margin_full),
    times FLAG_CONFIDENCE's factor of each flag set (DUPLICATE 0.5, SEQ_MISMATCH 0.4,
    STROBE_MISSING 0.9); 0 if UNEXPECTED.
    """
    res = np.abs(np.asarray(residual_us, dtype=np.float64))
    flags = np.asarray(flags)
    ct = np.clip(1 - (res / tol_us) ** 2, 0, 1)
    ca = 0.5 + 0.5 * np.clip(np.asarray(margin_us, dtype=np.float64) / margin_full_us, 0, 1)
    c = ct * ca
    for flag, factor in FLAG_CONFIDENCE:
        c = np.where(flags & flag, factor * c, c)
    c = np.where((flags & UNEXPECTED) | ~np.isfinite(c), 0.0, c)
    return c


def frame_confidence(res: float, tol: float, margin: float, full: float, flags: int) -> float:
    """``confidence`` of one frame, in plain floats (the online associator's per-frame call)."""
    if flags & UNEXPECTED or not math.isfinite(res):
        return 0.0
    c = max(0.0, 1.0 - (abs(res) / tol) ** 2) * (0.5 + 0.5 * min(1.0, max(0.0, margin / full)))
    for flag, factor in FLAG_CONFIDENCE:
        if flags & flag:
            c *= factor
    return c if math.isfinite(c) else 0.0


def associate(strobe_seq, strobe_t_board_us, camera, frame_seq, t_device, t_host_ns, *, clock=None,
              params: SyncParams | None = None, cameras=None) -> Association:
    """Assign every frame of a take to the strobe that exposed it.

    strobe_seq, strobe_t_board_us: (S,) the run's strobes (board seq, board µs).
    camera: (F,) camera id per frame (str or int); frame_seq: (F,) the camera's own
        counter (wrapping at 2**params.seq_bits); t_device: (F,) device µs stamps
        (wrapping at 2**params.device_bits); t_host_ns: (F,) host arrival,
        time.monotonic_ns.
    clock: ClockFit/BoardClock mapping host ns to board µs (None: board µs = host ns/1000).
    cameras: ids expected; one with no frames is reported "no_frames".
    Returns an Association (per-frame arrays in input order plus per-camera summaries).
    """
    params = (params or SyncParams()).check()
    clock = as_clock(clock)
    table = StrobeTable.from_arrays(strobe_seq, strobe_t_board_us, params.max_fill)
    cam = np.asarray(camera)
    fseq = np.asarray(frame_seq)
    tdev = np.asarray(t_device)
    th = np.asarray(t_host_ns)
    F = len(cam)
    if not (fseq.shape == tdev.shape == th.shape == (F,)):
        raise SyncError("camera, frame_seq, t_device and t_host_ns must be 1-D of one length, got %s %s %s %s"
                        % (cam.shape, fseq.shape, tdev.shape, th.shape))
    arrival_all = np.asarray(clock.host_to_board_us(th), dtype=np.float64) - table.ref_us
    ids, inv = np.unique(cam, return_inverse=True) if F else (np.empty(0, object), np.empty(0, np.int64))
    P = table.period_us
    tol = params.tol_us(P)
    out_seq = np.full(F, -1, np.int64)
    out_flags = np.zeros(F, np.uint16)
    out_conf = np.zeros(F)
    out_tb = np.full(F, np.nan)
    out_res = np.full(F, np.nan)
    summaries: dict = {}
    tracks: dict = {}
    for ci, cid in enumerate(ids):
        idx = np.flatnonzero(inv == ci)
        arr = arrival_all[idx]
        o = np.argsort(arr, kind="stable")
        tu = np.empty(len(idx), np.int64)
        su = np.empty(len(idx), np.int64)
        tu[o] = unwrap(tdev[idx][o], params.device_bits) if params.device_bits else tdev[idx][o].astype(np.int64)
        su[o] = unwrap(fseq[idx][o], params.seq_bits) if params.seq_bits else fseq[idx][o].astype(np.int64)
        tr = track_camera(tu, arr, su, table, params)
        tracks[cid] = (idx, arr, su, tr)
    free = _free_run_segments(tracks, params)
    for cid, (idx, arr, su, tr) in tracks.items():
        s = _label_camera(cid, idx, arr, su, tr, free.get(cid, set()), table, params, tol,
                          measured_drift_ppm(clock))
        summaries[cid] = s["summary"]
        out_seq[idx] = s["seq"]
        out_flags[idx] = s["flags"]
        out_conf[idx] = s["conf"]
        out_tb[idx] = tr.t_board_rel + table.ref_us
        out_res[idx] = tr.residual_us
    for cid in (cameras or []):
        if cid not in summaries:
            summaries[cid] = CameraSummary(cid, "no_frames", reason="no frames from this camera")
    return Association(out_seq, out_flags, out_conf, out_tb, out_res, summaries)


def associate_frames(strobes, frames, *, clock=None, params: SyncParams | None = None,
                     cameras=None) -> Association:
    """``associate`` over sequences of ``sync.types.Strobe`` and ``sync.types.Frame``.

    Per-frame arrays of the result follow the order of `frames`.
    """
    st = np.asarray([(int(s[0]), int(s[1])) for s in strobes], dtype=np.int64).reshape(-1, 2)
    cam = np.empty(len(frames), dtype=object)
    cam[:] = [f[0] for f in frames]
    fr = np.asarray([(int(f[1]), int(f[2]), int(f[3])) for f in frames], dtype=np.int64).reshape(-1, 3)
    return associate(st[:, 0], st[:, 1], cam, fr[:, 0], fr[:, 1], fr[:, 2], clock=clock, params=params,
                     cameras=cameras)


def _free_run_segments(tracks: dict, params: SyncParams) -> dict:
    """camera -> set of segment indices whose arrival floor drifts against the lock."""
    flagged: dict = {}
    slopes = []
    for cid, (_, _, _, tr) in tracks.items():
        for seg, fr in enumerate(tr.seg_free_run):
            if fr is None:
                continue
            slope, noise = fr
            slopes.append(slope)
            if abs(slope) > max(params.free_run_ppm, noise):
                flagged.setdefault(cid, set()).add(seg)
    n_seg = len(slopes)
    n_flag = sum(len(v) for v in flagged.values())
    if n_seg >= 2 and n_flag == n_seg and np.ptp(slopes) < 2 * params.free_run_ppm:
        log.warning("every camera's arrivals drift %.0f ppm against its lock; the board clock fit looks wrong "
                    "(pass clock=fit_board_clock(pings)); not marking cameras free-running", float(np.median(slopes)))
        return {}
    return flagged


def _label_camera(cid, idx, arr, su, tr: CameraTrack, free: set, table: StrobeTable, params: SyncParams,
                  tol: float, board_ppm: float = math.nan) -> dict:
    """One camera's track -> per-frame seq, flags, confidence and its CameraSummary."""
    assigned = tr.matched & (tr.segment >= 0)
    if free:
        assigned &= ~np.isin(tr.segment, list(free))
    seq = np.where(assigned, tr.seq, -1)
    flags, late = _time_flags(assigned, arr, tr, params)
    primary = _primaries(assigned, late, seq, arr, tr, flags)
    k0, slip_list = _numbering(primary, late, seq, su, flags, params)
    margins = np.array(tr.margins_us + [math.nan])
    m_frame = np.where(tr.segment >= 0, margins[np.clip(tr.segment, 0, None)], 0.0)
    conf = confidence(tr.residual_us, tol, m_frame, params.margin_us(table.period_us), flags)
    first_seq, dropped = _drops(primary, seq, table)
    status, reason = _status(len(idx), assigned, free, tr, table, params, board_ppm)
    try:
        fit = camera_fit_from_track(tr, table, params)
    except SyncError:
        fit = None
    fr = [f for f in tr.seg_free_run if f is not None]
    summ = CameraSummary(
        cid, status, n_frames=len(idx), n_assigned=int(assigned.sum()), n_dropped=int(len(dropped)),
        n_duplicate=int((flags & DUPLICATE).astype(bool).sum()), n_late=int(late.sum()),
        n_unexpected=int((flags & UNEXPECTED).astype(bool).sum()),
        n_seq_mismatch=int((flags & SEQ_MISMATCH).astype(bool).sum()), slips=slip_list,
        counter_offset=k0, first_seq=first_seq, dropped=dropped, clock=fit, frame_rate_hz=float(tr.frame_rate_hz),
        anchor_margin_us=float(np.min(tr.margins_us)) if tr.margins_us else math.nan,
        arrival_drift_ppm=float(fr[0][0]) if fr else math.nan, reason=reason)
    if slip_list:
        log.warning("camera %s: numbering slipped %s", cid, ", ".join("by %+d at strobe %d" % (k, s)
                                                                      for s, k in slip_list))
    return {"seq": seq, "flags": flags, "conf": conf, "summary": summ}


def _time_flags(assigned: np.ndarray, arr: np.ndarray, tr: CameraTrack, params: SyncParams):
    """(F,) flags (UNEXPECTED, LATE, STROBE_MISSING) and (F,) LATE mask of one camera's frames."""
    flags = np.where(assigned, 0, UNEXPECTED).astype(np.uint16)
    t_s = tr.t_board_rel - tr.residual_us
    late = assigned & (arr - t_s > params.late_us)
    flags |= np.where(late, LATE, 0).astype(np.uint16)
    flags |= np.where(assigned & ~tr.reported, STROBE_MISSING, 0).astype(np.uint16)
    return flags, late


def _primaries(assigned, late, seq, arr, tr: CameraTrack, flags: np.ndarray) -> np.ndarray:
    """Indices of the frame holding each strobe, in strobe order; the others get DUPLICATE.

    The on-time frame nearest its strobe on its segment's global fit (so that identical
    stamps tie exactly), then the earliest to arrive.
    """
    a = np.flatnonzero(assigned)
    t_s = tr.t_board_rel - tr.residual_us
    fits = np.array([f[:2] for f in tr.seg_fits] + [(0.0, 1.0)])
    cg, rg = fits[tr.segment[a], 0], fits[tr.segment[a], 1]
    res_g = np.abs(cg + rg * tr.t_dev_rel[a] - t_s[a])
    key2 = np.where(late[a], arr[a], res_g)
    o = a[np.lexsort((a, arr[a], key2, late[a], seq[a]))]
    first = np.ones(len(o), bool)
    first[1:] = seq[o][1:] != seq[o][:-1]
    flags[o[~first]] |= DUPLICATE
    return o[first]


def _numbering(pr: np.ndarray, late, seq, su, flags: np.ndarray, params: SyncParams):
    """Counter cross-check over the primaries: sets SEQ_MISMATCH and SLIP; -> (k0, [(strobe, K)])."""
    ontime = pr[~late[pr]]
    kvals = su[ontime] - seq[ontime]
    mism, slips, kcur, k0 = seq_runs(kvals, params.slip_confirm)
    flags[ontime[mism]] |= SEQ_MISMATCH
    slip_list = []
    for pos, dk in slips:
        flags[ontime[pos]] |= SLIP
        slip_list.append((int(seq[ontime[pos]]), int(dk)))
    lp = pr[late[pr]]
    if len(lp) and len(ontime):
        j = np.clip(np.searchsorted(seq[ontime], seq[lp]) - 1, 0, len(ontime) - 1)
        flags[lp[(su[lp] - seq[lp]) != kcur[j]]] |= SEQ_MISMATCH
    return k0, slip_list


def _drops(pr: np.ndarray, seq: np.ndarray, table: StrobeTable):
    """(first assigned strobe or None, (n,) strobes from it on with no frame)."""
    if not len(pr):
        return None, np.empty(0, np.int64)
    first_seq = int(seq[pr].min())
    span = table.seq[table.seq >= first_seq]
    return first_seq, np.setdiff1d(span, seq[pr], assume_unique=False)


def _status(n: int, assigned, free: set, tr: CameraTrack, table: StrobeTable, params: SyncParams,
            board_ppm: float) -> tuple[str, str]:
    """(status, reason) of one camera (see CameraSummary)."""
    if n == 0:
        return "no_frames", "no frames from this camera"
    if assigned.any():
        return "locked", ""
    if free:
        fr = [f for f in tr.seg_free_run if f is not None]
        return "free_running", "arrivals drift %.0f ppm against the strobes" % fr[0][0]
    rate = lattice_rate(tr.t_dev_rel, table.period_us, params.tol_us(table.period_us))
    if not math.isfinite(rate):
        rate = 1e6 / (tr.frame_rate_hz * table.period_us) - 1     # device clock against the board's
    status = unlocked_status(rate, params)
    if status == "clock_drift":
        return status, rate_verdict(rate, params.max_rate_ppm, board_ppm)
    return status, (tr.failures[0] if tr.failures else "no frame matches a strobe") + \
        (" (%d blocks)" % tr.n_failures if tr.n_failures > 1 else "")
