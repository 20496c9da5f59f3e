"""Issue 17 row 4: the board's serial port is opened exclusively; a second opener is told who
holds it, and the first client's run is untouched."""

import os

import pytest

from host_sdk.board import TriggerBoard
from host_sdk.board.errors import BoardDisconnected
from hw_mocks.board import MockTriggerBoard


def test_a_second_client_is_refused_and_the_first_run_is_whole():
    with MockTriggerBoard() as mock:
        path = mock.open_pty()
        with TriggerBoard.open(path) as first:
            first.configure(rate_hz=1000, count=1000)
            first.start()
            for _ in range(3):
                with pytest.raises(BoardDisconnected, match=f"serial port {path} is in use by pid {os.getpid()}"):
                    TriggerBoard.open(path)
            got = list(first.strobes(timeout=10.0))
            assert [s.seq for s in got] == list(range(1000))
            assert first.stats.bad_frames == 0
        with TriggerBoard.open(path) as again:  # released on close
            assert again.status().state == "IDLE"
