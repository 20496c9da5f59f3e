"""An append-only, checksummed record stream that survives kill -9 and power loss.

File layout::

    header   MAGIC (8 bytes) | u16 version | u16 reserved            (little-endian)
    record   u32 length | u8 kind | payload (length bytes) | u32 crc32(kind + payload)
    record   ...

Records are only ever appended, each with one unbuffered ``os.write`` as it is appended, so
a killed process (kill -9, a crash) loses nothing that append() returned for. The writer
calls ``os.fsync`` every ``sync_every`` records or ``sync_ms`` milliseconds, whichever comes
first (``tick()`` does it when no record comes), so at most that much is lost on a power cut.
The reader stops at the first record that is incomplete or fails its checksum (a torn tail)
and says how many bytes it dropped there; it never raises on a damaged tail, only on a file
that is not a stream at all.
"""

from __future__ import annotations

import logging
import heapq
import math
import mmap
import os
import struct
import time
import zlib
from dataclasses import dataclass, field
from typing import BinaryIO, Callable, Iterator

import numpy as np

from firmware_proto.errors import MocapRigError

from .atomic import fsync_dir
from .crcscan import WINDOW, HashWindow
from .inputs import check_input

log = logging.getLogger(__name__)

_FILE_HEAD = struct.Struct("<8sHH")
_REC_HEAD = struct.Struct("<IB")
_CRC = struct.Struct("<I")
MAX_PAYLOAD = 256 << 20  # a bigger length is a torn or foreign length field, not a record
_MIN_RECORD = _REC_HEAD.size + _CRC.size  # a record with an empty payload
MAX_PENDING = 1 << 22  # long candidate records a resync keeps undecided at once (20 bytes each)


class RecordError(MocapRigError, ValueError):
    """A file that is not a record stream of the expected kind and version."""


@dataclass
class SyncState:
    """What the writer knows is on stable storage (after its last fsync)."""

    records: int
    bytes: int


