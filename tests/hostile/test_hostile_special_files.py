"""Issue 17 row 14: a FIFO, a device or a socket given as any input file is refused with one line,
at once: every reader asks host_sdk.io.inputs before it opens the path."""

import os
import socket
import threading
from pathlib import Path

import pytest

from host_sdk.animation.skeleton import load_skeleton_toml
from host_sdk.animation.splice import read_keys
from host_sdk.cli.main import main
from host_sdk.errors import MocapRigError
from host_sdk.geometry.intrinsics import calibrate_intrinsics, load_image, parse_pattern
from host_sdk.io.bvh import read_bvh
from host_sdk.io.c3d import read_c3d
from host_sdk.io.calibfile import load_calibration
from host_sdk.io.markerfile import read_markers
from host_sdk.io.rigfile import RigFile
from host_sdk.io.take import Take
from host_sdk.recon.markerset import load_markerset
from host_sdk.recon.offline import load_markers_npz

READERS = {
    "take": (Take.open, "t.take"),
    "rig": (RigFile.load, "rig.toml"),
    "calibration": (load_calibration, "cal.toml"),
    "image": (load_image, "view.png"),
    "BVH": (read_bvh, "walk.bvh"),
    "C3D": (read_c3d, "trial.c3d"),
    "TRC": (read_markers, "m.trc"),
    "CSV": (read_markers, "m.csv"),
    "markers .npz": (load_markers_npz, "m.npz"),
    "marker set": (load_markerset, "set.toml"),
    "keys": (read_keys, "keys.csv"),
    "skeleton file": (load_skeleton_toml, "skel.toml"),
}


def _call_with_timeout(fn, *args, timeout=20.0):
    """fn(*args) on a thread: ('raised', exc) / ('returned', value), or ('blocked', None) after timeout."""
    out = []

    def run():
        try:
            out.append(("returned", fn(*args)))
        except BaseException as exc:  # noqa: BLE001 - whatever it raised is the verdict
            out.append(("raised", exc))

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(timeout)
    return out[0] if out else ("blocked", None)


def _unblock(path: Path) -> None:
    """Open a FIFO's writing end without blocking, so a reader stuck in open() goes on (and sees EOF)."""
    try:
        os.close(os.open(path, os.O_WRONLY | os.O_NONBLOCK))
    except OSError:
        pass


@pytest.mark.parametrize("kind", sorted(READERS))
def test_a_fifo_as_any_input_is_one_line_at_once(tmp_path, kind):
    fn, name = READERS[kind]
    path = tmp_path / name
    os.mkfifo(path)
    try:
        verdict, exc = _call_with_timeout(fn, path)
    finally:
        _unblock(path)
    assert verdict == "raised", f"{kind} reader {verdict} on a FIFO"
    assert isinstance(exc, MocapRigError), repr(exc)
    assert "is a named pipe (FIFO)" in str(exc) and str(path) in str(exc) and "\n" not in str(exc)


def test_a_socket_and_a_device_are_refused_too(tmp_path):
    sock_path = tmp_path / "s.take"
    s = socket.socket(socket.AF_UNIX)
    s.bind(str(sock_path))
    try:
        with pytest.raises(MocapRigError, match="is a socket, not a take file"):
            Take.open(sock_path)
    finally:
        s.close()
    with pytest.raises(MocapRigError, match="/dev/zero is a character device, not a calibration file"):
        load_calibration("/dev/zero")  # would read without end
    with pytest.raises(MocapRigError, match="/dev/null is a character device, not a BVH file"):
        read_bvh("/dev/null")


def test_a_fifo_among_images_is_skipped_and_the_run_goes_on(tmp_path, shared_data):
    images = sorted((shared_data / "chessboard").glob("left0*.jpg"))[:5]
    fifo = tmp_path / "stuck.png"
    os.mkfifo(fifo)
    try:
        verdict, res = _call_with_timeout(calibrate_intrinsics, [*images, fifo], parse_pattern("chessboard:9x6:0.025"))
    finally:
        _unblock(fifo)
    assert verdict == "returned", verdict
    assert res.images_used == [str(p) for p in images]
    assert "named pipe" in res.rejected[str(fifo)]


def test_the_cli_says_one_line_for_a_fifo_take(tmp_path, capsys):
    fifo = tmp_path / "t.take"
    os.mkfifo(fifo)
    try:
        verdict, code = _call_with_timeout(main, ["take", "info", str(fifo)])
    finally:
        _unblock(fifo)
    assert verdict == "returned" and code != 0
    err = capsys.readouterr().err.strip()
    assert "named pipe (FIFO), not a take file" in err and len(err.splitlines()) == 1
