"""The pyusb backend: enumeration, descriptors, strings, transfer errors as libusb reports them."""

import array
import errno
import threading

import pytest
import usb.core
import usb.util

from firmware_proto import protocol as P
from hw_mocks.board import MockTriggerBoard
from mock_host import is_enodev, usb_host


def _find(backend, **kw):
    return usb.core.find(idVendor=P.USB_VID, idProduct=P.USB_PID, backend=backend, **kw)


def test_find_sees_one_vendor_interface_with_two_bulk_endpoints(board):
    backend = board.usb_backend()
    assert board.usb_backend() is backend
    devs = list(_find(backend, find_all=True))
    assert len(devs) == 1
    dev = devs[0]
    assert (dev.bcdUSB, dev.bNumConfigurations, dev.bMaxPacketSize0) == (0x0200, 1, 64)
    intf = usb.util.find_descriptor(dev[0], bInterfaceClass=P.USB_INTERFACE_CLASS,
                                    bInterfaceSubClass=P.USB_INTERFACE_SUBCLASS,
                                    bInterfaceProtocol=P.USB_INTERFACE_PROTOCOL)
    assert intf is not None
    eps = {ep.bEndpointAddress: ep for ep in intf}
    assert set(eps) == {P.USB_EP_OUT, P.USB_EP_IN}
    for ep in eps.values():
        assert usb.util.endpoint_type(ep.bmAttributes) == usb.util.ENDPOINT_TYPE_BULK
        assert ep.wMaxPacketSize == P.USB_MAX_PACKET
    assert usb.util.endpoint_direction(P.USB_EP_IN) == usb.util.ENDPOINT_IN
    str(dev)  # pyusb's full descriptor dump reads every field
    usb.util.dispose_resources(dev)


def test_strings_and_raw_descriptors():
    with MockTriggerBoard(usb_serial="SIM0042") as b:
        dev = _find(b.usb_backend())
        assert dev.langids == (0x0409,)
        assert dev.serial_number == "SIM0042"
        assert usb.util.get_string(dev, dev.iSerialNumber) == "SIM0042"
        assert "mocap-rig" in dev.manufacturer and dev.product
        raw = dev.ctrl_transfer(0x80, 6, 0x0100, 0, 64)  # GET_DESCRIPTOR(device)
        assert len(raw) == 18 and raw[8] | raw[9] << 8 == P.USB_VID and raw[10] | raw[11] << 8 == P.USB_PID
        cfg = dev.ctrl_transfer(0x80, 6, 0x0200, 0, 255)
        assert len(cfg) == 32 and cfg[9 + 5] == P.USB_INTERFACE_CLASS
        with pytest.raises(usb.core.USBError) as err:
            dev.ctrl_transfer(0xC0, 0x42, 0, 0, 8)  # a vendor request the board does not know
        assert err.value.errno == errno.EPIPE
        usb.util.dispose_resources(dev)


def test_read_with_nothing_to_read_times_out_like_libusb(board):
    host = usb_host(board.usb_backend())
    with pytest.raises(usb.core.USBTimeoutError) as err:
        host.dev.read(P.USB_EP_IN, 64, timeout=50)
    assert err.value.errno == errno.ETIMEDOUT and err.value.backend_error_code == -7
    host.send("PING", host_time=3)
    buf = array.array("B", bytes(256))
    n = host.dev.read(P.USB_EP_IN, buf, timeout=2000)  # fills the caller's array, returns the count
    assert [m.name for m in P.Decoder().feed(buf[:n].tobytes())] == ["PONG"]
    host.dev.clear_halt(P.USB_EP_IN)
    usb.util.dispose_resources(host.dev)


def test_a_second_handle_cannot_claim_the_interface(board):
    a = _find(board.usb_backend())
    b = _find(board.usb_backend())
    usb.util.claim_interface(a, 0)
    with pytest.raises(usb.core.USBError) as err:
        usb.util.claim_interface(b, 0)
    assert err.value.errno == errno.EBUSY
    usb.util.dispose_resources(a)
    usb.util.claim_interface(b, 0)
    usb.util.dispose_resources(b)


def test_reset_device_keeps_the_board_talking(board):
    host = usb_host(board.usb_backend())
    host.dev.reset()
    assert host.request("HELLO", major=1, minor=0).opcode == P.INFO
    usb.util.dispose_resources(host.dev)


