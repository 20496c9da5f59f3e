"""A pyusb backend whose one device is the mock trigger board's USB vendor interface.

``usb.core.find(idVendor=USB_VID, idProduct=USB_PID, backend=board.usb_backend())`` finds it;
bulk OUT (0x01) carries host->board bytes, bulk IN (0x81) board->host bytes, the same stream
as the CDC port. Errors are ``usb.core.USBError`` with the errno and libusb code the libusb1
backend would give: ETIMEDOUT (``USBTimeoutError``) for a read with nothing to read, ENODEV
once the board is unplugged. As in libusb, descriptors stay readable after an unplug (they
are cached at enumeration) and closing a handle never fails.

Where libusb and the USB bus refuse or surprise, so does this backend (libusb/core.c,
libusb/io.c, libusb/sync.c; pyusb's usb/backend/libusb1.py):

- The OS configured the device when it enumerated, and on the composite board (the CDC
  port beside the vendor interface) cdc_acm holds the CDC interfaces, so set_configuration
  fails with EBUSY (``libusb_set_configuration``: "BUSY if interfaces are currently
  claimed", also by our own handle); on a device left unconfigured it configures it.
- Bulk transfers move 64-byte packets. An IN transfer ends on a short packet or when its
  buffer is full; data that ends on a packet boundary leaves the transfer waiting for more
  until its timeout. A transfer that times out after moving data returns its count without
  raising, as pyusb does ("do not assume LIBUSB_ERROR_TIMEOUT means no I/O"): a bulk write
  the board does not take in time is partial.
- ``halt(ep)`` stalls an endpoint: every transfer on it fails with EPIPE until clear_halt;
  ``interrupt(ep)`` fails the next transfer with EINTR.
- Closing the handle or releasing the interface while a transfer is in flight is recorded in
  ``misuse`` (libusb logs "Device handle closed while transfer was still being processed")
  and that transfer ends with ENODEV.
"""

from __future__ import annotations

import errno
import itertools
import logging
import struct
import threading
import time
from typing import Callable, Iterator

import usb.backend
import usb.core

from firmware_proto import core as fw_core
from firmware_proto import protocol as P

log = logging.getLogger(__name__)

# libusb error codes and the messages the libusb1 backend attaches to them.
_ERRORS = {
    errno.ENODEV: (-4, "No such device (it may have been disconnected)"),
    errno.ENOENT: (-5, "Entity not found"),
    errno.EBUSY: (-6, "Resource busy"),
    errno.ETIMEDOUT: (-7, "Operation timed out"),
    errno.EPIPE: (-9, "Pipe error"),
    errno.EINVAL: (-2, "Invalid parameter"),
    errno.EINTR: (-10, "System call interrupted (perhaps due to signal)"),
}

MANUFACTURER = "mocap-rig"
PRODUCT = "mocap-rig trigger board (simulated)"
LANGID_EN_US = 0x0409
SPEED_FULL = 2  # LIBUSB_SPEED_FULL
OUT_LIMIT = 64 * 1024  # host->board bytes queued before bulk_write waits, as a NAKing device
_addresses = itertools.count(2)  # distinct bus addresses, as a hub hands them out


def usb_error(code: int) -> usb.core.USBError:
    """The USBError the libusb1 backend raises for errno code."""
    backend_code, text = _ERRORS[code]
    cls = usb.core.USBTimeoutError if code == errno.ETIMEDOUT else usb.core.USBError
    return cls(text, backend_code, code)


class _Desc:
    """A descriptor: plain attributes, as pyusb reads them with getattr."""

    def __init__(self, **fields: object) -> None:
        self.__dict__.update(fields)
        self.extra_descriptors = []


