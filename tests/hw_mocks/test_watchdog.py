"""The board's watchdog (PROTOCOL.md section 7) on the mock board, which runs the firmware's core:
a client killed with SIGKILL leaves the board strobing only until the timeout; a live client's
keep-alive holds a run going for longer than that, even when it sends nothing itself."""

import signal
import subprocess
import sys
import time

import pytest

from firmware_proto import core as C
from firmware_proto import protocol as P
from host_sdk.board import TriggerBoard
from host_sdk.board.client import KEEPALIVE_S
from host_sdk.cli.main import main
from hw_mocks.board import MockTriggerBoard


def _wait_for(cond, what: str, seconds: float = 60.0) -> None:
    end = time.monotonic() + seconds
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


@pytest.fixture
def mock():
    with MockTriggerBoard() as b:
        edges = []
        b.add_strobe_listener(lambda k, edge_ns: edges.append(edge_ns // 1000))
        b.edges_us = edges
        yield b


def test_a_killed_client_leaves_the_board_strobing_only_until_the_watchdog(mock):
    path = mock.open_pty()
    proc = subprocess.Popen([sys.executable, "-m", "host_sdk.cli.main", "board", "strobe", "--board", path,
                             "--rate", "1000", "--count", "100000"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        _wait_for(lambda: mock.core.state != P.STATE_IDLE and mock.core.seq > 50, "the run to start")
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    _wait_for(lambda: mock.core.state == P.STATE_IDLE, "the watchdog to stop the run", 30)
    assert mock.core.watchdog_stops == 1
    # It strobed on until the timeout after the client's last message, and stopped there
    # (within the mock's 1 ms tick and the scheduling of a loaded host).
    last_edge_after_rx = mock.edges_us[-1] - mock.core.last_rx_us
    assert C.WATCHDOG_US - 1000 <= last_edge_after_rx <= C.WATCHDOG_US + 250_000, last_edge_after_rx
    assert mock.core.seq < 100000
    # A new client finds it idle: nothing to stop first.
    with TriggerBoard.open(path) as board:
        assert board.status().state == "IDLE"


def test_a_live_client_keeps_a_long_run_going_past_the_timeout(mock, capsys):
    """`board strobe` reads strobes and sends nothing for 2.5 timeouts: its keep-alive PINGs
    are all the traffic the board hears, and none of the run is cut."""
    path = mock.open_pty()
    count = round(2.5 * C.WATCHDOG_US / 5000)  # at 200 Hz
    rx_before = mock.core.rx_frames
    assert main(["board", "strobe", "--board", path, "--rate", "200", "--count", str(count), "--json"]) == 0
    assert f'"received": {count}' in capsys.readouterr().out
    assert mock.core.watchdog_stops == 0
    span_us = mock.edges_us[-1] - mock.edges_us[0]
    assert span_us >= 2.4 * C.WATCHDOG_US
    # HELLO, CONFIGURE, START, STOP and the keep-alive PINGs in between (every KEEPALIVE_S).
    pings = mock.core.rx_frames - rx_before - 4
    assert span_us / 1e6 / KEEPALIVE_S - 2 <= pings <= span_us / 1e6 / KEEPALIVE_S + 2


def test_a_client_that_stops_sends_no_more_keep_alives(mock):
    path = mock.open_pty()
    with TriggerBoard.open(path) as board:
        board.configure(rate_hz=100, count=5)
        board.start()
        assert len(list(board.strobes(timeout=10))) == 5
        board.stop()
        rx = mock.core.rx_frames
        time.sleep(3 * KEEPALIVE_S)
        assert mock.core.rx_frames == rx
