"""mocap-rig trigger board wire protocol: opcode table, codec, CRC and framing.

This module runs unchanged on CPython and on MicroPython (the RP2040 firmware
imports it), so it uses only ``struct`` and plain classes: no dataclasses, no
typing, no numpy. PROTOCOL.md beside this file is the specification; the table
``MESSAGES`` below is its single implementation, shared by firmware and host.

Frame on the wire::

    COBS( opcode:u8  req:u16le  payload  crc16:u16le )  0x00

The CRC is CRC-16/CCITT-FALSE over opcode, req and payload. COBS removes every
0x00 from the frame so that 0x00 only ever delimits frames: a receiver that
joins mid-stream or meets garbage resynchronises at the next 0x00.
"""

import struct

from firmware_proto.errors import MocapRigError

PROTOCOL_MAJOR = 1
PROTOCOL_MINOR = 0

DELIMITER = 0
# Largest decoded frame (opcode + req + payload + crc). Keeps buffers bounded
# on a microcontroller and lets the decoder drop a runaway frame.
MAX_FRAME = 256
MAX_PAYLOAD = MAX_FRAME - 5
# Strobes per STROBES event: 12 + 4 * 59 = 248 bytes of payload.
MAX_STROBE_BATCH = 60
MAX_CHANNELS = 8

# USB identity. The vendor interface (bulk endpoints, same byte stream as CDC)
# uses the open-hardware VID 0x1209 with a PID that is a placeholder until one
# is allocated by pid.codes; a stock MicroPython board enumerates as CDC with
# Raspberry Pi's MicroPython VID:PID.
USB_VID = 0x1209
USB_PID = 0x4D52
MICROPYTHON_VID = 0x2E8A
MICROPYTHON_PID = 0x0005
USB_INTERFACE_CLASS = 0xFF  # vendor specific
USB_INTERFACE_SUBCLASS = 0x4D  # "M"
USB_INTERFACE_PROTOCOL = 0x01  # this protocol's major version
USB_EP_OUT = 0x01
USB_EP_IN = 0x81
USB_MAX_PACKET = 64  # full speed bulk

# Tail kinds: a message may end in a variable-length part after its fixed fields.
TAIL_NONE = 0
TAIL_BYTES = 1  # raw bytes (UTF-8 text: board id, NACK reason)
TAIL_U32 = 2  # array of little-endian u32

# The one opcode table. Host->board opcodes are below 0x80, board->host at 0x80
# and above. Each row: name, opcode, struct format of the fixed part, field
# names of the fixed part, tail kind, tail field name.
MESSAGES = (
    # host -> board
    ("HELLO", 0x01, "<BB", ("major", "minor"), TAIL_NONE, None),
    ("CONFIGURE", 0x02, "<IIBBIB", ("period_ns", "pulse_ns", "channel_mask", "mode", "count", "timecode"), TAIL_U32, "delays_ns"),
    ("START", 0x03, "<Q", ("at_us",), TAIL_NONE, None),
    ("STOP", 0x04, "<", (), TAIL_NONE, None),
    ("PING", 0x05, "<Q", ("host_time",), TAIL_NONE, None),
    ("GET_STATUS", 0x06, "<", (), TAIL_NONE, None),
    ("RESET", 0x07, "<", (), TAIL_NONE, None),
    # board -> host
    ("INFO", 0x81, "<BBBBBBI", ("major", "minor", "fw_major", "fw_minor", "fw_patch", "channels", "clock_hz"), TAIL_BYTES, "board_id"),
    ("ACK", 0x82, "<B", ("op",), TAIL_NONE, None),
    ("NACK", 0x83, "<BB", ("op", "code"), TAIL_BYTES, "reason"),
    ("PONG", 0x84, "<QQQ", ("host_time", "board_rx_us", "board_tx_us"), TAIL_NONE, None),
    ("STROBES", 0x85, "<IQ", ("seq", "t_us"), TAIL_U32, "deltas_us"),
    ("STATUS", 0x86, "<BBIIIIIIQ", ("state", "configured", "strobes", "events_sent", "events_lost", "overruns", "bad_frames", "rx_frames", "uptime_us"), TAIL_NONE, None),
)

