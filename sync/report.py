"""sync-test verdicts: from one run's strobes, pings and frames to per-camera figures and PASS/FAIL.

Per camera: frames expected and received, dropped, duplicated, late, timecode mismatches,
association residual (µs p50/p99), exposure offset against the trigger and skew against the
rig (µs, from the LED timecode), device clock drift (ppm), numbering slips. For the rig: board
clock drift against the host (ppm), strobes the host did not receive, host latency. Each figure
beyond its threshold is a reason; any reason fails the run. Each clock's rate comes with its
standard error (1 σ): the board's from its pings (``sync.clock.drift_sigma``), a camera's from
its clock fit (``sync.camrate.slope_sigma``); a short run's estimate is only as good as its σ says.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from firmware_proto import timecode as TC

from .associate import Association, associate
from .clock import drift_sigma, fit_board_clock
from .errors import SyncError

log = logging.getLogger(__name__)


@dataclass
class CameraRecord:
    """What one camera delivered in a run. Arrays of shape (F,), in arrival order."""

    name: str
    hardware_sync: bool
    seq: np.ndarray
    t_device_us: np.ndarray
    t_host_ns: np.ndarray
    code: np.ndarray  # LED timecode read from the image, -1 where none
    code_valid: np.ndarray
    exposure_start_us: np.ndarray  # relative to the edge of the strobe the code names; NaN unknown
    exposure_end_us: np.ndarray
    error: str | None = None  # the camera failed mid-run (frames before it are kept)
    shed_by_host: int = 0     # frames the host received but could not keep (its grab ring full: a loaded host)
    timing: str = "ok"        # the capture's: "late" when its frames mostly missed their framesets


@dataclass
class Thresholds:
    max_skew_us: float = 50.0
    max_drop_rate: float = 0.001
    max_residual_p99_us: float = 100.0
    max_board_drift_ppm: float = 100.0
    max_latency_ms: float = 20.0


@dataclass
class CameraVerdict:
    name: str
    hardware_sync: bool
    status: str
    expected: int
    received: int
    dropped: int
    duplicated: int
    late: int
    unexpected: int
    timecode_read: int
    timecode_mismatches: int
    residual_us_p50: float | None
    residual_us_p99: float | None
    exposure_offset_us: float | None
    skew_us: float | None
    drift_ppm: float | None   # device clock against the board's: board rate / device rate − 1
    drift_sigma_ppm: float | None = None   # its standard error (1 σ)
    shed_by_host: int = 0     # of `dropped`: frames the host itself shed, not the camera
    unread: int = 0           # of `dropped`: on a late host, the strobes after its last frame that came in time
    timing: str = "ok"
    slips: list = field(default_factory=list)
    verdict: str = "PASS"
    reasons: list = field(default_factory=list)


@dataclass
class SyncReport:
    verdict: str
    reasons: list
    rate_hz: float
    strobes_expected: int
    strobes_received: int
    board_drift_ppm: float | None
    board_offset_uncertainty_us: float | None
    host_latency_ms_p50: float | None
    host_latency_ms_p99: float | None
    host_latency_ms_max: float | None
    cameras: list
    board_drift_sigma_ppm: float | None = None   # standard error (1 σ) of board_drift_ppm
    board_clock: dict = field(default_factory=dict)  # clock_figure(): the offset figure and its meaning
    # name -> (t_s, residual_us, exposure_offset_us), (F,) each, for plots; not in as_dict
    series: dict = field(default_factory=dict, repr=False)

    def as_dict(self) -> dict:
        d = asdict(self)
        d.pop("series")
        return _clean(d)


def _clean(x):
    """JSON-safe: NaN -> None, numpy scalars -> Python."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    return x


BOARD_CLOCK_MEANING = (
    "board - host clock offset from two-way pings. Two-way stamps cannot tell a clock offset from a "
    "difference between the request and reply delays (NTP and PTP assume them equal): where the link is "
    "symmetric the offset's error is offset_uncertainty_us (1 sigma); on a real link it is also off by half "
    "the asymmetry, at most offset_asymmetry_bound_us. Camera-to-camera skew comes from the LED timecode and "
    "does not depend on this offset.")


def clock_figure(fit) -> dict:
    """A sync.clock.ClockFit -> the board clock figure as reported, each number with its meaning.

    offset_us: board - host at the fit's centre; offset_uncertainty_us: its statistical error
    (1 sigma) assuming symmetric paths; offset_asymmetry_bound_us: the most an asymmetry between
    the paths can bias it (half the gap between the two delay envelopes); drift_ppm.
    """
    return _clean({"offset_us": fit.offset_us, "offset_uncertainty_us": fit.uncertainty_us(),
                   "offset_asymmetry_bound_us": fit.asymmetry_bound_us, "drift_ppm": fit.drift_ppm,
                   "pings": fit.n_used, "meaning": BOARD_CLOCK_MEANING})


