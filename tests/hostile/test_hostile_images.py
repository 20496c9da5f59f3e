"""Issue 17 row 7: one bad image among good ones is skipped, named and counted, and the run goes
on; copies of one image are one view. Ground truth: the same calibration from the good images
alone (OpenCV's left*.jpg chessboard photos, 9x6 inner corners)."""

import json
import shutil
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from host_sdk.cli.main import main
from host_sdk.geometry.intrinsics import calibrate_intrinsics, parse_pattern

PATTERN = "chessboard:9x6:0.025"


def _png_claiming(path: Path, w: int, h: int) -> None:
    """A PNG whose IHDR claims w x h pixels, with almost no image data behind it."""
    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d))
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64))
                     + chunk(b"IEND", b""))


@pytest.fixture
def good(shared_data):
    return sorted((shared_data / "chessboard").glob("left0*.jpg"))[:6]


@pytest.fixture
def truth(good):
    return calibrate_intrinsics(good, parse_pattern(PATTERN))


@pytest.fixture
def folder(tmp_path, good):
    d = tmp_path / "imgs"
    d.mkdir()
    for p in good:
        shutil.copy(p, d / p.name)
    return d


@pytest.mark.parametrize("bad", ["1x1", "60000x60000"])
def test_a_bad_image_is_skipped_and_counted(folder, good, bad, truth, capsys, caplog):
    name = "bad.png"
    if bad == "1x1":
        cv2.imwrite(str(folder / name), np.zeros((1, 1), np.uint8))
    else:
        _png_claiming(folder / name, 60000, 60000)
    assert main(["calibrate", "intrinsics", str(folder), "--pattern", PATTERN, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["images_used"] == [str(folder / p.name) for p in good]
    assert [r["image"] for r in out["images_rejected"]] == [str(folder / name)]
    assert out["images_rejected"][0]["why"].startswith("not an image OpenCV can read")
    assert any(name in r.getMessage() and "skipped" in r.getMessage() for r in caplog.records)
    assert out["rms_px"] == pytest.approx(truth.rms_px, rel=1e-9)  # the same fit as the good images alone


def test_twelve_copies_of_one_image_are_one_view(folder, good, capsys):
    for k in range(11):
        shutil.copy(good[0], folder / f"copy{k:02d}.jpg")
    assert main(["calibrate", "intrinsics", str(folder), "--pattern", PATTERN]) == 0
    out = capsys.readouterr().out
    assert f"{len(good)} images used, 11 rejected (11 duplicates)" in out
    assert out.count("the same image as") == 11


def test_duplicates_are_found_by_content_not_name(good):
    img = cv2.imread(str(good[0]), cv2.IMREAD_GRAYSCALE)
    flipped = img[:, ::-1].copy()
    res = calibrate_intrinsics([*good, img, img.copy(), flipped], parse_pattern(PATTERN),
                               names=[p.name for p in good] + ["a", "b", "mirror"])
    assert res.rejected["a"] == f"the same image as {good[0].name}"
    assert res.rejected["b"] == f"the same image as {good[0].name}"
    assert "mirror" in res.images_used  # another view of the same board is a view