# name -> opcode constants, so callers write protocol.PING rather than 0x05.
HELLO = 0x01
CONFIGURE = 0x02
START = 0x03
STOP = 0x04
PING = 0x05
GET_STATUS = 0x06
RESET = 0x07
INFO = 0x81
ACK = 0x82
NACK = 0x83
PONG = 0x84
STROBES = 0x85
STATUS = 0x86

# CONFIGURE.mode
MODE_CONTINUOUS = 0
MODE_COUNT = 1

# STATUS.state
STATE_IDLE = 0
STATE_ARMED = 1  # START accepted, first strobe not yet fired
STATE_RUNNING = 2
STATE_NAMES = ("IDLE", "ARMED", "RUNNING")

# NACK.code
ERR_UNKNOWN_OPCODE = 1
ERR_BAD_PAYLOAD = 2
ERR_BAD_STATE = 3
ERR_BAD_VALUE = 4
ERR_VERSION = 5
ERR_NOT_CONFIGURED = 6
ERROR_NAMES = {
    ERR_UNKNOWN_OPCODE: "unknown opcode",
    ERR_BAD_PAYLOAD: "bad payload",
    ERR_BAD_STATE: "bad state",
    ERR_BAD_VALUE: "bad value",
    ERR_VERSION: "protocol version",
    ERR_NOT_CONFIGURED: "not configured",
}


class ProtocolError(MocapRigError):
    """A frame or message that does not follow PROTOCOL.md.

    ``opcode`` and ``req`` are set when the frame itself was sound (its CRC
    matched) but its message was not, so that a board can NACK the request.
    """

    def __init__(self, message, opcode=None, req=None):
        super().__init__(message)  # MicroPython has no Exception.__init__ attribute
        self.opcode = opcode
        self.req = req


class Spec:
    """One row of MESSAGES, with its struct size worked out once."""

    def __init__(self, name, opcode, fmt, fields, tail, tail_name):
        self.name = name
        self.opcode = opcode
        self.fmt = fmt
        self.fields = fields
        self.tail = tail
        self.tail_name = tail_name
        self.size = struct.calcsize(fmt)


SPECS = {}
SPEC_BY_NAME = {}
for _row in MESSAGES:
    _spec = Spec(*_row)
    SPECS[_spec.opcode] = _spec
    SPEC_BY_NAME[_spec.name] = _spec


class Message:
    """A decoded or to-be-encoded message: opcode, request id and fields.

    Fields are attributes (``msg.period_ns``) and also ``msg.fields``. The tail
    field is bytes for TAIL_BYTES and a list of ints for TAIL_U32.
    """

    def __init__(self, opcode, req=0, **fields):
        if opcode not in SPECS:
            raise ProtocolError("unknown opcode 0x%02x" % opcode)
        self.opcode = opcode
        self.req = req
        self.fields = fields

    @property
    def name(self):
        return SPECS[self.opcode].name

    def __getattr__(self, key):
        # Only reached for names that are not real attributes.
        fields = self.__dict__.get("fields")
        if fields is not None and key in fields:
            return fields[key]
        raise AttributeError(key)

    def __eq__(self, other):
        return (
            isinstance(other, Message)
            and self.opcode == other.opcode
            and self.req == other.req
            and self.fields == other.fields
        )

    def __repr__(self):
        parts = ["%s=%r" % (k, self.fields[k]) for k in sorted(self.fields)]
        return "Message(%s, req=%d, %s)" % (self.name, self.req, ", ".join(parts))


# ---------------------------------------------------------------- CRC-16/CCITT-FALSE


def _crc_table():
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _crc_table()


