"""Byte-stream links to a trigger board, chosen by URL as pyserial's serial_for_url does.

    serial:///dev/ttyACM0   or a bare device path    USB CDC (or any serial port)
    usb://1209:4d52[/SERIAL]                         USB vendor interface through pyusb
    sim://[?ppm=P&...]                               a mock board, from the hw_mocks plugin

Schemes are plugins (host_sdk.plugins, entry point group ``mocap_rig.boards``); these two are built in.

A transport moves bytes only; framing and meaning live in firmware_proto.protocol.
"""

from __future__ import annotations

import errno
import logging
import os
from typing import Callable, Protocol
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
            self._ser = serial.serial_for_url(port, baudrate=baudrate, timeout=0.05, write_timeout=2.0)
        except (serial.SerialException, OSError, ValueError) as exc:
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


_GONE_ERRNOS = {errno.ENODEV, errno.EIO, errno.EPIPE, errno.ENOENT, errno.ESHUTDOWN}


class USBTransport:
    """The board's vendor bulk interface through pyusb (libusb by default, or any backend)."""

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
        self._closed = False

    def _gone(self, exc) -> bool:
        return getattr(exc, "errno", None) in _GONE_ERRNOS or getattr(exc, "backend_error_code", None) == -4

    def read(self, timeout: float) -> bytes:
        try:
            data = self._dev.read(P.USB_EP_IN, 512, timeout=max(1, int(timeout * 1000)))
        except self._usb.core.USBTimeoutError:
            return b""
        except self._usb.core.USBError as exc:
            raise BoardDisconnected(f"{self.description}: read failed ({exc}); the board was unplugged or reset") from exc
        return bytes(data)

    def write(self, data: bytes) -> None:
        try:
            self._dev.write(P.USB_EP_OUT, data, timeout=2000)
        except self._usb.core.USBError as exc:
            raise BoardDisconnected(f"{self.description}: write failed ({exc}); the board was unplugged or reset") from exc

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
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
    """Add a link kind for this process: factory(rest_of_url, **kw) -> Transport.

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