def _descriptors(serial: str) -> tuple[_Desc, _Desc, _Desc, tuple[_Desc, _Desc], dict[int, str]]:
    bcd = (fw_core.FW_VERSION[0] << 8) | (fw_core.FW_VERSION[1] << 4) | fw_core.FW_VERSION[2]
    strings = {1: MANUFACTURER, 2: PRODUCT, 3: serial}
    dev = _Desc(bLength=18, bDescriptorType=1, bcdUSB=0x0200, bDeviceClass=0, bDeviceSubClass=0,
                bDeviceProtocol=0, bMaxPacketSize0=64, idVendor=P.USB_VID, idProduct=P.USB_PID,
                bcdDevice=bcd, iManufacturer=1, iProduct=2, iSerialNumber=3, bNumConfigurations=1,
                bus=1, address=next(_addresses), port_number=1, port_numbers=(1,), speed=SPEED_FULL)
    cfg = _Desc(bLength=9, bDescriptorType=2, wTotalLength=9 + 9 + 7 + 7, bNumInterfaces=1,
                bConfigurationValue=1, iConfiguration=0, bmAttributes=0x80, bMaxPower=50)
    intf = _Desc(bLength=9, bDescriptorType=4, bInterfaceNumber=0, bAlternateSetting=0, bNumEndpoints=2,
                 bInterfaceClass=P.USB_INTERFACE_CLASS, bInterfaceSubClass=P.USB_INTERFACE_SUBCLASS,
                 bInterfaceProtocol=P.USB_INTERFACE_PROTOCOL, iInterface=0)
    eps = tuple(_Desc(bLength=7, bDescriptorType=5, bEndpointAddress=addr, bmAttributes=0x02,
                      wMaxPacketSize=P.USB_MAX_PACKET, bInterval=0, bRefresh=0, bSynchAddress=0)
                for addr in (P.USB_EP_OUT, P.USB_EP_IN))
    return dev, cfg, intf, eps, strings


def _raw(d: _Desc, fmt: str, names: str) -> bytes:
    return struct.pack(fmt, *(getattr(d, n) for n in names.split()))


class UsbLink:
    """The board side of the USB connection: two bounded byte queues and a plug state.

    The board's serving thread calls read_host/send/tx_room; pyusb calls reach it through
    MockUsbBackend from any host thread.
    """

    kind = "usb"

    def __init__(self, wake: Callable[[], None], tx_limit: int) -> None:
        self._wake = wake
        self.tx_limit = tx_limit
        self.cond = threading.Condition()
        self.alive = True
        self.hold_out = False  # the board reads nothing: OUT packets are NAKed once the queue is full
        self._out = bytearray()  # host -> board
        self._tx = bytearray()  # board -> host
        self._ends = []  # offsets into _tx where one of the board's writes ended
        self.in_transfers = []  # how each IN transfer ended: "short", "full" or "timeout"

    # ------------------------------------------------------------ board side

    def fileno(self) -> None:
        return None

    def wants_write(self) -> bool:
        return False

    def read_host(self) -> bytes:
        with self.cond:
            if self.hold_out:
                return b""
            data, self._out = bytes(self._out), bytearray()
            if data:
                self.cond.notify_all()  # room for a waiting bulk_write
            return data

    def tx_room(self) -> bool:
        return len(self._tx) < self.tx_limit

    def send(self, data: bytes) -> None:
        if data:
            with self.cond:
                if self.alive:
                    self._tx.extend(data)
                    self._ends.append(len(self._tx))
                    self.cond.notify_all()

    def flush(self) -> None:
        pass  # the host pulls with bulk_read

    def disconnect(self) -> None:
        with self.cond:
            self.alive = False
            self._out.clear()
            self._tx.clear()
            self._ends.clear()
            self.cond.notify_all()

    close = disconnect

    # ------------------------------------------------------------ host side

    def _deadline(self, timeout_ms: int) -> float | None:
        return None if timeout_ms == 0 else time.monotonic() + timeout_ms / 1000.0  # 0 = forever (libusb)

    def _wait(self, deadline: float | None) -> None:
        left = None if deadline is None else deadline - time.monotonic()
        if left is not None and left <= 0:
            raise usb_error(errno.ETIMEDOUT)
        self.cond.wait(left)
        if not self.alive:
            raise usb_error(errno.ENODEV)

    def host_write(self, data: bytes, timeout_ms: int) -> int:
        """Packets go as the board takes them; a timeout returns what went (ETIMEDOUT if none)."""
        deadline = self._deadline(timeout_ms)
        sent = 0
        with self.cond:
            if not self.alive:
                raise usb_error(errno.ENODEV)
            while sent < len(data):
                room = OUT_LIMIT - len(self._out)
                n = min(len(data) - sent, room)
                if n > 0:
                    self._out.extend(data[sent:sent + n])
                    sent += n
                    continue
                try:
                    self._wait(deadline)
                except usb.core.USBTimeoutError:
                    if sent:
                        break
                    raise
        self._wake()
        return sent

    def host_read(self, size: int, timeout_ms: int) -> bytes:
        """One IN transfer of up to size bytes: it ends on a short packet, when full, or at
        the timeout (with what it has, or ETIMEDOUT if nothing)."""
        deadline = self._deadline(timeout_ms)
        got = bytearray()
        with self.cond:
            if not self.alive:
                raise usb_error(errno.ENODEV)
            how = None
            while how is None:
                while self._tx and len(got) < size:
                    end = self._ends[0] if self._ends else len(self._tx)
                    n = min(P.USB_MAX_PACKET, end, size - len(got))
                    got += self._tx[:n]
                    del self._tx[:n]
                    self._ends = [e - n for e in self._ends if e - n > 0]
                    if n < P.USB_MAX_PACKET:
                        how = "short"  # a short packet ends the transfer
                        break
                if how is None and len(got) >= size:
                    how = "full"
                if how is None:
                    try:
                        self._wait(deadline)
                    except usb.core.USBTimeoutError:
                        if not got:
                            raise
                        how = "timeout"
            self.in_transfers.append(how)
            was_full = len(self._tx) + len(got) >= self.tx_limit
        if was_full:
            self._wake()  # the board holds output back until there is room
        return bytes(got)

    def flush_queues(self) -> None:
        with self.cond:
            self._out.clear()
            self._tx.clear()
            self._ends.clear()


