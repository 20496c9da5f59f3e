"""Takes: round trip, and a torn or corrupt tail never raises and never loses what came before."""

import os
import struct

import numpy as np
import pytest

from host_sdk.io.records import MAX_PAYLOAD, RecordReader, RecordWriter, ScanResult
from host_sdk.io.take import (EXTRA_LATE, FRAMESET, MAGIC, MISSING_DISCONNECTED, MISSING_DROPPED, MISSING_TIMEOUT,
                              VERSION, Take, TakeError, TakeWriter)
from sync.types import Detections, Frame, FrameSet, Strobe

CAMS = ["cam0", "cam1", "cam2"]


def make_framesets(n, rng):
    out = []
    for k in range(n):
        frames, dets = {}, {}
        missing = []
        for i, c in enumerate(CAMS):
            if (k + i) % 7 == 3:
                missing.append(c)
                continue
            img = rng.integers(0, 255, (12, 16), dtype=np.uint8)
            frames[c] = Frame(c, 1000 * i + k, (1 << 32) - 50 + k * 4167, 10**12 + k * 4_166_667, img)
            m = int(rng.integers(0, 4))
            dets[c] = Detections(c, 1000 * i + k, rng.uniform(0, 16, (m, 2)), rng.uniform(1, 9, m),
                                 rng.uniform(10, 200, m), rng.uniform(0.5, 1, m), rng.integers(0, 3, m).astype(np.uint8))
        out.append(FrameSet(Strobe(k, 5_000_000 + k * 4167), frames, dets, tuple(missing)))
    return out


def write_take(path, framesets, *, close=True, sync_every=4):
    w = TakeWriter(path, rig={"version": 1, "board": {"url": "sim://"}}, cameras=CAMS, sync_every=sync_every)
    w.write_strobes([fs.strobe for fs in framesets])
    for fs in framesets:
        w.write_frameset(fs, reasons={c: MISSING_DROPPED for c in fs.missing}, flags={"cam1": 1}, raw=True)
    w.write_extra_frames([("cam2", Frame("cam2", 77, 5, 6), 3, 1, EXTRA_LATE)])
    w.write_event({"kind": "disconnected", "camera": "cam0", "strobe_seq": 5})
    if close:
        w.close({"framesets": len(framesets)})
    else:
        w.abort()
    return w


def frameset_ends(path):
    """File offsets where each FRAMESET record ends."""
    recs = list(RecordReader(path, MAGIC, VERSION).scan(ScanResult()))
    ends = [r.offset for r in recs[1:]] + [os.path.getsize(path)]
    return [e for r, e in zip(recs, ends) if r.kind == FRAMESET]


def assert_same(fs_read, fs_written, images=True):
    assert fs_read.strobe == fs_written.strobe
    assert fs_read.missing == fs_written.missing
    assert fs_read.frames.keys() == fs_written.frames.keys()
    for c, f in fs_written.frames.items():
        g = fs_read.frames[c]
        assert g[:4] == f[:4]
        if images:
            np.testing.assert_array_equal(g.image, f.image)  # PNG is lossless
    assert fs_read.detections.keys() == fs_written.detections.keys()
    for c, d in fs_written.detections.items():
        e = fs_read.detections[c]
        for a, b in zip(e, d):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_round_trip(tmp_path):
    fss = make_framesets(40, np.random.default_rng(1))
    write_take(tmp_path / "t.take", fss)
    take = Take.open(tmp_path / "t.take")
    assert take.cameras == CAMS and take.rig["board"]["url"] == "sim://"
    assert not take.truncated and take.dropped_bytes == 0 and take.ended_cleanly
    assert take.stats == {"framesets": 40}
    np.testing.assert_array_equal(take.strobes, [(fs.strobe.seq, fs.strobe.t_board_us) for fs in fss])
    got = list(take.framesets())
    assert len(got) == 40
    for a, b in zip(got, fss):
        assert_same(a, b)
    meta = take.frames("cam1")
    assert list(meta["seq"][meta["extra"] == 0]) == [f.frames["cam1"].seq for f in fss if "cam1" in f.frames]
    assert set(meta["flags"]) == {1}
    late = take.frames("cam2")
    assert list(late[late["extra"] == EXTRA_LATE]["seq"]) == [77]
    info = take.info()
    n_missing = {c: sum(c in fs.missing for fs in fss) for c in CAMS}
    assert info["framesets"] == 40 and info["strobes"] == 40
    assert info["complete_framesets"] == sum(not fs.missing for fs in fss)
    assert {c: v["missing"] for c, v in info["cameras"].items()} == n_missing
    assert info["cameras"]["cam0"]["events"][0]["kind"] == "disconnected"
    assert info["raw_frames"] and not info["truncated"]
    assert info["duration_s"] == pytest.approx(39 * 4167 / 1e6)


