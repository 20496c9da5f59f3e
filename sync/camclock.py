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

The jobs live apart: ``sync.params`` (the knobs), ``sync.camrate`` (the rate from the
stamps), ``sync.camlock`` (steps 1-2 and the verdicts when they fail), ``sync.camtrack``
(step 3 over a whole take); this module holds the model and the one-call fit, and
re-exports the others' public names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .camlock import Acquisition, acquire, rate_verdict, unlocked_status
from .camrate import lattice_rate, line_fit
from .camtrack import CameraTrack, track_camera
from .errors import SyncError
from .params import MIN_LOCK_FRAMES, SyncParams
from .strobes import StrobeTable

__all__ = ["SyncParams", "StrobeTable", "CameraClockFit", "Acquisition", "acquire", "CameraTrack",
           "track_camera", "fit_camera_clock", "line_fit", "lattice_rate", "rate_verdict", "unlocked_status",
           "MIN_LOCK_FRAMES"]


@dataclass(frozen=True)
class CameraClockFit:
    """board_us ≈ board_ref_us + offset_us + (1 + drift)·(t_device − device_ref)/ticks_per_us.

    device_ref: integer unwrapped device reading used as origin.
    drift: board rate / device rate − 1; drift_ppm in ppm.
    drift_sigma: its standard error (1 σ) from the fit's residuals; drift_sigma_ppm in ppm.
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
    drift_sigma: float = math.nan

    @property
    def drift_ppm(self) -> float:
        return self.drift * 1e6

    @property
    def drift_sigma_ppm(self) -> float:
        return self.drift_sigma * 1e6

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
    c, r, rms, n, span, sig = tr.seg_fits[i]
    return CameraClockFit(tr.dev_ref, int(table.ref_us), float(c), float(r - 1), params.device_ticks_per_us,
                          rms, int(n), span / 1e6, sig)
