"""FrameSets by strobe: frames placed by the online associator, emitted in strobe order.

Association is ``sync.online.OnlineAssociator``'s (device stamps mapped to the board clock,
anchored by causality, cross-checked by the camera counters), never the host arrival order
or the cameras' own counters, which slip and start anywhere. A frame goes only under the
strobe the associator assigned it; DUPLICATE and UNEXPECTED frames go under none.

A frameset goes out when every camera has been decided for its strobe (a frame, or the
associator's Dropped) or when its deadline passes; its missing cameras carry a reason
(sync.types.MISSING_*). Framesets go out in strobe order, one per strobe. A frame decided after
its frameset went out is LATE: it is kept as an extra frame, not placed.
"""

from __future__ import annotations

import collections
import logging
import math
from dataclasses import dataclass, field
from typing import Callable

from sync.associate import DUPLICATE, UNEXPECTED
from sync.online import Assignment, CameraEvent, Dropped, OnlineAssociator
from sync.types import (EXTRA_DUPLICATE, EXTRA_LATE, EXTRA_UNEXPECTED, MISSING_DISCONNECTED, MISSING_DROPPED,
                        MISSING_HOST_BUFFER, MISSING_TIMEOUT, MISSING_UNSYNCED, Frame, FrameSet, Strobe)

from .grabber import Grabbed

log = logging.getLogger(__name__)

# Associator verdicts after which a camera's frames follow no strobe (they go to the take unplaced).
UNSYNCED_KINDS = ("free_running", "other_rate", "clock_drift")
TOO_SHORT = "too_short"  # a camera's status when the take has fewer strobes than a lock needs


@dataclass
class CameraCounts:
    """Per camera, over the capture."""

    delivered: int = 0          # frames that reached the capture loop
    placed: int = 0             # frames placed in a frameset
    dropped_device: int = 0     # strobes the camera's own frame stream skipped (device or link loss)
    dropped_host: int = 0       # frames shed by the host's grab ring (or lost past its limit)
    late: int = 0               # frames decided after their frameset went out
    duplicate: int = 0
    unexpected: int = 0         # frames that match no strobe
    missing: int = 0            # framesets without this camera, for any reason
    missing_disconnected: int = 0
    missing_timeout: int = 0
    missing_unsynced: int = 0
    status: str = "ok"          # ok | disconnected | free_running | other_rate | clock_drift | too_short | error text
    events: list = field(default_factory=list)


@dataclass
class Emitted:
    """One frameset as it goes out, with what the take records beside it."""

    frameset: FrameSet
    reasons: dict   # missing camera -> MISSING_*
    flags: dict     # camera -> association flags of its frame


class _Slot:
    __slots__ = ("strobe", "due_ns", "frames", "dets", "flags", "reasons", "decided")

    def __init__(self, strobe: Strobe, due_ns: int):
        self.strobe = strobe
        self.due_ns = due_ns
        self.frames: dict = {}
        self.dets: dict = {}
        self.flags: dict = {}
        self.reasons: dict = {}
        self.decided: set = set()


