"""Issue 17 row 2: a client never leaves the board strobing. SIGINT, SIGTERM or an exception
stop the run it started; a board left running (its client was killed) is reported with the fix,
`board stop` stops it, and `board strobe --stop-first` runs on it."""

import os
import signal
import subprocess
import sys
import time

import pytest

from firmware_proto import protocol as P
from host_sdk.board import TriggerBoard
from host_sdk.cli.main import main
from hw_mocks.board import MockTriggerBoard


@pytest.fixture
def board():
    # The board's watchdog stops a run 2 s after its client went silent (tests/hw_mocks/
    # test_watchdog.py); the next command here may take longer than that to start on a loaded
    # host, and these tests are about what a client does before then.
    with MockTriggerBoard(watchdog_us=600_000_000) as b:
        yield b, b.open_pty()


def _wait_for(cond, what: str, seconds: float = 60.0) -> None:
    end = time.monotonic() + seconds
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_the_run_the_client_started(board, sig):
    mock, path = board
    proc = subprocess.Popen([sys.executable, "-m", "host_sdk.cli.main", "board", "strobe", "--board", path,
                             "--rate", "1000", "--count", "100000"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        _wait_for(lambda: mock.core.state != P.STATE_IDLE and mock.core.seq > 50, "the run to start")
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "Traceback" not in err, err
    assert proc.returncode != 0
    assert mock.core.state == P.STATE_IDLE, "the board was left strobing"
    assert mock.core.seq < 100000


def test_an_exception_stops_the_run(board):
    mock, path = board
    with pytest.raises(RuntimeError):
        with TriggerBoard.open(path) as b:
            b.configure(rate_hz=1000)
            b.start()
            raise RuntimeError("the integrator's code failed")
    assert mock.core.state == P.STATE_IDLE


def _leave_running(path: str) -> None:
    """What a client killed with SIGKILL leaves: a run going and no STOP sent."""
    b = TriggerBoard.open(path)
    b.configure(rate_hz=500)
    b.start()
    b._started = False  # as if the process died here: close() must not stop it
    b.close()


def test_a_board_left_running_is_reported_and_stopped(board, capsys):
    mock, path = board
    _leave_running(path)
    assert mock.core.state != P.STATE_IDLE
    assert main(["board", "strobe", "--board", path, "--rate", "100", "--count", "5"]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "is still strobing from an earlier run" in err and "mocap-rig board stop" in err, err
    assert main(["board", "stop", "--board", path]) == 0
    assert "now IDLE" in capsys.readouterr().out
    assert mock.core.state == P.STATE_IDLE
    _leave_running(path)
    assert main(["board", "strobe", "--board", path, "--rate", "100", "--count", "5", "--stop-first", "--json"]) == 0
    assert '"received": 5' in capsys.readouterr().out
    assert mock.core.state == P.STATE_IDLE
