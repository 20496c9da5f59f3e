"""`mocap-rig calibrate intrinsics` as a user runs it: real photos, JSON, the files it writes, one-line errors."""

import json
import shutil
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

from host_sdk.cameras.base import CameraInfo
from host_sdk.plugins import CAMERAS
from host_sdk.cli.main import build_parser, main
from host_sdk.io.calibfile import load_calibration
from sync.types import Frame

CLI = [shutil.which("mocap-rig") or sys.executable, *([] if shutil.which("mocap-rig") else ["-m", "host_sdk.cli.main"])]
PUBLISHED = {"rms_px": 0.196334638034, "fx": 532.80992189, "fy": 532.93346422, "cx": 342.4952186, "cy": 233.8879292}


def test_chessboard_photos_json_out_and_report(shared_data, tmp_path):
    out, png = tmp_path / "cam.toml", tmp_path / "report.png"
    r = subprocess.run([*CLI, "calibrate", "intrinsics", str(shared_data / "chessboard" / "left*.jpg"),
                        "--pattern", "chessboard:9x6:1.0", "--name", "left", "--json", "--out", str(out),
                        "--report", str(png)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    j = json.loads(r.stdout)
    assert abs(j["rms_px"] - PUBLISHED["rms_px"]) < 0.01
    for key in ("fx", "fy", "cx", "cy"):
        assert abs(j[key] - PUBLISHED[key]) < 1.0, key
    assert len(j["dist"]) == 5 and len(j["images_used"]) == 13 and j["images_rejected"] == []
    assert set(j["per_image_rms_px"]) == set(j["images_used"]) and j["warnings"] == []
    cal = load_calibration(out)
    cam = cal.cameras["left"]
    assert cam.K[0, 0] == j["fx"] and cam.dist.tolist() == j["dist"]  # the file holds exactly what was printed
    assert cal.residuals["left"].rms_px == j["rms_px"] and cal.residuals["left"].samples == 702
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_a_rejected_image_is_listed_with_why(shared_data, tmp_path, capsys):
    src = shared_data / "chessboard"
    for p in sorted(src.glob("left0[1-5].jpg")):
        shutil.copy(p, tmp_path / p.name)
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((480, 640), 200, np.uint8))
    (tmp_path / "notes.txt").write_text("not an image")  # ignored: not an image suffix
    assert main(["calibrate", "intrinsics", str(tmp_path), "--pattern", "chessboard:9x6:1", "--json"]) == 0
    j = json.loads(capsys.readouterr().out)
    assert len(j["images_used"]) == 5
    assert j["images_rejected"] == [{"image": str(tmp_path / "blank.png"), "why": "pattern chessboard:9x6:1 not found"}]
    assert any("views (want >= 8)" in w for w in j["warnings"])  # 5 images is below the gate


class PhotoCamera:
    """A camera that delivers the chessboard photos as frames, each twice (the board held still)."""

    def __init__(self, url, photos):
        self.info = CameraInfo("photos", url, 640, 480, False)
        self.frames = [Frame("photos", 2 * i + k, 0, 0, cv2.imread(str(p), cv2.IMREAD_GRAYSCALE))
                       for i, p in enumerate(photos) for k in range(2)]
        self.started = self.closed = False

    def start(self):
        self.started = True

    def stop(self):
        pass

    def read(self, timeout):
        if not self.frames:
            time.sleep(min(timeout, 0.01))  # as a camera does: nothing until the timeout
            return None
        return self.frames.pop(0)

    def close(self):
        self.closed = True


def test_live_frames_match_the_files(shared_data, capsys, monkeypatch):
    photos = sorted((shared_data / "chessboard").glob("left*.jpg"))
    cams = []
    monkeypatch.setitem(CAMERAS.registered, "photos", lambda url, **kw: cams.append(PhotoCamera(url, photos)) or cams[-1])
    # left11 and left14 differ by 15 px on average: under the default 20 px, left14 would not be kept
    assert main(["calibrate", "intrinsics", "--live", "photos://x", "--views", "13", "--seconds", "30",
                 "--min-shift", "10", "--pattern", "chessboard:9x6:1", "--json"]) == 0
    live = json.loads(capsys.readouterr().out)
    assert cams[0].started and cams[0].closed
    assert live["images_used"] == [f"frame{2 * i}" for i in range(13)]  # the repeats are not kept
    assert main(["calibrate", "intrinsics", *map(str, photos), "--pattern", "chessboard:9x6:1", "--json"]) == 0
    files = json.loads(capsys.readouterr().out)
    assert live["rms_px"] == pytest.approx(files["rms_px"], rel=1e-9)
    assert live["fx"] == pytest.approx(files["fx"], rel=1e-9)


def _one_line_error(capsys, argv, match):
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("mocap-rig: error:") and "\n" not in err and "Traceback" not in err, err
    assert match in err, err


def test_no_images_found(tmp_path, capsys):
    _one_line_error(capsys, ["calibrate", "intrinsics", str(tmp_path), "--pattern", "chessboard:9x6:1"],
                    "no images found")
    _one_line_error(capsys, ["calibrate", "intrinsics", str(tmp_path / "*.png"), "--pattern", "chessboard:9x6:1"],
                    "no images found")
    _one_line_error(capsys, ["calibrate", "intrinsics", str(tmp_path / "x.png"), "--pattern", "chessboard:9x6:1"],
                    "does not exist")


def test_pattern_in_no_image(tmp_path, capsys):
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"b{i}.png"), np.random.default_rng(i).integers(0, 255, (240, 320), np.uint8))
    _one_line_error(capsys, ["calibrate", "intrinsics", str(tmp_path), "--pattern", "chessboard:9x6:0.02"],
                    "found in none of the 3 images")


@pytest.mark.parametrize("spec", ["chessboard:9x6", "chess:9x6:1", "chessboard:9*6:1", "charuco:7x5:0.04:0.03:9X9_1"])
def test_bad_pattern_syntax(tmp_path, capsys, spec):
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((10, 10), np.uint8))
    _one_line_error(capsys, ["calibrate", "intrinsics", str(tmp_path), "--pattern", spec], "pattern")


def test_calibrate_group_has_every_subcommand():
    for cmd, extra in (("intrinsics", ["x.png", "--pattern", "chessboard:9x6:1"]),
                       ("wand", ["--take", "t", "--intrinsics", "i.toml", "--wand-length", "500"]),
                       ("ground", ["--take", "t", "--calibration", "c.toml"])):
        assert build_parser().parse_args(["calibrate", cmd, *extra]).calibrate_command == cmd
    with pytest.raises(SystemExit):
        build_parser().parse_args(["calibrate", "nonsense"])