def test_every_torn_tail_reads_back_the_whole_records_before_it(tmp_path):
    fss = make_framesets(6, np.random.default_rng(2))
    path = tmp_path / "t.take"
    write_take(path, fss)
    data = path.read_bytes()
    full = Take.open(path)
    assert full.records > 10
    scan = ScanResult()
    starts = [r.offset for r in RecordReader(path, MAGIC, VERSION).scan(scan)] + [len(data)]
    # Cuts inside the file header, and on, just around and inside every record.
    cuts = set(range(1, 13))
    for a, b in zip(starts, starts[1:]):
        cuts |= {a - 1, a, a + 1, a + 4, a + 5, (a + b) // 2, b - 4, b - 1}
    cut = tmp_path / "cut.take"
    for n in sorted(cuts):
        cut.write_bytes(data[:n])
        t = Take.open(cut)  # never raises
        whole = sum(1 for s in starts[1:] if s <= n)  # records entirely before the cut
        assert t.records == whole
        good = starts[whole] if n >= 12 else 0  # 12: the file header
        assert t.dropped_bytes == n - good
        assert t.truncated == (t.dropped_bytes > 0)
        assert not t.ended_cleanly  # the END record is the last one: any cut loses it
        got = list(t.framesets())
        for a, b in zip(got, fss):
            assert_same(a, b)
        assert len(got) == sum(1 for fs_end in frameset_ends(path) if fs_end <= n)


@pytest.mark.parametrize("where", [0.1, 0.4, 2 / 3, 0.9])
@pytest.mark.parametrize("field", ["length", "kind", "payload"])
def test_corrupt_byte_mid_take_skips_that_record_only(tmp_path, where, field):
    fss = make_framesets(30, np.random.default_rng(3))
    path = tmp_path / "t.take"
    write_take(path, fss)
    data = path.read_bytes()
    recs = list(RecordReader(path, MAGIC, VERSION).scan(ScanResult()))
    starts = [r.offset for r in recs] + [len(data)]
    i = next(j for j in range(len(recs)) if starts[j] >= len(data) * where)  # the record hit
    # Truth: the same take with that record cut out whole.
    (tmp_path / "cut.take").write_bytes(data[:starts[i]] + data[starts[i + 1]:])
    want = list(Take.open(tmp_path / "cut.take").framesets())
    bad = bytearray(data)
    bad[starts[i] + {"length": 1, "kind": 4, "payload": 7}[field]] ^= 0x40
    path.write_bytes(bytes(bad))

    t = Take.open(path)
    assert not t.truncated and t.dropped_bytes == 0 and t.ended_cleanly  # it reads on to the END record
    assert [c[:2] for c in t._scan.corrupt] == [(starts[i], starts[i + 1])]
    assert t.records == len(recs) - 1
    got = list(t.framesets())
    assert len(got) == 30 - (recs[i].kind == FRAMESET)
    for a, b in zip(got, want):
        assert_same(a, b)
    # The framesets the damaged record did not belong to are as written.
    owner = next(r.offset for r in recs[i:] if r.kind == FRAMESET)
    by_seq = {fs.strobe.seq: fs for fs in fss}
    intact = [g for g, r in zip(got, [r for r in recs if r.kind == FRAMESET and r.offset != starts[i]]) if r.offset != owner]
    assert len(intact) >= 28
    for g in intact:
        assert_same(g, by_seq[g.strobe.seq])
    info = t.info()
    assert info["corrupt_bytes"] == starts[i + 1] - starts[i]
    assert [(c["start"], c["end"]) for c in info["corrupt"]] == [(starts[i], starts[i + 1])]


def test_huge_length_field_is_a_torn_tail_not_an_allocation(tmp_path):
    fss = make_framesets(3, np.random.default_rng(4))
    path = tmp_path / "t.take"
    write_take(path, fss, close=False)
    with open(path, "ab") as f:
        f.write(struct.pack("<IB", MAX_PAYLOAD + 1, 3) + b"junk")
    t = Take.open(path)
    assert t.truncated and t.tail_reason == "corrupt record length" and t.dropped_bytes == 9
    assert len(t) == 3 and not t.ended_cleanly


def test_clear_errors(tmp_path):
    with pytest.raises(TakeError, match="no such file"):
        Take.open(tmp_path / "nope.take")
    (tmp_path / "x.png").write_bytes(b"\x89PNG\r\n\x1a\nxxxxxxxxxx")
    with pytest.raises(TakeError, match="not a mocap-rig take"):
        Take.open(tmp_path / "x.png")
    path = tmp_path / "t.take"
    write_take(path, make_framesets(2, np.random.default_rng(5)))
    with pytest.raises(TakeError, match="already exists"):
        TakeWriter(path, rig={}, cameras=CAMS)
    data = bytearray(path.read_bytes())
    data[8:10] = struct.pack("<H", 99)
    path.write_bytes(bytes(data))
    with pytest.raises(TakeError, match="version 99.*newer mocap-rig"):
        Take.open(path)
    with pytest.raises(TakeError, match="uint8 or uint16"):
        w = TakeWriter(tmp_path / "f.take", rig={}, cameras=["a"])
        w.write_frameset(FrameSet(Strobe(0, 0), {"a": Frame("a", 0, 0, 0, np.zeros((2, 2)))}, {}, ()), raw=True)
    os.remove(tmp_path / "f.take")


def test_missing_reasons_and_disconnect(tmp_path):
    path = tmp_path / "t.take"
    w = TakeWriter(path, rig={}, cameras=["a", "b"])
    for k in range(5):
        fr = {"a": Frame("a", k, k, k)}
        if k < 2:
            fr["b"] = Frame("b", k, k, k)
        w.write_frameset(FrameSet(Strobe(k, k * 10), fr, {}, () if k < 2 else ("b",)),
                         reasons={"b": MISSING_DISCONNECTED})
    w.close()
    t = Take.open(path)
    info = t.info()
    assert info["cameras"]["b"]["missing_by_reason"]["disconnected"] == 3
    assert info["cameras"]["b"]["gap_ranges"] == [[2, 4]] and info["cameras"]["a"]["gaps"] == 0
    assert dict(t.missing_reasons())[4] == {"b": MISSING_DISCONNECTED}


def test_every_appended_record_is_in_the_os_before_any_sync(tmp_path):
    # What kill -9 leaves: the file as the OS has it, never synced nor closed by the writer.
    w = RecordWriter(tmp_path / "r.bin", b"TESTRECS", 1, sync_every=10**9, sync_ms=1e9)
    payloads = [bytes([i % 256]) * (i % 97) for i in range(1000)]
    for p in payloads:
        w.append(7, p)
    scan = ScanResult()
    got = [r.payload for r in RecordReader(tmp_path / "r.bin", b"TESTRECS", 1).scan(scan)]
    assert got == payloads and not scan.truncated
    w.close()


def test_tick_syncs_when_idle_and_only_then(tmp_path, monkeypatch):
    from host_sdk.io import records

    now = [100.0]
    monkeypatch.setattr(records.time, "monotonic", lambda: now[0])
    synced = []
    w = records.RecordWriter(tmp_path / "r.bin", b"TESTRECS", 1, sync_every=10**9, sync_ms=200,
                             on_sync=lambda s: synced.append(s.records))
    w.append(1, b"x")
    w.tick()
    assert synced == [0]  # the header's sync only: 200 ms have not passed
    now[0] += 0.25
    w.tick()
    assert synced == [0, 1]
    now[0] += 1.0
    w.tick()
    assert synced == [0, 1]  # nothing new to sync
    w.close()


@pytest.mark.parametrize("kw", [{"sync_every": 0}, {"sync_every": 1.5}, {"sync_ms": -5.0},
                                {"sync_ms": float("nan")}, {"sync_ms": float("inf")}])
def test_bad_sync_options_are_refused(tmp_path, kw):
    with pytest.raises(TakeError, match="sync_"):
        TakeWriter(tmp_path / "t.take", rig={}, cameras=["a"], **kw)
    assert not (tmp_path / "t.take").exists()


def raw_take(path, records):
    """A take of hand-made, checksum-valid records [(kind, payload)]."""
    w = RecordWriter(path, MAGIC, VERSION)
    offsets = []
    for kind, payload in records:
        offsets.append(w.bytes)
        w.append(kind, payload)
    w.close()
    return offsets


RIG_OK = (1, b'{"rig":{},"cameras":["a","b"]}')


@pytest.mark.parametrize("records, bad, what", [
    ([(1, b'{"rig":{}}')], 0, "rig record"),                          # no cameras
    ([(1, b'[1, 2]')], 0, "rig record"),                              # not an object
    ([RIG_OK, (3, b"\x00" * 7)], 1, "frameset record"),               # shorter than its header
    ([RIG_OK, (3, struct.pack("<qqHH", 0, 0, 1, 0) + struct.pack("<Hqqqi", 9, 0, 0, 0, 0))], 1,
     "frameset record"),                                              # camera 9 of 2
    ([RIG_OK, (3, struct.pack("<qqHH", 0, 0, 0, 1) + struct.pack("<HB", 5, 1))], 1, "frameset record"),
    ([RIG_OK, (2, b"\x00" * 12)], 1, "strobes record"),               # no whole strobe
    ([RIG_OK, (7, b"not json")], 1, "event record"),
])
def test_malformed_records_are_take_errors_naming_their_offset(tmp_path, records, bad, what):
    path = tmp_path / "m.take"
    offsets = raw_take(path, records)
    with pytest.raises(TakeError, match=f"the {what} at byte {offsets[bad]} is malformed"):
        Take.open(path)


def test_take_cut_short_after_it_was_opened_is_a_take_error(tmp_path):
    path = tmp_path / "t.take"
    write_take(path, make_framesets(6, np.random.default_rng(6)))
    take = Take.open(path)
    with open(path, "r+b") as f:
        f.truncate(os.path.getsize(path) // 2)
    with pytest.raises(TakeError, match="changed since it was scanned"):
        list(take.framesets())


def test_a_drop_whose_frame_came_late_reads_back_as_a_timeout(tmp_path):
    path = tmp_path / "l.take"
    w = TakeWriter(path, rig={}, cameras=["a", "b"])
    for k in range(3):
        fa = Frame("a", k, k, k)
        w.write_frameset(FrameSet(Strobe(k, k), {"a": fa}, {}, ("b",)), reasons={"b": MISSING_DROPPED})
    w.write_extra_frames([("b", Frame("b", 1, 1, 1), 1, 0, EXTRA_LATE)])  # strobe 1's frame came after all
    w.close({})
    t = Take.open(path)
    assert dict(t.missing_reasons()) == {0: {"b": MISSING_DROPPED}, 1: {"b": MISSING_TIMEOUT}, 2: {"b": MISSING_DROPPED}}
    m = t.info()["cameras"]["b"]["missing_by_reason"]
    assert m["dropped"] == 2 and m["timeout"] == 1 and m["late"] == 1
