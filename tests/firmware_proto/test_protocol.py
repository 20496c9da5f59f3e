"""Wire protocol: CRC, COBS, message codec, streaming decoder, and PROTOCOL.md against the code.

Run as a script with ``--tables`` to print the code-derived skeleton of PROTOCOL.md's tables.
"""

import re
import struct
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_proto import core as C
from firmware_proto import protocol as P

DOC = Path(P.__file__).with_name("PROTOCOL.md")
TYPE_OF = {"B": "u8", "H": "u16", "I": "u32", "Q": "u64"}
MAX_OF = {"B": 0xFF, "H": 0xFFFF, "I": 0xFFFFFFFF, "Q": 0xFFFFFFFFFFFFFFFF}
ENCODED_LIMIT = P.MAX_FRAME + P.MAX_FRAME // 254 + 2  # the decoder's limit on an encoded frame


# ---------------------------------------------------------------- helpers


def field_rows(spec):
    """(offset, name, type) of each payload field of a spec, tail last, from its struct format."""
    rows = []
    offset = 0
    for code, name in zip(spec.fmt[1:], spec.fields):
        rows.append((offset, name, TYPE_OF[code]))
        offset += struct.calcsize("<" + code)
    assert offset == spec.size
    if spec.tail == P.TAIL_BYTES:
        rows.append((offset, spec.tail_name, "bytes"))
    elif spec.tail == P.TAIL_U32:
        rows.append((offset, spec.tail_name, "u32[]"))
    return rows


def tail_text(spec):
    if spec.tail == P.TAIL_NONE:
        return "none"
    return "`%s` %s" % (spec.tail_name, "bytes" if spec.tail == P.TAIL_BYTES else "u32[]")


def render_tables():
    """Markdown skeleton of PROTOCOL.md's code-derived tables."""
    lines = ["| opcode | name | direction | fixed format | fixed size | tail |",
             "| --- | --- | --- | --- | --- | --- |"]
    for spec in (P.SPECS[op] for op in sorted(P.SPECS)):
        direction = "host → board" if spec.opcode < 0x80 else "board → host"
        lines.append("| 0x%02X | %s | %s | `%s` | %d | %s |"
                     % (spec.opcode, spec.name, direction, spec.fmt, spec.size, tail_text(spec)))
    for spec in (P.SPECS[op] for op in sorted(P.SPECS)):
        lines += ["", "### 0x%02X %s" % (spec.opcode, spec.name), ""]
        rows = field_rows(spec)
        if not rows:
            lines.append("Payload: *(empty)*.")
            continue
        lines += ["| offset | field | type | unit | meaning |", "| --- | --- | --- | --- | --- |"]
        lines += ["| %d | %s | %s | | |" % row for row in rows]
    return "\n".join(lines)


def doc_text():
    return DOC.read_text(encoding="utf-8")


def section(text, heading):
    """Text from a markdown heading (a line starting with it) up to the next heading of the same or higher level."""
    level = heading.split(" ")[0]
    start = None
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if start is None:
            if line.startswith(heading):
                start = i + 1
        elif line.startswith("#") and len(line.split(" ")[0]) <= len(level):
            return "\n".join(lines[start:i])
    assert start is not None, "PROTOCOL.md has no heading %r" % heading
    return "\n".join(lines[start:])


def table_rows(text):
    """Rows (lists of stripped cells) of the first markdown table in text, header and rule skipped."""
    rows = []
    in_table = False
    for line in text.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if not in_table:
                in_table = True  # header
                continue
            if set("".join(cells)) <= set("-: "):
                continue
            rows.append(cells)
        elif in_table:
            break
    return rows


def frame_with_crc(opcode, req, payload):
    """A COBS-encoded, delimited frame with a correct CRC around any payload bytes."""
    body = bytes([opcode]) + struct.pack("<H", req) + payload
    return P.cobs_encode(body + struct.pack("<H", P.crc16(body))) + b"\x00"


