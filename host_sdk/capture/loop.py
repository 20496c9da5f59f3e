"""The capture loop: board strobes and every camera's frames in, FrameSets (and a take) out.

    with Capture(board, cameras, rate_hz=240, take=writer, detector=detect) as cap:
        for fs in cap.framesets(seconds=10):
            ...                      # Ctrl-C here stops the threads and flushes the take

One grab thread per camera (host_sdk.capture.grabber); this loop, on the caller's thread,
pings the board for the clock model, feeds strobes and frames to the online associator,
and hands out framesets in strobe order (host_sdk.capture.framesets). A camera that goes
away mid-take ends its own thread only: its framesets list it missing, an event records the
gap, and no exception leaves the loop (``status`` and ``on_event`` say what happened).
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import threading
import time
from typing import Callable, Iterator

from firmware_proto.errors import MocapRigError
from host_sdk.board import Pong, TriggerBoard
from host_sdk.board.errors import BoardError
from host_sdk.cameras.base import Camera, CameraError
from host_sdk.io.take import TakeWriter
from sync.camclock import MIN_LOCK_FRAMES, SyncParams
from sync.clock import BoardClock
from sync.online import Assignment, OnlineAssociator
from sync.types import Frame, FrameSet, Strobe

from .framesets import TOO_SHORT, UNSYNCED_KINDS, Emitted, FrameSetAssembler
from .grabber import Detector, Grabber
from .health import TimingMonitor
from .interrupt import DeferredInterrupt

log = logging.getLogger(__name__)


# Cameras that lag real time (a rendered simulated scene) are waited for on their own clock: a
# frameset's deadline runs on the host stamp of the newest frame such a camera has handed over,
# not on the wall clock, so a slow renderer makes a take slow, never incomplete. One that hands
# over nothing for STALL_S is stalled, and the wall clock rules again. The associator's time
# follows the same clock, so its strobes need only cover how far the board's strobes run ahead
# of such a camera's frames (at most the take's length, however slow the renderer): it keeps
# them LAG_MARGIN_S plus a few times the take's length, a minute's worth when open-ended; frames
# further behind than that are counted and make the take late (host_sdk.capture.health).
STALL_S = 10.0
LAG_MARGIN_S = 10.0
LAG_FACTOR = 4.0
OPEN_ENDED_S = 60.0
REASONS_KEPT = 4096  # framesets whose missing cameras' reasons missing_reasons() still answers for


def strobe_count(seconds: float, rate_hz: float) -> int:
    """Strobes in a take of seconds at rate_hz: round(seconds x rate_hz), at least 1.

    The one rule for "S seconds of capture" (``Capture.framesets(seconds=)``, ``record --seconds``):
    5 s at 120 Hz is 600 framesets, not the 601 that strobes from t=0 to t=5 s would give.
    """
    if not (seconds > 0 and rate_hz > 0):
        raise ValueError(f"seconds and rate_hz must be positive, got {seconds} s at {rate_hz} Hz")
    return max(1, round(seconds * rate_hz))


def lag_bound_s(duration_s: float | None) -> float:
    """How far behind real time a lagging camera may run in a take of duration_s (None: open-ended)."""
    return LAG_MARGIN_S + LAG_FACTOR * (OPEN_ENDED_S if duration_s is None else duration_s)


class CaptureError(MocapRigError, RuntimeError):
    """The capture loop cannot start or go on (the board failed); the message says what to do."""


def _check_wiring(board: TriggerBoard, cameras: list[Camera]) -> None:
    """CaptureError when a camera declares (CameraInfo.board_id) another board than this one."""
    info = getattr(board, "info", None)
    ours = getattr(info, "board_id", None)
    if not ours:
        return
    other = {c.info.name: c.info.board_id for c in cameras if getattr(c.info, "board_id", "") not in ("", ours)}
    if other:
        theirs = ", ".join(sorted(set(other.values())))
        raise CaptureError(f"camera(s) {', '.join(other)} are exposed by the strobes of trigger board {theirs}, not "
                           f"of this capture's board {ours}: every frameset would miss them. Open the board and its "
                           "cameras together: host_sdk.capture.rig.open_rig(spec or rig file), then "
                           "Capture(rig.board, rig.cameras, ...)")


class Capture:
    """A running capture. Use as a context manager; framesets() drives it.

    :rate_hz: strobe rate.
    :count: strobes to run (None: until stop(), or as many as ``framesets(seconds=)`` asks for).
        The board starts strobing when framesets() is first called.
    :take: a TakeWriter that gets strobes, framesets, extra frames, events and the final
        counters (closed by close()).
    :detector: frame -> Detections, run on the grab threads; one with a ``for_rate(rate_hz)``
        method (host_sdk.vision.RigDetector) is told the strobe rate.
    :deadline_s: longest a frameset waits for its cameras after its strobe reached the host
        (None: long enough for the associator to lock at this rate). For a camera whose info
        says it ``lags_real_time`` (a rendered simulated scene) the deadline runs on the stamps
        of the frames it has handed over, not the wall clock: a slow renderer makes the take
        slow, never incomplete. A frame that comes later is kept as LATE, never counted as the
        device's drop. When a camera's frames mostly miss their framesets, a warning says so
        with the figures and ``stats()`` reports ``timing: "late"`` (host_sdk.capture.health).
    :ring_size: frames per camera between its grab thread and this loop.
    :on_event(dict): camera events as they happen (disconnected, lost, slip, ...).
    :timecode: the board drives its LED timecode panel during the run (sync-test reads it).
    :crop: (x, y, width, height): hand on only this region of each image (after detection).
    :observers: called on the caller's thread: on_strobes(list of Strobe) as the board's
        strobes come in; on_pong(Pong) for every ping of the clock model; on_frame(camera,
        frame, sync.online.Assignment) for every frame as the online associator decides it
        (what sync-test judges: the decisions this loop placed frames by).
    :reconstructor: frameset -> Markers3D (host_sdk.recon.Reconstructor), run on each frameset
        as it goes out; its result rides on the frameset as ``fs.markers``. A failure there is
        logged and leaves ``markers`` None: it never ends the capture or the take.
    """

    def __init__(self, board: TriggerBoard, cameras: list[Camera], *, rate_hz: float, count: int | None = None,
                 take: TakeWriter | None = None, detector: Detector | None = None, raw: bool = False,
                 deadline_s: float | None = None, ring_size: int = 256, params: SyncParams | None = None,
                 ping_interval_s: float = 0.05, exposure_us: float | None = None,
                 on_event: Callable[[dict], None] | None = None, timecode: bool = False,
                 crop: tuple[int, int, int, int] | None = None,
                 on_strobes: Callable[[list[Strobe]], None] | None = None,
                 on_pong: Callable[[Pong], None] | None = None,
                 on_frame: Callable[[str, Frame, Assignment], None] | None = None,
                 reconstructor: Callable | None = None):
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        if not cameras:
            raise ValueError("a capture needs at least one camera")
        self.board = board
        self.cameras = list(cameras)
        self.names = [c.info.name for c in self.cameras]
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"camera names must be unique, got {self.names}")
        _check_wiring(board, self.cameras)
        self.rate_hz = float(rate_hz)
        self.count = count
        self.take = take
        self.raw = raw
        self.exposure_us = exposure_us
        self.on_event = on_event
        self.on_strobes = on_strobes
        self.on_pong = on_pong
        self.timecode = timecode
        self.reconstructor = reconstructor
        self.ping_interval_s = ping_interval_s
        self.params = params or SyncParams()
        lag_s = (self.params.late_us + self.params.reorder_us) / 1e6
        if deadline_s is None:
            deadline_s = max(0.5, 1.5 * self.params.acquire_frames / self.rate_hz + lag_s + 0.2)
        self.deadline_s = deadline_s
        self.lagging = [c.info.name for c in self.cameras if getattr(c.info, "lags_real_time", False)]
        # Strobes stay in the associator's memory well past the deadline, so that a frame later
        # than its frameset is still recognised (LATE, its strobe's), not unmatched.
        memory_s = 2 * deadline_s
        if self.lagging:
            memory_s += lag_bound_s(None if count is None else count / self.rate_hz)
        if self.params.strobe_memory_s < memory_s:
            self.params = dataclasses.replace(self.params, strobe_memory_s=memory_s)
        self._stream_ns: dict[str, int | None] = {n: None for n in self.lagging}  # newest frame's host stamp
        self._progress_ns: dict[str, int] = {n: 0 for n in self.lagging}  # wall time it was handed over
        self._start_ns = 0
        self._last_strobe_ns = 0  # host time the newest strobe came
        self.clock = BoardClock()
        self.assoc = OnlineAssociator(self.clock, self.params, cameras=self.names)
        self.asm = FrameSetAssembler(self.names, self.assoc, deadline_ns=round(deadline_s * 1e9), on_frame=on_frame)
        self.timing = TimingMonitor(self.names, self.rate_hz, deadline_s, memory_s=self.params.strobe_memory_s)
        if detector is not None and callable(getattr(detector, "for_rate", None)):
            detector.for_rate(self.rate_hz)  # a tracking detector steps one strobe period per frame
        self._wake = threading.Event()
        self.grabbers = [Grabber(c, self._wake, ring_size=ring_size, detector=detector, crop=crop)
                         for c in self.cameras]
        self._strobes: collections.deque[tuple[Strobe, int]] = collections.deque()
        self._lost_seen = [0] * len(self.grabbers)
        self.strobes_received = 0
        self.framesets_out = 0
        self.complete_out = 0
        self._reasons: collections.OrderedDict[int, dict] = collections.OrderedDict()  # recent framesets' MISSING_*
        self.board_error: str | None = None
        self.interrupted = False
        self._started = False
        self._board_started = False
        self._board_done = False
        self._drained = False
        self._closed = False
        self._next_ping = 0.0
        self._stop_requested = False
        self._atomic = DeferredInterrupt()

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> "Capture":
        self.start()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is KeyboardInterrupt:
            self.interrupted = True
        self.close(error=None if exc_type in (None, KeyboardInterrupt, GeneratorExit)
                   else f"{exc_type.__name__}: {exc}")

    def start(self) -> None:
        """Arm the cameras; the board starts strobing when framesets() is first called."""
        if self._started:
            return
        self._started = True
        self.board.on_strobe(self._on_strobe)
        try:
            for _ in range(10):  # a clock model before the first frame needs it
                self._ping()
            for c in self.cameras:
                if self.exposure_us is not None:
                    c.configure(exposure_us=self.exposure_us, external_trigger=True)
                c.start()
            for g in self.grabbers:
                g.start()
        except (BoardError, CameraError) as exc:
            self.close(error=f"cannot start: {exc}")
            raise CaptureError(f"cannot start the capture: {exc}") from exc

    def _start_board(self) -> None:
        if self._board_started:
            return
        self._board_started = True
        try:
            self.board.configure(rate_hz=self.rate_hz, count=self.count, timecode=self.timecode)
            self.board.start()
        except BoardError as exc:
            self.close(error=f"cannot start: {exc}")
            raise CaptureError(f"cannot start the capture: {exc}") from exc
        self._next_ping = time.monotonic() + self.ping_interval_s
        self._start_ns = time.monotonic_ns()

    def stop(self) -> None:
        """Stop the board; framesets() then hands out what is still in flight and ends."""
        if self._board_done:
            return
        self._board_done = True
        if not self._board_started:
            return
        try:
            self.board.stop()
        except BoardError as exc:
            self._board_failed(exc)

    def request_stop(self) -> None:
        """Have framesets() stop the board at its next turn and hand out every frameset still in
        flight before it ends. Only sets a flag: safe from a signal handler or another thread."""
        self._stop_requested = True

    def close(self, error: str | None = None) -> None:
        """Stop everything, flush every frameset still pending into the take, close it. Idempotent.

        error: why the capture failed; the take then gets a capture_error event and no END
        record (it did not end cleanly), after everything that was captured.
        """
        if self._closed:
            return
        self._closed = True
        # A second Ctrl-C (or SIGTERM) while flushing waits until the take is whole: raised at the end.
        held = self._atomic.noted
        with self._atomic:
            self._close(error, held)

    def _close(self, error: str | None, held: int) -> None:
        try:
            if self._started and not self._drained:
                self.stop()
                try:
                    for _ in self._drain(settle_s=0.3):
                        pass
                except Exception as exc:
                    if error is None:
                        error = f"{type(exc).__name__}: {exc}"  # then the take must not read as ended cleanly
                        raise
                    log.error("flushing the take after the failure: %s", exc)  # the first error is the one to tell
        finally:
            for g in self.grabbers:
                g.stop()
            for g in self.grabbers:
                if g.ident is not None:  # a failed start may not have started them all
                    g.join(timeout=2.0)
            self.board.on_strobe(None)
            for c in self.cameras:
                try:
                    c.stop()
                except CameraError as exc:
                    log.warning("stopping %s: %s", c.info.name, exc)
            if self.take is not None:
                if error is None:
                    stats = self.stats()
                    stats["interrupts_while_flushing"] = self._atomic.noted - held  # the END says it held them off
                    self.take.close(stats)
                else:
                    log.error("capture failed: %s; the take ends without an END record", error)
                    try:
                        self.take.write_event({"kind": "capture_error", "error": error})
                    except OSError as exc:  # e.g. the full disk that ended the capture: the take stays readable
                        log.error("cannot note the failure in the take: %s", exc)
                    finally:
                        try:
                            self.take.abort()
                        except OSError as exc:
                            log.error("closing the take: %s", exc)

    # ------------------------------------------------------------------ the loop
    def framesets(self, seconds: float | None = None) -> Iterator[FrameSet]:
        """FrameSets in strobe order until count strobes are out, or stop().

        seconds: run ``strobe_count(seconds, rate_hz)`` strobes (fewer when count is smaller);
        it has effect only on the call that starts the board. The take (if any) is written as
        they go out; when this ends, everything is out.
        """
        if not self._started:
            self.start()
        if seconds is not None and not self._board_started:
            n = strobe_count(seconds, self.rate_hz)
            self.count = n if self.count is None else min(self.count, n)
        self._start_board()
        while not self._board_done:
            if self._stop_requested:
                self.stop()
                break
            if self.count is not None and self.strobes_received >= self.count:
                self._board_done = True
                break
            yield from self._step()
            self._wake.wait(0.005)
            self._wake.clear()
        yield from self._drain(settle_s=self.deadline_s)

    def _catching_up(self) -> bool:
        """A camera that lags real time, still handing frames over, has not reached the last strobe."""
        return bool(self.lagging) and self._deadline_clock(time.monotonic_ns()) < self._last_strobe_ns

    def _deadline_clock(self, now_ns: int) -> int:
        """The time framesets' deadlines are judged at: the wall clock, or behind it the newest
        frame of a camera that lags real time and is still handing frames over."""
        t = now_ns
        for name in self.lagging:
            if name in self.asm.gone or now_ns - (self._progress_ns[name] or self._start_ns) > STALL_S * 1e9:
                continue
            stream = self._stream_ns[name]
            t = min(t, self._start_ns if stream is None else stream)
        return t

    def _drain(self, settle_s: float) -> Iterator[FrameSet]:
        """After the board stopped: wait for frames in flight, then decide and emit the rest."""
        until = time.monotonic() + settle_s
        while self.asm.waiting and (time.monotonic() < until or self._catching_up()):
            # No more strobes: a camera not locked yet only locks at finish(), so no deadline then.
            yield from self._step(ping=False, deadlines=not self.asm.acquiring())
            self._wake.wait(0.005)
            self._wake.clear()
        with self._atomic:
            self._collect()
            self._drained = True  # the associator is finished: nothing more may be fed
            out = self._out(self.asm.finish())
            self._flush_side()
        yield from out

    def _step(self, ping: bool = True, deadlines: bool = True) -> Iterator[FrameSet]:
        with self._atomic:  # a Ctrl-C waits until what was taken in is placed and written
            now = time.monotonic()
            if ping and now >= self._next_ping and not self.board_error:
                try:
                    self._ping()
                except BoardError as exc:
                    self._board_failed(exc)
                self._next_ping = now + self.ping_interval_s
            self._collect()
            now_ns = time.monotonic_ns()
            # The associator's time, too, runs on a lagging camera's clock: on the wall clock it
            # would give up strobes whose frames are still being rendered (Dropped, then evicted:
            # the lock lost, the rest of the take unplaced as if the camera ran free).
            clock_ns = self._deadline_clock(now_ns)
            self.asm.advance(clock_ns)
            out = self._out(self.asm.poll(clock_ns, deadlines=deadlines))
            self._flush_side()
            if self.take is not None:
                self.take.tick()  # sync_ms holds while no frameset goes out, too
        yield from out

    def _collect(self) -> None:
        """Feed what arrived since the last step to the assembler, in host arrival order.

        In arrival order and in one associator pass, not source by source: after a stall of
        this loop, a batch of one source's later times would let the associator decide strobes
        before the frames that arrived for them are in.
        """
        strobes = []
        while self._strobes:
            strobes.append(self._strobes.popleft())
        if strobes and self.take is not None:
            self.take.write_strobes([s for s, _ in strobes])
        if strobes and self.on_strobes is not None:
            self.on_strobes([s for s, _ in strobes])
        batch = [(host_ns, 0, s) for s, host_ns in strobes]
        if strobes:
            self._last_strobe_ns = strobes[-1][1]
        ended = [g.gone for g in self.grabbers]  # before draining: then its last frames are in this batch
        now_ns = time.monotonic_ns()
        for g in self.grabbers:
            items = g.drain()
            if items:
                # what the associator's time has reached: the newest strobe, or the deadline clock
                rig_ns = max(self._last_strobe_ns, self._deadline_clock(now_ns))
                self.timing.frames_drained(g.camera_name, [it.frame.t_host_ns for it in items], now_ns, rig_ns)
                if g.camera_name in self._stream_ns:
                    self._stream_ns[g.camera_name] = max(f.frame.t_host_ns for f in items)
                    self._progress_ns[g.camera_name] = now_ns
            batch.extend((item.frame.t_host_ns, 1, (g.camera_name, item)) for item in items)
        batch.sort(key=lambda b: (b[0], b[1]))
        # one associator pass per step, not per frame: it decides as a pass per item would
        self.asm.add_batch([(s, host_ns) for host_ns, kind, s in batch if kind == 0],
                           [what for _, kind, what in batch if kind == 1])
        for i, g in enumerate(self.grabbers):
            if g.lost != self._lost_seen[i]:
                self.asm.add_lost(g.camera_name, g.lost - self._lost_seen[i])
                self._lost_seen[i] = g.lost
            if ended[i] and g.camera_name not in self.asm.gone:
                self.asm.camera_gone(g.camera_name, g.ended_ns, g.error)

    def _out(self, emitted: list[Emitted]) -> list[FrameSet]:
        """Write a step's framesets to the take, all of them, before the caller gets the first.

        The assembler has let go of them: one the caller never takes (Ctrl-C or a break
        while the generator sits at an earlier one of the batch) would otherwise be lost.
        """
        late = {n: self.asm.counts[n].late for n in self.names} if emitted else {}
        for e in emitted:
            self.timing.frameset_out(e.frameset.strobe.seq, e.reasons, late)
            self.framesets_out += 1
            self.complete_out += not e.frameset.missing
            self._reasons[e.frameset.strobe.seq] = dict(e.reasons)
            if len(self._reasons) > REASONS_KEPT:
                self._reasons.popitem(last=False)
            if self.take is not None:
                self.take.write_frameset(e.frameset, reasons=e.reasons, flags=e.flags, raw=self.raw)
        if self.reconstructor is None:
            return [e.frameset for e in emitted]
        return [self._reconstruct(e.frameset) for e in emitted]

    def _reconstruct(self, fs: FrameSet) -> FrameSet:
        try:
            return fs._replace(markers=self.reconstructor(fs))
        except Exception:  # the take is written already; a reconstruction bug must not end it
            log.exception("reconstruction failed on strobe %d; the frameset goes on without markers", fs.strobe.seq)
            return fs

    def _flush_side(self) -> None:
        extras = self.asm.take_extras()
        events = self.asm.take_events()
        if self.take is not None:
            self.take.write_extra_frames(extras)
            for ev in events:
                self.take.write_event(ev)
        if self.on_event is not None:
            for ev in events:
                try:
                    self.on_event(ev)
                except Exception:  # a user's callback must not end the capture
                    log.exception("on_event callback failed")

    def _ping(self) -> None:
        pong = self.board.ping()
        self.clock.add(pong)
        if self.on_pong is not None:
            self.on_pong(pong)

    def _on_strobe(self, s: Strobe) -> None:  # the board's reader thread
        self._strobes.append((s, time.monotonic_ns()))
        self.strobes_received += 1
        self._wake.set()

    def _board_failed(self, exc: BoardError) -> None:
        if self.board_error is None:
            self.board_error = str(exc)
            log.error("board failed during capture: %s; ending the take", exc)
            ev = {"kind": "board_error", "error": str(exc)}
            self.asm.events.append(ev)
        self._board_done = True

    # ------------------------------------------------------------------ status
    def missing_reasons(self, seq: int) -> dict:
        """camera -> MISSING_* (sync.types) of each camera the frameset of strobe seq went out
        without ({} when complete); KeyError for a strobe not among the last REASONS_KEPT out."""
        return self._reasons[seq]

    @property
    def status(self) -> dict:
        """camera -> "ok", "disconnected" or the error that ended it."""
        return {n: self.asm.counts[n].status for n in self.names}

    def stats(self) -> dict:
        """The capture's counters (what the take's END record holds)."""
        cams = {}
        for g in self.grabbers:
            c = self.asm.counts[g.camera_name]
            cams[g.camera_name] = {
                "status": c.status, "error": g.error, "delivered": c.delivered, "placed": c.placed,
                "after_end": g.delivered - c.delivered - g.lost,  # read while the capture was shutting down
                "dropped_device": c.dropped_device, "dropped_host": c.dropped_host, "shed": g.shed, "lost": g.lost,
                "late": c.late, "duplicate": c.duplicate, "unexpected": c.unexpected, "missing": c.missing,
                "missing_disconnected": c.missing_disconnected, "missing_timeout": c.missing_timeout,
                "missing_unsynced": c.missing_unsynced,
                "detect_errors": g.detect_errors, "detect_error": g.detect_error,
            }
        for name, t in self.timing.stats().items():
            cams[name].update(t)
        summary = self.assoc.summary()
        for name, s in summary.items():
            if name in cams:
                cams[name]["sync"] = s.status
                cams[name]["slips"] = [list(map(int, x)) for x in s.slips]
        short = self.strobes_received < MIN_LOCK_FRAMES
        for c in cams.values():
            if short and c["placed"] == 0 and c["status"] in UNSYNCED_KINDS:
                c["status"] = TOO_SHORT  # not free-running: too few strobes to tell; its frames are kept, unplaced
        return {"rate_hz": self.rate_hz, "strobes": self.strobes_received, "framesets": self.framesets_out,
                "min_strobes": MIN_LOCK_FRAMES,
                "complete_framesets": self.complete_out, "board_error": self.board_error,
                "interrupted": self.interrupted, "deadline_s": self.deadline_s,
                "timing": "ok" if all(c["timing"] == "ok" for c in cams.values()) else "late",
                "board_link": {"strobes_missing": self.board.stats.strobes_missing,
                               "strobes_dropped": self.board.stats.strobes_dropped},
                "cameras": cams}
