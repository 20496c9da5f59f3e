"""`calibrate ground` on a real terminal (a pseudo-terminal) draws its progress: reading the take,
then the L-frame frames; through a pipe it prints no bar."""

from __future__ import annotations

import fcntl
import os
import pty
import struct
import subprocess
import sys
import termios

import pytest

from host_sdk.cli.main import main


def run_on_a_terminal(args: list[str], columns: int) -> tuple[int, str]:
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, columns, 0, 0))
    proc = subprocess.Popen([sys.executable, "-m", "host_sdk.cli.main", *args], stdin=slave, stdout=slave,
                            stderr=slave, close_fds=True)
    os.close(slave)
    out = b""
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not chunk:
            break
        out += chunk
    os.close(master)
    return proc.wait(timeout=120), out.decode(errors="replace")


@pytest.mark.parametrize("columns", [100, 0])  # 0: a terminal that reports no size
def test_calibrate_ground_shows_progress_on_a_terminal_only(tmp_path, columns):
    take, cal = tmp_path / "wand.take", tmp_path / "world.toml"
    assert main(["record", "--rig", "sim:scene=wand,cameras=3,rate=10", "--seconds", "2", "--detect",
                 "--out", str(take)]) == 0
    assert main(["sim", "intrinsics", "--take", str(take), "--poses", "--out", str(cal)]) == 0
    code, screen = run_on_a_terminal(["calibrate", "ground", "--take", str(take), "--calibration", str(cal),
                                      "--out", str(tmp_path / "g.toml")], columns)
    assert code == 0, screen
    assert "ground: reading the take" in screen and "20/20" in screen
    assert "ground: L-frame frames" in screen and "calibration written to" in screen
    piped = subprocess.run([sys.executable, "-m", "host_sdk.cli.main", "calibrate", "ground", "--take", str(take),
                            "--calibration", str(cal), "--out", str(tmp_path / "p.toml")],
                           capture_output=True, text=True, timeout=120)
    assert piped.returncode == 0 and "reading the take" not in piped.stderr + piped.stdout
