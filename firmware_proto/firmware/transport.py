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
PACKET = 64  # a full-speed bulk packet: the most one write sends at once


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
        """Send up to budget queued bytes, a USB packet's worth (64 bytes) per write.

        Each write is one call into the CDC driver, which puts the bytes in its transmit FIFO
        and starts a USB packet at once (shared/tinyusb/mp_usbd_cdc.c, tud_cdc_write_flush):
        written a byte per call, as this once did, every byte went out as a packet of its own,
        and at 2 kHz the STROBES stream (8.5 kB/s) took most of the loop in USB interrupts and
        calls. POLLOUT says only that one byte of the FIFO is free, and a write longer than
        what is free waits for the host, up to MICROPY_HW_USB_CDC_TX_TIMEOUT (500 ms) without
        progress; so a host that holds the port open but stops reading stalls this loop for
        as long as it does not read (at most that), never more. The strobe timestamps do not
        depend on the loop (pio.py's DMA ring keeps pio.STAMP_RING of them), so that costs
        no edge: only the queue of strobes for such a host fills."""
        pending = self._pending
        sent = 0
        while sent < len(pending) and sent < budget and self._tx.poll(0):
            n = self._out.write(pending[sent:sent + min(PACKET, budget - sent)])
            if not n:
                break
            sent += n
        if sent:
            self._pending = pending[sent:]
        return sent

    def close(self):
        """Give Ctrl-C back to the REPL."""
        micropython.kbd_intr(3)
