"""Issue 17 row 15: the damage scan of a take is linear in the file's size with a small constant,
on bytes crafted to look like a record at every offset. The work is counted, not timed: bytes
run through a checksum (zlib's, or the resync's hash) and records checked one by one."""

import os
import struct
import zlib

import numpy as np
import pytest

from host_sdk.io import records
from host_sdk.io.records import RecordReader, ScanResult
from host_sdk.io.take import END, FRAMESET, MAGIC, VERSION, Take, TakeWriter
from sync.types import Frame, FrameSet, Strobe

# Each pattern, repeated, makes every few offsets look like a record header of a known kind
# whose length fits in the file: the checks a resync must make.
PATTERNS = {
    "empty records every 5 bytes": b"\0\0\0\0\x01",       # length 0, kind 1: a checksum of 1 byte each
    "64 KiB records every 2 bytes": b"\x01\x00",          # length 65537, kind 1, a plausible header after it
    "random bytes": None,
}
BYTES_PER_BYTE = 8   # checksummed or hashed bytes per byte of the file (the scan itself reads each once)
CHECKS = 16          # records checked one by one, beyond one per good record and per damaged stretch


class _Budget(Exception):
    pass


def _take_with_junk(path, junk: bytes, framesets: int = 3) -> int:
    """A take: RIG, framesets, then junk, then more framesets and END. Returns where the junk starts."""
    w = TakeWriter(path, rig={}, cameras=["cam0"])
    for k in range(framesets):
        w.write_frameset(FrameSet(Strobe(k, 1000 * k), {"cam0": Frame("cam0", k, k, k)}, {}, ()))
    w.close({"framesets": 2 * framesets})
    data = path.read_bytes()
    recs = list(RecordReader(path, MAGIC, VERSION).scan(ScanResult()))
    cut = recs[-1].offset  # before END
    tail = data[recs[1].offset:cut]  # the framesets again, after the junk
    os.remove(path)
    path.write_bytes(data[:cut] + junk + tail + data[cut:])
    return cut


def _junk(name: str, n: int) -> bytes:
    pat = PATTERNS[name]
    if pat is None:
        return np.random.default_rng(7).integers(0, 256, n, dtype=np.uint8).tobytes()
    return (pat * (n // len(pat) + 1))[:n]


def _counted_open(monkeypatch, path, size: int):
    """Take.open(path), counting checksummed bytes and one-by-one record checks; _Budget past the bound."""
    work = {"crc_bytes": 0, "checks": 0}
    real_crc, real_record_at = zlib.crc32, RecordReader._record_at

    class CountingZlib:
        def __getattr__(self, name):
            return getattr(zlib, name)

        @staticmethod
        def crc32(data, value=0):
            work["crc_bytes"] += len(data)
            if work["crc_bytes"] > BYTES_PER_BYTE * size:
                raise _Budget(f"{work['crc_bytes']} bytes checksummed for a {size} byte file")
            return real_crc(data, value)

    def counting_record_at(self, *a, **k):
        work["checks"] += 1
        if work["checks"] > 100 + CHECKS * 10:
            raise _Budget(f"{work['checks']} records checked one by one")
        return real_record_at(self, *a, **k)

    monkeypatch.setattr(records, "zlib", CountingZlib())
    monkeypatch.setattr(RecordReader, "_record_at", counting_record_at)
    take = Take.open(path)
    work["hashed_bytes"] = getattr(take._scan, "resync_bytes", 0)
    return take, work


@pytest.mark.parametrize("name", sorted(PATTERNS))
@pytest.mark.parametrize("mib", [0.5, 1])
def test_crafted_damage_costs_work_linear_in_its_size(tmp_path, monkeypatch, name, mib):
    n = int(mib * (1 << 20))
    path = tmp_path / "t.take"
    start = _take_with_junk(path, _junk(name, n))
    size = path.stat().st_size
    take, work = _counted_open(monkeypatch, path, size)
    # ground truth: the junk is one damaged stretch, every frameset on both sides of it is read
    assert [(a, b) for a, b, _ in take.corrupt] == [(start, start + n)]
    assert len(take) == 6 and take.ended_cleanly and [fs.strobe.seq for fs in take.framesets()] == [0, 1, 2] * 2
    assert work["crc_bytes"] + work["hashed_bytes"] <= BYTES_PER_BYTE * size
    assert work["checks"] <= take.records + len(take.corrupt) + CHECKS


def test_the_work_grows_in_proportion(tmp_path, monkeypatch):
    """Twice the crafted bytes, at most twice the work (plus a constant): linear, not quadratic."""
    got = []
    for mib in (0.25, 1):
        path = tmp_path / f"t{mib}.take"
        _take_with_junk(path, _junk("64 KiB records every 2 bytes", int(mib * (1 << 20))))
        take, work = _counted_open(monkeypatch, path, path.stat().st_size)
        got.append(work["crc_bytes"] + work["hashed_bytes"])
        monkeypatch.undo()
    assert got[1] <= 4 * got[0] + (1 << 16)


def test_records_inside_the_damage_are_found_exactly(tmp_path):
    """The hash finds every real record hidden in crafted bytes, however long, and nothing else."""
    def rec(kind, payload):
        h = struct.pack("<IB", len(payload), kind)
        return h + payload + struct.pack("<I", zlib.crc32(payload, zlib.crc32(h[4:])))

    fs = FrameSet(Strobe(9, 9000), {"cam0": Frame("cam0", 9, 9, 9)}, {}, ())
    w = TakeWriter(tmp_path / "one.take", rig={}, cameras=["cam0"])
    w.write_frameset(fs)
    w.close()
    one = list(RecordReader(tmp_path / "one.take", MAGIC, VERSION).scan(ScanResult(), keep_payload=lambda k: True))
    frameset_payload = next(r.payload for r in one if r.kind == FRAMESET)
    big = np.random.default_rng(3).integers(0, 256, 200_000, dtype=np.uint8).tobytes()
    junk = _junk("empty records every 5 bytes", 70_001)
    # damage, a long END-kind-free record whose length field sits in the junk's shadow, damage, a frameset
    hidden = junk + rec(7, b'{"kind":"note"}') + junk[:33] + rec(5, b"\0" * 18 + big) + junk + rec(FRAMESET, frameset_payload)
    path = tmp_path / "t.take"
    start = _take_with_junk(path, hidden, framesets=1)
    t = Take.open(path)
    assert t.events == [{"kind": "note"}]
    assert [fs.strobe.seq for fs in t.framesets()] == [0, 9, 0]
    assert len(t.corrupt) == 3 and t.corrupt[0][0] == start and t.ended_cleanly
    assert END in {r.kind for r in RecordReader(path, MAGIC, VERSION).scan(ScanResult())}
