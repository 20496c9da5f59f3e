"""Fuzzing the decoder and the board core with garbage and mutated frames.

The default suite runs a few thousand seeded mutations and some hypothesis examples; the
``long`` tests (opt in with --run-long) run more than 100,000 mutated frames each.

Properties:
- ``Decoder.feed`` never raises, terminates, keeps its buffer within the encoded frame limit, and
  gives exactly what a frame-by-frame reference built on ``decode_frame`` gives: one message per
  sound frame, one bad frame per unsound one (so it counts them all and resumes at the next frame).
- ``decode_frame`` raises nothing but ``ProtocolError``.
- ``BoardCore`` fed the same never raises, only ever sends well-formed board -> host frames, and
  still answers a PING afterwards.
"""

import contextlib
import random
import signal
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_proto import core as C
from firmware_proto import protocol as P

LIMIT = P.MAX_FRAME + P.MAX_FRAME // 254 + 2  # the decoder's limit on an encoded frame
MAX_OF = {"B": 0xFF, "H": 0xFFFF, "I": 0xFFFFFFFF, "Q": 0xFFFFFFFFFFFFFFFF}
REQUESTS = [s for s in P.SPECS.values() if s.opcode < 0x80]
ALL = list(P.SPECS.values())


@contextlib.contextmanager
def deadline(seconds):
    """Fail instead of hanging if the block runs longer than seconds (where SIGALRM exists)."""
    if not hasattr(signal, "setitimer"):
        yield
        return

    def expired(signum, frame):
        raise AssertionError("did not terminate within %s s" % seconds)

    old = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


# ---------------------------------------------------------------- generators


def crc_frame(opcode, req, payload):
    """A delimited frame with a correct CRC around any opcode and payload (built from the internals)."""
    body = bytes([opcode & 0xFF]) + struct.pack("<H", req) + payload
    return P.cobs_encode(body + struct.pack("<H", P.crc16(body))) + b"\x00"


def random_value(rng, code):
    r = rng.random()
    if r < 0.2:
        return 0
    if r < 0.35:
        return MAX_OF[code]
    if r < 0.5:
        return rng.randrange(16)
    return rng.randrange(MAX_OF[code] + 1)


