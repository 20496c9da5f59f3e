"""A bare host speaking firmware_proto over pyserial or pyusb, for the mock board tests."""

import errno
import time

import serial
import usb.core
import usb.util

from firmware_proto import protocol as P

PERIOD_NS = 1_000_000  # 1 kHz


def config_fields(period_ns=PERIOD_NS, count=0, pulse_ns=100_000, mask=1):
    """CONFIGURE fields: continuous, or count mode when count is given."""
    mode = P.MODE_COUNT if count else P.MODE_CONTINUOUS
    return dict(period_ns=period_ns, pulse_ns=pulse_ns, channel_mask=mask, mode=mode,
                count=count, timecode=0, delays_ns=[])


class Host:
    """A minimal host: writes frames, decodes whatever comes back, keeps every message."""

    def __init__(self, write, read):
        self._write, self._read = write, read
        self.decoder = P.Decoder()
        self.messages = []  # every message received, in order
        self._req = 0

    def send(self, name, **fields):
        self._req = self._req % 0xFFFF + 1
        self._write(P.make(name, self._req, **fields))
        return self._req

    def send_raw(self, data):
        self._write(bytes(data))

    def poll(self, timeout=0.05):
        got = self.decoder.feed(self._read(timeout))
        self.messages += got
        return got

    def wait_for(self, pred, timeout=3.0):
        """Poll until pred(message) holds for a new message; return it (None on timeout)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for m in self.poll():
                if pred(m):
                    return m
        return None

    def request(self, name, timeout=3.0, **fields):
        req = self.send(name, **fields)
        reply = self.wait_for(lambda m: m.req == req and m.opcode != P.STROBES, timeout)
        assert reply is not None, f"no reply to {name} (req {req})"
        return reply

    def collect(self, seconds):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.poll()

    def strobes(self, messages=None):
        out = []
        for m in self.messages if messages is None else messages:
            if m.opcode == P.STROBES:
                out += P.strobe_list(m)
        return out


def pty_host(path):
    ser = serial.Serial(path, timeout=0.05)

    def read(timeout):
        ser.timeout = timeout
        return ser.read(max(1, ser.in_waiting))

    host = Host(ser.write, read)
    host.port = ser
    return host


def usb_host(backend):
    dev = usb.core.find(idVendor=P.USB_VID, idProduct=P.USB_PID, backend=backend)
    assert dev is not None, "the mock board did not enumerate"

    def read(timeout):
        try:
            # One packet a transfer: a larger buffer waits out the timeout on a packet boundary.
            return bytes(dev.read(P.USB_EP_IN, P.USB_MAX_PACKET, timeout=max(1, int(timeout * 1000))))
        except usb.core.USBTimeoutError:
            return b""

    host = Host(lambda data: dev.write(P.USB_EP_OUT, data), read)
    host.dev = dev
    return host


def is_enodev(exc):
    return isinstance(exc, usb.core.USBError) and exc.errno == errno.ENODEV
