"""Issue 17 rows 1, 1b and 10: no command writes over one of its inputs, nor over an existing
file unless --force, and the output path is checked before any work (one shared check,
host_sdk.io.atomic.check_output)."""

import hashlib

import cv2
import numpy as np
import pytest

from cli_errors import assert_one_line_error
from host_sdk.io.atomic import check_output
from host_sdk.errors import UsageError
from host_sdk.io.take import Take, TakeWriter


def _digest(path) -> str:
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


_one_line_error = assert_one_line_error


@pytest.fixture
def take(tmp_path):
    path = tmp_path / "wand.take"
    w = TakeWriter(path, rig={"board": "sim://"}, cameras=["cam0", "cam1"])
    w.close()
    return path


@pytest.fixture
def images(tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"good0{i}.png"), np.full((60, 80), 100 + i, np.uint8))
    return folder


@pytest.mark.parametrize("cmd", [
    ["calibrate", "ground", "--take", "{take}", "--calibration", "{cal}", "--out", "{take}"],
    ["calibrate", "wand", "--take", "{take}", "--intrinsics", "{cal}", "--wand-length", "500", "--out", "{take}"],
    ["calibrate", "wand", "--take", "{take}", "--intrinsics", "{cal}", "--wand-length", "500",
     "--report", "{take}", "--force"],
    ["calibrate", "ground", "--take", "{take}", "--calibration", "{cal}", "--out", "{cal}", "--force"],
])
def test_calibration_never_lands_on_the_take(tmp_path, capsys, take, cmd):
    cal = tmp_path / "cal.toml"
    cal.write_text("version = 1\n")
    before = _digest(take), _digest(cal)
    argv = [a.format(take=take, cal=cal) for a in cmd]
    _one_line_error(capsys, argv, "is the input file")
    assert (_digest(take), _digest(cal)) == before
    assert Take.open(take).cameras == ["cam0", "cam1"]


def test_ground_writes_beside_the_calibration_by_default(tmp_path, capsys, take):
    cal = tmp_path / "cal.toml"
    cal.write_text("version = 1\n")
    (tmp_path / "cal.ground.toml").write_text("mine\n")
    # the default output exists: refused, not replaced
    _one_line_error(capsys, ["calibrate", "ground", "--take", str(take), "--calibration", str(cal)],
                    "cal.ground.toml already exists; pass --force")
    assert (tmp_path / "cal.ground.toml").read_text() == "mine\n"


@pytest.mark.parametrize("option", ["--out", "--report"])
def test_intrinsics_never_lands_on_an_image(capsys, images, option):
    target = images / "good00.png"
    before = _digest(target)
    for extra in ([], ["--force"]):
        _one_line_error(capsys, ["calibrate", "intrinsics", str(images), "--pattern", "chessboard:9x6:0.025",
                                 option, str(target), *extra], "is the input file")
    assert _digest(target) == before


def test_an_existing_output_is_replaced_only_with_force(tmp_path, capsys, images):
    out = tmp_path / "cam.toml"
    out.write_text("keep me\n")
    _one_line_error(capsys, ["calibrate", "intrinsics", str(images), "--pattern", "chessboard:9x6:0.025",
                             "--out", str(out)], "already exists; pass --force")
    assert out.read_text() == "keep me\n"
    # with --force the output check passes and the run goes on to the images (no board in them)
    _one_line_error(capsys, ["calibrate", "intrinsics", str(images), "--pattern", "chessboard:9x6:0.025",
                             "--out", str(out), "--force"], "was found in none of the 3 images")
    assert out.read_text() == "keep me\n"


def test_a_hard_link_or_symlink_to_an_input_is_the_input(tmp_path, take):
    (tmp_path / "link.take").hardlink_to(take)
    (tmp_path / "sym.take").symlink_to(take)
    for alias in ("link.take", "sym.take"):
        with pytest.raises(UsageError, match="is the input file"):
            check_output(tmp_path / alias, "--out", [take], force=True)


def test_a_file_named_as_a_folder_says_so(tmp_path, take):
    with pytest.raises(UsageError, match="wand.take is a file, not a folder"):
        check_output(take / "x.toml", "--out")


def test_sync_test_checks_plot_before_the_run(tmp_path, capsys):
    # the run is never started (an unseeded 1e9 s run would not end): the path is refused first
    _one_line_error(capsys, ["sync-test", "--rig", "sim", "--seconds", "1e9", "--plot", "/nonexistent/x.png"],
                    "folder /nonexistent does not exist")
    _one_line_error(capsys, ["sync-test", "--rig", "sim", "--seconds", "1e9", "--plot", str(tmp_path / "dir")],
                    "the plot is a PNG image")
    assert not (tmp_path / "dir.png").exists()
