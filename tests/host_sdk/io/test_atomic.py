"""Atomic replacement: a crash or a failed write never leaves a half-written calibration file."""

import os
import signal
import subprocess
import sys
import time

import pytest

from host_sdk.io import atomic
from host_sdk.io.atomic import atomic_write_bytes, check_writable

A, B = b"a" * (4 << 20), b"b" * (4 << 20)

_WRITER = """
import sys
from host_sdk.io.atomic import atomic_write_bytes
path = sys.argv[1]
A, B = b"a" * (4 << 20), b"b" * (4 << 20)
print("ready", flush=True)
while True:
    atomic_write_bytes(path, B)
    atomic_write_bytes(path, A)
"""


def test_kill_during_writes_leaves_old_or_new_file(tmp_path):
    target = tmp_path / "cal.toml"
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    for delay in (0.05, 0.13, 0.31):
        target.write_bytes(A)
        p = subprocess.Popen([sys.executable, "-c", _WRITER, str(target)], stdout=subprocess.PIPE, cwd=root)
        assert p.stdout.readline().strip() == b"ready"
        time.sleep(delay)
        p.send_signal(signal.SIGKILL)
        p.wait()
        p.stdout.close()
        data = target.read_bytes()
        assert data in (A, B), f"torn file after kill at {delay} s: {len(data)} bytes"


def test_failed_replace_keeps_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "cal.toml"
    target.write_bytes(b"old")

    def broken(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(atomic.os, "replace", broken)
    with pytest.raises(OSError, match="No space"):
        atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cal.toml"]


def test_file_and_folder_are_fsynced_and_mode_kept(tmp_path, monkeypatch):
    target = tmp_path / "cal.toml"
    target.write_bytes(b"old")
    os.chmod(target, 0o640)
    synced = []
    real = os.fsync

    def spy(fd):
        synced.append(os.path.isdir(f"/proc/self/fd/{fd}"))
        real(fd)

    monkeypatch.setattr(atomic.os, "fsync", spy)
    atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"new"
    assert synced == [False, True]  # the file's data first, then the folder's entry for the rename
    assert os.stat(target).st_mode & 0o777 == 0o640


def test_check_writable_says_what_is_wrong(tmp_path):
    assert check_writable(tmp_path / "x.toml") == tmp_path / "x.toml"
    with pytest.raises(ValueError, match=r"folder .*missing does not exist; create it first"):
        check_writable(tmp_path / "missing" / "x.toml", "--out")
    with pytest.raises(ValueError, match=r"^--out .* is a folder; give a file name$"):
        check_writable(tmp_path, "--out")
