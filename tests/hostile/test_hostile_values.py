"""Issue 17 row 6: every key of a rig file, a calibration file and a take's JSON records has its type
checked (a wrong type is said to be one, never "missing" and never a TypeError), and a value
nested thousands deep is one line before any parser recurses into it."""

import json
import struct
import sys

import pytest

from host_sdk.io.calibfile import CalibrationFileError, load_calibration
from host_sdk.io.records import RecordReader, ScanResult
from host_sdk.io.rigfile import RigFile, RigFileError
from host_sdk.io.take import EVENT, MAGIC, RIG, VERSION, Take, TakeError, TakeWriter

CALIBRATION = """\
version = 1
kind = "mocap-rig calibration"
date = 2026-12-15T11:32:14Z
method = "intrinsics/chessboard"

[[camera]]
name = "cam0"
size = [640, 480]
K = [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]
dist = [0.0, 0.0, 0.0, 0.0, 0.0]
R = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
t = [0.0, 0.0, 0.0]
[camera.residuals]
rms_px = 0.2
"""

RIG_FILE = """\
version = 1
name = "studio"

[board]
url = "sim://"
rate_hz = 120.0

[[cameras]]
name = "cam0"
url = "sim://cam0"
resolution = [640, 480]
exposure_us = 500.0
"""

DEEP = 5000  # what the probe used: far past Python's recursion limit of 1000


def test_the_good_files_load(tmp_path):
    (tmp_path / "c.toml").write_text(CALIBRATION)
    (tmp_path / "r.toml").write_text(RIG_FILE)
    assert load_calibration(tmp_path / "c.toml").residuals["cam0"].rms_px == 0.2
    assert RigFile.load(tmp_path / "r.toml").cameras[0].resolution == (640, 480)