def crc16_bitwise(data):
    """Independent bit-by-bit CRC-16/CCITT-FALSE, as PROTOCOL.md section 4 gives it."""
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def edge_messages(spec):
    """Messages of one type with every fixed field at 0 and at its maximum, with empty and full tails."""
    out = []
    for pick in (lambda c: 0, lambda c: MAX_OF[c], lambda c: 1):
        fields = {name: pick(code) for code, name in zip(spec.fmt[1:], spec.fields)}
        room = P.MAX_PAYLOAD - spec.size
        if spec.tail == P.TAIL_BYTES:
            for tail in (b"", b"\x00", b"\xff" * room, bytes(range(256))[:room]):
                out.append(P.Message(spec.opcode, 0xFFFF, **dict(fields, **{spec.tail_name: tail})))
        elif spec.tail == P.TAIL_U32:
            for tail in ([], [0], [0xFFFFFFFF] * (room // 4), list(range(room // 4))):
                out.append(P.Message(spec.opcode, 0, **dict(fields, **{spec.tail_name: tail})))
        else:
            out.append(P.Message(spec.opcode, 1, **fields))
    return out


def message_strategy(spec):
    fixed = {name: st.integers(0, MAX_OF[code]) for code, name in zip(spec.fmt[1:], spec.fields)}
    room = P.MAX_PAYLOAD - spec.size
    if spec.tail == P.TAIL_BYTES:
        fixed[spec.tail_name] = st.binary(max_size=room)
    elif spec.tail == P.TAIL_U32:
        fixed[spec.tail_name] = st.lists(st.integers(0, 0xFFFFFFFF), max_size=room // 4)
    return st.builds(lambda req, f: P.Message(spec.opcode, req, **f),
                     st.integers(0, 0xFFFF), st.fixed_dictionaries(fixed))


ALL_SPECS = [P.SPECS[op] for op in sorted(P.SPECS)]
SPEC_IDS = [s.name for s in ALL_SPECS]


# ---------------------------------------------------------------- CRC


def test_crc_check_value():
    assert P.crc16(b"123456789") == 0x29B1


def test_crc_of_nothing_is_the_initial_value():
    assert P.crc16(b"") == 0xFFFF


@given(st.binary(max_size=300), st.binary(max_size=300))
def test_crc_matches_bitwise_reference_and_chains(a, b):
    assert P.crc16(a + b) == crc16_bitwise(a + b)
    assert P.crc16(b, P.crc16(a)) == P.crc16(a + b)


def test_crc_detects_every_single_bit_flip_of_a_frame():
    body = bytes([P.PING, 1, 0]) + struct.pack("<Q", 0x0102030405060708)
    crc = P.crc16(body)
    for i in range(len(body) * 8):
        flipped = bytearray(body)
        flipped[i // 8] ^= 1 << (i % 8)
        assert P.crc16(bytes(flipped)) != crc


# ---------------------------------------------------------------- COBS


@pytest.mark.parametrize("raw, encoded", [
    (b"", b"\x01"),
    (b"\x00", b"\x01\x01"),
    (b"\x00\x00", b"\x01\x01\x01"),
    (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
    (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
    (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    (b"\xaa" * 254, b"\xff" + b"\xaa" * 254 + b"\x01"),
    (b"\xaa" * 255, b"\xff" + b"\xaa" * 254 + b"\x02\xaa"),
    (bytes(range(1, 256)), b"\xff" + bytes(range(1, 255)) + b"\x02\xff"),
    (bytes(range(2, 256)) + b"\x00", b"\xff" + bytes(range(2, 256)) + b"\x01\x01"),
    (b"\x00" + b"\xaa" * 254, b"\x01\xff" + b"\xaa" * 254 + b"\x01"),
], ids=["empty", "zero", "two-zeros", "0-11-0", "11-22-0-33", "no-zero", "trailing-zeros",
        "run254", "run255", "01-to-ff", "run254-then-zero", "zero-then-run254"])
def test_cobs_known_vectors(raw, encoded):
    assert P.cobs_encode(raw) == encoded
    assert P.cobs_decode(encoded) == raw


def test_cobs_decoder_accepts_the_form_without_the_final_empty_block():
    # Many COBS libraries end a frame right after a 0xFF block; PROTOCOL.md requires accepting it.
    assert P.cobs_decode(b"\xff" + b"\xaa" * 254) == b"\xaa" * 254


@pytest.mark.parametrize("n", [253, 254, 255, 508, 509, 600])
@pytest.mark.parametrize("fill", [b"\x5a", b"\x00", b"\x00\x01"])
def test_cobs_round_trip_of_long_runs(n, fill):
    raw = (fill * n)[:n]
    enc = P.cobs_encode(raw)
    assert 0 not in enc
    assert P.cobs_decode(enc) == raw
    assert len(enc) <= n + 1 + n // 254


@given(st.binary(max_size=1200))
def test_cobs_round_trip_property(raw):
    enc = P.cobs_encode(raw)
    assert 0 not in enc
    assert len(enc) <= len(raw) + 1 + len(raw) // 254
    assert P.cobs_decode(enc) == raw


def test_cobs_rejects_zero_inside_a_frame():
    with pytest.raises(P.ProtocolError, match="zero byte"):
        P.cobs_decode(b"\x02\x11\x00\x22")


def test_cobs_rejects_a_block_running_past_the_end():
    with pytest.raises(P.ProtocolError, match="past the end"):
        P.cobs_decode(b"\x05\x11\x22")


# ---------------------------------------------------------------- message codec


def roundtrip(msg):
    frame = P.encode(msg)
    assert frame.endswith(b"\x00") and 0 not in frame[:-1]
    d = P.Decoder()
    out = d.feed(frame)
    assert d.bad_frames == 0 and d.good_frames == 1
    assert len(out) == 1
    assert P.decode_frame(frame[:-1]) == out[0]
    return out[0]


@pytest.mark.parametrize("spec", ALL_SPECS, ids=SPEC_IDS)
def test_every_message_round_trips_at_edge_values(spec):
    for msg in edge_messages(spec):
        back = roundtrip(msg)
        assert back == msg
        assert back.name == spec.name
        for name in spec.fields:
            assert getattr(back, name) == msg.fields[name]


@pytest.mark.parametrize("spec", ALL_SPECS, ids=SPEC_IDS)
def test_every_message_round_trips_property(spec):
    @settings(max_examples=60, deadline=None)
    @given(message_strategy(spec))
    def check(msg):
        assert roundtrip(msg) == msg
    check()


@pytest.mark.parametrize("spec", [s for s in ALL_SPECS if s.tail != P.TAIL_NONE], ids=lambda s: s.name)
def test_tail_defaults_to_empty(spec):
    fields = {name: 0 for name in spec.fields}
    back = roundtrip(P.Message(spec.opcode, 3, **fields))
    assert back.fields[spec.tail_name] == ([] if spec.tail == P.TAIL_U32 else b"")


def test_text_tail_given_as_str_is_sent_as_utf8():
    back = roundtrip(P.Message(P.NACK, 9, op=P.START, code=P.ERR_BAD_VALUE, reason="größer"))
    assert back.reason == "größer".encode("utf-8")


def test_message_layout_is_byte_exact():
    msg = P.Message(P.CONFIGURE, 0x1234, period_ns=0x11223344, pulse_ns=0x55667788, channel_mask=0x0F,
                    mode=1, count=0xA1B2C3D4, timecode=1, delays_ns=[5, 0x01020304])
    raw = P.cobs_decode(P.encode(msg)[:-1])
    assert raw[:3] == b"\x02\x34\x12"
    assert raw[3:-2] == bytes.fromhex("44332211" "88776655" "0f" "01" "d4c3b2a1" "01" "05000000" "04030201")
    assert raw[-2:] == struct.pack("<H", P.crc16(raw[:-2]))


def test_full_strobe_batch_fits_and_one_more_does_not():
    spec = P.SPEC_BY_NAME["STROBES"]
    assert spec.size + 4 * (P.MAX_STROBE_BATCH - 1) <= P.MAX_PAYLOAD < spec.size + 4 * P.MAX_STROBE_BATCH
    deltas = [0xFFFFFFFF] * (P.MAX_STROBE_BATCH - 1)
    msg = P.Message(P.STROBES, 0, seq=0xFFFFFFFF, t_us=0xFFFFFFFFFFFFFFFF - 1, deltas_us=deltas)
    assert roundtrip(msg) == msg
    with pytest.raises(P.ProtocolError, match="STROBES payload is 252 bytes, limit 251"):
        P.make("STROBES", 0, seq=0, t_us=0, deltas_us=[1] * P.MAX_STROBE_BATCH)


def test_largest_frame_is_max_frame_bytes():
    frame = P.make("NACK", 1, op=1, code=1, reason=b"\x01" * (P.MAX_PAYLOAD - 2))
    assert len(P.cobs_decode(frame[:-1])) == P.MAX_FRAME
    assert len(frame) - 1 <= ENCODED_LIMIT
    assert P.Decoder().feed(frame)[0].reason == b"\x01" * (P.MAX_PAYLOAD - 2)


def test_strobe_list_expands_a_batch_and_wraps_sequence_numbers():
    msg = P.Message(P.STROBES, 0, seq=0xFFFFFFFE, t_us=1000, deltas_us=[10, 0, 0xFFFFFFFF])
    assert P.strobe_list(msg) == [(0xFFFFFFFE, 1000), (0xFFFFFFFF, 1010), (0, 1010), (1, 1010 + 0xFFFFFFFF)]
    assert P.strobe_list(P.Message(P.STROBES, 0, seq=7, t_us=5, deltas_us=[])) == [(7, 5)]


def test_error_name():
    assert P.error_name(P.ERR_BAD_STATE) == "bad state"
    assert P.error_name(200) == "error 200"


def test_message_attributes_and_repr():
    msg = P.Message(P.PING, 7, host_time=42)
    assert msg.name == "PING" and msg.host_time == 42 and msg.req == 7
    with pytest.raises(AttributeError):
        msg.nonexistent
    assert repr(msg) == "Message(PING, req=7, host_time=42)"
    assert msg != P.Message(P.PING, 8, host_time=42)
    assert msg != P.Message(P.PING, 7, host_time=43)


# ---------------------------------------------------------------- codec errors


@pytest.mark.parametrize("spec", [s for s in ALL_SPECS if s.fields], ids=lambda s: s.name)
def test_out_of_range_fixed_fields_raise_protocol_error(spec):
    good = {name: 0 for name in spec.fields}
    for code, name in zip(spec.fmt[1:], spec.fields):
        for bad in (-1, MAX_OF[code] + 1, "7", 1.5, None):
            msg = P.Message(spec.opcode, 1, **dict(good, **{name: bad}))
            with pytest.raises(P.ProtocolError, match="%s: field out of range" % spec.name):
                P.encode(msg)


@pytest.mark.parametrize("spec", [s for s in ALL_SPECS if s.fields], ids=lambda s: s.name)
def test_missing_field_raises_protocol_error(spec):
    fields = {name: 0 for name in spec.fields[1:]}
    with pytest.raises(P.ProtocolError, match="%s is missing field %s" % (spec.name, spec.fields[0])):
        P.encode(P.Message(spec.opcode, 1, **fields))


@pytest.mark.parametrize("bad", [-1, 1 << 32, "3", 2.0])
def test_out_of_range_u32_tail_item_raises_protocol_error(bad):
    with pytest.raises(P.ProtocolError, match=r"deltas_us must be a u32, got %s" % re.escape(repr(bad))):
        P.make("STROBES", 0, seq=0, t_us=0, deltas_us=[1, bad])


@pytest.mark.parametrize("req", [-1, 0x10000])
def test_out_of_range_request_id_raises_protocol_error(req):
    with pytest.raises(P.ProtocolError, match="request id %d is not a u16" % req):
        P.encode(P.Message(P.PING, req, host_time=0))


def test_too_long_payload_raises_protocol_error():
    with pytest.raises(P.ProtocolError, match="NACK payload is 252 bytes, limit 251"):
        P.make("NACK", 1, op=1, code=1, reason=b"x" * 250)


def test_unknown_opcode_and_name_raise_protocol_error():
    with pytest.raises(P.ProtocolError, match="unknown opcode 0x55"):
        P.Message(0x55, 1)
    with pytest.raises(P.ProtocolError, match="unknown message 'NOPE'"):
        P.make("NOPE", 1)


@pytest.mark.parametrize("req", [1.5, None])
def test_non_integer_request_id_raises_protocol_error(req):
    with pytest.raises(P.ProtocolError):
        P.encode(P.Message(P.PING, req, host_time=0))


def test_bytes_tail_with_out_of_range_items_raises_protocol_error():
    with pytest.raises(P.ProtocolError):
        P.make("NACK", 1, op=1, code=1, reason=[65, 300])


def test_bytes_tail_given_an_int_raises_protocol_error():
    with pytest.raises(P.ProtocolError):
        P.make("INFO", 1, major=1, minor=0, fw_major=0, fw_minor=1, fw_patch=0, channels=8,
               clock_hz=1, board_id=5)


def test_unpack_rejects_short_payload_extra_bytes_and_ragged_tail():
    with pytest.raises(P.ProtocolError, match="PING payload is 7 bytes, needs 8"):
        P.unpack_payload(P.PING, 1, b"\x00" * 7)
    with pytest.raises(P.ProtocolError, match="PING: 1 unexpected bytes after the payload"):
        P.unpack_payload(P.PING, 1, b"\x00" * 9)
    with pytest.raises(P.ProtocolError, match="STOP: 1 unexpected bytes"):
        P.unpack_payload(P.STOP, 1, b"\x00")
    with pytest.raises(P.ProtocolError, match="STROBES: tail of 3 bytes is not whole u32s"):
        P.unpack_payload(P.STROBES, 1, b"\x00" * 15)
    with pytest.raises(P.ProtocolError, match="unknown opcode 0x7f"):
        P.unpack_payload(0x7F, 1, b"")


def test_decode_frame_errors_carry_opcode_and_req_only_when_the_crc_is_sound():
    with pytest.raises(P.ProtocolError) as info:
        P.decode_frame(frame_with_crc(P.PING, 0xBEEF, b"\x01\x02\x03")[:-1])
    assert (info.value.opcode, info.value.req) == (P.PING, 0xBEEF)
    assert "PING payload is 3 bytes, needs 8" in str(info.value)

    with pytest.raises(P.ProtocolError) as info:
        P.decode_frame(frame_with_crc(0x42, 0x0102, b"")[:-1])
    assert (info.value.opcode, info.value.req) == (0x42, 0x0102)
    assert "unknown opcode 0x42" in str(info.value)

    good = bytearray(P.cobs_decode(P.make("PING", 5, host_time=1)[:-1]))
    good[-1] ^= 0x01
    with pytest.raises(P.ProtocolError, match="CRC mismatch") as info:
        P.decode_frame(P.cobs_encode(bytes(good)))
    assert (info.value.opcode, info.value.req) == (None, None)

    with pytest.raises(P.ProtocolError, match="shorter than header and CRC"):
        P.decode_frame(P.cobs_encode(b"\x05\x01\x00\x00"))

    with pytest.raises(P.ProtocolError, match="exceeds the 256-byte limit"):
        P.decode_frame(b"\x01" * (ENCODED_LIMIT + 1))


@pytest.mark.parametrize("extra", [1, 2])
def test_decoder_rejects_frames_longer_than_max_frame(extra):
    frame = frame_with_crc(P.NACK, 1, b"\x01\x01" + b"\x00" * (P.MAX_PAYLOAD - 2 + extra))
    assert len(P.cobs_decode(frame[:-1])) == P.MAX_FRAME + extra
    d = P.Decoder()
    assert d.feed(frame) == []
    assert d.bad_frames == 1


# ---------------------------------------------------------------- streaming decoder


def sample_messages():
    return [
        P.Message(P.PING, 1, host_time=0x0102030405060708),
        P.Message(P.STROBES, 0, seq=0, t_us=5, deltas_us=list(range(P.MAX_STROBE_BATCH - 1))),
        P.Message(P.ACK, 0, op=P.STOP),
        P.Message(P.NACK, 0xFFFF, op=0x42, code=1, reason=b"unknown opcode 0x42"),
        P.Message(P.STATUS, 9, state=2, configured=1, strobes=7, events_sent=7, events_lost=0,
                  overruns=0, bad_frames=0, rx_frames=3, uptime_us=99),
        P.Message(P.STOP, 0),
    ]


def test_decoder_byte_at_a_time():
    msgs = sample_messages()
    stream = b"".join(P.encode(m) for m in msgs)
    d = P.Decoder()
    out = []
    for i in range(len(stream)):
        out += d.feed(stream[i:i + 1])
    assert out == msgs
    assert (d.good_frames, d.bad_frames) == (len(msgs), 0)


def test_decoder_frames_split_at_every_position():
    msgs = sample_messages()[:3]
    stream = b"".join(P.encode(m) for m in msgs)
    for cut in range(len(stream) + 1):
        d = P.Decoder()
        assert d.feed(stream[:cut]) + d.feed(stream[cut:]) == msgs


def test_decoder_accepts_bytearray_and_memoryview():
    frame = P.encode(sample_messages()[0])
    assert P.Decoder().feed(bytearray(frame)) == [sample_messages()[0]]
    assert P.Decoder().feed(memoryview(frame)) == [sample_messages()[0]]


def test_decoder_ignores_empty_frames():
    d = P.Decoder()
    assert d.feed(b"\x00\x00\x00" + P.encode(sample_messages()[0]) + b"\x00\x00") == [sample_messages()[0]]
    assert (d.good_frames, d.bad_frames) == (1, 0)


def test_decoder_drops_garbage_between_frames_and_counts_it():
    errors = []
    d = P.Decoder(on_error=errors.append)
    a, b = sample_messages()[:2]
    garbage = b"\x13\x37\xff\xfe\x01\x02"
    out = d.feed(garbage + b"\x00" + P.encode(a) + garbage + b"\x00" + P.encode(b))
    assert out == [a, b]
    assert d.bad_frames == 2 and d.good_frames == 2
    assert len(errors) == 2 and all(isinstance(e, P.ProtocolError) for e in errors)
    assert d.last_error == str(errors[-1])


def test_garbage_without_delimiter_costs_exactly_the_next_frame():
    a, b, c = sample_messages()[:3]
    d = P.Decoder()
    assert d.feed(P.encode(a) + b"\x17\x99" + P.encode(b) + P.encode(c)) == [a, c]
    assert d.bad_frames == 1


def test_decoder_joining_mid_frame_resynchronises():
    msgs = sample_messages()
    stream = b"".join(P.encode(m) for m in msgs)
    first = P.encode(msgs[0])
    for start in range(1, len(first)):
        d = P.Decoder()
        assert d.feed(stream[start:]) == msgs[1:]
        # joining right at the delimiter leaves an empty frame, which is no error
        assert d.bad_frames == (0 if start == len(first) - 1 else 1)


@pytest.mark.parametrize("chunk", [1, 64, 1000, 100000])
def test_oversize_frame_is_dropped_with_bounded_memory(chunk):
    errors = []
    d = P.Decoder(on_error=errors.append)
    runaway = bytes((i % 255) + 1 for i in range(100000))
    for i in range(0, len(runaway), chunk):
        assert d.feed(runaway[i:i + chunk]) == []
        assert len(d._buf) <= ENCODED_LIMIT
    msg = sample_messages()[0]
    assert d.feed(b"\x00" + P.encode(msg)) == [msg]
    assert d.bad_frames == 1
    assert "exceeds the 256-byte limit" in str(errors[0])


def test_frame_exactly_at_the_encoded_limit_is_kept_and_one_more_byte_is_dropped():
    d = P.Decoder()
    d.feed(b"\x01" * ENCODED_LIMIT)
    assert len(d._buf) == ENCODED_LIMIT and not d._overflow
    d.feed(b"\x01")
    assert len(d._buf) == 0 and d._overflow
    d.feed(b"\x00")
    assert d.bad_frames == 1 and not d._overflow


# ---------------------------------------------------------------- PROTOCOL.md against the code


def test_doc_message_table_matches_MESSAGES():
    rows = table_rows(section(doc_text(), "### Message table"))
    assert len(rows) == len(P.MESSAGES)
    seen = set()
    for opcode_s, name, direction, fmt, size, tail in rows:
        spec = P.SPECS[int(opcode_s, 16)]
        seen.add(spec.opcode)
        assert name == spec.name
        assert direction == ("host → board" if spec.opcode < 0x80 else "board → host")
        assert fmt == "`%s`" % spec.fmt
        assert int(size) == spec.size
        assert tail == tail_text(spec)
    assert seen == set(P.SPECS)


@pytest.mark.parametrize("spec", ALL_SPECS, ids=SPEC_IDS)
def test_doc_field_table_matches_MESSAGES(spec):
    text = section(doc_text(), "### 0x%02X %s" % (spec.opcode, spec.name))
    rows = table_rows(text)
    got = [(int(r[0]), r[1], r[2]) for r in rows]
    assert got == field_rows(spec)
    if not rows:
        assert "*(empty)*" in text


def test_doc_direction_matches_opcode_ranges():
    for spec in ALL_SPECS:
        text = section(doc_text(), "### 0x%02X %s" % (spec.opcode, spec.name))
        first = text.strip().splitlines()[0]
        assert first.startswith("Host → board" if spec.opcode < 0x80 else "Board → host"), spec.name


def test_doc_states_table():
    rows = table_rows(section(doc_text(), "### States"))
    assert [(int(v), n) for v, n, _ in rows] == list(enumerate(P.STATE_NAMES))


def test_doc_error_codes_table():
    rows = table_rows(section(doc_text(), "### Error codes"))
    assert {int(c): n for c, n, _ in rows} == P.ERROR_NAMES


def test_doc_constants_table():
    rows = table_rows(section(doc_text(), "## 12. Constants"))
    names = set()
    for name, value, _ in rows:
        module, attr = (C, name[5:]) if name.startswith("core.") else (P, name)
        assert getattr(module, attr) == int(value, 0), name
        names.add(name)
    public = {n for n, v in vars(P).items() if n.isupper() and isinstance(v, int) and not n.startswith("_")}
    opcodes = set(P.SPEC_BY_NAME)
    tails = {n for n in public if n.startswith("TAIL_")}
    assert public - opcodes - tails <= names, "constants of protocol.py missing from PROTOCOL.md"


def test_doc_worked_examples_are_what_the_code_sends():
    text = doc_text()
    wires = re.findall(r"wire  \(hex\): ([0-9a-f ]+)", text)
    expected = [
        P.make("PING", 1, host_time=0x0102030405060708),
        P.make("PONG", 1, host_time=0x0102030405060708, board_rx_us=1000000, board_tx_us=1000012),
        P.make("STROBES", 0, seq=0, t_us=5000000, deltas_us=[10000, 10000]),
    ]
    assert [bytes.fromhex(w) for w in wires] == expected
    frames = re.findall(r"frame \(hex\): ([0-9a-f ]+)", text)
    assert [bytes.fromhex(f) for f in frames] == [P.cobs_decode(expected[0][:-1])]
    assert "crc 0x%04X" % P.crc16(P.cobs_decode(expected[0][:-1])[:-2]) in text
    assert P.strobe_list(P.Decoder().feed(expected[2])[0]) == [(0, 5000000), (1, 5010000), (2, 5020000)]


def test_doc_version_and_change_log():
    text = doc_text()
    version = "%d.%d" % (P.PROTOCOL_MAJOR, P.PROTOCOL_MINOR)
    assert text.splitlines()[0] == "# mocap-rig trigger board protocol, version " + version
    rows = table_rows(section(text, "## 14. Change log"))
    assert rows[-1][0] == version


def test_doc_numbers_quoted_in_prose_match_the_code():
    text = doc_text()
    assert "`MAX_FRAME + MAX_FRAME // 254 + 2` = %d bytes" % ENCODED_LIMIT in text
    assert "up to %d bytes" % (P.MAX_PAYLOAD - P.SPEC_BY_NAME["INFO"].size) in text
    assert "0 to %d entries" % (P.MAX_STROBE_BATCH - 1) in text
    assert "check value `crc(\"123456789\") = 0x%04X`" % P.crc16(b"123456789") in text


if __name__ == "__main__":
    if "--tables" in sys.argv:
        print(render_tables())
    else:
        print("usage: python %s --tables" % sys.argv[0])
