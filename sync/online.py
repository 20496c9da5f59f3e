"""Streaming frame ↔ strobe association, with the same rules as ``sync.associate``.

Feed strobes and frames as they arrive, in any interleaving (each stream may be
out of host-arrival order by up to ``params.reorder_us``); every call returns
the events it decided:

- ``Assignment(frame_id, camera, strobe_seq, flags, confidence, t_board_us, residual_us)``
  for every frame, once decided (``strobe_seq`` −1 with UNEXPECTED);
- ``Dropped(camera, strobe_seq)`` when a locked camera's frame for a strobe has not
  come within ``late_us`` by its own later frames' arrival stamps (a LATE frame may
  still follow: it then arrives as an Assignment for that strobe and the drop is
  withdrawn from the summary);
- ``CameraEvent(camera, kind, strobe_seq, value)`` for "locked", "lost",
  "free_running", "other_rate", "clock_drift" (value: the verdict naming the board's
  or the camera's clock and its figure; the frames then go out UNEXPECTED, kept but
  unplaced) and "slip" (value K).

A strobe is decided for a camera ``late_us + reorder_us`` after its board time,
as seen through that camera's own newest arrival (the stamp its frames carry),
not the rig's: a camera whose frames reach the reader late in wall time (a slow
transport or simulator) is not found to drop them; a Dropped is a strobe its
own frame stream has gone past.  Decisions lag exposure by about that much;
numbering decisions wait up to ``slip_confirm`` more frames.  A camera that
has a frame on the newest strobe, or sends nothing more (``end_camera``), is
decided on the rig's time; one that falls silent, once ``strobe_memory_s``
behind.  Memory is bounded: strobes are kept ``strobe_memory_s``, the clock fit
holds ``fit_window`` pairs, pending frames only span the decision lag.

Given the same data, in host-arrival order, and the same (frozen) board clock,
the assignments, flags and per-camera summaries equal the batch ones; confidences
agree to within the difference of the two forms' sliding fits (< 0.005 for clean
frames).  Frames are processed in host-arrival order: each is held ``reorder_us``
first, which costs no latency since strobes wait that long anyway.  Known
differences: a camera free-running at the *nominal* rate is only recognised
once ``free_run_min_span_s`` of its frames are in (batch: from the first); input
more than ``reorder_us`` out of order, or a board clock that changes under the
association, can change decisions near the thresholds.
"""

from __future__ import annotations

import heapq
import logging
import math

import numpy as np

from .associate import DUPLICATE, LATE, SEQ_MISMATCH, STROBE_MISSING, UNEXPECTED, frame_confidence
from .camlock import acquire, rate_verdict, unlocked_status
from .camrate import lattice_rate, line_fit
from .clock import MAX_BOARD_DRIFT_PPM, ClockDriftError, as_clock, envelope_line, measured_drift_ppm
from .errors import SyncError
from .online_state import Assignment, CameraEvent, CameraState, Dropped, FrameRecord
from .params import SyncParams
from .strobes import StrobeTable

log = logging.getLogger(__name__)

__all__ = ["Assignment", "Dropped", "CameraEvent", "OnlineAssociator"]


