"""The firmware type-checked against MicroPython's own rp2 stubs, for the Pico and the Pico W.

Every module, class, method and keyword that main.py, pio.py, leds.py and transport.py call
must exist in micropython-rp2-rpi-pico-stubs / micropython-rp2-rpi-pico-w-stubs at the
MicroPython release the firmware targets, with that signature. The two packages declare the
same modules, so each is installed (once, by pip) into a folder of its own inside the
environment and given to mypy as its typeshed and search path (firmware/mypy-rp2.ini).
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from mypy import api as mypy_api

import firmware_proto

STUBS_VERSION = "1.29.0.post1"  # MicroPython v1.29.0
BOARDS = ("rpi-pico", "rpi-pico-w")
FIRMWARE = Path(firmware_proto.__file__).resolve().parent / "firmware"
SOURCES = ("main.py", "pio.py", "leds.py", "transport.py")
STORE = Path(sys.prefix) / "firmware-stubs"


def stubs(board):
    """The stub package's folder, installed by pip on first use."""
    package = "micropython-rp2-%s-stubs==%s" % (board, STUBS_VERSION)
    where = STORE / package.replace("==", "-")
    if not (where / "rp2" / "__init__.pyi").exists():
        shutil.rmtree(where, ignore_errors=True)
        done = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                               "--target", str(where), package, "micropython-stdlib-stubs~=1.29.0"],
                              capture_output=True, text=True)
        assert done.returncode == 0, "pip could not install %s:\n%s" % (package, done.stderr[-2000:])
    return where


def board_files(folder):
    """The firmware's files as the board's filesystem has them (/main.py, /pio.py, ...)."""
    for name in SOURCES:
        shutil.copy(FIRMWARE / name, folder / name)
    return folder


def check(board, folder, monkeypatch):
    """mypy over the board files in folder against board's stubs: (report, exit status)."""
    where = stubs(board)
    root = Path(firmware_proto.__file__).resolve().parent.parent  # for /firmware_proto/*.py
    monkeypatch.setenv("MYPYPATH", os.pathsep.join([str(where), str(folder), str(root)]))
    out, err, status = mypy_api.run([
        "--config-file", str(FIRMWARE / "mypy-rp2.ini"), "--custom-typeshed-dir", str(where),
        "--cache-dir", str(STORE / ("mypy-cache-" + board)), *[str(folder / name) for name in SOURCES]])
    return out + err, status


@pytest.mark.parametrize("board", BOARDS)
def test_the_firmware_type_checks_against_the_rp2_stubs(board, tmp_path, monkeypatch):
    out, status = check(board, board_files(tmp_path), monkeypatch)
    assert status == 0, out
    assert "Success: no issues found in %d source files" % len(SOURCES) in out


def test_the_check_finds_a_call_the_board_does_not_have(tmp_path, monkeypatch):
    # The same files with one wrong keyword and one wrong method: the check must say so.
    pio = board_files(tmp_path) / "pio.py"
    text = pio.read_text()
    assert "sm.active(1)" in text and "trigger=True," in text
    pio.write_text(text.replace("sm.active(1)", "sm.activate(1)").replace("trigger=True,", "trigger=True, rising=1,"))
    out, status = check("rpi-pico", tmp_path, monkeypatch)
    assert status == 1
    assert '"StateMachine" has no attribute "activate"' in out
    assert 'Unexpected keyword argument "rising"' in out, out