def test_disconnect_makes_every_call_fail_with_enodev(board):
    backend = board.usb_backend()
    host = usb_host(backend)
    assert host.request("PING", host_time=1).opcode == P.PONG
    result = {}

    def reader():
        try:
            host.dev.read(P.USB_EP_IN, 64, timeout=0)  # 0 = wait forever, as in libusb
        except usb.core.USBError as exc:
            result["error"] = exc

    t = threading.Thread(target=reader)
    t.start()
    board.faults.disconnect()
    t.join(5)
    assert is_enodev(result.get("error")), result
    for call in (lambda: host.dev.write(P.USB_EP_OUT, b"\x00"),
                 lambda: host.dev.read(P.USB_EP_IN, 64, timeout=10),
                 lambda: host.dev.ctrl_transfer(0x80, 6, 0x0303, 0x0409, 255),
                 lambda: host.dev.set_configuration()):
        with pytest.raises(usb.core.USBError) as err:
            call()
        assert err.value.errno == errno.ENODEV and err.value.backend_error_code == -4
    assert _find(backend) is None
    usb.util.dispose_resources(host.dev)  # releasing a gone device does not raise, as with libusb
    # Plugging in again: a fresh backend with the board on it, same core.
    again = usb_host(board.usb_backend())
    assert again.request("HELLO", major=1, minor=0).opcode == P.INFO
    usb.util.dispose_resources(again.dev)


def test_usb_calls_fail_after_close():
    b = MockTriggerBoard()
    backend = b.usb_backend()
    dev = _find(backend)
    b.close()
    with pytest.raises(usb.core.USBError) as err:
        dev.write(P.USB_EP_OUT, b"\x00")
    assert err.value.errno == errno.ENODEV
    assert _find(backend) is None


def test_set_configuration_on_the_configured_composite_board_is_busy(board):
    # libusb_set_configuration: BUSY while interfaces are claimed (cdc_acm holds the CDC port).
    backend = board.usb_backend()
    dev = _find(backend)
    assert dev.get_active_configuration().bConfigurationValue == 1
    with pytest.raises(usb.core.USBError) as err:
        dev.set_configuration()
    assert err.value.errno == errno.EBUSY
    usb.util.dispose_resources(dev)
    # Without a kernel driver it is a lightweight reset: what was queued is lost.
    backend.kernel_driver_bound = False
    host = usb_host(backend)
    host.send("PING", host_time=1)  # pyusb claimed the interface for the write: BUSY again
    with pytest.raises(usb.core.USBError) as err:
        host.dev.set_configuration()
    assert err.value.errno == errno.EBUSY
    usb.util.release_interface(host.dev, 0)
    host.dev.set_configuration()
    assert backend.lightweight_resets == 1
    usb.util.dispose_resources(host.dev)


def test_an_in_transfer_ends_on_a_short_packet_or_waits_out_its_timeout(board):
    backend = board.usb_backend()
    dev = _find(backend)
    link = backend.link
    link.send(bytes(100))  # a full packet and a short one: the transfer ends at once
    assert len(dev.read(P.USB_EP_IN, 512, timeout=2000)) == 100 and link.in_transfers[-1] == "short"
    link.send(bytes(64))  # ends on a packet boundary: nothing tells the host it is over
    assert len(dev.read(P.USB_EP_IN, 512, timeout=50)) == 64 and link.in_transfers[-1] == "timeout"
    link.send(bytes(64))
    assert len(dev.read(P.USB_EP_IN, 64, timeout=2000)) == 64 and link.in_transfers[-1] == "full"
    usb.util.dispose_resources(dev)


def test_a_write_the_board_does_not_take_in_time_is_partial_without_an_error(board):
    backend = board.usb_backend()
    dev = _find(backend)
    backend.link.hold_out = True  # the board stops reading
    n = dev.write(P.USB_EP_OUT, bytes(70_000), timeout=20)  # its 64 KiB queue fills, then nothing
    assert n == 64 * 1024
    with pytest.raises(usb.core.USBTimeoutError):
        dev.write(P.USB_EP_OUT, b"\x00" * 10, timeout=20)  # nothing went: pyusb raises
    backend.link.hold_out = False
    usb.util.dispose_resources(dev)


def test_a_halted_endpoint_fails_until_cleared_and_an_interrupt_once(board):
    backend = board.usb_backend()
    dev = _find(backend)
    backend.halt(P.USB_EP_IN)
    for _ in range(2):
        with pytest.raises(usb.core.USBError) as err:
            dev.read(P.USB_EP_IN, 64, timeout=10)
        assert err.value.errno == errno.EPIPE and err.value.backend_error_code == -9
    dev.clear_halt(P.USB_EP_IN)
    backend.interrupt(P.USB_EP_OUT)
    with pytest.raises(usb.core.USBError) as err:
        dev.write(P.USB_EP_OUT, b"\x00", timeout=100)
    assert err.value.errno == errno.EINTR
    assert dev.write(P.USB_EP_OUT, b"\x00", timeout=100) == 1
    usb.util.dispose_resources(dev)
