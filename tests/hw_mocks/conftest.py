"""Fixtures for the mock board tests: a board, a bare host on each link, no leftover threads."""

import threading
import time

import pytest
import usb.util

from hw_mocks.board import MockTriggerBoard
from mock_host import pty_host, usb_host


@pytest.fixture
def board():
    with MockTriggerBoard(jitter_us=20, seed=7) as b:
        yield b


@pytest.fixture(params=["pty", "usb"])
def host(request, board):
    """A Host on the board fixture, over the pty and over USB."""
    if request.param == "pty":
        h = pty_host(board.open_pty())
        yield h
        h.port.close()
    else:
        h = usb_host(board.usb_backend())
        yield h
        usb.util.dispose_resources(h.dev)


@pytest.fixture(autouse=True)
def no_leftover_threads():
    yield
    deadline = time.monotonic() + 2
    while time.monotonic() < deadline:
        left = [t.name for t in threading.enumerate() if t.name.startswith("mock-board-")]
        if not left:
            return
        time.sleep(0.01)
    pytest.fail(f"serving threads still running after the test: {left}")