class _Handle:
    def __init__(self) -> None:
        self.closed = False


class MockUsbBackend(usb.backend.IBackend):
    """usb.backend.IBackend with one device: the mock board's vendor interface."""

    def __init__(self, link: UsbLink, serial: str, *, configured: bool = True, composite: bool = True) -> None:
        self.link = link
        self.serial = serial
        self._dev_token = object()
        self._dev, self._cfg, self._intf, self._eps, self._strings = _descriptors(serial)
        self._configuration = 1 if configured else 0  # the OS configures a device when it enumerates
        self.kernel_driver_bound = composite  # cdc_acm on the CDC interfaces beside ours
        self.lightweight_resets = 0  # SET_CONFIGURATION to the current configuration
        self._claimed_by: _Handle | None = None
        self._lock = threading.Lock()
        self._halted: set[int] = set()
        self._interrupt: set[int] = set()
        self._in_flight: dict[int, int] = {}  # id(handle) -> transfers under way
        self.misuse: list[str] = []

    def __repr__(self) -> str:
        return f"<MockUsbBackend {P.USB_VID:04x}:{P.USB_PID:04x} serial={self.serial!r} alive={self.link.alive}>"

    def _check(self, handle: _Handle | None = None) -> None:
        if not self.link.alive:
            raise usb_error(errno.ENODEV)
        if handle is not None and handle.closed:
            raise usb_error(errno.EINVAL)

    # ------------------------------------------------------------ enumeration, descriptors

    def enumerate_devices(self) -> Iterator[object]:
        if self.link.alive:
            yield self._dev_token

    def get_parent(self, dev: object) -> None:
        return None

    def get_device_descriptor(self, dev: object) -> _Desc:
        return self._dev

    def get_configuration_descriptor(self, dev: object, config: int) -> _Desc:
        if config != 0:
            raise IndexError(f"configuration index {config} out of range (the board has one)")
        return self._cfg

    def get_interface_descriptor(self, dev: object, intf: int, alt: int, config: int) -> _Desc:
        if (intf, alt, config) != (0, 0, 0):
            raise IndexError(f"no interface {intf} alt {alt} in configuration {config}")
        return self._intf

    def get_endpoint_descriptor(self, dev: object, ep: int, intf: int, alt: int, config: int) -> _Desc:
        if (intf, alt, config) != (0, 0, 0) or not 0 <= ep < len(self._eps):
            raise IndexError(f"no endpoint {ep} in interface {intf} alt {alt}")
        return self._eps[ep]

    # ------------------------------------------------------------ handles, configuration

    def open_device(self, dev: object) -> _Handle:
        self._check()
        return _Handle()

    def _misuse(self, dev_handle: _Handle, what: str) -> None:
        if self._in_flight.get(id(dev_handle)):
            self.misuse.append(f"{what} while a transfer was in flight")
            with self.link.cond:
                dev_handle.closed = True  # the transfer ends with NO_DEVICE
                self.link.cond.notify_all()

    def close_device(self, dev_handle: _Handle) -> None:
        self._misuse(dev_handle, "handle closed")
        with self._lock:
            if self._claimed_by is dev_handle:
                self._claimed_by = None
        dev_handle.closed = True  # libusb_close returns nothing, even after an unplug

    def set_configuration(self, dev_handle: _Handle, config_value: int) -> None:
        self._check(dev_handle)
        if config_value not in (0, self._cfg.bConfigurationValue):
            raise usb_error(errno.ENOENT)
        if self._claimed_by is not None or (self.kernel_driver_bound and self._configuration):
            raise usb_error(errno.EBUSY)  # interfaces are claimed (by us, or by cdc_acm)
        if config_value == self._configuration:
            self.lightweight_resets += 1  # halts cleared, toggles reset: queued bytes lost
            self.link.flush_queues()
        self._configuration = config_value

    def get_configuration(self, dev_handle: _Handle) -> int:
        self._check(dev_handle)
        return self._configuration

    def set_interface_altsetting(self, dev_handle: _Handle, intf: int, altsetting: int) -> None:
        self._check(dev_handle)
        if (intf, altsetting) != (0, 0):
            raise usb_error(errno.ENOENT)

    def claim_interface(self, dev_handle: _Handle, intf: int) -> None:
        self._check(dev_handle)
        if intf != 0:
            raise usb_error(errno.ENOENT)
        with self._lock:
            if self._claimed_by is not None and self._claimed_by is not dev_handle:
                raise usb_error(errno.EBUSY)  # another handle (program) has the interface
            self._claimed_by = dev_handle

    def release_interface(self, dev_handle: _Handle, intf: int) -> None:
        self._misuse(dev_handle, "interface released")
        self._check(dev_handle)
        with self._lock:
            if intf != 0 or self._claimed_by is not dev_handle:
                raise usb_error(errno.ENOENT)
            self._claimed_by = None

    def is_kernel_driver_active(self, dev_handle: _Handle, intf: int) -> bool:
        self._check(dev_handle)
        return False

    def detach_kernel_driver(self, dev_handle: _Handle, intf: int) -> None:
        self._check(dev_handle)
        raise usb_error(errno.ENOENT)  # no kernel driver is bound to a vendor interface

    def attach_kernel_driver(self, dev_handle: _Handle, intf: int) -> None:
        self._check(dev_handle)
        raise usb_error(errno.ENOENT)

    def clear_halt(self, dev_handle: _Handle, ep: int) -> None:
        self._check(dev_handle)
        if ep not in (P.USB_EP_OUT, P.USB_EP_IN):
            raise usb_error(errno.ENOENT)
        self._halted.discard(ep)

    def halt(self, ep: int) -> None:
        """The board stalls ep: transfers on it fail with EPIPE until the host clears the halt."""
        self._halted.add(ep)

    def interrupt(self, ep: int) -> None:
        """The next transfer on ep fails with EINTR (a signal during the wait)."""
        self._interrupt.add(ep)

    def _transfer(self, dev_handle: _Handle, ep: int, run: Callable[[], int]) -> int:
        self._check(dev_handle)
        if ep in self._halted:
            raise usb_error(errno.EPIPE)
        if ep in self._interrupt:
            self._interrupt.discard(ep)
            raise usb_error(errno.EINTR)
        key = id(dev_handle)
        self._in_flight[key] = self._in_flight.get(key, 0) + 1
        try:
            n = run()
        finally:
            self._in_flight[key] -= 1
        if dev_handle.closed:
            raise usb_error(errno.ENODEV)
        return n

    def reset_device(self, dev_handle: _Handle) -> None:
        """A bus reset: queued bytes in both directions are lost; the board keeps running."""
        self._check(dev_handle)
        self.link.flush_queues()
        self._configuration = 1

    # ------------------------------------------------------------ transfers

    def bulk_write(self, dev_handle: _Handle, ep: int, intf: int, data, timeout: int) -> int:
        if ep != P.USB_EP_OUT:
            raise usb_error(errno.EPIPE)
        raw = data.tobytes() if hasattr(data, "tobytes") else bytes(data)
        return self._transfer(dev_handle, ep, lambda: self.link.host_write(raw, timeout))

    def bulk_read(self, dev_handle: _Handle, ep: int, intf: int, buff, timeout: int) -> int:
        if ep != P.USB_EP_IN:
            raise usb_error(errno.EPIPE)
        view = memoryview(buff).cast("B")

        def run() -> int:
            data = self.link.host_read(len(view), timeout)
            view[:len(data)] = data
            return len(data)

        return self._transfer(dev_handle, ep, run)

    def ctrl_transfer(self, dev_handle: _Handle, bmRequestType: int, bRequest: int, wValue: int,
                      wIndex: int, data, timeout: int) -> int:
        self._check(dev_handle)
        if bmRequestType & 0x80:  # device to host
            reply = self._standard_in(bmRequestType, bRequest, wValue, wIndex)
            view = memoryview(data).cast("B")
            n = min(len(view), len(reply))
            view[:n] = reply[:n]
            return n
        if bmRequestType == 0x00 and bRequest == 0x09:  # SET_CONFIGURATION
            self.set_configuration(dev_handle, wValue)
            return 0
        raise usb_error(errno.EPIPE)  # the board stalls requests it does not know

    def _standard_in(self, bmRequestType: int, bRequest: int, wValue: int, wIndex: int) -> bytes:
        if bmRequestType != 0x80:
            raise usb_error(errno.EPIPE)
        if bRequest == 0x00:  # GET_STATUS: bus powered, no remote wakeup
            return b"\x00\x00"
        if bRequest == 0x08:  # GET_CONFIGURATION
            return bytes([self._configuration])
        if bRequest != 0x06:  # only GET_DESCRIPTOR beyond these
            raise usb_error(errno.EPIPE)
        kind, index = wValue >> 8, wValue & 0xFF
        if kind == 1 and index == 0:
            return _raw(self._dev, "<BBHBBBBHHHBBBB", "bLength bDescriptorType bcdUSB bDeviceClass "
                        "bDeviceSubClass bDeviceProtocol bMaxPacketSize0 idVendor idProduct bcdDevice "
                        "iManufacturer iProduct iSerialNumber bNumConfigurations")
        if kind == 2 and index == 0:
            raw = _raw(self._cfg, "<BBHBBBBB", "bLength bDescriptorType wTotalLength bNumInterfaces "
                       "bConfigurationValue iConfiguration bmAttributes bMaxPower")
            raw += _raw(self._intf, "<BBBBBBBBB", "bLength bDescriptorType bInterfaceNumber bAlternateSetting "
                        "bNumEndpoints bInterfaceClass bInterfaceSubClass bInterfaceProtocol iInterface")
            for ep in self._eps:
                raw += _raw(ep, "<BBBBHB", "bLength bDescriptorType bEndpointAddress bmAttributes "
                            "wMaxPacketSize bInterval")
            return raw
        if kind == 3 and index == 0:  # the LANGID table
            return struct.pack("<BBH", 4, 3, LANGID_EN_US)
        if kind == 3 and index in self._strings and wIndex == LANGID_EN_US:
            text = self._strings[index].encode("utf-16-le")
            return bytes([2 + len(text), 3]) + text
        raise usb_error(errno.EPIPE)
