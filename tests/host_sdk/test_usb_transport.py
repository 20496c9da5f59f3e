"""USBTransport against the mock board's pyusb backend, which behaves as libusb does where the
device or the bus refuses: a configured composite device, partial writes, packet boundaries,
stalls, interrupted calls, a handle closed under a transfer (hw_mocks/usb_backend.py)."""

import threading

import pytest

from firmware_proto import protocol as P
from host_sdk.board import TriggerBoard
from host_sdk.board.errors import BoardDisconnected
from host_sdk.board.transports import USBTransport
from hw_mocks.board import MockTriggerBoard


@pytest.fixture
def board():
    with MockTriggerBoard(seed=3) as b:
        yield b


def transport(board):
    return USBTransport(P.USB_VID, P.USB_PID, backend=board.usb_backend())


def drain(t):
    while t.read(0.05):
        pass


def request(t, frame):
    t.write(frame)
    got = P.Decoder()
    for _ in range(40):
        msgs = got.feed(t.read(0.05))
        if msgs:
            return msgs[0]
    raise AssertionError("no answer")


def test_a_configured_composite_board_opens_without_set_configuration(board):
    backend = board.usb_backend()
    with TriggerBoard.open("usb://%04x:%04x" % (P.USB_VID, P.USB_PID), backend=backend) as b:
        assert b.ping().rtt_us >= 0
    assert backend.lightweight_resets == 0


def test_an_unconfigured_board_is_configured(board):
    backend = board.usb_backend()
    backend.kernel_driver_bound = False
    backend._configuration = 0  # as before any driver set a configuration
    t = USBTransport(P.USB_VID, P.USB_PID, backend=backend)
    assert request(t, P.make("PING", 1, host_time=5)).name == "PONG"
    t.close()


def test_a_frame_ending_on_a_packet_boundary_is_read_without_waiting_out_the_timeout(board):
    t = transport(board)
    drain(t)
    link = board.usb_backend().link
    link.send(bytes(range(64)))
    link.send(bytes(range(128)))
    assert t.read(1.0) + t.read(1.0) + t.read(1.0) == bytes(range(64)) + bytes(range(128))
    assert "timeout" not in link.in_transfers
    t.close()


def test_a_write_the_board_takes_late_is_sent_whole(board):
    # The board reads nothing for longer than one transfer's timeout: pyusb returns the part
    # that went, without raising; the rest must follow, in order.
    t = transport(board)
    link = board.usb_backend().link
    link.hold_out = True
    threading.Timer(2.2, lambda: setattr(link, "hold_out", False)).start()
    data = bytes(k % 251 for k in range(70_000))
    got = bytearray()
    orig = link.read_host

    def read_host():
        chunk = orig()
        got.extend(chunk)
        return chunk

    link.read_host = read_host
    t.write(data)
    for _ in range(100):
        if len(got) >= len(data):
            break
        threading.Event().wait(0.02)
    assert bytes(got[:len(data)]) == data
    t.close()


def test_a_stall_is_cleared_and_an_interrupted_call_retried(board):
    t = transport(board)
    backend = board.usb_backend()
    backend.halt(P.USB_EP_IN)
    backend.halt(P.USB_EP_OUT)
    assert request(t, P.make("PING", 1, host_time=5)).name == "PONG"
    backend.interrupt(P.USB_EP_OUT)
    backend.interrupt(P.USB_EP_IN)
    assert request(t, P.make("PING", 2, host_time=6)).name == "PONG"
    t.close()


def test_only_no_device_is_unplugged(board):
    t = transport(board)
    board.faults.disconnect()
    with pytest.raises(BoardDisconnected, match="unplugged"):
        t.read(0.05)
    t.close()


def test_close_waits_for_the_read_under_way_before_releasing_the_interface(board):
    t = transport(board)
    backend = board.usb_backend()
    started, ended = threading.Event(), []

    def reader():
        started.set()
        try:
            while True:
                t.read(0.2)
        except BoardDisconnected as exc:
            ended.append(exc)

    th = threading.Thread(target=reader)
    th.start()
    started.wait()
    threading.Event().wait(0.05)  # the reader is inside a transfer
    t.close()
    th.join(2)
    assert ended and backend.misuse == []