def _pct(x: np.ndarray, q: float) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.percentile(x, q)) if len(x) else None


def analyze(strobes: np.ndarray, pongs, cameras: list[CameraRecord], *, rate_hz: float, expected: int,
            thresholds: Thresholds | None = None, board_error: str | None = None,
            association: Association | None = None) -> SyncReport:
    """One run -> SyncReport.

    strobes: (S, 2) int64 board seq and t_board_us as received; pongs: ping exchanges
    (host_sdk.board.Pong or (host_send_ns, host_recv_ns, board_rx_us, board_tx_us));
    cameras: what each camera delivered; expected: strobes the board was asked for.
    association: the decisions the capture made (the online associator's, per frame in the
    order of cameras' frames, and its camera summaries): sync-test judges those. None: the
    frames are associated here by the batch associator, an offline re-check of a recorded run.
    """
    th = thresholds or Thresholds()
    strobes = np.asarray(strobes, dtype=np.int64).reshape(-1, 2)
    reasons: list[str] = []
    if board_error:
        reasons.append(f"board failed during the run: {board_error}")
    if len(strobes) < 2:
        raise SyncError(f"only {len(strobes)} strobes arrived; is the board connected and started?")
    missing = expected - len(np.unique(strobes[:, 0]))
    if missing > 0:
        reasons.append(f"{missing} of {expected} strobes never reached the host")
    clock = fit_board_clock(pongs)
    drift, sigma = clock.drift_ppm, drift_sigma(pongs, clock) * 1e6
    if drift is not None and math.isfinite(drift) and abs(drift) > th.max_board_drift_ppm:
        reasons.append(f"board clock drifts {drift:+.1f} ± {sigma:.1f} ppm against the host "
                       f"(limit ±{th.max_board_drift_ppm:g} ppm): check the board's crystal")
    names = [c.name for c in cameras]
    cam_col = np.concatenate([np.full(len(c.seq), c.name, dtype=object) for c in cameras]) if cameras else np.empty(0, object)
    cat = lambda attr: np.concatenate([getattr(c, attr) for c in cameras]) if cameras else np.empty(0)  # noqa: E731
    if association is None:
        assoc = associate(strobes[:, 0], strobes[:, 1], cam_col, cat("seq"), cat("t_device_us"), cat("t_host_ns"),
                          clock=clock, cameras=names)
    else:
        assoc = association
        if len(assoc.strobe_seq) != len(cam_col):
            raise SyncError(f"the association holds {len(assoc.strobe_seq)} frames, the cameras {len(cam_col)}; "
                            "pass the decisions made for exactly these frames")
    order = np.argsort(strobes[:, 0], kind="stable")
    s_seq, s_t = strobes[order, 0], strobes[order, 1].astype(float)
    verdicts = []
    latencies = []
    series = {}
    start = 0
    for c in cameras:
        n = len(c.seq)
        sl = slice(start, start + n)
        start += n
        v = _camera_verdict(c, assoc, sl, expected, th, s_seq)
        seqs = assoc.strobe_seq[sl]
        t_s = (assoc.t_board_us[sl] - strobes[0, 1]) / 1e6
        offset = np.where(_code_matches(c, seqs), c.exposure_start_us, np.nan)
        series[c.name] = (t_s, assoc.residual_us[sl], offset)
        ok = seqs >= 0
        if ok.any():
            arrival = np.asarray(clock.host_to_board_us(c.t_host_ns[ok]), dtype=float)
            i = np.clip(np.searchsorted(s_seq, seqs[ok]), 0, len(s_seq) - 1)
            ts = np.where(s_seq[i] == seqs[ok], s_t[i], np.nan)  # NaN: a strobe the host never got
            latencies.append((arrival - ts) / 1e3)
        verdicts.append(v)
    _skews(verdicts, th)
    lat = np.concatenate(latencies) if latencies else np.empty(0)
    lat_max = float(np.nanmax(lat)) if len(lat) else None
    lat_p99 = _pct(lat, 99)
    # p99, not the maximum: one stall of the host's scheduler is not a rig fault, a spike of
    # a good fraction of a second is.
    if lat_p99 is not None and lat_p99 > th.max_latency_ms:
        reasons.append(f"host latency p99 {lat_p99:.1f} ms, peak {lat_max:.1f} ms (limit {th.max_latency_ms:g} ms): "
                       "frames reached the host late; check host load and USB bandwidth")
    for v in verdicts:
        if v.verdict != "PASS":
            reasons.append(f"{v.name}: {'; '.join(v.reasons)}")
    return SyncReport("FAIL" if reasons else "PASS", reasons, rate_hz, expected, len(strobes), drift,
                      clock.uncertainty_us(), _pct(lat, 50), lat_p99, lat_max, verdicts,
                      board_drift_sigma_ppm=sigma, board_clock=clock_figure(clock), series=series)