def crc16(data, crc=0xFFFF):
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF); crc16(b"123456789") == 0x29B1."""
    table = _CRC_TABLE
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ b) & 0xFF]
    return crc


# ---------------------------------------------------------------- COBS


def cobs_encode(data):
    """Consistent Overhead Byte Stuffing: bytes with no 0x00 in them."""
    out = bytearray()
    code_pos = 0
    out.append(0)
    code = 1
    for b in data:
        if b == 0:
            out[code_pos] = code
            code_pos = len(out)
            out.append(0)
            code = 1
        else:
            out.append(b)
            code += 1
            if code == 0xFF:
                out[code_pos] = code
                code_pos = len(out)
                out.append(0)
                code = 1
    out[code_pos] = code
    return bytes(out)


def cobs_decode(data):
    """Inverse of cobs_encode; raises ProtocolError on a malformed block."""
    out = bytearray()
    i = 0
    n = len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise ProtocolError("COBS: zero byte inside a frame")
        end = i + code
        if end > n:
            raise ProtocolError("COBS: block runs past the end of the frame")
        out.extend(data[i + 1:end])
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


# ---------------------------------------------------------------- messages


def _check_u32(value, name):
    if not isinstance(value, int) or value < 0 or value > 0xFFFFFFFF:
        raise ProtocolError("%s must be a u32, got %r" % (name, value))


def pack_payload(msg):
    """Message -> payload bytes (no header, no CRC)."""
    spec = SPECS[msg.opcode]
    fields = msg.fields
    try:
        values = [fields[name] for name in spec.fields]
    except KeyError as exc:
        raise ProtocolError("%s is missing field %s" % (spec.name, exc.args[0]))
    try:
        body = struct.pack(spec.fmt, *values)
    except (struct.error, OverflowError, TypeError, ValueError) as exc:
        raise ProtocolError("%s: field out of range (%s)" % (spec.name, exc))
    if list(struct.unpack(spec.fmt, body)) != values:
        # MicroPython's struct truncates out-of-range integers instead of raising.
        raise ProtocolError("%s: field out of range (%r)" % (spec.name, values))
    if spec.tail == TAIL_BYTES:
        tail = fields.get(spec.tail_name, b"")
        if isinstance(tail, str):
            tail = tail.encode()
        elif isinstance(tail, int):
            # bytes(n) would silently send n zero bytes
            raise ProtocolError("%s.%s must be bytes or text, got an int" % (spec.name, spec.tail_name))
        try:
            body += bytes(tail)
        except (ValueError, TypeError) as exc:
            raise ProtocolError("%s.%s is not bytes (%s)" % (spec.name, spec.tail_name, exc))
    elif spec.tail == TAIL_U32:
        items = fields.get(spec.tail_name, ())
        for v in items:
            _check_u32(v, spec.tail_name)
        body += struct.pack("<%dI" % len(items), *items)
    if len(body) > MAX_PAYLOAD:
        raise ProtocolError("%s payload is %d bytes, limit %d" % (spec.name, len(body), MAX_PAYLOAD))
    return body


def unpack_payload(opcode, req, payload):
    """opcode, req, payload bytes -> Message; raises ProtocolError."""
    spec = SPECS.get(opcode)
    if spec is None:
        raise ProtocolError("unknown opcode 0x%02x" % opcode)
    if len(payload) < spec.size:
        raise ProtocolError("%s payload is %d bytes, needs %d" % (spec.name, len(payload), spec.size))
    values = struct.unpack(spec.fmt, payload[:spec.size]) if spec.size else ()
    fields = {}
    for name, value in zip(spec.fields, values):
        fields[name] = value
    rest = payload[spec.size:]
    if spec.tail == TAIL_BYTES:
        fields[spec.tail_name] = bytes(rest)
    elif spec.tail == TAIL_U32:
        if len(rest) % 4:
            raise ProtocolError("%s: tail of %d bytes is not whole u32s" % (spec.name, len(rest)))
        fields[spec.tail_name] = list(struct.unpack("<%dI" % (len(rest) // 4), rest))
    elif rest:
        raise ProtocolError("%s: %d unexpected bytes after the payload" % (spec.name, len(rest)))
    msg = Message(opcode, req)
    msg.fields = fields
    return msg


def encode(msg):
    """Message -> one framed, delimited frame ready for the wire."""
    if not isinstance(msg.req, int) or not 0 <= msg.req <= 0xFFFF:
        raise ProtocolError("request id %r is not a u16" % (msg.req,))
    raw = bytes([msg.opcode]) + struct.pack("<H", msg.req) + pack_payload(msg)
    raw += struct.pack("<H", crc16(raw))
    return cobs_encode(raw) + b"\x00"


def make(name, req=0, **fields):
    """Build and encode a message by name: make("PING", 3, host_time=t)."""
    spec = SPEC_BY_NAME.get(name)
    if spec is None:
        raise ProtocolError("unknown message %r" % (name,))
    return encode(Message(spec.opcode, req, **fields))


def decode_frame(frame):
    """One frame without its delimiter -> Message; raises ProtocolError."""
    if len(frame) > MAX_FRAME + MAX_FRAME // 254 + 2:
        raise ProtocolError("frame of %d bytes exceeds the %d-byte limit" % (len(frame), MAX_FRAME))
    raw = cobs_decode(frame)
    if len(raw) > MAX_FRAME:
        raise ProtocolError("frame of %d bytes exceeds the %d-byte limit" % (len(raw), MAX_FRAME))
    if len(raw) < 5:
        raise ProtocolError("frame of %d bytes is shorter than header and CRC" % len(raw))
    body = raw[:-2]
    (crc,) = struct.unpack("<H", raw[-2:])
    if crc16(body) != crc:
        raise ProtocolError("CRC mismatch")
    (req,) = struct.unpack("<H", body[1:3])
    try:
        return unpack_payload(body[0], req, body[3:])
    except ProtocolError as exc:
        raise ProtocolError(str(exc), body[0], req)


class Decoder:
    """Streaming decoder: feed it bytes as they arrive, get whole messages.

    Bad frames (COBS, CRC, length, unknown opcode, bad payload) are dropped and
    counted; decoding resumes at the next delimiter. Memory stays bounded: a
    frame that grows past the limit without a delimiter is discarded.
    """

    def __init__(self, on_error=None):
        # on_error(ProtocolError) is called for each rejected frame.
        self.on_error = on_error
        self._buf = bytearray()
        self._overflow = False
        self.bad_frames = 0
        self.good_frames = 0
        self.last_error = None

    def feed(self, data):
        """bytes -> list of Message. Never raises for bad input."""
        return [m for m in self.feed_items(data) if isinstance(m, Message)]

    def feed_items(self, data):
        """bytes -> list of Message and ProtocolError, in stream order.

        A board answers frames in the order they came, bad ones (NACK) included.
        """
        out = []
        data = bytes(data)
        limit = MAX_FRAME + MAX_FRAME // 254 + 2
        start = 0
        n = len(data)
        while start < n:
            end = data.find(b"\x00", start)
            chunk_end = n if end < 0 else end
            if not self._overflow:
                self._buf.extend(data[start:chunk_end])
                if len(self._buf) > limit:
                    self._overflow = True
                    self._buf = bytearray()
            if end < 0:
                break
            if self._overflow:
                out.append(self._reject(ProtocolError("frame exceeds the %d-byte limit" % MAX_FRAME)))
                self._overflow = False
            elif self._buf:
                try:
                    out.append(decode_frame(bytes(self._buf)))
                    self.good_frames += 1
                except ProtocolError as exc:
                    out.append(self._reject(exc))
                self._buf = bytearray()
            start = end + 1
        return out

    def _reject(self, exc):
        self.bad_frames += 1
        self.last_error = str(exc)
        if self.on_error is not None:
            self.on_error(exc)
        return exc


# ---------------------------------------------------------------- helpers


def strobe_list(msg):
    """A STROBES message -> list of (seq, t_us), sequence numbers mod 2**32."""
    seq = msg.fields["seq"]
    t = msg.fields["t_us"]
    out = [(seq, t)]
    for d in msg.fields["deltas_us"]:
        seq = (seq + 1) & 0xFFFFFFFF
        t += d
        out.append((seq, t))
    return out


def error_name(code):
    return ERROR_NAMES.get(code, "error %d" % code)
