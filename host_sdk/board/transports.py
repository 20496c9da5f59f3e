"""Byte-stream links to a trigger board, chosen by URL as pyserial's serial_for_url does.

    serial:///dev/ttyACM0   or a bare device path    USB CDC (or any serial port)
    usb://1209:4d52[/SERIAL]                         USB vendor interface through pyusb
    sim://[?ppm=P&...]                               a mock board, from the simulated rig's plugin

Schemes are plugins (host_sdk.plugins, entry point group ``mocap_rig.boards``); these two are built in.

A transport moves bytes only; framing and meaning live in firmware_proto.protocol.
"""

from __future__ import annotations

import errno
import logging
import os
import threading
import time
from typing import Any, Callable, Protocol
from urllib.parse import urlsplit

from firmware_proto import protocol as P
from host_sdk.plugins import BOARDS

from .discovery import serial_of
from .errors import BadURL, BoardDisconnected, BoardError

log = logging.getLogger(__name__)


class Transport(Protocol):
    """The one small interface every board link implements."""

    description: str

    def read(self, timeout: float) -> bytes:
        """Whatever bytes arrive within timeout seconds (b"" if none); raises BoardDisconnected."""

    def write(self, data: bytes) -> None:
        """Send all of data; raises BoardDisconnected."""

    def close(self) -> None:
        """Release the link; idempotent."""