class OnlineAssociator:
    """Streaming association of frames to strobes (see module docstring).

    clock: ClockFit or BoardClock mapping host ns to board µs (None: identity).
    params: SyncParams shared with the batch form.
    cameras: ids expected (one that never sends is "no_frames" in the summary).
    """

    def __init__(self, clock=None, params: SyncParams | None = None, cameras=None):
        self.clock = as_clock(clock)
        self.params = (params or SyncParams()).check()
        self.table = StrobeTable(self.params.max_fill)
        self._cams: dict = {}
        for c in cameras or []:
            self._cam(c)
        self._out: list = []
        self._held: list = []      # frames waiting reorder_us, as a heap by arrival
        self._wm = -math.inf
        self._fed = -math.inf      # the newest time the input itself shows (strobes, arrivals), not the wall clock
        self._nf = 0
        self._finished = False
        self._finishing = False
        self.board_verdict: str | None = None   # why no frame is placed any more (the board's clock)
        self._told_board_drift: set = set()

    # ------------------------------------------------------------------ input
    def add_strobe(self, seq: int, t_board_us: int) -> list:
        """One strobe (board seq, board µs), in seq order."""
        self._check_open()
        self.table.add(seq, t_board_us)
        t = float(int(t_board_us) - self.table.ref_us)
        self._wm = max(self._wm, t)
        self._fed = max(self._fed, t)
        self._pump()
        return self._take()

    def add_strobes(self, strobes) -> list:
        """Several Strobe(seq, t_board_us), oldest first."""
        return self.add_batch(strobes=strobes)

    def add_frame(self, camera, seq: int, t_device: int, t_host_ns: int, frame_id: int | None = None) -> list:
        """One frame: camera id, its counter, raw device µs stamp, host arrival (monotonic ns).

        frame_id defaults to the running count of frames fed (0, 1, ...).
        """
        self._check_open()
        self._take_frame(camera, seq, t_device, t_host_ns, frame_id)
        self._pump()
        return self._take()

    def add_batch(self, strobes=(), frames=()) -> list:
        """What arrived together (a capture loop's step), decided in one pass.

        strobes: Strobe(seq, t_board_us) pairs, in seq order; frames: (camera, seq, t_device,
        t_host_ns, frame_id) tuples (frame_id None: the running count), in host-arrival order.
        A frame is held ``reorder_us`` before it is tracked and a strobe is decided ``late_us +
        reorder_us`` after it, so one pass at the end sees what a pass per item would and places
        every frame alike; what it saves is the per-item pass over every camera's pending
        strobes.  (A frame later than its strobe's decision in the per-item form is a LATE
        frame after a Dropped; in one batch, a LATE frame with no Dropped.)
        """
        self._check_open()
        for s in strobes:
            self.table.add(s[0], s[1])
            t = float(int(s[1]) - self.table.ref_us)
            self._wm = max(self._wm, t)
            self._fed = max(self._fed, t)
        for f in frames:
            self._take_frame(*f)
        self._pump()
        return self._take()

    def _take_frame(self, camera, seq: int, t_device: int, t_host_ns: int, frame_id: int | None) -> None:
        """Count one frame in and hold it for release in arrival order (no decisions)."""
        cam = self._cam(camera)
        fid = self._nf if frame_id is None else frame_id
        self._nf += 1
        arr_abs = self._board_us(t_host_ns)
        cam.n["frames"] += 1
        if arr_abs is None:     # the board's clock is off beyond following: kept, unplaced
            self._out.append(Assignment(fid, cam.cid, -1, UNEXPECTED, 0.0, math.nan, math.nan))
            cam.n["unexpected"] += 1
            self._tell_board_drift()
            return
        if self.table.ref_us is None:
            self.table.ref_us = int(arr_abs)
        arr = arr_abs - self.table.ref_us
        # x holds the unwrapped stamp until released
        rec = FrameRecord(fid, cam.ut(t_device), arr, int(t_host_ns), cam.us(seq))
        self._wm = max(self._wm, arr)
        self._fed = max(self._fed, arr)
        cam.wm = max(cam.wm, arr)
        heapq.heappush(self._held, (arr, self._nf, cam.cid, rec))

    def _release(self) -> None:
        """Hand held frames on in host-arrival order once no earlier one can still come."""
        limit = self._wm - self.params.reorder_us
        while self._held and self._held[0][0] <= limit:
            _, _, cid, rec = heapq.heappop(self._held)
            cam = self._cams[cid]
            if cam.dev_ref is None:
                cam.dev_ref = rec.x
            rec.x = (rec.x - cam.dev_ref) / self.params.device_ticks_per_us
            if cam.last is not None and \
                    abs((rec.x - cam.last[0]) - (rec.arr - cam.last[1])) > self.params.clock_jump_s * 1e6:
                self._new_epoch(cam)
            cam.last = (rec.x, rec.arr)
            self._feed(cam, rec)

    def add(self, frame) -> list:
        """A sync.types.Frame (camera, seq, t_device_us, t_host_ns, image)."""
        return self.add_frame(frame[0], frame[1], frame[2], frame[3])

    def advance(self, now_host_ns: int) -> list:
        """Let time pass with no input (decides strobes whose wait is over)."""
        now = self._board_us(now_host_ns) if self.table.ref_us is not None else None
        if now is not None:
            self._wm = max(self._wm, now - self.table.ref_us)
        self._pump()
        return self._take()

    def end_camera(self, camera) -> list:
        """No more frames will come from camera (it went away): decide its strobes on the rig's time."""
        self._check_open()
        self._cam(camera).ended = True
        self._pump()
        return self._take()

    def finish(self) -> list:
        """End of input: decide everything still pending."""
        if self._finished:
            return []
        self._finishing = True
        self._wm = math.inf
        self._release()
        for cam in self._cams.values():
            if not cam.locked and cam.block:
                self._close_block(cam)
        self._pump()
        for cam in self._cams.values():
            self._flush_misses(cam)
            for rec in cam.second:
                self._emit(cam, rec, UNEXPECTED)
            cam.second = []
            self._emit_numbered(cam, cam.numbering.flush())
        self._finished = True
        return self._take()

    # ------------------------------------------------------------------ output
    def summary(self) -> dict:
        """camera id -> CameraSummary (counts so far; final after finish())."""
        board_ppm = measured_drift_ppm(self.clock)
        return {cid: cam.summary(self.table, self.params, self._clock_rate(cam), board_ppm, self.board_verdict)
                for cid, cam in self._cams.items()}

    # ------------------------------------------------------------------ internals
    def _board_us(self, t_host_ns: int) -> float | None:
        """Host ns on the board clock; None once the board's clock is found off beyond following."""
        if self.board_verdict is None:
            try:
                return float(self.clock.host_to_board_us(int(t_host_ns)))
            except ClockDriftError as exc:
                self.board_verdict = ("the board's clock runs %+.0f ppm against the host, beyond ±%g ppm: check "
                                      "the board's crystal; frames are not placed from here on"
                                      % (exc.ppm, getattr(self.clock, "max_drift_ppm", MAX_BOARD_DRIFT_PPM)))
                log.error("%s", self.board_verdict)
        return None

    def _clock_rate(self, cam: CameraState) -> float:
        """The camera's device clock rate against the board's − 1: its last failed block's lattice,
        else its median frame interval."""
        if math.isfinite(cam.clock_rate):
            return cam.clock_rate
        P = self.table.period_us if len(self.table) >= 2 else math.nan
        return 1e6 / (cam.rate_hz * P) - 1

    def _tell_board_drift(self) -> None:
        for cam in self._cams.values():
            if cam.cid not in self._told_board_drift:
                self._told_board_drift.add(cam.cid)
                self._out.append(CameraEvent(cam.cid, "clock_drift", -1, self.board_verdict))

    def _check_open(self):
        if self._finished:
            raise SyncError("OnlineAssociator.finish() was called; start a new one for a new run")

    def _cam(self, cid) -> CameraState:
        cam = self._cams.get(cid)
        if cam is None:
            cam = self._cams[cid] = CameraState(cid, self.params)
        return cam

    def _take(self) -> list:
        out, self._out = self._out, []
        return out

    def _horizon(self, cam: CameraState) -> float:
        """How far (board µs from ref) time has gone for cam: its own newest arrival; the rig's
        when nothing is outstanding (it has a frame on the newest strobe, or has ended), or once
        it has fallen strobe_memory_s behind."""
        if cam.ended or cam.top >= self.table.last_seq:
            return self._wm
        return min(self._wm, max(cam.wm, self._wm - self.params.strobe_memory_s * 1e6))

    def _tol(self) -> float:
        return self.params.tol_us(self.table.period_us)

    def _emit(self, cam: CameraState, rec: FrameRecord, flags: int) -> None:
        P = self.table.period_us
        unexpected = bool(flags & UNEXPECTED)
        seq = -1 if unexpected else rec.seq
        c, r, margin = cam.segs.get(rec.seg, (cam.c, cam.r, cam.margin))
        conf = frame_confidence(rec.res, self._tol(), margin, self.params.margin_us(P), flags)
        b = c + r * rec.x
        tb = self.table.ref_us + b if cam.ever_locked else math.nan
        self._out.append(Assignment(rec.fid, cam.cid, int(seq), int(flags), conf, tb, rec.res))
        n = cam.n
        if unexpected:
            n["unexpected"] += 1
        else:
            n["assigned"] += 1
            n["late"] += bool(flags & LATE)
            n["dup"] += bool(flags & DUPLICATE)
        n["mismatch"] += bool(flags & SEQ_MISMATCH)

    def _feed(self, cam: CameraState, rec: FrameRecord) -> None:
        if cam.locked:
            self._track(cam, rec)
            return
        if cam.block and rec.arr > cam.a0 + self.params.acquire_window_s * 1e6:
            if not self._close_block(cam):
                cam.block.append(rec)      # no strobes yet: keep buffering
                return
            if cam.locked:
                self._track(cam, rec)
                return
        if not cam.block:
            cam.a0 = rec.arr
        cam.block.append(rec)
        if len(cam.block) >= self.params.acquire_frames:
            self._close_block(cam)

    def _close_block(self, cam: CameraState) -> bool:
        """Try to lock on the buffered block; False if it must wait for strobes."""
        if self.board_verdict is not None:
            # The board's clock is beyond following: no new lock on frames held from before the
            # verdict (a camera that lost its lock on a loaded host would lock again, and its
            # verdict read "locked").
            blk, cam.block = cam.block, []
            for rec in cam.second + blk:
                self._emit(cam, rec, UNEXPECTED)
            cam.second = []
            return True
        if len(self.table) < 2:
            if not self._finishing:
                return False
            blk, cam.block = cam.block, []
            for rec in blk:
                self._emit(cam, rec, UNEXPECTED)
            return True
        p = self.params
        blk, cam.block = cam.block, []
        x = np.array([r.x for r in blk])
        arr = np.array([r.arr for r in blk])
        su = np.array([r.su for r in blk], dtype=np.int64)
        xs = np.sort(x)
        dd = np.diff(xs)
        dd = dd[dd > 0]
        if len(dd):
            cam.rate_hz = 1e6 / float(np.median(dd))
        acq, why = acquire(x, arr, su, self.table, p)
        if acq is None:
            cam.clock_rate = lattice_rate(x, self.table.period_us, self._tol())
            rate = self._clock_rate(cam)
            kind = unlocked_status(rate, p)
            if kind == "clock_drift":
                why = rate_verdict(rate, p.max_rate_ppm, measured_drift_ppm(self.clock))
            cam.n_failures += 1
            if len(cam.failures) < 4:
                cam.failures.append(why)
            if cam.n_failures == 1:
                (log.error if kind == "clock_drift" else log.warning)("camera %s: %s", cam.cid, why)
                self._out.append(CameraEvent(cam.cid, kind, -1, why))
            for rec in cam.second + blk:
                self._emit(cam, rec, UNEXPECTED)
            cam.second = []
            return True
        cam.locked = True
        cam.free = False
        cam.ever_locked = True
        cam.c, cam.r = acq.c, acq.r
        cam.margin = acq.margin_us
        cam.seg += 1
        cam.segs[cam.seg] = (cam.c, cam.r, cam.margin)
        for old in [k for k in cam.segs if k < cam.seg - 8]:
            del cam.segs[old]
        cam.margins.append(acq.margin_us)
        cam.hist.clear()
        cam.env.clear()
        cam.env_host.clear()
        ts = self.table.time_of(acq.seq[acq.fit_mask])
        cam.hist.extend(np.column_stack([x[acq.fit_mask], ts]))
        cam.since_fit = 0
        cam.misses = []
        order = np.argsort(x, kind="stable")
        seqs = []
        retry, cam.second = cam.second, []
        for rec in sorted(retry, key=lambda r: r.x):
            self._track(cam, rec, refit=False, retry=True)
            if rec.seq >= 0:
                seqs.append(rec.seq)
        for i in order:
            self._track(cam, blk[i], refit=False)
            if blk[i].seq >= 0:
                seqs.append(blk[i].seq)
        self._refit(cam)
        if cam.next_fin is None and cam.pending:
            cam.next_fin = min(cam.pending)
            cam.first_seq = cam.next_fin
        self._out.append(CameraEvent(cam.cid, "locked", int(min(seqs)) if seqs else -1, acq.margin_us))
        return True


    def _refit(self, cam: CameraState) -> None:
        if len(cam.hist) < 2:
            return
        h = cam.hist.view()
        cam.c, cam.r = line_fit(h[:, 0], h[:, 1], cam.r, min_span=50 * self.table.period_us)
        cam.segs[cam.seg] = (cam.c, cam.r, cam.margin)
        cam.since_fit = 0

    def _track(self, cam: CameraState, rec: FrameRecord, refit: bool = True, retry: bool = False) -> None:
        p = self.params
        b = cam.c + cam.r * rec.x
        seq, ts = self.table.nearest1(b)
        res = b - ts
        min_lat = p.min_latency_us - p.causal_slack_us
        if abs(res) > self._tol() or rec.arr - ts < min_lat:
            rec.res = res
            if retry:
                self._emit(cam, rec, UNEXPECTED)
                return
            cam.misses.append(rec)          # held: they start the next acquisition if the lock is lost
            if len(cam.misses) >= p.lost_after:
                cam.locked = False
                log.info("camera %s: lock lost after %d misses", cam.cid, p.lost_after)
                self._out.append(CameraEvent(cam.cid, "lost", -1 if cam.next_fin is None else cam.next_fin - 1))
                cam.second, cam.misses = cam.misses, []     # retried once against the next lock
            return
        if not retry:
            self._flush_misses(cam)
        rec.seq, rec.res, rec.ts, rec.seg = seq, res, ts, cam.seg
        cam.top = max(cam.top, seq)
        if abs(res) <= self.params.gate_us(self.table.period_us) and rec.arr - ts <= p.late_us:
            cam.hist.append(rec.x, ts)
            cam.since_fit += 1
            if refit and cam.since_fit >= 64:
                self._refit(cam)
        self._check_free(cam, rec.x, rec.host_ns, b)
        if cam.free:
            self._emit(cam, rec, UNEXPECTED)
            return
        if cam.next_fin is not None and seq < cam.next_fin:
            self._after_final(cam, rec)
        else:
            cam.pending.setdefault(seq, []).append(rec)

    def _new_epoch(self, cam: CameraState) -> None:
        """The device clock jumped (a reboot): forget the lock, start acquiring afresh."""
        if not cam.locked and cam.block and not self._close_block(cam):
            blk, cam.block = cam.block, []
            for rec in blk:
                self._emit(cam, rec, UNEXPECTED)
        self._flush_misses(cam)
        for rec in cam.second:
            self._emit(cam, rec, UNEXPECTED)
        cam.second = []
        if cam.locked:
            log.info("camera %s: device clock jumped; locking afresh", cam.cid)
            self._out.append(CameraEvent(cam.cid, "lost", -1 if cam.next_fin is None else cam.next_fin - 1))
        cam.locked = False
        cam.free = False

    def _flush_misses(self, cam: CameraState) -> None:
        held, cam.misses = cam.misses, []
        for r in held:
            self._emit(cam, r, UNEXPECTED)

    def _check_free(self, cam: CameraState, x: float, host_ns: int, b: float) -> None:
        """Is the lock's arrival floor drifting against the strobes (a nominal-rate free-runner)?

        Arrivals are mapped to the board clock afresh with the current clock model, not the
        one each frame met: a young model (drift 0 for its first seconds) tilts the early
        arrivals by the board's drift, which would read as the camera's.
        """
        p = self.params
        cam.env.append(x, b)
        cam.env_host.append(host_ns)
        cam.since_env += 1
        if cam.since_env < 256 or cam.free:
            return
        cam.since_env = 0
        h = cam.env.view()
        span = float(np.ptp(h[:, 0]))
        if span < p.free_run_min_span_s * 1e6:
            return
        try:
            arr = np.asarray(self.clock.host_to_board_us(cam.env_host.view()[:, 0]))
        except SyncError:
            return
        e = arr - self.table.ref_us - h[:, 1]
        _, slope, spread = envelope_line(h[:, 0] - h[:, 0].mean(), e)
        noise = 6 * max(spread, 1.0) / (span / 2)
        # the arrivals reach the board clock through its model: its drift error tilts them all
        noise = max(noise, 3 * float(getattr(getattr(self.clock, "fit", self.clock), "sigma_drift", 0.0)))
        cam.drift_ppm_env = slope * 1e6
        cam.env_limit_ppm = max(p.free_run_ppm, noise * 1e6)
        if abs(slope) * 1e6 > cam.env_limit_ppm and self._drifts_alone(cam):
            cam.free = True
            log.warning("camera %s: arrivals drift %.0f ppm against its strobe lock: free-running", cam.cid,
                        slope * 1e6)
            self._out.append(CameraEvent(cam.cid, "free_running", -1, slope * 1e6))
            for pend in (cam.pending, cam.late_pending):
                for s in sorted(pend):
                    for rec in pend[s]:
                        self._emit(cam, rec, UNEXPECTED)
                pend.clear()

    def _drifts_alone(self, cam: CameraState) -> bool:
        """cam's arrivals drift against its lock, and not as every locked camera's do.

        The same drift on every camera is the board clock model's error (on a loaded host its
        pings wander), not a rig of free-running cameras, whose crystals differ: as in the
        batch form, no camera is then marked.  Until every other locked camera has been
        judged once, the verdict waits.
        """
        others = [c for c in self._cams.values() if c is not cam and c.locked and not c.free]
        if not others:
            return True
        if any(not math.isfinite(c.drift_ppm_env) for c in others):
            return False
        slopes = [cam.drift_ppm_env] + [c.drift_ppm_env for c in others]
        same = max(slopes) - min(slopes) < 2 * self.params.free_run_ppm and \
            all(abs(c.drift_ppm_env) > c.env_limit_ppm for c in others)
        if same:
            log.warning("every camera's arrivals drift %.0f ppm against its lock; the board clock model looks wrong; "
                        "not marking cameras free-running", float(np.median(slopes)))
        return not same

    def _late(self, rec: FrameRecord, ts: float) -> bool:
        return rec.arr - ts > self.params.late_us

    def _missing(self, s: int) -> int:
        tab = self.table
        return STROBE_MISSING if s <= tab.last_seq and tab.is_filled(s) else 0

    def _after_final(self, cam: CameraState, rec: FrameRecord) -> None:
        """A frame for a strobe this camera has already decided (without a frame, or with one)."""
        ts = self.table.time_at(rec.seq)
        c, r, _ = cam.segs.get(rec.seg, (cam.c, cam.r, cam.margin))
        rec.res = c + r * rec.x - ts
        if rec.seq in cam.has_primary:
            self._emit(cam, rec, (LATE if self._late(rec, ts) else 0) | self._missing(rec.seq) | DUPLICATE)
            return
        # no frame yet: this one (the earliest to arrive) holds it
        cam.late_pending.setdefault(rec.seq, []).append(rec)
        self._decide_late(cam, rec.seq)

    def _decide_late(self, cam: CameraState, s: int) -> None:
        cands = cam.late_pending.pop(s)
        ts = self.table.time_at(s)
        keyed = []
        for rec in cands:
            late = self._late(rec, ts)
            keyed.append(((late, rec.arr if late else abs(rec.res), rec.arr, rec.fid), rec, late))
        keyed.sort(key=lambda k: k[0])
        for _, rec, late in keyed[1:]:
            self._emit(cam, rec, (LATE if late else 0) | self._missing(s) | DUPLICATE)
        _, rec, late = keyed[0]
        flags = (LATE if late else 0) | self._missing(s)
        cam.has_primary.add(rec.seq)
        cam.dropped_set.discard(rec.seq)
        if cam.first_seq is not None and rec.seq < cam.first_seq:
            for s in range(rec.seq + 1, cam.first_seq):
                if s >= int(self.table.seq[0]) and s not in cam.has_primary:
                    cam.dropped_set.add(s)
                    self._out.append(Dropped(cam.cid, s))
            cam.first_seq = rec.seq
        cur = cam.numbering.cur
        if cur is not None and rec.su - rec.seq != cur:
            flags |= SEQ_MISMATCH
        self._emit(cam, rec, flags)

    def _finalize(self, cam: CameraState, s: int) -> None:
        cands = cam.pending.pop(s, None)
        if not cands:
            if cam.first_seq is not None and s >= cam.first_seq:
                cam.dropped_set.add(s)
                self._out.append(Dropped(cam.cid, s))
            return
        ts = self.table.time_at(s)
        keyed = []
        for rec in cands:
            c, r, _ = cam.segs.get(rec.seg, (cam.c, cam.r, cam.margin))
            rec.res = c + r * rec.x - ts
            late = self._late(rec, ts)
            keyed.append(((late, rec.arr if late else abs(rec.res), rec.arr, rec.fid), rec, late))
        keyed.sort(key=lambda k: k[0])
        miss = self._missing(s)
        _, prim, plate = keyed[0]
        cam.has_primary.add(s)
        for _, rec, late in keyed[1:]:
            self._emit(cam, rec, DUPLICATE | (LATE if late else 0) | miss)
        if plate:
            flags = LATE | miss
            cur = cam.numbering.cur
            if cur is not None and prim.su - s != cur:
                flags |= SEQ_MISMATCH
            self._emit(cam, prim, flags)
        else:
            self._emit_numbered(cam, cam.numbering.push(prim, prim.su - s))

    def _emit_numbered(self, cam: CameraState, decided: list) -> None:
        for rec, extra, dk in decided:
            if dk is not None:
                cam.slips.append((int(rec.seq), int(dk)))
                log.warning("camera %s: numbering slipped by %+d at strobe %d", cam.cid, dk, rec.seq)
                self._out.append(CameraEvent(cam.cid, "slip", int(rec.seq), int(dk)))
            self._emit(cam, rec, extra | self._missing(rec.seq))

    def _pump(self) -> None:
        self._release()
        if len(self.table) < 2:
            return
        p = self.params
        wait = p.late_us + p.reorder_us
        for cam in self._cams.values():
            h = self._horizon(cam)
            if not cam.locked and cam.block and h > cam.a0 + p.acquire_window_s * 1e6 + p.reorder_us:
                self._close_block(cam)
            if cam.next_fin is None or cam.free or (not cam.locked and cam.block):
                continue
            while True:
                s = cam.next_fin
                if s > self.table.last_seq:
                    if not cam.pending or s > max(cam.pending):
                        break
                    # Past the newest strobe: its report may lag the frames (a slow link), which is
                    # no proof it never came, so the frames wait as long as strobes are remembered
                    # for late frames, by the input's own time: a loop running behind the wall
                    # clock has strobes and frames still to feed.
                    ts = self.table.time_at(s)
                    if not self._finishing and self._fed < ts + wait + p.strobe_memory_s * 1e6:
                        break
                    for rec in cam.pending.pop(s, []):
                        self._emit(cam, rec, UNEXPECTED)
                    cam.next_fin += 1
                    continue
                ts = self.table.time_at(s)
                if h < ts + wait:
                    break
                self._finalize(cam, s)
                cam.next_fin += 1
        self._evict()

    def _evict(self) -> None:
        tab = self.table
        if len(tab) < 4 or not math.isfinite(self._wm):
            return
        limit_t = self._wm - self.params.strobe_memory_s * 1e6
        fins = [c.next_fin for c in self._cams.values() if c.next_fin is not None and c.locked]
        if fins:
            limit_t = min(limit_t, tab.time_at(min(fins)) - tab.period_us)
        if tab.oldest_t < limit_t - 1e6:       # evict in steps of a second
            tab.evict_before_time(limit_t)
            lo = int(tab.seq[0])
            for cam in self._cams.values():
                if cam.has_primary and len(cam.has_primary) > 4 * len(tab):
                    cam.has_primary = {s for s in cam.has_primary if s >= lo}
                if len(cam.dropped_set) > 4 * len(tab):
                    cam.dropped_log.extend(s for s in cam.dropped_set if s < lo)
                    cam.dropped_set = {s for s in cam.dropped_set if s >= lo}