class FrameSetAssembler:
    """Strobes and frames in, framesets out. Single-threaded: the capture loop drives it.

    :cameras: the rig's camera names (the order of FrameSet.missing).
    :deadline_ns: how long after a strobe reached the host its frameset may wait.
    :on_frame(camera, frame, assignment): every frame as the associator decides it (placed, late,
        duplicate or unexpected alike; a frame never decided comes at finish as UNEXPECTED, strobe -1).
    """

    def __init__(self, cameras: list[str], associator: OnlineAssociator, *, deadline_ns: int = 500_000_000,
                 on_frame: Callable[[str, Frame, Assignment], None] | None = None):
        self.cameras = list(cameras)
        self.assoc = associator
        self.deadline_ns = int(deadline_ns)
        self.on_frame = on_frame
        self.counts = {c: CameraCounts() for c in self.cameras}
        self._slots: dict[int, _Slot] = {}
        self._next: int | None = None  # lowest strobe seq not emitted yet
        self._pending: dict[int, tuple[str, Grabbed]] = {}  # frame id -> frame awaiting its decision
        self._fid = 0
        self.gone: dict[str, int] = {}  # camera -> host ns it went away (read-only outside)
        self._last_due = 0
        self._recent: collections.deque = collections.deque(maxlen=4096)  # (strobe seq, host ns it came)
        self._unsynced: set = set()  # cameras the associator found not following the strobes
        self._sent_drops: set = set()  # (camera, seq) that went out as dropped: a LATE frame withdraws it
        self._sent_drops_order: collections.deque = collections.deque()
        self._last_frame = {c: -1 for c in self.cameras}  # highest strobe a frame was assigned to
        self._unproven: dict[str, set] = {c: set() for c in self.cameras}  # drops no later frame has shown yet
        self.extras: list[tuple] = []    # (camera, Frame, strobe_seq, flags, EXTRA_*) since the last take
        self.events: list[dict] = []     # camera events since the last take

    # ------------------------------------------------------------------ input
    def add_strobe(self, strobe: Strobe, host_ns: int) -> None:
        self._strobe_in(strobe, host_ns)
        self._handle(self.assoc.add_strobe(strobe.seq, strobe.t_board_us))

    def add_frames(self, camera: str, items: list[Grabbed]) -> None:
        self.add_batch([], [(camera, g) for g in items])

    def add_batch(self, strobes: list[tuple[Strobe, int]], frames: list[tuple[str, Grabbed]]) -> None:
        """A capture step's strobes (each with its host arrival ns) and frames (camera, Grabbed), in
        arrival order: the associator decides them in one pass (``OnlineAssociator.add_batch``)."""
        for strobe, host_ns in strobes:
            self._strobe_in(strobe, host_ns)
        self._handle(self.assoc.add_batch([(s.seq, s.t_board_us) for s, _ in strobes],
                                          [self._frame_in(camera, g) for camera, g in frames]))

    def _strobe_in(self, strobe: Strobe, host_ns: int) -> None:
        if self._next is None:
            self._next = strobe.seq
        self._recent.append((strobe.seq, host_ns))
        if strobe.seq >= self._next and strobe.seq not in self._slots:
            self._slots[strobe.seq] = _Slot(strobe, host_ns + self.deadline_ns)
            self._last_due = max(self._last_due, host_ns + self.deadline_ns)

    def _frame_in(self, camera: str, g: Grabbed) -> tuple:
        """Count a frame in and keep it until decided -> the associator's frame tuple."""
        c = self.counts[camera]
        c.delivered += 1
        c.dropped_host += g.shed
        fid = self._fid
        self._fid += 1
        self._pending[fid] = (camera, g)
        f = g.frame
        return camera, f.seq, f.t_device_us, f.t_host_ns, fid

    def camera_gone(self, camera: str, host_ns: int, why: str) -> None:
        """The camera's grab thread ended (its last frames are in); strobes after host_ns will not wait for it."""
        if camera in self.gone:
            return
        self.gone[camera] = host_ns
        self._handle(self.assoc.end_camera(camera))  # what it sent is final: decide the rest now
        # Past its last frame nothing was skipped: those frames were lost with the camera.
        for seq in sorted(self._unproven[camera]):
            slot = self._slots.get(seq) if self._next is not None and seq >= self._next else None
            if slot is not None:
                slot.decided.add(camera)
                slot.reasons.setdefault(camera, MISSING_DISCONNECTED)
        self._unproven[camera].clear()
        c = self.counts[camera]
        c.status = "disconnected" if why.startswith("disconnected") else why
        ev = {"kind": "disconnected", "camera": camera, "error": why, "host_ns": host_ns,
              "strobe_seq": self._first_seq_after(host_ns)}
        c.events.append(ev)
        self.events.append(ev)

    def add_lost(self, camera: str, n: int) -> None:
        """Frames the grab ring could not even keep metadata for."""
        self.counts[camera].dropped_host += n

    def advance(self, now_ns: int) -> None:
        self._handle(self.assoc.advance(now_ns))

    # ------------------------------------------------------------------ output
    def poll(self, now_ns: int, *, deadlines: bool = True) -> list[Emitted]:
        """The framesets that are complete, or past their deadline, in strobe order.

        deadlines False: only complete ones (after the last strobe, while a camera is still
        acquiring: finish() decides the rest; a deadline would call frames missing that the
        associator has not locked onto yet).
        """
        if not deadlines:
            now_ns = -1 << 62
        out = []
        while self._next is not None:
            slot = self._slots.get(self._next)
            if slot is None:
                later = [s for s in self._slots if s > self._next]
                if not later:
                    break
                nxt = min(later)
                if not (self._ready(self._slots[nxt]) or now_ns >= self._slots[nxt].due_ns):
                    break
                log.info("strobes %d..%d: the board reported none and no frame came; no frameset",
                         self._next, nxt - 1)
                self._next = nxt
                continue
            if not (self._ready(slot) or now_ns >= slot.due_ns):
                break
            out.append(self._emit(slot))
        return out

    @property
    def waiting(self) -> int:
        """Framesets begun (a strobe or a frame came for them) and not out yet."""
        return len(self._slots)

    def acquiring(self) -> bool:
        """A camera has frames waiting but the associator has placed none of its frames yet."""
        waiting = {camera for camera, _ in self._pending.values()}
        return any(self._last_frame[c] < 0 and c not in self._unsynced and c not in self.gone for c in waiting)

    def finish(self) -> list[Emitted]:
        """End of input: the associator decides what is left; everything goes out.

        A strobe past a camera's last frame is no drop: its frame may have been on its way
        (the frameset goes out missing it by timeout); the associator counts it in its summary.
        """
        events = self.assoc.finish()
        last = dict(self._last_frame)
        for e in events:
            if isinstance(e, Assignment) and not e.flags & UNEXPECTED and e.strobe_seq > last[e.camera]:
                last[e.camera] = e.strobe_seq
        self._handle([e for e in events if not (isinstance(e, Dropped) and e.strobe_seq > last[e.camera])])
        out = []
        while self._slots:
            self._next = min(self._slots)
            out.append(self._emit(self._slots[self._next]))
        for fid, (camera, g) in sorted(self._pending.items()):
            if self.on_frame is not None:
                self.on_frame(camera, g.frame, Assignment(fid, camera, -1, UNEXPECTED, 0.0, math.nan, math.nan))
            self._extra(camera, g, -1, UNEXPECTED, EXTRA_UNEXPECTED)  # never decided
        self._pending.clear()
        return out

    def take_extras(self) -> list[tuple]:
        out, self.extras = self.extras, []
        return out

    def take_events(self) -> list[dict]:
        out, self.events = self.events, []
        return out

    # ------------------------------------------------------------------ internals
    def _first_seq_after(self, host_ns: int) -> int | None:
        """The first strobe to reach the host after host_ns (the next one, if none has yet)."""
        before = [s for s, t in self._recent if t <= host_ns]
        if before:
            return max(before) + 1
        return self._recent[0][0] if self._recent else None

    def _waits_for(self, slot: _Slot, camera: str) -> bool:
        gone = self.gone.get(camera)
        return gone is None or slot.due_ns - self.deadline_ns <= gone

    def _ready(self, slot: _Slot) -> bool:
        return all(c in slot.decided or c in self._unsynced or not self._waits_for(slot, c) for c in self.cameras)

    def _emit(self, slot: _Slot) -> Emitted:
        del self._slots[slot.strobe.seq]
        self._next = slot.strobe.seq + 1
        missing = []
        for c in self.cameras:
            if c in slot.frames:
                self.counts[c].placed += 1
                continue
            missing.append(c)
            why = slot.reasons.get(c)
            if why is None:
                why = MISSING_DISCONNECTED if not self._waits_for(slot, c) else \
                    MISSING_UNSYNCED if c in self._unsynced else MISSING_TIMEOUT
                slot.reasons[c] = why
            if why == MISSING_DROPPED:
                self._remember_drop(c, slot.strobe.seq)
            cc = self.counts[c]
            cc.missing += 1
            cc.missing_disconnected += why == MISSING_DISCONNECTED
            cc.missing_timeout += why == MISSING_TIMEOUT
            cc.missing_unsynced += why == MISSING_UNSYNCED
        fs = FrameSet(slot.strobe, {c: slot.frames[c] for c in self.cameras if c in slot.frames},
                      {c: slot.dets[c] for c in self.cameras if c in slot.dets}, tuple(missing))
        return Emitted(fs, {c: slot.reasons[c] for c in missing}, slot.flags)

    def _remember_drop(self, camera: str, seq: int) -> None:
        self._sent_drops.add((camera, seq))
        self._sent_drops_order.append((camera, seq))
        while len(self._sent_drops_order) > 1 << 16:  # strobe memory is bounded in the associator too
            self._sent_drops.discard(self._sent_drops_order.popleft())

    def _slot_for(self, seq: int, t_board_us: float) -> _Slot | None:
        """The pending slot of strobe seq, made if the board never reported it (None if emitted)."""
        if self._next is None or seq < self._next:
            return None
        slot = self._slots.get(seq)
        if slot is None:
            slot = self._slots[seq] = _Slot(Strobe(seq, int(round(t_board_us))), self._last_due)
        return slot

    def _extra(self, camera: str, g: Grabbed, seq: int, flags: int, why: int) -> None:
        self.extras.append((camera, g.frame, seq, flags, why))
        c = self.counts[camera]
        if why == EXTRA_LATE:
            c.late += 1
        elif why == EXTRA_DUPLICATE:
            c.duplicate += 1
        else:
            c.unexpected += 1

    def _handle(self, events: list) -> None:
        for e in events:
            if isinstance(e, Assignment):
                self._assigned(e)
            elif isinstance(e, Dropped):
                if self._last_frame[e.camera] > e.strobe_seq:
                    self._dropped(e.camera, e.strobe_seq)
                else:
                    # No later frame of this camera yet: the verdict rests on the wall clock, and a
                    # camera running late in wall time would be called dropping. Only its next frame
                    # proves the skip; until then the frameset waits (deadline: timeout).
                    self._unproven[e.camera].add(e.strobe_seq)
            elif isinstance(e, CameraEvent):
                ev = {"kind": e.kind, "camera": e.camera, "strobe_seq": int(e.strobe_seq),
                      "value": e.value if isinstance(e.value, (int, float, str)) or e.value is None else str(e.value)}
                self.counts[e.camera].events.append(ev)
                self.events.append(ev)
                c = self.counts[e.camera]
                if e.kind in UNSYNCED_KINDS:
                    self._unsynced.add(e.camera)  # its framesets need not wait for it
                    if c.status == "ok":
                        c.status = e.kind  # its frames are kept, unplaced; the event says why
                elif e.kind == "locked":
                    self._unsynced.discard(e.camera)
                    if c.status in UNSYNCED_KINDS:
                        c.status = "ok"
                if e.kind in UNSYNCED_KINDS or e.kind == "lost":
                    log.warning("camera %s: %s at strobe %d%s", e.camera, e.kind, e.strobe_seq,
                                ": %s" % e.value if isinstance(e.value, str) else "")

    def _dropped(self, camera: str, seq: int) -> None:
        """Strobe seq's frame was skipped by the camera's stream (proven by a later frame of it)."""
        slot = self._slots.get(seq) if self._next is not None and seq >= self._next else None
        if slot is not None and self._waits_for(slot, camera):
            self.counts[camera].dropped_device += 1
            slot.decided.add(camera)
            slot.reasons.setdefault(camera, MISSING_DROPPED)
        elif slot is None and (camera not in self.gone):
            self.counts[camera].dropped_device += 1
            self._remember_drop(camera, seq)  # its frame may yet come, late
        elif slot is not None:
            slot.decided.add(camera)

    def _assigned(self, a: Assignment) -> None:
        camera, g = self._pending.pop(a.frame_id)
        if self.on_frame is not None:
            self.on_frame(camera, g.frame, a)
        if a.flags & UNEXPECTED or a.strobe_seq < 0:
            self._extra(camera, g, -1, a.flags, EXTRA_UNEXPECTED)
            return
        self._last_frame[camera] = max(self._last_frame[camera], a.strobe_seq)
        unproven = self._unproven[camera]
        if unproven:
            unproven.discard(a.strobe_seq)  # its frame came after all
            for seq in sorted(x for x in unproven if x < a.strobe_seq):
                unproven.discard(seq)
                self._dropped(camera, seq)
        if a.flags & DUPLICATE:
            self._extra(camera, g, a.strobe_seq, a.flags, EXTRA_DUPLICATE)
            return
        slot = self._slot_for(a.strobe_seq, a.t_board_us - a.residual_us)
        if slot is None:
            if (camera, a.strobe_seq) in self._sent_drops:
                self._sent_drops.discard((camera, a.strobe_seq))
                self.counts[camera].dropped_device -= 1  # not lost: late (the associator withdraws it too)
            self._extra(camera, g, a.strobe_seq, a.flags, EXTRA_LATE)
            return
        if slot.reasons.get(camera) == MISSING_DROPPED:
            self.counts[camera].dropped_device -= 1  # the associator withdraws a drop when a LATE frame comes
            del slot.reasons[camera]
        slot.decided.add(camera)
        slot.flags[camera] = int(a.flags)
        if g.shed:
            slot.reasons[camera] = MISSING_HOST_BUFFER
            return
        slot.frames[camera] = g.frame
        if g.detections is not None:
            slot.dets[camera] = g.detections
