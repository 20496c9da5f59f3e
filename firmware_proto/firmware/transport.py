"""The host link: the protocol's byte stream over MicroPython's USB CDC (board only).

Why CDC and not a USB vendor interface: a stock MicroPython build already
enumerates as CDC (protocol.MICROPYTHON_VID/PID), so the firmware is a few .py
files copied with mpremote, with no custom build and no USB descriptors of our
own. The vendor bulk interface (protocol.USB_VID/PID/USB_INTERFACE_*/USB_EP_*)
needs machine.USBDevice (MicroPython >= 1.23) plus micropython-lib's
usb-device package, and a runtime interface disconnects the whole USB device
on every soft reset, which also takes the REPL's CDC port away from mpremote.
It is left for a later version; the host side reaches CDC boards with
serial:///dev/ttyACM0.

stdout is the protocol channel, so nothing on the board may print while the
firmware runs; micropython.kbd_intr(-1) makes 0x03 bytes in frames data, not
Ctrl-C.
"""

import select
import sys

import micropython

READ_MAX = 512  # bytes taken from the host per read() call


class CdcTransport:
    """Non-blocking reads; writes queued here and sent as the host takes them."""

    def __init__(self):
        micropython.kbd_intr(-1)
        self._in = sys.stdin.buffer
        self._out = sys.stdout.buffer
        self._rx = select.poll()
        self._rx.register(sys.stdin, select.POLLIN)
        self._tx = select.poll()
        self._tx.register(sys.stdout, select.POLLOUT)
        self._pending = b""
        self._one = bytearray(1)

    def read(self):
        """What the host has sent so far, without waiting (b"" if nothing)."""
        buf = bytearray()
        while len(buf) < READ_MAX and self._rx.poll(0):
            b = self._in.read(1)
            if not b:
                break
            buf.extend(b)
        return bytes(buf)

    def write(self, data):
        """Queue bytes for the host; flush() sends them."""
        if data:
            self._pending += data

    def backlog(self):
        """Bytes queued but not yet taken by USB."""
        return len(self._pending)

    def flush(self, budget=256):
        """Send up to budget queued bytes, never waiting for the host.

        POLLOUT says only that one byte is free in the CDC transmit FIFO, and a longer write
        waits for the rest, up to MICROPY_HW_USB_CDC_TX_TIMEOUT (500 ms) without progress,
        when the host holds the port open but does not read (shared/tinyusb/mp_usbd_cdc.c).
        So one byte per POLLOUT: the loop never stalls and the edge ring never overflows.
        The price: each byte may go out as a USB packet of its own (on the emulated board every
        one does), and at 2 kHz the STROBES stream (8.5 kB/s) then takes most of the loop.
        Writing 64 bytes per POLLOUT cut the emulated 2 kHz run's lost strobes from 4114 to 247
        in 6 s but stalls the loop for a host that holds the port and stops reading
        (tests/firmware_proto/test_firmware_boot.py), so it is not done."""
        pending = self._pending
        one = self._one
        sent = 0
        while sent < len(pending) and sent < budget and self._tx.poll(0):
            one[0] = pending[sent]
            if not self._out.write(one):
                break
            sent += 1
        if sent:
            self._pending = pending[sent:]
        return sent

    def close(self):
        """Give Ctrl-C back to the REPL."""
        micropython.kbd_intr(3)