class SerialTransport:
    """A serial port through pyserial: USB CDC on a real board, a pty on the mock."""

    def __init__(self, port: str, baudrate: int = 115200):
        import serial  # pyserial

        self._serial_mod = serial
        self.description = f"serial://{port}"
        try:
            # exclusive: a second client on the port would steal the first one's replies and strobes
            self._ser = serial.serial_for_url(port, baudrate=baudrate, timeout=0.05, write_timeout=2.0, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            if "exclusively lock" in str(exc):
                from .holders import port_in_use_message
                raise BoardDisconnected(port_in_use_message(port)) from None
            raise BoardDisconnected(f"cannot open serial port {port}: {exc}; check the cable and the path") from exc

    def read(self, timeout: float) -> bytes:
        ser = self._ser
        try:
            if ser.timeout != timeout:
                ser.timeout = timeout
            data = ser.read(max(1, ser.in_waiting))
        except (self._serial_mod.SerialException, OSError, TypeError, AttributeError) as exc:
            # TypeError/AttributeError: pyserial's read on a port closed under it.
            raise BoardDisconnected(f"{self.description}: read failed ({exc}); the board was unplugged or the port closed") from exc
        return bytes(data)

    def write(self, data: bytes) -> None:
        try:
            self._ser.write(data)
        except (self._serial_mod.SerialException, OSError, TypeError, AttributeError) as exc:
            raise BoardDisconnected(f"{self.description}: write failed ({exc}); the board was unplugged or the port closed") from exc

    def close(self) -> None:
        try:
            self._ser.close()
        except Exception:  # closing a port that vanished must not mask the reason it vanished
            log.debug("closing %s", self.description, exc_info=True)


class USBTransport:
    """The board's vendor bulk interface through pyusb (libusb by default, or any backend).

    What libusb does that this code is shaped by (libusb/core.c, libusb/sync.c, libusb/io.c,
    pyusb's usb/backend/libusb1.py):

    - set_configuration on a configured device is a lightweight reset, and fails with BUSY
      while any interface is claimed, as cdc_acm claims the CDC port of a composite board:
      the configuration is set only on a device that has none.
    - a bulk transfer that times out after moving data returns its count without raising,
      so a write loops until every byte went.
    - an IN transfer ends on a short packet or a full buffer: a read of one packet
      (wMaxPacketSize) returns as soon as a packet arrives, where a larger buffer would
      wait out the timeout whenever the board's data ends on a packet boundary.
    - only NO_DEVICE means unplugged; a halted endpoint (PIPE) is cleared and the transfer
      tried again, as is one interrupted by a signal (INTERRUPTED).
    - closing the handle while another thread's transfer is in flight is undefined: close()
      waits for the read under way (reads are short) before releasing the interface.
    """

    TRANSFER_TIMEOUT_MS = 500  # one bulk OUT transfer; a partial one is carried on by the next
    WRITE_STALL_S = 5.0  # the board took nothing for this long: it is stuck or gone
    RETRIES = 3  # stalls or interruptions in a row before giving up on a transfer

    def __init__(self, vid: int, pid: int, serial_number: str | None = None, backend=None):
        import usb.core
        import usb.util

        self._usb = usb
        self.description = f"usb://{vid:04x}:{pid:04x}" + (f"/{serial_number}" if serial_number else "")
        match = (lambda dev: serial_of(dev) == serial_number) if serial_number else None
        try:
            dev = usb.core.find(idVendor=vid, idProduct=pid, backend=backend, custom_match=match)
        except usb.core.NoBackendError as exc:
            raise BoardError("no USB backend: install libusb-1.0 (apt install libusb-1.0-0), or use the serial:// URL of the board") from exc
        if dev is None:
            raise BoardDisconnected(f"no USB device {self.description}; is the board plugged in? `mocap-rig devices` lists what is there")
        try:
            try:
                cfg = dev.get_active_configuration()
            except usb.core.USBError as exc:
                if getattr(exc, "errno", None) == errno.ENODEV:
                    raise
                # "Configuration not set": a device no driver has configured yet.
                dev.set_configuration()
                cfg = dev.get_active_configuration()
            intf = usb.util.find_descriptor(cfg, bInterfaceClass=P.USB_INTERFACE_CLASS, bInterfaceSubClass=P.USB_INTERFACE_SUBCLASS)
            if intf is None:
                raise BoardError(f"{self.description} has no mocap-rig vendor interface; is it running mocap-rig firmware?")
            usb.util.claim_interface(dev, intf)
        except usb.core.USBError as exc:
            raise BoardDisconnected(f"cannot claim {self.description}: {exc}; another program may hold it, or a udev rule is missing") from exc
        self._dev = dev
        self._intf = intf
        ep_in = usb.util.find_descriptor(intf, bEndpointAddress=P.USB_EP_IN)
        self._packet = ep_in.wMaxPacketSize if ep_in is not None else P.USB_MAX_PACKET
        self._closed = False
        self._reading = threading.Lock()  # held by the read under way; close() waits for it

    def _transfer(self, what: str, ep: int, call: Callable[[], Any]) -> Any:
        """call() with stalls cleared and interruptions retried; raises USBTimeoutError,
        BoardDisconnected (unplugged) or BoardError."""
        for attempt in range(self.RETRIES + 1):
            try:
                return call()
            except self._usb.core.USBTimeoutError:
                raise
            except self._usb.core.USBError as exc:
                code = getattr(exc, "errno", None)
                if code == errno.ENODEV:
                    raise BoardDisconnected(f"{self.description}: {what} failed ({exc}); the board was unplugged or reset") from exc
                if attempt < self.RETRIES and code == errno.EPIPE:
                    log.warning("%s: endpoint 0x%02x stalled; clearing the halt", self.description, ep)
                    self._dev.clear_halt(ep)
                    continue
                if attempt < self.RETRIES and code == errno.EINTR:
                    continue
                raise BoardError(f"{self.description}: {what} failed ({exc}); unplug and replug the board, "
                                 f"and report it if it happens again") from exc
        raise AssertionError("unreachable")

    def read(self, timeout: float) -> bytes:
        with self._reading:
            if self._closed:
                raise BoardDisconnected(f"{self.description} was closed")
            try:
                data = self._transfer("read", P.USB_EP_IN, lambda: self._dev.read(
                    P.USB_EP_IN, self._packet, timeout=max(1, int(timeout * 1000))))
            except self._usb.core.USBTimeoutError:
                return b""
            return bytes(data)

    def write(self, data: bytes) -> None:
        if self._closed:
            raise BoardDisconnected(f"{self.description} was closed")
        view = memoryview(data)
        progress = time.monotonic()
        while view:
            try:
                n = self._transfer("write", P.USB_EP_OUT, lambda: self._dev.write(
                    P.USB_EP_OUT, view, timeout=self.TRANSFER_TIMEOUT_MS))
            except self._usb.core.USBTimeoutError:
                n = 0
            if n:
                view = view[n:]
                progress = time.monotonic()
            elif time.monotonic() - progress >= self.WRITE_STALL_S:
                raise BoardDisconnected(f"{self.description}: the board took no data for {self.WRITE_STALL_S:.3g} s "
                                        f"({len(view)} of {len(data)} bytes unsent); power-cycle it")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        with self._reading:  # the read under way ends within its timeout
            try:
                self._usb.util.release_interface(self._dev, self._intf)
                self._usb.util.dispose_resources(self._dev)
            except Exception:  # the device may be gone already; nothing left to release
                log.debug("closing %s", self.description, exc_info=True)


def _parse_vid_pid(text: str) -> tuple[int, int, str | None]:
    head, _, serial_number = text.partition("/")
    try:
        vid_s, pid_s = head.split(":")
        return int(vid_s, 16), int(pid_s, 16), serial_number or None
    except ValueError as exc:
        raise BadURL(f"usb:// needs VID:PID in hex, e.g. usb://{P.USB_VID:04x}:{P.USB_PID:04x}, not {text!r}") from exc


def open_serial(rest: str, **kw) -> Transport:
    """serial://PATH -> the port at PATH (the ``mocap_rig.boards`` entry point ``serial``)."""
    return SerialTransport(rest, **kw)


def open_usb(rest: str, **kw) -> Transport:
    """usb://VID:PID[/SERIAL] -> that device's vendor interface (entry point ``usb``)."""
    vid, pid, serial_number = _parse_vid_pid(rest)
    return USBTransport(vid, pid, serial_number, **kw)


def register_scheme(scheme: str, factory: Callable[..., Transport]) -> None:
    """Add a link kind for this process: ``factory(rest_of_url, **kw) -> Transport``.

    A package adds one for good through the ``mocap_rig.boards`` entry point group (host_sdk.plugins).
    """
    BOARDS.register(scheme, factory)


def open_transport(url: str, **kw) -> Transport:
    """URL -> an open Transport; raises BadURL or BoardDisconnected with what to do.

    The scheme's factory (an entry point of group ``mocap_rig.boards``) gets the URL after
    ``scheme://`` and kw.
    """
    if url.startswith("/") or url.startswith("COM") or os.path.exists(url):
        return SerialTransport(url, **kw)
    scheme = urlsplit(url).scheme
    factory = BOARDS.get(scheme) if scheme and url.startswith(scheme + "://") else None
    if factory is None:
        installed = ", ".join(f"{s}://" for s in BOARDS.names()) or "none"
        raise BadURL(f"unknown board URL {url!r}; installed board schemes: {installed} "
                     "(e.g. serial:///dev/ttyACM0, or a bare device path)")
    return factory(url[len(scheme) + 3:], **kw)
