"""Finding trigger boards on this host: USB CDC ports and USB vendor interfaces."""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass

from firmware_proto import protocol as P

log = logging.getLogger(__name__)

# (VID, PID) pairs a mocap-rig board may enumerate as over CDC.
CDC_IDS = {(P.USB_VID, P.USB_PID), (P.MICROPYTHON_VID, P.MICROPYTHON_PID)}


@dataclass(frozen=True)
class FoundBoard:
    url: str
    kind: str  # "serial" or "usb"
    description: str
    serial_number: str | None

    def as_dict(self) -> dict:
        return asdict(self)


def find_serial_boards() -> list[FoundBoard]:
    """Serial ports whose USB VID:PID is a mocap-rig (or stock MicroPython) board."""
    from serial.tools import list_ports

    found = []
    for port in list_ports.comports():
        if (port.vid, port.pid) in CDC_IDS:
            found.append(FoundBoard(f"serial://{port.device}", "serial",
                                    f"{port.description} ({port.vid:04x}:{port.pid:04x})", port.serial_number))
    return found


def serial_of(dev) -> str | None:
    """The USB serial number string of a pyusb device; None if it has none or cannot be read."""
    import usb.core
    import usb.util

    try:
        return usb.util.get_string(dev, dev.iSerialNumber) if dev.iSerialNumber else None
    except (usb.core.USBError, ValueError):
        return None


def find_usb_boards(backend=None) -> list[FoundBoard]:
    """Devices with the mocap-rig vendor interface, through pyusb (libusb unless backend is given)."""
    import usb.core
    import usb.util

    try:
        devices = list(usb.core.find(find_all=True, idVendor=P.USB_VID, idProduct=P.USB_PID, backend=backend))
    except usb.core.NoBackendError:
        log.info("no libusb backend: USB vendor-interface boards are not listed (install libusb-1.0)")
        return []
    found = []
    for dev in devices:
        try:
            serial_number = usb.util.get_string(dev, dev.iSerialNumber) if dev.iSerialNumber else None
            product = usb.util.get_string(dev, dev.iProduct) if dev.iProduct else "mocap-rig board"
        except (usb.core.USBError, ValueError) as exc:
            log.info("USB device %04x:%04x unreadable (%s); check udev permissions", P.USB_VID, P.USB_PID, exc)
            serial_number, product = None, "mocap-rig board (no permission to read strings)"
        url = f"usb://{P.USB_VID:04x}:{P.USB_PID:04x}" + (f"/{serial_number}" if serial_number else "")
        found.append(FoundBoard(url, "usb", product, serial_number))
    return found


def find_boards(usb_backend=None) -> list[FoundBoard]:
    """Every board this host can see, serial ports first."""
    return find_serial_boards() + find_usb_boards(usb_backend)
