"""Takes: what one recording captured, as a crash-safe record stream (host_sdk.io.records).

Records, in the order the capture loop writes them::

    RIG         JSON: the rig description (rig file dict) and the camera names, in index order
    STROBES     (n, 2) int64 seq, t_board_us: every strobe the board reported
    DETECTIONS  one camera's Detections for one strobe         } written before the FRAMESET
    IMAGE       one camera's raw frame, PNG                     } they belong to
    FRAMESET    strobe, each present camera's frame metadata and flags, each missing camera's reason
    FRAMES      frames that are in no frameset (late, duplicate, unexpected), with why
    EVENT       JSON: camera disconnected, lock lost, numbering slip, ...
    END         JSON: the capture's final counters; absent when the recording was killed

    writer = TakeWriter(path, rig={...}, cameras=["cam0", "cam1"])
    writer.write_frameset(fs, reasons={"cam1": MISSING_DROPPED})
    writer.close(stats)

    take = Take.open(path)          # never raises on a torn tail: take.truncated, take.dropped_bytes
    for fs in take.framesets(): ...
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import struct
from typing import Callable, Iterator

import numpy as np

from firmware_proto.errors import MocapRigError
# The reason codes are the capture's vocabulary (sync.types); a take stores them as they are.
from sync.types import (EXTRA_DUPLICATE, EXTRA_LATE, EXTRA_NAMES, EXTRA_UNEXPECTED, MISSING_DISCONNECTED,  # noqa: F401
                        MISSING_DROPPED, MISSING_HOST_BUFFER, MISSING_NAMES, MISSING_TIMEOUT, MISSING_UNSYNCED,
                        Detections, Frame, FrameSet, Strobe)

from .fields import Fields
from .inputs import check_nesting
from .records import RecordError, RecordReader, RecordWriter, ScanResult, SyncState

log = logging.getLogger(__name__)

MAGIC = b"MOCAPTAK"
VERSION = 1

RIG, STROBES, FRAMESET, DETECTIONS, IMAGE, FRAMES, EVENT, END = range(1, 9)

_FS_HEAD = struct.Struct("<qqHH")
_FS_FRAME = struct.Struct("<Hqqqi")   # camera, frame seq, t_device_us, t_host_ns, flags
_FS_MISS = struct.Struct("<HB")
_DET_HEAD = struct.Struct("<HqqI")    # camera, strobe seq, frame seq, n
_IMG_HEAD = struct.Struct("<Hqq")     # camera, strobe seq, frame seq; then PNG bytes
FRAME_DTYPE = np.dtype([("camera", "<u2"), ("seq", "<i8"), ("t_device_us", "<i8"), ("t_host_ns", "<i8"),
                        ("strobe_seq", "<i8"), ("flags", "<i4"), ("extra", "u1")])


class TakeError(MocapRigError, ValueError):
    """A take that cannot be written or read; the message says what to do."""


def _json(obj) -> bytes:
    return json.dumps(obj, separators=(",", ":"), default=_jsonable).encode()


def _jsonable(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


class TakeWriter:
    """Writes one take. Not thread-safe: one capture loop calls it.

    sync_every / sync_ms: fsync after that many records or milliseconds (the power-cut loss
    bound). on_sync(SyncState) is told after every fsync.
    """

    def __init__(self, path: str | os.PathLike, *, rig: dict, cameras: list[str], sync_every: int = 256,
                 sync_ms: float = 200.0, on_sync: Callable[[SyncState], None] | None = None):
        if not cameras:
            raise TakeError("a take needs at least one camera")
        if len(set(cameras)) != len(cameras):
            raise TakeError(f"camera names must be unique, got {cameras}")
        self.cameras = list(cameras)
        self._index = {c: i for i, c in enumerate(self.cameras)}
        try:
            self._w = RecordWriter(path, MAGIC, VERSION, sync_every=sync_every, sync_ms=sync_ms, on_sync=on_sync)
        except RecordError as exc:
            raise TakeError(str(exc)) from None
        self.path = self._w.path
        try:
            self._w.append(RIG, _json({"rig": rig, "cameras": self.cameras}))
        except OSError as exc:
            self._w.discard()  # nothing captured yet: a headless stub would only block the retry
            raise TakeError(f"cannot start {self.path}: {exc.strerror}; free some space (or choose another disk) "
                            "and try again") from None

    @property
    def records(self) -> int:
        return self._w.records

    def write_strobes(self, strobes) -> None:
        """Strobe(seq, t_board_us) items, oldest first."""
        a = np.asarray([(s[0], s[1]) for s in strobes], dtype="<i8").reshape(-1, 2)
        if len(a):
            self._w.append(STROBES, a.tobytes())

    def write_frameset(self, fs: FrameSet, *, reasons: dict | None = None, flags: dict | None = None,
                       raw: bool = False) -> None:
        """One frameset; its detections (and images when raw) go first, then the frameset itself.

        reasons: camera -> MISSING_* for its missing cameras (default MISSING_DROPPED).
        flags: camera -> association flags of its frame (sync.associate bits).
        """
        seq = int(fs.strobe.seq)
        for cam, det in fs.detections.items():
            self._w.append(DETECTIONS, _pack_detections(self._index[cam], seq, det))
        if raw:
            for cam, fr in fs.frames.items():
                if fr.image is not None:
                    self._w.append(IMAGE, _IMG_HEAD.pack(self._index[cam], seq, int(fr.seq)) + _encode_image(fr.image))
        reasons = reasons or {}
        flags = flags or {}
        parts = [_FS_HEAD.pack(seq, int(fs.strobe.t_board_us), len(fs.frames), len(fs.missing))]
        for cam, fr in fs.frames.items():
            parts.append(_FS_FRAME.pack(self._index[cam], int(fr.seq), int(fr.t_device_us), int(fr.t_host_ns),
                                        int(flags.get(cam, 0))))
        for cam in fs.missing:
            parts.append(_FS_MISS.pack(self._index[cam], int(reasons.get(cam, MISSING_DROPPED))))
        self._w.append(FRAMESET, b"".join(parts))

    def write_extra_frames(self, rows: list[tuple]) -> None:
        """Frames in no frameset: (camera, Frame, strobe_seq or -1, flags, EXTRA_*) rows."""
        if not rows:
            return
        a = np.empty(len(rows), FRAME_DTYPE)
        for i, (cam, fr, strobe_seq, fl, why) in enumerate(rows):
            a[i] = (self._index[cam], fr.seq, fr.t_device_us, fr.t_host_ns, strobe_seq, fl, why)
        self._w.append(FRAMES, a.tobytes())

    def write_event(self, event: dict) -> None:
        """A JSON-able dict with at least 'kind' (e.g. camera disconnected: camera, strobe_seq, error)."""
        self._w.append(EVENT, _json(event))

    def sync(self) -> SyncState:
        return self._w.sync()

    def tick(self) -> None:
        """The time-based fsync when no record is appended (the capture loop calls it)."""
        self._w.tick()

    def close(self, stats: dict | None = None) -> None:
        """Write the END record (the recording finished) and fsync; idempotent."""
        if self._w.closed:
            return
        try:
            self._w.append(END, _json(stats or {}))
        finally:
            self._w.close()

    def abort(self) -> None:
        """Close without an END record (what a crash leaves, but with everything synced)."""
        self._w.close()

    def __enter__(self) -> "TakeWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        """A clean exit writes the END record (close()); an exception leaves the take without one (abort())."""
        if exc_type is None:
            self.close()
        else:
            self.abort()


def _pack_detections(cam: int, strobe_seq: int, d: Detections) -> bytes:
    xy = np.asarray(d.xy, "<f8").reshape(-1, 2)
    n = len(xy)
    cols = [np.asarray(c, dt).reshape(n) for c, dt in ((d.size, "<f8"), (d.peak, "<f8"), (d.roundness, "<f8"),
                                                       (d.flags, "u1"))]
    return _DET_HEAD.pack(cam, strobe_seq, int(d.seq), n) + xy.tobytes() + b"".join(c.tobytes() for c in cols)


def _unpack_detections(payload: bytes, cameras: list[str]) -> tuple[int, Detections]:
    cam, strobe_seq, fseq, n = _DET_HEAD.unpack_from(payload)
    o = _DET_HEAD.size
    xy = np.frombuffer(payload, "<f8", 2 * n, o).reshape(n, 2)
    o += 16 * n
    cols = []
    for dt, size in (("<f8", 8), ("<f8", 8), ("<f8", 8), ("u1", 1)):
        cols.append(np.frombuffer(payload, dt, n, o))
        o += size * n
    return strobe_seq, Detections(cameras[cam], fseq, xy, *cols)


def _encode_image(image: np.ndarray) -> bytes:
    import cv2

    im = np.asarray(image)
    if im.dtype not in (np.uint8, np.uint16) or im.ndim not in (2, 3):
        raise TakeError(f"raw frames must be (H, W[, C]) uint8 or uint16 to store as PNG, got {im.dtype} {im.shape}")
    ok, buf = cv2.imencode(".png", im, [cv2.IMWRITE_PNG_COMPRESSION, 1])  # fast: the grab loop waits on it
    if not ok:
        raise TakeError(f"PNG encoding failed for a {im.shape} frame")
    return buf.tobytes()


def _decode_image(payload: bytes) -> np.ndarray:
    import cv2

    return cv2.imdecode(np.frombuffer(payload, np.uint8, offset=_IMG_HEAD.size), cv2.IMREAD_UNCHANGED)


class Take:
    """A recorded take, read back. Open with Take.open(path).

    rig: the rig description dict; cameras: names in index order; strobes: (S, 2) int64;
    events: list of dicts; stats: the END record's dict, or None when the take did not end
    cleanly; truncated / dropped_bytes / tail_reason: what the reader cut off a torn tail;
    corrupt: [(start, end, why)] damaged byte ranges skipped between good records.
    """

    def __init__(self, reader: RecordReader, scan: ScanResult, rig: dict, cameras: list[str], strobes: np.ndarray,
                 framesets_index: list, fs_seq: np.ndarray, fs_miss: np.ndarray, frames: np.ndarray, events: list,
                 stats: dict | None, detections: np.ndarray | None = None):
        self._reader = reader
        self.path = reader.path
        self._scan = scan
        self.rig = rig
        self.cameras = cameras
        self.strobes = strobes
        self._fs_index = framesets_index  # (frameset offset, [(attachment offset, kind)])
        self._fs_seq = fs_seq             # (F,) strobe seq of each frameset
        self._fs_miss = _withdraw_late_drops(fs_seq, fs_miss, frames)  # (F, C) uint8: MISSING_*, 0 if present
        self._frames = frames
        self.events = events
        self.stats = stats
        # (C, 2): per camera, the frames detection ran on and the markers it found in them
        self._detections = detections if detections is not None else np.zeros((len(cameras), 2), np.int64)

    @property
    def truncated(self) -> bool:
        return self._scan.truncated

    @property
    def dropped_bytes(self) -> int:
        return self._scan.dropped_bytes

    @property
    def corrupt(self) -> list[tuple[int, int, str]]:
        return list(self._scan.corrupt)

    @property
    def tail_reason(self) -> str:
        return self._scan.reason

    @property
    def records(self) -> int:
        return self._scan.records

    @property
    def ended_cleanly(self) -> bool:
        return self.stats is not None

    @classmethod
    def open(cls, path: str | os.PathLike) -> "Take":
        """Scan the take once: metadata in memory, images and detections read on demand."""
        path = os.fspath(path)
        reader = RecordReader(path, MAGIC, VERSION, kinds=set(range(RIG, END + 1)))
        scan = ScanResult()
        rig, cameras, stats = None, None, None
        strobes, events, index, pending = [], [], [], []
        frame_rows: list[np.ndarray] = []
        fs_seq: list[int] = []
        fs_miss: list[np.ndarray] = []
        detections: list[tuple[int, int]] = []  # (camera index, markers) of each detections record
        try:
            for rec in reader.scan(scan, keep_payload=lambda k: k != IMAGE):
                k, p = rec.kind, rec.payload
                if k == RIG:
                    with _malformed(path, rec):
                        rig, cameras = _parse_rig(_json_dict(p))
                    continue
                if cameras is None:
                    raise TakeError(f"{path}: record kind {k} before the rig record; the file is not a take")
                with _malformed(path, rec):
                    if k == STROBES:
                        strobes.append(np.frombuffer(p, "<i8").reshape(-1, 2))
                    elif k in (DETECTIONS, IMAGE):
                        pending.append((rec.offset, k))
                        if k == DETECTIONS:
                            cam, _, _, n = _DET_HEAD.unpack_from(p)
                            if cam >= len(cameras):
                                raise ValueError(f"camera index {cam} of {len(cameras)} cameras")
                            detections.append((cam, n))
                    elif k == FRAMESET:
                        rows, seq, miss = _parse_frameset(p, len(cameras))
                        index.append((rec.offset, pending))
                        pending = []
                        frame_rows.append(rows)
                        fs_seq.append(seq)
                        fs_miss.append(miss)
                    elif k == FRAMES:
                        rows = np.frombuffer(p, FRAME_DTYPE)
                        if len(rows) and rows["camera"].max() >= len(cameras):
                            raise ValueError(f"camera index {rows['camera'].max()} of {len(cameras)} cameras")
                        frame_rows.append(rows)
                    elif k == EVENT:
                        ev = _json_dict(p)
                        _RECORD_FIELDS.string(ev, "kind", "event.", empty=False)
                        events.append(ev)
                    elif k == END:
                        stats = _json_dict(p)
                    else:
                        log.debug("%s: skipping record kind %d (newer writer)", path, k)
        except RecordError as exc:
            raise TakeError(str(exc)) from None
        if cameras is None:
            cameras, rig = [], {}
        frames = np.concatenate(frame_rows) if frame_rows else np.empty(0, FRAME_DTYPE)
        st = np.concatenate(strobes) if strobes else np.empty((0, 2), np.int64)
        det = np.zeros((len(cameras), 2), np.int64)
        if detections:
            cam, n = np.array(detections, np.int64).T
            np.add.at(det, (cam, 0), 1)
            np.add.at(det, (cam, 1), n)
        take = cls(reader, scan, rig, cameras, st, index, np.array(fs_seq, np.int64),
                   np.array(fs_miss, np.uint8).reshape(len(fs_miss), len(cameras)), frames, events, stats, det)
        if scan.truncated:
            log.warning("%s: %s; dropped the last %d bytes, kept %d records", path, scan.reason,
                        scan.dropped_bytes, scan.records)
        return take

    def __len__(self) -> int:
        return len(self._fs_index)

    def frames(self, camera: str | None = None) -> np.ndarray:
        """Frame metadata, structured FRAME_DTYPE rows (camera index, seq, t_device_us, t_host_ns,
        strobe_seq, flags, extra: 0 in a frameset, else EXTRA_*), for one camera or all."""
        if camera is None:
            return self._frames
        if camera not in self.cameras:
            raise TakeError(f"no camera {camera!r} in {self.path}; it has {', '.join(self.cameras)}")
        return self._frames[self._frames["camera"] == self.cameras.index(camera)]

    def framesets(self, *, images: bool = True) -> Iterator[FrameSet]:
        """FrameSets in strobe order, with detections and (when recorded and images) raw frames."""
        try:
            f = open(self.path, "rb")
        except OSError as exc:
            raise TakeError(f"cannot read {self.path} again: {exc.strerror}; was it moved?") from None
        with f:
            for offset, attach in self._fs_index:
                try:
                    fs = self._frameset_at(f, offset, attach, images)
                except RecordError as exc:
                    raise TakeError(str(exc)) from None
                except (ValueError, IndexError, KeyError, struct.error) as exc:
                    raise TakeError(f"{self.path}: the frameset at byte {offset} (or a record it owns) is malformed "
                                    f"({exc}); the file is damaged or not a take this mocap-rig wrote") from None
                yield fs

    def missing_reasons(self) -> Iterator[tuple[int, dict]]:
        """(strobe seq, {camera: MISSING_*}) for every frameset (a withdrawn drop: MISSING_TIMEOUT)."""
        for seq, row in zip(self._fs_seq.tolist(), self._fs_miss):
            yield seq, {self.cameras[i]: int(row[i]) for i in np.flatnonzero(row)}

    def _frameset_at(self, f, offset: int, attach: list, images: bool) -> FrameSet:
        p = self._reader.read_at(offset, f).payload
        seq, t_board, n_f, n_m = _FS_HEAD.unpack_from(p)
        imgs, dets = {}, {}
        for a, kind in attach:
            if kind == IMAGE and not images:
                continue
            rec = self._reader.read_at(a, f)
            if kind == IMAGE:
                cam, s, _ = _IMG_HEAD.unpack_from(rec.payload)
                if s == seq:
                    imgs[self.cameras[cam]] = _decode_image(rec.payload)
            else:
                s, det = _unpack_detections(rec.payload, self.cameras)
                if s == seq:
                    dets[det.camera] = det
        frames = {}
        o = _FS_HEAD.size
        for _ in range(n_f):
            cam, fseq, t_dev, t_host, _fl = _FS_FRAME.unpack_from(p, o)
            o += _FS_FRAME.size
            name = self.cameras[cam]
            frames[name] = Frame(name, fseq, t_dev, t_host, imgs.get(name))
        missing = tuple(self.cameras[_FS_MISS.unpack_from(p, o + i * _FS_MISS.size)[0]] for i in range(n_m))
        return FrameSet(Strobe(seq, t_board), frames, dets, missing)

    def info(self) -> dict:
        """Summary for `mocap-rig take info`: counts, duration, per-camera frames/missing/gaps.

        missing_by_reason: the reason each missing frame was given when its frameset went out (a
        "dropped" one that came after all counts as "timeout"), and "late": how many of those
        frames did come, after it (they are in frames(), extra LATE). detections: per camera,
        the frames detection ran on (``frames``) and the markers found in them (``markers``);
        at the top, the markers of every camera together (``detections``).
        """
        n_cam = len(self.cameras)
        fsr = self._frames[self._frames["extra"] == 0]
        seqs, miss = self._fs_seq, self._fs_miss
        present = miss == 0
        reasons_count = []
        for i in range(n_cam):
            counts = {name: int((miss[:, i] == k).sum()) for k, name in MISSING_NAMES.items()}
            # A frame that came after its frameset went out: missing there, but late, not lost.
            mine = self._frames[(self._frames["camera"] == i) & (self._frames["extra"] == EXTRA_LATE)]
            came = np.isin(seqs, mine["strobe_seq"]) & ~present[:, i]
            counts["late"] = int(came.sum())
            reasons_count.append(counts)
        cams = {}
        for i, name in enumerate(self.cameras):
            mine = self._frames[self._frames["camera"] == i]
            gaps = _runs(seqs[~present[:, i]]) if len(seqs) else []
            cams[name] = {
                "frames": int((fsr["camera"] == i).sum()),
                "missing": int((~present[:, i]).sum()),
                "missing_by_reason": reasons_count[i],
                "gaps": len(gaps),
                "longest_gap": max((b - a + 1 for a, b in gaps), default=0),
                "gap_ranges": [[a, b] for a, b in gaps[:20]],
                "extra_frames": {n: int((mine["extra"] == k).sum()) for k, n in EXTRA_NAMES.items()},
                "events": [e for e in self.events if e.get("camera") == name],
                "detections": {"frames": int(self._detections[i, 0]), "markers": int(self._detections[i, 1])},
            }
        t = self.strobes[:, 1] if len(self.strobes) else np.empty(0, np.int64)
        duration = float((t[-1] - t[0]) / 1e6) if len(t) >= 2 else 0.0
        rate = float((len(t) - 1) / duration) if duration > 0 else None
        return {
            "path": self.path,
            "version": self._scan.version,
            "framesets": len(self._fs_index),
            "complete_framesets": int(present.all(axis=1).sum()) if len(present) else 0,
            "strobes": int(len(self.strobes)),
            "first_strobe": int(self.strobes[0, 0]) if len(self.strobes) else None,
            "last_strobe": int(self.strobes[-1, 0]) if len(self.strobes) else None,
            "duration_s": duration,
            "rate_hz": rate,
            "cameras": cams,
            "detections": int(self._detections[:, 1].sum()),
            "raw_frames": any(k == IMAGE for _, att in self._fs_index for _, k in att),
            "truncated": self.truncated,
            "dropped_bytes": self.dropped_bytes,
            "tail": self.tail_reason,
            "corrupt": [{"start": a, "end": b, "bytes": b - a, "why": why} for a, b, why in self._scan.corrupt],
            "corrupt_bytes": self._scan.corrupt_bytes,
            "ended_cleanly": self.ended_cleanly,
            "capture_error": next((e.get("error") for e in self.events if e.get("kind") == "capture_error"), None),
            "records": self.records,
            "rig": self.rig,
            "stats": self.stats,
        }


_KIND_NAMES = {RIG: "rig", STROBES: "strobes", FRAMESET: "frameset", DETECTIONS: "detections", IMAGE: "image",
               FRAMES: "frames", EVENT: "event", END: "end"}


@contextlib.contextmanager
def _malformed(path: str, rec):
    """A checksum-valid record whose contents do not parse: a TakeError naming it and its byte offset."""
    try:
        yield
    except TakeError:
        raise
    except (ValueError, KeyError, IndexError, TypeError, struct.error, RecursionError) as exc:  # deep JSON
        what = _KIND_NAMES.get(rec.kind, f"kind {rec.kind}")
        raise TakeError(f"{path}: the {what} record at byte {rec.offset} is malformed ({type(exc).__name__}: {exc}); "
                        "the file is damaged or not a take this mocap-rig wrote") from None


def _json_dict(p: bytes) -> dict:
    check_nesting(p, "its JSON", ValueError, toml=False, advice="")
    d = json.loads(p)
    if not isinstance(d, dict):
        raise ValueError(f"expected a JSON object, got {type(d).__name__}")
    return d


_RECORD_FIELDS = Fields("record", ValueError)  # _malformed names the file and the record around it


def _parse_rig(d: dict) -> tuple[dict, list[str]]:
    """A RIG record's JSON -> (the rig description, the camera names in index order)."""
    f = _RECORD_FIELDS
    rig = f.table(d, "rig", "")
    cameras = f.get(d, "cameras", "")
    if not (isinstance(cameras, list) and all(isinstance(c, str) and c for c in cameras)):
        raise f.fail("cameras", f"expected a list of camera names, got {cameras!r}")
    if rig.get("rate_hz") is not None:
        f.number(rig, "rate_hz", "rig.")
    return rig, cameras