def random_message(rng, specs=ALL):
    spec = rng.choice(specs)
    fields = {name: random_value(rng, code) for code, name in zip(spec.fmt[1:], spec.fields)}
    room = P.MAX_PAYLOAD - spec.size
    if spec.tail == P.TAIL_BYTES:
        fields[spec.tail_name] = bytes(rng.randrange(256) for _ in range(rng.choice([0, 1, 5, rng.randrange(room + 1)])))
    elif spec.tail == P.TAIL_U32:
        n = rng.choice([0, 1, 3, rng.randrange(room // 4 + 1)])
        fields[spec.tail_name] = [random_value(rng, "I") for _ in range(n)]
    return P.Message(spec.opcode, rng.randrange(0x10000), **fields)


def plausible_request(rng, now):
    """Host requests that a board would mostly accept, so that the core's states get visited."""
    k = rng.randrange(8)
    req = rng.randrange(1, 0x10000)
    if k == 0:
        period = rng.choice([20000, 100000, 1000000])
        return P.make("CONFIGURE", req, period_ns=period, pulse_ns=rng.choice([1000, period // 2]),
                      channel_mask=rng.randrange(1, 256), mode=rng.randrange(2), count=rng.randrange(1, 300),
                      timecode=rng.randrange(2), delays_ns=[rng.randrange(1000) for _ in range(rng.randrange(9))])
    if k == 1:
        return P.make("START", req, at_us=rng.choice([0, now + rng.randrange(1, 10000), max(0, now - 5)]))
    if k == 2:
        return P.make("STOP", req)
    if k == 3:
        return P.make("PING", req, host_time=rng.randrange(1 << 64))
    if k == 4:
        return P.make("GET_STATUS", req)
    if k == 5:
        return P.make("HELLO", req, major=rng.randrange(3), minor=rng.randrange(3))
    if k == 6 and rng.random() < 0.2:
        return P.make("RESET", req)
    return P.encode(random_message(rng, REQUESTS))


def garbage(rng, n=None):
    n = rng.randrange(1, 40) if n is None else n
    return bytes(rng.choice([0, rng.randrange(1, 256), rng.randrange(1, 256), rng.randrange(1, 256)])
                 for _ in range(n))


def mutate(rng, frame, other):
    """One mutation of an encoded, delimited frame; other is a second frame to splice with."""
    k = rng.randrange(12)
    b = bytearray(frame)
    if k == 0:  # bit flips
        for _ in range(rng.randrange(1, 4)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        return bytes(b)
    if k == 1:  # truncation, with or without a delimiter after it
        return bytes(b[:rng.randrange(len(b))]) + rng.choice([b"", b"\x00"])
    if k == 2:  # insertion
        i = rng.randrange(len(b) + 1)
        return bytes(b[:i]) + garbage(rng, rng.randrange(1, 6)) + bytes(b[i:])
    if k == 3:  # deleted delimiter
        return bytes(b[:-1])
    if k == 4:  # concatenation without a delimiter between
        return bytes(b[:-1]) + other
    if k == 5:  # a random opcode, sound CRC
        payload = bytes(rng.randrange(256) for _ in range(rng.randrange(30)))
        return crc_frame(rng.randrange(256), rng.randrange(0x10000), payload)
    if k == 6:  # a known opcode, sound CRC, payload of the wrong length or content
        spec = rng.choice(ALL)
        n = max(0, spec.size + rng.choice([-3, -1, 1, 2, 3, 5]))
        return crc_frame(spec.opcode, rng.randrange(0x10000), bytes(rng.randrange(256) for _ in range(n)))
    if k == 7:  # a byte replaced by a zero: the frame splits in two
        b[rng.randrange(len(b))] = 0
        return bytes(b)
    if k == 8:  # a byte deleted
        del b[rng.randrange(len(b))]
        return bytes(b)
    if k == 9:  # pure garbage
        return garbage(rng)
    if k == 10:  # a runaway frame
        return bytes(rng.randrange(1, 256) for _ in range(rng.randrange(LIMIT - 5, 2 * LIMIT))) + rng.choice([b"", b"\x00"])
    return frame + frame  # duplicated


def mutated_stream(rng, n_frames, make_frame):
    """n_frames items, each an intact or a mutated frame; returns the joined bytes."""
    parts = []
    prev = make_frame()
    for _ in range(n_frames):
        frame = make_frame()
        parts.append(frame if rng.random() < 0.3 else mutate(rng, frame, prev))
        prev = frame
    return b"".join(parts)


def reference_decode(stream):
    """What the decoder must give for a stream: decode_frame on every complete, non-empty segment."""
    msgs = []
    bad = 0
    segments = stream.split(b"\x00")[:-1]  # the last piece is not yet delimited
    for seg in segments:
        if not seg:
            continue
        try:
            msgs.append(P.decode_frame(seg))
        except P.ProtocolError:  # anything else escapes and fails the test
            bad += 1
    return msgs, bad


def feed_in_chunks(rng, decoder, stream):
    out = []
    i = 0
    while i < len(stream):
        n = rng.choice([1, 2, 7, 64, 300, 5000])
        out += decoder.feed(stream[i:i + n])
        assert len(decoder._buf) <= LIMIT
        i += n
    return out


SENTINEL = P.Message(P.PING, 0x5EED, host_time=0x0123456789ABCDEF)


def check_decoder_on(rng, stream):
    errors = []
    d = P.Decoder(on_error=errors.append)
    got = feed_in_chunks(rng, d, stream)
    want, bad = reference_decode(stream)
    assert got == want
    assert (d.good_frames, d.bad_frames) == (len(want), bad)
    assert len(errors) == bad and all(isinstance(e, P.ProtocolError) for e in errors)
    # recovery: whatever came before, the next frame after a delimiter decodes
    tail = d.feed(b"\x00" + P.encode(SENTINEL))
    assert tail[-1] == SENTINEL
    return len(want), bad


def run_decoder_fuzz(seed, n_frames, per_stream=50):
    rng = random.Random(seed)
    total_good = total_bad = 0
    for _ in range(n_frames // per_stream):
        stream = mutated_stream(rng, per_stream, lambda: P.encode(random_message(rng)))
        good, bad = check_decoder_on(rng, stream)
        total_good += good
        total_bad += bad
    # the mutations hit both outcomes, so the run exercised the rejection paths
    assert total_good > n_frames // 10 and total_bad > n_frames // 10
    return total_good, total_bad


def run_core_fuzz(seed, n_frames):
    rng = random.Random(seed)
    core = C.BoardCore(max_events=rng.choice([4, 64, 2048]), max_output=rng.choice([64, 1024, 4096]),
                       batch_latency_us=rng.choice([0, 1000, 50000]))
    host = P.Decoder()
    now = 10 ** 6
    sent = 0
    states = set()
    names = set()
    while sent < n_frames:
        n = rng.randrange(1, 8)
        stream = mutated_stream(rng, n, lambda: plausible_request(rng, now))
        sent += n
        i = 0
        while i < len(stream):
            step = rng.choice([1, 5, 64, 1000])
            now += rng.randrange(0, 3000)
            core.receive(stream[i:i + step], now)
            i += step
            for _ in range(rng.randrange(4)):
                if core.state != P.STATE_IDLE:
                    now += rng.randrange(1, 2000)
                    core.strobe(now)
                if rng.random() < 0.05:
                    core.overrun()
                core.tick(now)
            states.add(core.state)
        for cmd in core.take_commands():
            assert cmd[0] in ("start", "stop", "reset")
        if rng.random() < 0.8:  # sometimes the host does not read
            for m in host.feed(core.take_output()):
                assert m.opcode >= 0x80
                names.add(m.name)
            assert host.bad_frames == 0, host.last_error
    # afterwards the board still answers, and a host reading it all finds only sound frames
    core.receive(b"\x00" + P.encode(SENTINEL), now + 1)
    out = host.feed(core.take_output())
    assert host.bad_frames == 0, host.last_error
    pong = out[-1]
    assert (pong.name, pong.req, pong.host_time, pong.board_rx_us) == ("PONG", SENTINEL.req, SENTINEL.host_time, now + 1)
    assert states == {P.STATE_IDLE, P.STATE_ARMED, P.STATE_RUNNING}
    # the run went through every state and drew every kind of reply and event
    assert names == {"INFO", "ACK", "NACK", "PONG", "STROBES", "STATUS"}, names
    return core


# ---------------------------------------------------------------- default suite


def test_reference_model_agrees_with_a_hand_checked_stream():
    # The reference itself: two good frames, one bad, one empty segment, one undelimited tail.
    a = P.encode(P.Message(P.ACK, 1, op=2))
    b = P.encode(P.Message(P.STOP, 2))
    msgs, bad = reference_decode(a + b"\x07\x07\x00" + b"\x00" + b + b"\x05\x01")
    assert msgs == [P.Message(P.ACK, 1, op=2), P.Message(P.STOP, 2)] and bad == 1


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_decoder_fuzz_mutated_frames(seed):
    with deadline(60):
        run_decoder_fuzz(seed, 2500)


@pytest.mark.parametrize("seed", [11, 12])
def test_core_fuzz_mutated_requests(seed):
    with deadline(60):
        run_core_fuzz(seed, 3000)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=400), max_size=12))
def test_decoder_never_raises_on_arbitrary_chunks(chunks):
    d = P.Decoder()
    got = []
    for c in chunks:
        got += d.feed(c)
        assert len(d._buf) <= LIMIT
    want, bad = reference_decode(b"".join(chunks))
    assert got == want and d.bad_frames == bad
    assert d.feed(b"\x00" + P.encode(SENTINEL))[-1] == SENTINEL


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=300))
def test_decode_frame_raises_only_protocol_error(data):
    try:
        msg = P.decode_frame(data)
    except P.ProtocolError:
        return
    # what decodes is a real message, and encodes back to a frame that decodes the same
    assert msg.opcode in P.SPECS
    assert P.decode_frame(P.encode(msg)[:-1]) == msg


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 255), st.integers(0, 0xFFFF), st.binary(max_size=60))
def test_decode_frame_on_sound_crc_and_any_payload_raises_only_protocol_error_with_the_request_id(opcode, req, payload):
    frame = crc_frame(opcode, req, payload)[:-1]
    try:
        msg = P.decode_frame(frame)
    except P.ProtocolError as exc:
        assert (exc.opcode, exc.req) == (opcode, req)
        return
    assert (msg.opcode, msg.req) == (opcode, req)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.one_of(st.binary(min_size=1, max_size=30).map(lambda b: ("g", b)),
                          st.integers(0, 0xFFFF).map(lambda r: ("p", r))), max_size=20))
def test_core_never_raises_and_answers_every_sound_ping(items):
    core = C.BoardCore()
    host = P.Decoder()
    pings = []
    for kind, x in items:
        if kind == "g":
            core.receive(x, 1000)
        else:
            core.receive(b"\x00" + P.make("PING", x, host_time=x), 1000)
            pings.append(x)
    core.receive(b"\x00" + P.encode(SENTINEL), 2000)
    out = host.feed(core.take_output())
    assert host.bad_frames == 0
    pongs = [(m.req, m.host_time) for m in out if m.name == "PONG"]
    assert pongs[-1] == (SENTINEL.req, SENTINEL.host_time)
    # garbage can take out at most the PING right after it; with a delimiter in front, none
    assert pongs[:-1] == [(r, r) for r in pings]


# ---------------------------------------------------------------- long runs


@pytest.mark.long
def test_decoder_fuzz_long():
    with deadline(1200):
        good, bad = run_decoder_fuzz(1000, 150000, per_stream=100)
    assert good + bad >= 100000


@pytest.mark.long
def test_core_fuzz_long():
    with deadline(1200):
        for seed in range(2000, 2020):
            run_core_fuzz(seed, 10000)
