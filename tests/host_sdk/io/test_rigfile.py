"""Rig files: round trip through TOML, and loading errors that name the file, the key and the fix."""

import pytest

from host_sdk.io.rigfile import CameraEntry, RigFile, RigFileError

GOOD = """\
version = 1
name = "studio-a"
calibration = "calib/cal.toml"

[board]
url = "serial:///dev/ttyACM0"
rate_hz = 240

[[cameras]]
name = "cam0"
url = "oak://18443010A1B2C3D400"
resolution = [1280, 800]
exposure_us = 500

[[cameras]]
name = "cam1"
url = "uvc://0"
"""


def test_round_trip(tmp_path):
    rig = RigFile("usb://1209:4d52/ABC", [CameraEntry("a", "oak://X1", (1280, 800), 400.0),
                                           CameraEntry("b", "sim://cam1")], 120.0, "lab", "cal.toml")
    p = tmp_path / "rig.toml"
    rig.save(p)
    back = RigFile.load(p)
    assert back == rig
    assert back.calibration_path == tmp_path / "cal.toml"
    assert "version = 1" in p.read_text()


def test_hand_written_file(tmp_path):
    p = tmp_path / "rig.toml"
    p.write_text(GOOD)
    rig = RigFile.load(p)
    assert rig.board_url == "serial:///dev/ttyACM0" and rig.rate_hz == 240.0 and rig.name == "studio-a"
    assert [c.name for c in rig.cameras] == ["cam0", "cam1"]
    assert rig.cameras[0].resolution == (1280, 800) and rig.cameras[0].exposure_us == 500.0
    assert rig.cameras[1].resolution is None and rig.cameras[1].exposure_us is None
    assert rig.calibration_path == tmp_path / "calib" / "cal.toml"


@pytest.mark.parametrize("edit, match", [
    (lambda s: s.replace("version = 1\n", ""), r"version: missing; add `version = 1`"),
    (lambda s: s.replace("version = 1", "version = 2"), r"version: is 2; this mocap-rig reads version 1"),
    (lambda s: s.replace('url = "serial:///dev/ttyACM0"\n', ""), r"board\.url: missing"),
    (lambda s: s.replace("serial:///dev/ttyACM0", "tcp://10.0.0.2"), r"board\.url: 'tcp://10\.0\.0\.2' is not a URL"),
    (lambda s: s.replace("uvc://0", "webcam0"), r"cameras\[1\]\.url: 'webcam0' is not a URL.*oak://"),
    (lambda s: s.replace("oak://18443010A1B2C3D400", "oak://"), r"cameras\[0\]\.url: 'oak://' names no device"),
    (lambda s: s.replace('name = "cam1"', 'name = "cam0"'), r"cameras: camera name 'cam0' appears more than once"),
    (lambda s: s.replace("[1280, 800]", "[1280]"), r"cameras\[0\]\.resolution: must be \[width, height\]"),
    (lambda s: s.replace("exposure_us = 500", "exposure_us = -5"), r"cameras\[0\]\.exposure_us"),
    (lambda s: s.replace("rate_hz = 240", "rate_hz = 0"), r"board\.rate_hz: must be a positive number"),
    (lambda s: s.split("[[cameras]]")[0], r"cameras: missing; add one \[\[cameras\]\]"),
    (lambda s: s.replace("[board]", "[board"), r"is not valid TOML"),
])
def test_bad_files_say_file_key_and_fix(tmp_path, edit, match):
    p = tmp_path / "bad.toml"
    p.write_text(edit(GOOD))
    with pytest.raises(RigFileError, match=match) as e:
        RigFile.load(p)
    assert str(p) in str(e.value)
    assert "\n" not in str(e.value).strip() or "TOML" in str(e.value)


def test_missing_file(tmp_path):
    with pytest.raises(RigFileError, match=r"does not exist.*--rig sim"):
        RigFile.load(tmp_path / "none.toml")
