"""The pty link: raw bytes, unplug as a host sees it, symlink, replug."""

import os
import struct
import threading
import time

import pytest
import serial

from firmware_proto import protocol as P
from hw_mocks.board import MockTriggerBoard
from mock_host import config_fields, pty_host


def test_slave_is_raw_for_a_host_that_sets_no_termios(board):
    """No echo, no CR/LF mapping, no XON/XOFF, no ^C: what the host writes is what the board reads."""
    path = board.open_pty()
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    try:
        host_time = struct.unpack("<Q", b"\x03\r\n\x11\x13\x7f\x1a\x04")[0]
        os.write(fd, b"\x00" + P.make("PING", 9, host_time=host_time))
        dec = P.Decoder()
        msgs = []
        deadline = time.monotonic() + 3
        while not msgs and time.monotonic() < deadline:
            msgs = dec.feed(os.read(fd, 4096))
    finally:
        os.close(fd)
    assert [m.name for m in msgs] == ["PONG"], "the host must read only the board's reply (no echo)"
    assert msgs[0].host_time == host_time and dec.bad_frames == 0


def test_disconnect_fails_a_blocked_pyserial_read(board):
    host = pty_host(board.open_pty())
    assert host.request("PING", host_time=1).opcode == P.PONG
    host.port.timeout = 1.0
    result = {}

    def reader():
        try:
            result["data"] = host.port.read(100)
        except serial.SerialException as exc:
            result["error"] = exc

    t = threading.Thread(target=reader)
    t.start()
    time.sleep(0.1)  # let the read block
    board.faults.disconnect()
    t.join(5)
    assert "error" in result, f"read returned {result.get('data')!r} instead of failing"
    assert "returned no data" in str(result["error"])
    with pytest.raises(serial.SerialException):
        host.port.write(b"\x00")
    host.port.close()
    assert board.pty_path is None


def test_open_pty_after_disconnect_is_a_replug(board):
    first = board.open_pty()
    with pytest.raises(RuntimeError, match="already serves a pty"):
        board.open_pty()
    board.faults.disconnect()
    host = pty_host(board.open_pty())
    assert host.request("HELLO", major=1, minor=0).opcode == P.INFO
    host.port.close()
    assert board.pty_path != first or os.path.exists(first)


def test_symlink_is_made_replaced_and_removed(tmp_path):
    link = tmp_path / "ttyMOCK"
    os.symlink("/dev/pts/does-not-exist", link)  # stale, from a board that died
    with MockTriggerBoard() as b:
        path = b.open_pty(link=str(link))
        assert os.readlink(link) == path
        host = pty_host(str(link))
        assert host.request("HELLO", major=1, minor=0).opcode == P.INFO
        host.port.close()
    assert not os.path.lexists(link)


def test_symlink_never_clobbers_a_real_file(tmp_path):
    victim = tmp_path / "notes.txt"
    victim.write_text("keep me")
    with MockTriggerBoard() as b:
        with pytest.raises(FileExistsError, match="not a symlink"):
            b.open_pty(link=str(victim))
    assert victim.read_text() == "keep me"


def test_a_host_that_does_not_read_only_backs_events_up_into_the_core(board):
    """Memory stays bounded: what the pty and the link buffer cannot hold is lost in the core."""
    host = pty_host(board.open_pty())
    assert host.request("CONFIGURE", **config_fields(period_ns=20_000, pulse_ns=5_000)).opcode == P.ACK  # 50 kHz
    assert host.request("START", at_us=0).opcode == P.ACK
    time.sleep(1.5)  # do not read: ~75 000 strobes, far more than every buffer on the way
    lk = board._active
    assert len(lk._tx) <= lk.tx_limit + board.core.max_output + 1024
    assert len(board.core.pending) <= board.core.max_events
    host.port.reset_input_buffer()
    stop = host.send("STOP")
    assert host.wait_for(lambda m: m.req == stop, timeout=5) is not None
    status = host.request("GET_STATUS")
    assert status.events_lost > 0
    host.port.close()