def _withdraw_late_drops(fs_seq: np.ndarray, fs_miss: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """A frame that went out "dropped" but came after its frameset (a LATE extra frame) was no
    drop: the capture withdrew it from its counters, so it reads back as a timeout here too.

    fs_seq (F,), fs_miss (F, C) -> (F, C)."""
    miss = fs_miss.copy()
    late = frames[frames["extra"] == EXTRA_LATE]
    for i in np.unique(late["camera"]).tolist():
        if i < miss.shape[1]:
            came = np.isin(fs_seq, late["strobe_seq"][late["camera"] == i]) & (miss[:, i] == MISSING_DROPPED)
            miss[came, i] = MISSING_TIMEOUT
    return miss


def _parse_frameset(p: bytes, n_cam: int) -> tuple[np.ndarray, int, np.ndarray]:
    """FRAMESET payload -> (its frames as FRAME_DTYPE rows, strobe seq, (n_cam,) MISSING_* or 0)."""
    seq, _, n_f, n_m = _FS_HEAD.unpack_from(p)
    a = np.empty(n_f, FRAME_DTYPE)
    o = _FS_HEAD.size
    for i in range(n_f):
        cam, fseq, t_dev, t_host, fl = _FS_FRAME.unpack_from(p, o)
        o += _FS_FRAME.size
        a[i] = (cam, fseq, t_dev, t_host, seq, fl, 0)
    if n_f and a["camera"].max() >= n_cam:
        raise ValueError(f"camera index {a['camera'].max()} of {n_cam} cameras")
    miss = np.zeros(n_cam, np.uint8)
    for _ in range(n_m):
        cam, why = _FS_MISS.unpack_from(p, o)
        o += _FS_MISS.size
        miss[cam] = why
    return a, seq, miss


def _runs(s: np.ndarray) -> list[tuple[int, int]]:
    """Sorted strobe seqs -> runs of consecutive ones [(first, last)]."""
    if not len(s):
        return []
    breaks = np.nonzero(np.diff(s) != 1)[0]
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [len(s) - 1]])
    return [(int(s[a]), int(s[b])) for a, b in zip(starts, ends)]