class RecordWriter:
    """Appends records to a new file: one os.write per record; fsyncs in chunks.

    on_sync(SyncState) is called after every fsync: from then on those records survive a
    power cut. The file must not exist (a take is never overwritten).
    """

    def __init__(self, path: str | os.PathLike, magic: bytes, version: int, *, sync_every: int = 256,
                 sync_ms: float = 200.0, on_sync: Callable[[SyncState], None] | None = None):
        if len(magic) != 8:
            raise RecordError(f"record stream magic must be 8 bytes, got {magic!r}")
        if not (sync_every >= 1 and int(sync_every) == sync_every):
            raise RecordError(f"sync_every must be a whole number of records >= 1, got {sync_every!r}")
        if not (math.isfinite(sync_ms) and sync_ms >= 0):
            raise RecordError(f"sync_ms must be a finite number of milliseconds >= 0, got {sync_ms!r}")
        self.path = os.fspath(path)
        try:
            self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            raise RecordError(f"{self.path} already exists; choose another output path or remove it") from None
        except OSError as exc:
            raise RecordError(f"cannot create {self.path}: {exc.strerror}; give a path in an existing folder "
                              "you can write to") from None
        self.sync_every = int(sync_every)
        self.sync_s = sync_ms / 1e3
        self.on_sync = on_sync
        self.records = 0
        self.bytes = 0
        self._unsynced = 0
        self._last_sync = time.monotonic()
        try:
            self._write(_FILE_HEAD.pack(magic, version, 0))
            self.bytes = _FILE_HEAD.size
            self.sync()
        except OSError as exc:
            self.discard()  # a full disk at the start: leave no empty file to block the retry
            raise RecordError(f"cannot start {self.path}: {exc.strerror}; free some space (or choose another "
                              "disk) and try again") from None
        fsync_dir(os.path.dirname(os.path.abspath(self.path)))  # the new directory entry must survive a power cut too

    def append(self, kind: int, payload: bytes) -> None:
        """Hand one record to the OS now (it survives kill -9 once this returns)."""
        if not 0 <= kind <= 255:
            raise RecordError(f"record kind {kind} is outside 0..255")
        if len(payload) > MAX_PAYLOAD:
            raise RecordError(f"record of {len(payload)} bytes is over the {MAX_PAYLOAD} byte limit; split it")
        head = _REC_HEAD.pack(len(payload), kind)
        crc = zlib.crc32(payload, zlib.crc32(head[4:]))
        # One write per record: a kill between records leaves only whole ones in the OS.
        self._write(head + payload + _CRC.pack(crc))
        self.records += 1
        self.bytes += _REC_HEAD.size + len(payload) + _CRC.size
        self._unsynced += 1
        if self._unsynced >= self.sync_every or time.monotonic() - self._last_sync >= self.sync_s:
            self.sync()

    def tick(self) -> None:
        """fsync if records are waiting and sync_ms has passed: call it when nothing is appended."""
        if self._unsynced and time.monotonic() - self._last_sync >= self.sync_s:
            self.sync()

    def sync(self) -> SyncState:
        """fsync now; returns what is durable."""
        if self._fd is None:
            raise RecordError(f"{self.path} is closed")
        os.fsync(self._fd)
        self._unsynced = 0
        self._last_sync = time.monotonic()
        state = SyncState(self.records, self.bytes)
        if self.on_sync is not None:
            self.on_sync(state)
        return state

    def close(self) -> None:
        if self._fd is None:
            return
        try:
            self.sync()
        finally:
            os.close(self._fd)
            self._fd = None

    def discard(self) -> None:
        """Close and remove the file: for a stream that failed before holding any record of its own."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass

    @property
    def closed(self) -> bool:
        return self._fd is None

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)  # a short write (signal, pipe-like fs) goes on where it stopped
            view = view[n:]


@dataclass
class Record:
    kind: int
    offset: int  # of the record's header in the file
    payload: bytes


@dataclass
class ScanResult:
    """Filled in by RecordReader.scan as it goes: where the good records are, what was skipped."""

    version: int = 0
    records: int = 0
    good_bytes: int = 0  # where the last good record ends (the header's end if there is none)
    file_bytes: int = 0
    truncated: bool = False  # a torn tail: something after the last good record that is none
    reason: str = ""         # why the tail is torn
    corrupt: list = field(default_factory=list)  # [(start, end, why)]: damaged bytes skipped between good records
    resync_bytes: int = 0       # bytes the resyncs hashed: the work a damaged file costs
    resync_candidates: int = 0  # offsets that looked like a record and were checked

    @property
    def dropped_bytes(self) -> int:
        """Bytes of the torn tail (after the last good record)."""
        return self.file_bytes - self.good_bytes

    @property
    def corrupt_bytes(self) -> int:
        return sum(b - a for a, b, _ in self.corrupt)


class RecordReader:
    """Reads a record stream written by RecordWriter, tolerating damage.

    A record that is incomplete or fails its checksum is skipped: the reader resynchronises on
    the next offset that holds a whole record with a valid checksum (the skipped bytes are a
    ``corrupt`` range); if none follows, the damage is a torn tail. kinds: the record kinds a
    resync may land on (None: any), which keeps a scan through damage cheap.
    """

    def __init__(self, path: str | os.PathLike, magic: bytes, max_version: int, kinds: set[int] | None = None):
        self.path = os.fspath(path)
        self.magic = magic
        self.max_version = max_version
        self._kind_ok = np.zeros(256, bool)
        self._kind_ok[list(kinds) if kinds is not None else slice(None)] = True

    def scan(self, result: ScanResult, *, keep_payload: Callable[[int], bool] = lambda kind: True,
             chunk: int = 1 << 20) -> Iterator[Record]:
        """Every good record in order; result says where the stream ended and what was skipped.

        keep_payload(kind) False skips reading that record's payload into the Record (its
        checksum is still verified), so big image records cost no memory on a scan.
        """
        check_input(self.path, "take", RecordError)
        try:
            f = open(self.path, "rb")
        except FileNotFoundError:
            raise RecordError(f"{self.path}: no such file; give the path of a recorded take") from None
        except IsADirectoryError:
            raise RecordError(f"{self.path} is a directory; give the path of a take file") from None
        except OSError as exc:
            raise RecordError(f"cannot read {self.path}: {exc.strerror}; check the path and its permissions") from None
        with f:
            size = result.file_bytes = os.fstat(f.fileno()).st_size
            if size == 0:
                raise RecordError(f"{self.path} is an empty file: nothing was recorded in it")
            head = f.read(_FILE_HEAD.size)
            if len(head) < _FILE_HEAD.size:
                if not self.magic.startswith(head[:8]):
                    raise RecordError(f"{self.path} is not a mocap-rig take (bad magic); give a file `record` wrote")
                result.truncated, result.reason = True, "file ends inside its header"
                result.good_bytes = 0
                return
            magic, version, _ = _FILE_HEAD.unpack(head)
            if magic != self.magic:
                raise RecordError(f"{self.path} is not a mocap-rig take (magic {magic!r}); give a file `record` wrote")
            if not 1 <= version <= self.max_version:
                raise RecordError(f"{self.path} is take format version {version}; this mocap-rig reads up to "
                                  f"{self.max_version}: install a newer mocap-rig")
            result.version = version
            pos = result.good_bytes = _FILE_HEAD.size
            resync = None
            try:
                while pos < size:
                    rec, end, why = self._record_at(f, pos, size, keep_payload, chunk)
                    if rec is None:
                        resync = resync or _Resync(f, size, self._kind_ok, result)
                        nxt = resync.next_record(pos + 1)
                        if nxt is None:
                            result.truncated, result.reason = True, why
                            return
                        log.warning("%s: bytes %d..%d are damaged (%s); skipped to the next good record",
                                    self.path, pos, nxt, why)
                        result.corrupt.append((pos, nxt, why))
                        pos = nxt
                        continue
                    yield rec
                    pos = end
                    result.records += 1
                    result.good_bytes = pos
            finally:
                if resync is not None:
                    resync.close()

    def _record_at(self, f: BinaryIO, pos: int, size: int, keep_payload: Callable[[int], bool],
                   chunk: int) -> tuple[Record | None, int, str]:
        """(the whole record at pos with a valid checksum, its end, "") or (None, 0, why not)."""
        f.seek(pos)
        rh = f.read(_REC_HEAD.size)
        if len(rh) < _REC_HEAD.size:
            return None, 0, "file ends inside a record header"
        length, kind = _REC_HEAD.unpack(rh)
        if length > MAX_PAYLOAD:
            return None, 0, "corrupt record length"
        end = pos + _REC_HEAD.size + length + _CRC.size
        if end > size:
            return None, 0, "file ends inside a record"
        crc = zlib.crc32(rh[4:])
        keep = keep_payload(kind)
        parts = []
        left = length
        while left:
            b = f.read(min(chunk, left))
            if not b:
                return None, 0, "file ends inside a record"  # shrank while reading
            crc = zlib.crc32(b, crc)
            if keep:
                parts.append(b)
            left -= len(b)
        tail = f.read(_CRC.size)
        if len(tail) < _CRC.size:
            return None, 0, "file ends inside a record"
        if _CRC.unpack(tail)[0] != crc:
            return None, 0, f"checksum mismatch in the record at byte {pos}"
        return Record(kind, pos, b"".join(parts) if keep else b""), end, ""

    def read_at(self, offset: int, f: BinaryIO | None = None) -> Record:
        """The record at offset (from a scan), checksum verified; f: this file, already open."""
        if f is None:
            with open(self.path, "rb") as f:
                return self.read_at(offset, f)
        f.seek(offset)
        rh = f.read(_REC_HEAD.size)
        if len(rh) == _REC_HEAD.size:
            length, kind = _REC_HEAD.unpack(rh)
            payload = f.read(length)
            tail = f.read(_CRC.size)
            if len(payload) == length and len(tail) == _CRC.size and \
                    zlib.crc32(payload, zlib.crc32(rh[4:])) == _CRC.unpack(tail)[0]:
                return Record(kind, offset, payload)
        raise RecordError(f"{self.path}: the record at byte {offset} changed since it was scanned "
                          "(is something writing the file?); open the take again")


class _Resync:
    """The resyncs of one scan: the first offset >= start holding a whole record with a valid checksum.

    Every candidate offset (a known kind, a length that fits in the file, and for a long record
    a plausible header or the file's end right after it) is checked once per scan, however often
    the scan resyncs, by comparing two position-normalised CRC values (io.crcscan), so a stretch
    of crafted bytes costs time linear in its length: never a checksum over megabytes per offset.
    A candidate whose record ends beyond the bytes hashed so far waits (pending) until they reach it.
    """

    def __init__(self, f: BinaryIO, size: int, kind_ok: np.ndarray, result: ScanResult):
        self._mm = mmap.mmap(f.fileno(), size, access=mmap.ACCESS_READ)
        self.data = np.frombuffer(self._mm, np.uint8)
        self.size, self.kind_ok, self.result = size, kind_ok, result
        self.x = -1  # hashed up to here; -1: nothing yet

    def close(self) -> None:
        self.data = None
        try:
            self._mm.close()
        except BufferError:  # a view still alive somewhere: the map goes with it
            pass

    def _reset(self, start: int) -> None:
        self.hw = HashWindow()
        self.x = self.cand_upto = start  # hashed up to x; candidates enumerated below cand_upto
        self.valid: list[int] = []       # heap of checked-good offsets
        self.pend = _Pending()

    def next_record(self, start: int) -> int | None:
        if start > self.x:
            self._reset(start)  # the scan read on past everything known: start afresh there
        while True:
            while self.valid and self.valid[0] < start:
                heapq.heappop(self.valid)
            first = self.valid[0] if self.valid else None
            undecided = self.pend.first_at_or_after(start)
            if first is not None and (undecided is None or first < undecided):
                return first  # no undecided candidate before it
            if first is None and undecided is None and self.cand_upto > self.size - _MIN_RECORD:
                return None
            if self.pend.waiting > MAX_PENDING:
                log.warning("resync gave up: %d candidate records undecided at once; the rest of the file is "
                            "treated as a torn tail", self.pend.waiting)
                return None
            self._step()

    def _step(self) -> None:
        x, size, data = self.x, self.size, self.data
        n = min(WINDOW, size - x)
        self.hw.feed(data[x:x + n])
        hz, hi = self.hw.hz, self.hw.hi  # at positions x .. x + n
        self.result.resync_bytes += n
        # candidates p whose checksummed bytes start (a = p + 4) in this window
        p = np.arange(self.cand_upto, min(x + n - 3, size - _MIN_RECORD + 1), dtype=np.int64)
        self.cand_upto = max(self.cand_upto, x + n - 3)
        length = _u32(data, p)
        end = p + _MIN_RECORD + length
        ok = self.kind_ok[data[p + 4]] & (length <= MAX_PAYLOAD) & (end <= size)
        p, end, length = p[ok], end[ok], length[ok]
        near = end <= x + n
        found = [p[near][hz[end[near] - x] == hi[p[near] + 4 - x]]]
        far = ~near & ((length <= 1 << 16) | self._plausible_heads(end))
        self.result.resync_candidates += int(near.sum() + far.sum())
        self.pend.add(p[far], end[far], hi[p[far] + 4 - x])
        due_p, due_e, due_h = self.pend.pop_due(x + n)
        found.append(due_p[hz[due_e - x] == due_h])
        for q in np.concatenate(found).tolist():
            heapq.heappush(self.valid, q)
        self.x = x + n

    def _plausible_heads(self, pos: np.ndarray) -> np.ndarray:
        """A record header could start at each pos: a known kind and a sane length, or the file's end
        (random bytes after a long record's claimed end rarely pass, which keeps a scan through them cheap)."""
        out = pos + _REC_HEAD.size > self.size  # a torn header at the end of the file
        inside = np.flatnonzero(~out)
        q = pos[inside]
        out[inside] = self.kind_ok[self.data[q + 4]] & (_u32(self.data, q) <= MAX_PAYLOAD)
        return out


class _Pending:
    """Candidate records waiting for the hash to reach their end: found by end (runs sorted by it,
    merged as they grow, so each costs O(log n)) and by offset (they arrive in offset order)."""

    def __init__(self) -> None:
        self.runs: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (end, index, hash), sorted by end
        self.offsets = np.empty(1024, np.int64)
        self.open = np.empty(1024, bool)
        self.count = 0    # candidates ever added
        self.head = 0     # every candidate before it is decided or before the last start
        self.waiting = 0  # undecided candidates

    def add(self, p: np.ndarray, end: np.ndarray, h: np.ndarray) -> None:
        if not len(p):
            return
        n = self.count + len(p)
        if n > len(self.offsets):
            grow = max(n, 2 * len(self.offsets))
            self.offsets = np.concatenate([self.offsets, np.empty(grow - len(self.offsets), np.int64)])
            self.open = np.concatenate([self.open, np.empty(grow - len(self.open), bool)])
        idx = np.arange(self.count, n)
        self.offsets[idx], self.open[idx] = p, True
        self.count, self.waiting = n, self.waiting + len(p)
        order = np.argsort(end, kind="stable")
        self.runs.append((end[order], idx[order], h[order]))
        while len(self.runs) >= 2 and len(self.runs[-2][0]) <= 2 * len(self.runs[-1][0]):
            (e1, i1, h1), (e2, i2, h2) = self.runs.pop(), self.runs.pop()
            e, i, hh = np.concatenate([e2, e1]), np.concatenate([i2, i1]), np.concatenate([h2, h1])
            order = np.argsort(e, kind="stable")
            self.runs.append((e[order], i[order], hh[order]))

    def pop_due(self, limit: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(offsets, ends, hashes) of the candidates ending at or before limit, taken out."""
        out_i, out_e, out_h, runs = [np.empty(0, np.int64)], [np.empty(0, np.int64)], [np.empty(0, np.uint32)], []
        for e, i, h in self.runs:
            k = int(np.searchsorted(e, limit, "right"))
            out_e.append(e[:k]), out_i.append(i[:k]), out_h.append(h[:k])
            if k < len(e):
                runs.append((e[k:], i[k:], h[k:]))
        self.runs = runs
        idx = np.concatenate(out_i)
        self.open[idx] = False
        self.waiting -= len(idx)
        return self.offsets[idx], np.concatenate(out_e), np.concatenate(out_h)

    def first_at_or_after(self, start: int) -> int | None:
        """The smallest undecided candidate offset >= start."""
        while self.head < self.count:
            blk = slice(self.head, min(self.count, self.head + 4096))
            ok = self.open[blk] & (self.offsets[blk] >= start)
            i = int(np.argmax(ok))
            if ok[i]:
                self.head += i
                return int(self.offsets[self.head])
            self.head = blk.stop
        return None


def _u32(data: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The little-endian u32 at each offset p, as int64."""
    return (data[p].astype(np.int64) | data[p + 1].astype(np.int64) << 8 | data[p + 2].astype(np.int64) << 16
            | data[p + 3].astype(np.int64) << 24)