def _code_matches(c: CameraRecord, seqs: np.ndarray) -> np.ndarray:
    """(F,) the frame's LED code names the strobe it was matched to."""
    return c.code_valid & (seqs >= 0) & (c.code == seqs % TC.CODE_MOD)


def _camera_verdict(c: CameraRecord, assoc, sl: slice, expected: int, th: Thresholds,
                    strobe_seq: np.ndarray) -> CameraVerdict:
    s = assoc.cameras.get(c.name)
    seqs = assoc.strobe_seq[sl]
    res = np.abs(assoc.residual_us[sl][seqs >= 0])
    valid = c.code_valid & (seqs >= 0)
    matches = _code_matches(c, seqs)
    mismatches = int(np.sum(valid & ~matches))
    good = matches & np.isfinite(c.exposure_start_us)
    offset = float(np.median(c.exposure_start_us[good])) if good.any() else None
    assigned = len(np.unique(seqs[seqs >= 0]))
    v = CameraVerdict(
        name=c.name, hardware_sync=c.hardware_sync, status=s.status if s else "no_frames", expected=expected,
        received=len(c.seq), dropped=max(0, expected - assigned), duplicated=s.n_duplicate if s else 0,
        late=s.n_late if s else 0, unexpected=s.n_unexpected if s else 0, timecode_read=int(valid.sum()),
        timecode_mismatches=mismatches, residual_us_p50=_pct(res, 50), residual_us_p99=_pct(res, 99),
        exposure_offset_us=offset, skew_us=None,
        drift_ppm=s.clock.drift_ppm if s is not None and s.clock is not None else None,
        drift_sigma_ppm=s.clock.drift_sigma_ppm if s is not None and s.clock is not None else None,
        slips=[[int(a), int(k)] for a, k in (s.slips if s else [])])
    r = v.reasons
    if c.error:
        r.append(f"camera failed mid-run: {c.error}")
    if not c.hardware_sync:
        v.verdict = "SOFTWARE"
        r.append("software-synced only (free-running camera, e.g. uvc://): its exposures are not triggered")
        return v
    if v.status == "clock_drift":
        r.append(s.reason)   # names the clock that drifts (the board's or the camera's), with its figure
    elif v.status != "locked":
        what = {"free_running": "free-running: its frames do not follow the trigger",
                "other_rate": f"runs at another rate ({s.frame_rate_hz:.1f} Hz) than the strobes" if s else "",
                "no_frames": "delivered no frames"}.get(v.status, v.status)
        r.append(what + "; check its trigger input and wiring")
    # Frames the host shed are the host's fault, not the camera's: said as load, never as drops;
    # so, on a host whose capture ran late, are the strobes after the last frame that came in time
    # (the run ended before the rest were read).
    v.shed_by_host, v.timing = min(v.dropped, int(c.shed_by_host)), c.timing
    if c.timing == "late" and (seqs >= 0).any():
        v.unread = min(v.dropped - v.shed_by_host, int(np.sum(strobe_seq > seqs.max())))
    if v.shed_by_host or c.timing == "late":
        r.append(f"the host fell behind (timing {c.timing}): of {expected} frames it shed {v.shed_by_host} and had "
                 f"not read {v.unread} when the run ended (check the host's load and rerun)")
    lost = v.dropped - v.shed_by_host - v.unread
    if lost > th.max_drop_rate * expected:
        r.append(f"dropped {lost} of {expected} frames ({100 * lost / expected:.2f} %)")
    if v.duplicated:
        r.append(f"{v.duplicated} duplicated frames")
    for at, k in v.slips:
        r.append(f"frame numbering slipped by {k:+d} at strobe {at}")
    if mismatches:
        r.append(f"{mismatches} frames show another strobe's LED timecode than the one they were matched to")
    if v.residual_us_p99 is not None and v.residual_us_p99 > th.max_residual_p99_us:
        r.append(f"timestamp residual p99 {v.residual_us_p99:.1f} µs (limit {th.max_residual_p99_us:g} µs)")
    if r:
        v.verdict = "FAIL"
    return v


def _skews(verdicts: list[CameraVerdict], th: Thresholds) -> None:
    """Skew = exposure offset minus the rig's median offset (triggered, locked cameras)."""
    ref = [v.exposure_offset_us for v in verdicts
           if v.hardware_sync and v.status == "locked" and v.exposure_offset_us is not None]
    if not ref:
        return
    median = float(np.median(ref))
    for v in verdicts:
        if v.exposure_offset_us is None or not v.hardware_sync:
            continue
        v.skew_us = v.exposure_offset_us - median
        if abs(v.skew_us) > th.max_skew_us and v.status == "locked":
            v.reasons.append(f"exposes {v.skew_us:+.1f} µs off the rig (limit ±{th.max_skew_us:g} µs): "
                             "check its trigger delay and exposure settings")
            v.verdict = "FAIL"
