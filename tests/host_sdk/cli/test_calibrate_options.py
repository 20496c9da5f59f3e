"""`mocap-rig calibrate` refuses nonsense options and unwritable outputs up front, in one line, before any work."""

import cv2
import numpy as np
import pytest

from cli_errors import assert_one_line_error


def _one_line_error(capsys, argv, match):
    assert_one_line_error(capsys, argv, match)


@pytest.fixture
def blank_images(tmp_path):
    # no board in them: reaching the solver would fail with "found in none", so a path or option
    # error proves that the check came first
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"b{i}.png"), np.full((60, 80), 100 + i, np.uint8))
    return str(tmp_path)


@pytest.mark.parametrize("extra, match", [
    (["--max-rms", "-1"], "--max-rms must be a finite number above 0, got -1"),
    (["--max-rms", "nan"], "--max-rms must be a finite number above 0, got nan"),
    (["--min-coverage", "5"], "--min-coverage must be a finite number from 0 to 1, got 5"),
    (["--out", "{tmp}/missing/cam.toml"], "missing does not exist; create it first"),
    (["--out", "{tmp}"], "is a folder; give a file name"),
    (["--report", "{tmp}/missing/r.png"], "missing does not exist"),
    (["--report", "{tmp}/report.txt"], "the quality report is a PNG image; give a name ending in .png"),
])
def test_intrinsics_checks_come_first(blank_images, capsys, extra, match):
    extra = [x.format(tmp=blank_images) for x in extra]
    _one_line_error(capsys, ["calibrate", "intrinsics", blank_images, "--pattern", "chessboard:9x6:1", *extra], match)


@pytest.mark.parametrize("extra, match", [
    (["--views", "0"], "--views must be at least 3"),
    (["--seconds", "-5"], "--seconds must be a finite number above 0, got -5"),
    (["--seconds", "inf"], "--seconds must be a finite number above 0, got inf"),
    (["--min-shift", "-1"], "--min-shift must be a finite number at least 0"),
])
def test_live_options_are_checked_before_opening_the_camera(capsys, extra, match):
    # the URL would fail to open (no such scheme): the option error must win
    _one_line_error(capsys, ["calibrate", "intrinsics", "--live", "nowhere://0", "--pattern", "chessboard:9x6:1",
                             *extra], match)


@pytest.mark.parametrize("extra, match", [
    (["--wand-length", "nan"], "--wand-length must be a finite number above 0, got nan"),
    (["--wand-length", "-500"], "--wand-length must be a finite number above 0, got -500"),
    (["--wand-length", "500", "--wand-middle", "-3"], "--wand-middle must be a finite number above 0, got -3"),
    (["--wand-length", "500", "--max-rms", "0"], "--max-rms must be a finite number above 0, got 0"),
    (["--wand-length", "500", "--min-coverage", "-0.1"], "--min-coverage must be a finite number from 0 to 1"),
    (["--wand-length", "500", "--out", "{tmp}/missing/c.toml"], "missing does not exist; create it first"),
    (["--wand-length", "500", "--report", "{tmp}/q.txt"], "the quality report is a PNG image"),
])
def test_wand_checks_come_first(tmp_path, capsys, extra, match):
    # neither the take nor the intrinsics exist: an option or output error must come before reading them
    extra = [x.format(tmp=tmp_path) for x in extra]
    _one_line_error(capsys, ["calibrate", "wand", "--take", str(tmp_path / "none.take"),
                             "--intrinsics", str(tmp_path / "none.toml"), *extra], match)


@pytest.mark.parametrize("extra, match", [
    (["--marker-height", "nan"], "--marker-height must be a finite number at least 0, got nan"),
    (["--marker-height", "-12"], "--marker-height must be a finite number at least 0, got -12"),
    (["--long-arm", "inf"], "--long-arm must be a finite number above 0, got inf"),
    (["--short-arm", "0"], "--short-arm must be a finite number above 0, got 0"),
    (["--out", "{tmp}/missing/w.toml"], "missing does not exist; create it first"),
])
def test_ground_checks_come_first(tmp_path, capsys, extra, match):
    extra = [x.format(tmp=tmp_path) for x in extra]
    _one_line_error(capsys, ["calibrate", "ground", "--take", str(tmp_path / "none.take"),
                             "--calibration", str(tmp_path / "none.toml"), *extra], match)