@pytest.mark.parametrize("edit, match", [
    (lambda s: s.split("[[camera]]")[0] + "camera = [1, 2]\n", r"camera: expected one or more \[\[camera\]\] tables"),
    (lambda s: s.replace("[camera.residuals]\nrms_px = 0.2\n", "residuals = 5\n"),
     r"camera\[0\] \(cam0\)\.residuals: expected a table, got 5"),
    (lambda s: s.replace('method = "intrinsics/chessboard"', 'method = "intrinsics/chessboard"\nwand = 5'),
     r"wand: expected a table, got 5"),
    (lambda s: s.replace("version = 1", "version = true"), r"version: expected an integer, got True"),
    (lambda s: s.replace("version = 1", "version = 1.0"), r"version: expected an integer, got 1\.0"),
    (lambda s: s.replace("size = [640, 480]", "size = [true, true]"), r"size: must be \[width, height\]"),
    (lambda s: s.replace("dist = [0.0, 0.0, 0.0, 0.0, 0.0]", "dist = [true, 0.0, 0.0, 0.0, 0.0]"),
     r"dist: expected numbers in shape \(5,\)"),
    (lambda s: s.replace('name = "cam0"', "name = 5"), r"camera\[0\]\.name: expected a non-empty string, got 5"),
    (lambda s: s.replace('method = "intrinsics/chessboard"', "method = []"), r"method: expected a string"),
    (lambda s: s.replace("rms_px = 0.2", 'rms_px = "0.2"'), r"residuals\.rms_px: expected a number, got '0\.2'"),
    (lambda s: s + "x = " + "[" * DEEP + "]" * DEEP + "\n", r"values nest 5000 deep"),
    (lambda s: s + "x = " + "{a = " * DEEP + "}" * DEEP + "\n", r"values nest 5000 deep"),
])
def test_calibration_values_of_the_wrong_type_are_one_line(tmp_path, edit, match):
    p = tmp_path / "c.toml"
    p.write_text(edit(CALIBRATION))
    with pytest.raises(CalibrationFileError, match=match) as e:
        load_calibration(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("edit, match", [
    (lambda s: s.replace('[board]\nurl = "sim://"\nrate_hz = 120.0\n', "").replace('name = "studio"', "board = 5"),
     r"board: expected a table, got 5"),
    (lambda s: s.replace("version = 1", "version = true"), r"version: expected an integer, got True"),
    (lambda s: s.replace("version = 1", "version = 1.0"), r"version: expected an integer, got 1\.0"),
    (lambda s: s.replace("[640, 480]", "[true, true]"), r"cameras\[0\]\.resolution: must be \[width, height\]"),
    (lambda s: s.replace("rate_hz = 120.0", "rate_hz = true"), r"board\.rate_hz: expected a number, got True"),
    (lambda s: s.replace("exposure_us = 500.0", "exposure_us = true"), r"exposure_us: expected a number, got True"),
    (lambda s: s.split("[[cameras]]")[0].replace('name = "studio"', "cameras = 5"),
     r"cameras: expected one or more \[\[cameras\]\] tables, got 5"),
    (lambda s: s.replace('name = "studio"', "name = 5"), r"name: expected a string, got 5"),
    (lambda s: s.replace('name = "studio"', "calibration = 5"), r"calibration: expected a string, got 5"),
    (lambda s: s.replace('url = "sim://cam0"', "url = 7"), r"cameras\[0\]\.url: expected a string, got 7"),
    (lambda s: s.replace('name = "studio"', "x = " + "[" * DEEP + "]" * DEEP), r"values nest 5000 deep"),
])
def test_rig_values_of_the_wrong_type_are_one_line(tmp_path, edit, match):
    p = tmp_path / "r.toml"
    p.write_text(edit(RIG_FILE))
    with pytest.raises(RigFileError, match=match) as e:
        RigFile.load(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)


def test_brackets_inside_strings_and_comments_do_not_count_as_nesting(tmp_path):
    p = tmp_path / "r.toml"
    p.write_text(RIG_FILE.replace('name = "studio"', 'name = "' + "[" * 200 + '"  # ' + "{" * 200))
    assert RigFile.load(p).name == "[" * 200


def _take_with(tmp_path, rig_payload: bytes | None = None, event: bytes | None = None):
    """A take whose RIG (or one EVENT) record is the given JSON, with a valid checksum."""
    path = tmp_path / "t.take"
    w = TakeWriter(path, rig={}, cameras=["cam0"])
    w.close({})
    scan = ScanResult()
    recs = list(RecordReader(path, MAGIC, VERSION).scan(scan))
    data = path.read_bytes()
    head = data[:recs[0].offset]
    rest = data[recs[1].offset:]  # the END record
    from zlib import crc32

    def rec(kind, payload):
        h = struct.pack("<IB", len(payload), kind)
        return h + payload + struct.pack("<I", crc32(payload, crc32(h[4:])))

    body = rec(RIG, rig_payload if rig_payload is not None else data[recs[0].offset + 5:recs[1].offset - 4])
    if event is not None:
        body += rec(EVENT, event)
    path.write_bytes(head + body + rest)
    return path


@pytest.mark.parametrize("rig, event, match", [
    (b'{"rig": {}, "cameras": [1, 2]}', None, r"cameras: expected a list of camera names, got \[1, 2\]"),
    (b'{"rig": 5, "cameras": ["a"]}', None, r"rig: expected a table, got 5"),
    (b'{"rig": {"rate_hz": "fast"}, "cameras": ["a"]}', None, r"rig\.rate_hz: expected a number"),
    (b'{"cameras": ["a"]}', None, r"rig: missing"),
    (None, b'{"kind": 5}', r"event\.kind: expected a non-empty string, got 5"),
    (b'{"rig": {"x": ' + b"[" * DEEP + b"]" * DEEP + b'}, "cameras": ["a"]}', None, r"nest 5002 deep"),
    (None, b'{"kind": "x", "y": ' + b"{\"a\":" * DEEP + b"1" + b"}" * DEEP + b"}", r"nest 5001 deep"),
])
def test_take_records_of_the_wrong_type_are_one_line(tmp_path, rig, event, match):
    path = _take_with(tmp_path, rig, event)
    limit = sys.getrecursionlimit()
    with pytest.raises(TakeError, match=match) as e:
        Take.open(path)
    assert sys.getrecursionlimit() == limit
    assert str(path) in str(e.value) and "\n" not in str(e.value)
    assert "malformed" in str(e.value)


def test_a_take_with_good_records_still_opens(tmp_path):
    path = _take_with(tmp_path, json.dumps({"rig": {"rate_hz": 60.0}, "cameras": ["a", "b"]}).encode(),
                      b'{"kind": "note", "deep": [[[1]]]}')
    t = Take.open(path)
    assert t.cameras == ["a", "b"] and t.events == [{"kind": "note", "deep": [[[1]]]}] and t.ended_cleanly
