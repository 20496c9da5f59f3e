"""BoardCore: scripted host sessions against the board's hardware-free state machine."""

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_proto import core as C
from firmware_proto import protocol as P

PERIOD_US = 10000
CFG = dict(period_ns=PERIOD_US * 1000, pulse_ns=100000, channel_mask=0x03, mode=P.MODE_CONTINUOUS,
           count=0, timecode=0, delays_ns=[])


class Session:
    """A host talking to a BoardCore: send requests, read back decoded replies and events."""

    def __init__(self, now=1000, **core_kw):
        self.core = C.BoardCore(**core_kw)
        self.decoder = P.Decoder()
        self.now = now

    def send_raw(self, data, now=None):
        if now is not None:
            self.now = now
        self.core.receive(data, self.now)
        return self.read()

    def send(self, name, req=1, now=None, **fields):
        return self.send_raw(P.make(name, req, **fields), now)

    def one(self, name, req=1, now=None, **fields):
        out = self.send(name, req, now, **fields)
        assert len(out) == 1, out
        assert out[0].req == req
        return out[0]

    def read(self):
        out = self.decoder.feed(self.core.take_output())
        assert self.decoder.bad_frames == 0
        return out

    def status(self):
        return self.one("GET_STATUS", 77)

    def configure(self, **over):
        m = self.one("CONFIGURE", 2, **dict(CFG, **over))
        assert m.name == "ACK", m
        return m

    def start(self, at_us=0):
        m = self.one("START", 3, at_us=at_us)
        assert m.name == "ACK", m
        cmds = self.core.take_commands()
        assert cmds[-1][0] == "start"
        return cmds

    def strobes(self, n, t0=None, period=PERIOD_US):
        """n strobe edges from t0 on, then a tick at the last one; returns the board times."""
        t0 = self.now if t0 is None else t0
        times = [t0 + i * period for i in range(n)]
        for t in times:
            self.core.strobe(t)
        self.now = max(self.now, times[-1]) if times else self.now
        return times


def assert_ack(m, op, req=None):
    assert m.name == "ACK" and m.op == op, m
    if req is not None:
        assert m.req == req


def assert_nack(m, op, code, reason_part, req=None):
    assert m.name == "NACK", m
    assert (m.op, m.code) == (op, code), m
    assert reason_part in m.reason.decode(), m.reason
    if req is not None:
        assert m.req == req


def strobe_events(msgs):
    """Flatten STROBES events to (seq, t) pairs, asserting nothing else is among msgs."""
    out = []
    for m in msgs:
        assert m.name == "STROBES" and m.req == 0, m
        assert 1 <= 1 + len(m.deltas_us) <= P.MAX_STROBE_BATCH
        out += P.strobe_list(m)
    return out


def session_in(state):
    """A session in one of: unconfigured, idle, armed, running."""
    s = Session()
    if state == "unconfigured":
        return s
    s.configure()
    if state == "idle":
        return s
    s.start()
    if state == "running":
        s.core.strobe(s.now + 10)
        assert s.core.state == P.STATE_RUNNING
    return s


STATES = ["unconfigured", "idle", "armed", "running"]
STATE_VALUE = {"unconfigured": P.STATE_IDLE, "idle": P.STATE_IDLE, "armed": P.STATE_ARMED,
               "running": P.STATE_RUNNING}


# ---------------------------------------------------------------- requests in every state


@pytest.mark.parametrize("state", STATES)
def test_hello_answers_info_in_every_state(state):
    s = session_in(state)
    m = s.one("HELLO", 0x1234, major=1, minor=0)
    assert m.name == "INFO" and m.req == 0x1234
    assert (m.major, m.minor) == (P.PROTOCOL_MAJOR, P.PROTOCOL_MINOR)
    assert (m.fw_major, m.fw_minor, m.fw_patch) == C.FW_VERSION
    assert (m.channels, m.clock_hz, m.board_id) == (P.MAX_CHANNELS, 125000000, b"mocap-rig")
    assert s.core.state == STATE_VALUE[state]


def test_hello_from_another_major_version_still_gets_info():
    # PROTOCOL.md section 11: the 1.0 board answers INFO whatever the host's version; the host decides.
    s = Session(board_id="rig-7", channels=4, clock_hz=48000000)
    m = s.one("HELLO", 5, major=2, minor=9)
    assert (m.name, m.major, m.board_id, m.channels, m.clock_hz) == ("INFO", 1, b"rig-7", 4, 48000000)


def test_announce_sends_info_as_an_event():
    s = Session()
    s.core.announce()
    (m,) = s.read()
    assert m.name == "INFO" and m.req == 0


@pytest.mark.parametrize("state", ["unconfigured", "idle"])
def test_configure_in_idle_is_acked_and_stored(state):
    s = session_in(state)
    m = s.one("CONFIGURE", 9, **dict(CFG, delays_ns=[5, 7], timecode=1))
    assert_ack(m, P.CONFIGURE, 9)
    assert s.core.config == dict(CFG, delays_ns=[5, 7] + [0] * (P.MAX_CHANNELS - 2), timecode=1)
    assert s.status().configured == 1


@pytest.mark.parametrize("state", ["armed", "running"])
def test_configure_while_strobing_is_refused(state):
    s = session_in(state)
    before = dict(s.core.config)
    m = s.one("CONFIGURE", 9, **dict(CFG, period_ns=50000))
    assert_nack(m, P.CONFIGURE, P.ERR_BAD_STATE, "cannot configure while strobing; send STOP first", 9)
    assert s.core.config == before and s.core.state == STATE_VALUE[state]


@pytest.mark.parametrize("over, reason", [
    (dict(period_ns=19999), "period 19999 ns is below the 20000 ns minimum"),
    (dict(pulse_ns=999), "pulse 999 ns must be at least 1000 ns"),
    (dict(pulse_ns=CFG["period_ns"]), "shorter than the period"),
    (dict(channel_mask=0), "channel mask 0x00 must name channels among the board's 8"),
    (dict(mode=2), "mode 2 is neither continuous (0) nor count (1)"),
    (dict(mode=P.MODE_COUNT, count=0), "count mode needs a count of at least 1"),
    (dict(delays_ns=[0] * 9), "9 channel delays for a 8-channel board"),
    (dict(delays_ns=[0, CFG["period_ns"] - CFG["pulse_ns"]]), "does not fit in the period"),
])
def test_configure_bad_values_are_refused_with_reasons(over, reason):
    s = session_in("idle")
    before = dict(s.core.config)
    m = s.one("CONFIGURE", 4, **dict(CFG, **over))
    assert_nack(m, P.CONFIGURE, P.ERR_BAD_VALUE, reason, 4)
    assert s.core.config == before


def test_configure_accepts_the_edge_values():
    s = session_in("unconfigured")
    period = C.MIN_PERIOD_NS
    for over in (dict(period_ns=period, pulse_ns=C.MIN_PULSE_NS),
                 dict(period_ns=period, pulse_ns=period - 1),
                 dict(period_ns=period, pulse_ns=C.MIN_PULSE_NS, delays_ns=[period - C.MIN_PULSE_NS - 1] * 8),
                 dict(channel_mask=0xFF),
                 dict(mode=P.MODE_COUNT, count=1),
                 dict(mode=P.MODE_COUNT, count=0xFFFFFFFF),
                 dict(period_ns=0xFFFFFFFF, pulse_ns=0xFFFFFFFE)):
        assert_ack(s.one("CONFIGURE", 1, **dict(CFG, **over)), P.CONFIGURE)


def test_channel_mask_is_checked_against_the_boards_channel_count():
    s = Session(channels=4)
    assert_ack(s.one("CONFIGURE", 1, **dict(CFG, channel_mask=0x0F)), P.CONFIGURE)
    assert_nack(s.one("CONFIGURE", 2, **dict(CFG, channel_mask=0x10)), P.CONFIGURE, P.ERR_BAD_VALUE,
                "channel mask 0x10 must name channels among the board's 4")
    assert_nack(s.one("CONFIGURE", 3, **dict(CFG, delays_ns=[0] * 5)), P.CONFIGURE, P.ERR_BAD_VALUE,
                "5 channel delays for a 4-channel board")
    assert s.core.config["delays_ns"] == [0, 0, 0, 0]


def test_start_before_configure_is_refused():
    s = session_in("unconfigured")
    assert_nack(s.one("START", 6, at_us=0), P.START, P.ERR_NOT_CONFIGURED, "send CONFIGURE before START", 6)
    assert s.core.state == P.STATE_IDLE and s.core.take_commands() == []


def test_start_now_arms_and_the_first_strobe_makes_it_running():
    s = session_in("idle")
    assert_ack(s.one("START", 6, at_us=0), P.START, 6)
    assert s.core.take_commands() == [("start", s.core.config, 0)]
    assert s.core.state == P.STATE_ARMED and s.status().state == P.STATE_ARMED
    s.core.strobe(s.now + 5)
    assert s.core.state == P.STATE_RUNNING and s.status().state == P.STATE_RUNNING


def test_start_at_a_future_time_arms_then_runs_on_the_first_strobe():
    s = session_in("idle")
    at = s.now + 500000
    assert_ack(s.one("START", 6, at_us=at), P.START, 6)
    cmds = s.core.take_commands()
    assert cmds == [("start", s.core.config, at)]
    assert cmds[0][1] is not s.core.config  # the hardware gets its own copy
    s.core.tick(at - 1)
    assert s.core.state == P.STATE_ARMED
    s.core.strobe(at)
    assert s.core.state == P.STATE_RUNNING
    s.core.tick(at + 2000)
    assert strobe_events(s.read()) == [(0, at)]


@pytest.mark.parametrize("delta", [0, 1, 10 ** 6])
def test_start_in_the_past_is_refused(delta):
    s = session_in("idle")
    now = 5000000
    m = s.one("START", 6, now=now, at_us=now - delta)
    assert_nack(m, P.START, P.ERR_BAD_VALUE, "start time %d us is %d us in the past" % (now - delta, delta), 6)
    assert s.core.state == P.STATE_IDLE and s.core.take_commands() == []


@pytest.mark.parametrize("state", ["armed", "running"])
def test_start_while_strobing_is_refused(state):
    s = session_in(state)
    assert_nack(s.one("START", 6, at_us=0), P.START, P.ERR_BAD_STATE, "already strobing; send STOP first", 6)
    assert s.core.state == STATE_VALUE[state] and s.core.take_commands() == []


@pytest.mark.parametrize("state", ["unconfigured", "idle"])
def test_stop_in_idle_is_acked_and_does_nothing(state):
    s = session_in(state)
    assert_ack(s.one("STOP", 8), P.STOP, 8)
    assert s.core.take_commands() == [] and s.core.state == P.STATE_IDLE


@pytest.mark.parametrize("state", ["armed", "running"])
def test_stop_while_strobing_stops_the_hardware(state):
    s = session_in(state)
    out = s.send("STOP", 8)
    assert_ack(out[-1], P.STOP, 8)
    assert s.core.take_commands() == [("stop",)]
    assert s.core.state == P.STATE_IDLE
    assert strobe_events(out[:-1]) == ([(0, s.now + 10)] if state == "running" else [])


def test_stop_sends_every_pending_strobe_before_its_ack():
    s = session_in("idle")
    s.start()
    times = s.strobes(150, t0=s.now + 1)
    out = s.send("STOP", 8, now=times[-1] + 1)  # no tick in between: all 150 still pending
    assert_ack(out[-1], P.STOP, 8)
    assert strobe_events(out[:-1]) == list(enumerate(times))
    assert len(out) - 1 == 3  # 60 + 60 + 30


@pytest.mark.parametrize("state", STATES)
def test_ping_is_answered_in_every_state(state):
    s = session_in(state)
    m = s.one("PING", 0xFFFF, now=123456789, host_time=0xFFFFFFFFFFFFFFFF)
    assert m.name == "PONG"
    assert (m.host_time, m.board_rx_us, m.board_tx_us) == (0xFFFFFFFFFFFFFFFF, 123456789, 123456789)
    assert s.core.state == STATE_VALUE[state]


def test_pong_transmit_time_comes_from_the_clock_when_there_is_one():
    ticks = iter([2000017, 2000030])
    s = Session(clock=lambda: next(ticks))
    a, b = s.send_raw(P.make("PING", 1, host_time=0) + P.make("PING", 2, host_time=1), now=2000000)
    assert (a.req, a.host_time, a.board_rx_us, a.board_tx_us) == (1, 0, 2000000, 2000017)
    assert (b.req, b.host_time, b.board_rx_us, b.board_tx_us) == (2, 1, 2000000, 2000030)


@pytest.mark.parametrize("state", STATES)
def test_get_status_in_every_state(state):
    s = session_in(state)
    m = s.status()
    assert m.name == "STATUS" and m.req == 77
    assert m.state == STATE_VALUE[state]
    assert m.configured == (0 if state == "unconfigured" else 1)
    assert m.strobes == (1 if state == "running" else 0)


@pytest.mark.parametrize("state", STATES)
def test_reset_in_every_state_forgets_everything(state):
    s = session_in(state)
    s.send_raw(b"\x99\x98\x00")  # a bad frame, so there is a counter to clear
    m = s.one("RESET", 0x0F0F)
    assert_ack(m, P.RESET, 0x0F0F)
    assert s.core.take_commands()[-1] == ("reset",)
    assert s.core.state == P.STATE_IDLE and s.core.config is None and s.core.pending == []
    st_ = s.status()
    assert (st_.state, st_.configured, st_.strobes, st_.events_sent, st_.events_lost, st_.overruns,
            st_.bad_frames, st_.rx_frames) == (0, 0, 0, 0, 0, 0, 0, 1)
    assert_nack(s.one("START", 3, at_us=0), P.START, P.ERR_NOT_CONFIGURED, "send CONFIGURE before START")


def test_reset_does_not_restart_uptime():
    s = Session()
    s.one("PING", 1, now=100, host_time=0)
    s.one("RESET", 2, now=5000)
    assert s.one("GET_STATUS", 3, now=7000).uptime_us == 6900


# ---------------------------------------------------------------- frames the board cannot use


def raw_frame(opcode, req, payload):
    body = bytes([opcode]) + struct.pack("<H", req) + payload
    return P.cobs_encode(body + struct.pack("<H", P.crc16(body))) + b"\x00"


@pytest.mark.parametrize("opcode", [0x00, 0x08, 0x42, 0x7F, 0x80, 0x87, 0xFF])
def test_unknown_opcode_with_a_sound_crc_gets_a_nack_with_its_request_id(opcode):
    s = session_in("idle")
    (m,) = s.send_raw(raw_frame(opcode, 0xABCD, b"\x01\x02"))
    assert_nack(m, opcode, P.ERR_UNKNOWN_OPCODE, "unknown opcode 0x%02x" % opcode, 0xABCD)
    assert s.status().bad_frames == 1


@pytest.mark.parametrize("name", ["INFO", "ACK", "NACK", "PONG", "STROBES", "STATUS"])
def test_board_bound_opcode_gets_a_nack(name):
    spec = P.SPEC_BY_NAME[name]
    s = session_in("running")
    (m,) = s.send(name, 0x0102, **{f: 0 for f in spec.fields})
    assert_nack(m, spec.opcode, P.ERR_UNKNOWN_OPCODE, "%s is not a host request" % name, 0x0102)
    assert s.core.state == P.STATE_RUNNING
    st_ = s.status()
    assert (st_.bad_frames, st_.rx_frames) == (0, 4)  # CONFIGURE, START, the frame, GET_STATUS


@pytest.mark.parametrize("opcode, payload, reason", [
    (P.PING, b"\x01\x02\x03", "PING payload is 3 bytes, needs 8"),
    (P.STOP, b"\x01", "STOP: 1 unexpected bytes after the payload"),
    (P.CONFIGURE, b"\x00" * 17, "CONFIGURE: tail of 2 bytes is not whole u32s"),
    (P.PONG, b"", "PONG payload is 0 bytes, needs 24"),
])
def test_bad_payload_with_a_sound_crc_gets_a_nack(opcode, payload, reason):
    s = session_in("idle")
    (m,) = s.send_raw(raw_frame(opcode, 0x4242, payload))
    assert_nack(m, opcode, P.ERR_BAD_PAYLOAD, reason, 0x4242)
    assert s.status().bad_frames == 1


def test_nack_reason_is_cut_to_200_bytes():
    s = Session()
    s.core._nack(P.PING, 1, P.ERR_BAD_VALUE, "x" * 300)
    (m,) = s.read()
    assert m.reason == b"x" * 200


def test_garbage_is_counted_and_the_board_keeps_answering():
    s = session_in("idle")
    good = P.make("PING", 1, host_time=0)
    bad_crc = bytearray(good)
    bad_crc[4] ^= 0x40
    garbage = [b"\x00\xff\xfe\xfd\x00", bytes(bad_crc), b"\x01\x02\x00", b"\x05" * 400 + b"\x00", b"\x03\x00"]
    for i, g in enumerate(garbage):
        assert s.send_raw(g) == []  # no reply: the request id cannot be trusted
        m = s.one("PING", 100 + i, host_time=i)
        assert (m.name, m.host_time) == ("PONG", i)
    st_ = s.status()
    assert st_.bad_frames == len(garbage)
    assert st_.rx_frames == 1 + len(garbage) + 1  # CONFIGURE, the PINGs, GET_STATUS


def test_requests_in_one_read_are_answered_in_order():
    s = session_in("idle")
    data = (P.make("PING", 1, host_time=11) + P.make("START", 2, at_us=0) + P.make("GET_STATUS", 3)
            + P.make("STOP", 4) + P.make("HELLO", 5, major=1, minor=0))
    out = s.send_raw(data)
    assert [(m.name, m.req) for m in out] == [("PONG", 1), ("ACK", 2), ("STATUS", 3), ("ACK", 4), ("INFO", 5)]
    assert out[2].state == P.STATE_ARMED
    assert s.core.take_commands() == [("start", s.core.config, 0), ("stop",)]


# ---------------------------------------------------------------- count mode, sequence numbers


@pytest.mark.parametrize("count", [1, 2, 59, 60, 61, 250])
def test_count_mode_stops_exactly_after_n(count):
    s = session_in("unconfigured")
    s.configure(mode=P.MODE_COUNT, count=count)
    s.start()
    times = []
    for k in range(count + 5):
        t = s.now + 1 + k * PERIOD_US
        s.core.strobe(t)
        if k < count:
            times.append(t)
        cmds = s.core.take_commands()
        assert cmds == ([("stop", "count")] if k == count - 1 else [])
        assert s.core.state == (P.STATE_IDLE if k >= count - 1 else P.STATE_RUNNING)
    # the events were flushed when the run ended, with no tick
    assert strobe_events(s.read()) == list(enumerate(times))
    assert s.status().strobes == count
    assert_ack(s.one("STOP", 9), P.STOP)
    assert s.core.take_commands() == []


def test_sequence_numbers_restart_at_every_start():
    s = session_in("idle")
    for run in range(3):
        s.start()
        times = s.strobes(5 + run, t0=s.now + 1)
        out = s.send("STOP", 10 + run, now=times[-1] + 1)
        assert strobe_events(out[:-1]) == list(enumerate(times))
        assert s.status().strobes == 5 + run
        s.core.take_commands()


def test_sequence_numbers_wrap_at_u32():
    s = session_in("idle")
    s.start()
    s.core.seq = 0xFFFFFFFE  # as after 2**32 - 2 strobes
    times = s.strobes(4, t0=s.now + 1)
    out = s.send("STOP", 8, now=times[-1] + 1)
    assert [q for q, _ in strobe_events(out[:-1])] == [0xFFFFFFFE, 0xFFFFFFFF, 0, 1]
    assert len(out) == 2  # one batch across the wrap


def test_strobe_in_idle_is_ignored():
    s = session_in("idle")
    s.core.strobe(s.now + 1)
    s.core.tick(s.now + 10 ** 6)
    assert s.read() == [] and s.status().strobes == 0


def test_overruns_are_counted():
    s = session_in("running")
    s.core.overrun()
    s.core.overrun()
    assert s.status().overruns == 2


def test_an_overrun_edge_leaves_a_sequence_gap():
    s = session_in("idle")
    s.start()
    s.core.strobe(s.now + 1)
    s.core.overrun()
    s.core.strobe(s.now + 1 + 2 * PERIOD_US)
    out = s.send("STOP", 8, now=s.now + 3 * PERIOD_US)
    assert [q for q, _ in strobe_events(out[:-1])] == [0, 2]


# ---------------------------------------------------------------- batching


def started(**kw):
    s = Session(**kw)
    s.configure()
    s.start()
    return s


def test_a_full_batch_is_sent_at_the_next_tick():
    s = started()
    times = s.strobes(P.MAX_STROBE_BATCH, t0=s.now + 1, period=1)
    s.core.tick(times[0])  # the oldest is 0 µs old: only fullness can flush it
    out = s.read()
    assert len(out) == 1 and strobe_events(out) == list(enumerate(times))
    assert out[0].deltas_us == [1] * (P.MAX_STROBE_BATCH - 1)


def test_less_than_a_batch_waits_for_the_latency():
    s = started(batch_latency_us=1000)
    times = s.strobes(P.MAX_STROBE_BATCH - 1, t0=s.now + 1, period=1)
    s.core.tick(times[0] + 999)
    assert s.read() == []
    s.core.tick(times[0] + 1000)
    assert strobe_events(s.read()) == list(enumerate(times))


def test_more_than_a_batch_goes_out_in_full_batches_and_a_rest():
    s = started()
    times = s.strobes(2 * P.MAX_STROBE_BATCH + 7, t0=s.now + 1, period=1)
    s.core.tick(times[0])
    out = s.read()
    assert [1 + len(m.deltas_us) for m in out] == [60, 60, 7]
    assert strobe_events(out) == list(enumerate(times))


def test_sequence_numbers_are_contiguous_across_batches():
    s = started(batch_latency_us=2500)
    got = []
    expected = []
    t = s.now + 1
    for k in range(1000):
        s.core.strobe(t)
        expected.append((k, t))
        s.core.tick(t + 3)
        got += strobe_events(s.read())
        t += 997 + (k % 7)  # jitter in the period
    s.core.tick(t + 10 ** 6)
    got += strobe_events(s.read())
    assert got == expected
    assert s.status().events_sent == 1000


def test_a_step_too_long_for_a_u32_delta_starts_a_new_batch():
    s = started()
    t0 = s.now + 1
    for t in (t0, t0 + 0xFFFFFFFF, t0 + 0xFFFFFFFF + 0x100000000, t0 + 0xFFFFFFFF + 0x100000000 - 5):
        s.core.strobe(t)
    s.core.tick(t0 + 1)
    s.core.tick(t0 + 2 * 0x100000000)
    out = s.read()
    # a step of 2**32 µs and a step back each split the batch
    assert [(m.seq, m.t_us, m.deltas_us) for m in out] == [
        (0, t0, [0xFFFFFFFF]), (2, t0 + 0xFFFFFFFF + 0x100000000, []), (3, t0 + 0xFFFFFFFF + 0x100000000 - 5, [])]


@pytest.mark.parametrize("mode", [P.MODE_COUNT, P.MODE_CONTINUOUS])
def test_once_idle_the_rest_goes_out_at_the_next_tick_however_young(mode):
    # A count run of 70 whose final flush the output budget cut after one full batch: 10 stay pending.
    s = Session(max_output=1, batch_latency_us=10 ** 9)
    s.configure(mode=mode, count=70 if mode == P.MODE_COUNT else 0)
    s.start()
    times = s.strobes(70, t0=s.now + 1, period=1)
    if mode == P.MODE_CONTINUOUS:
        s.core.tick(times[0])  # full: flush, cut short by the budget after one batch
    first = strobe_events(s.read())
    assert first == list(enumerate(times))[:60]
    assert len(s.core.pending) == 10
    s.core.tick(times[-1])  # 10 pending, neither full nor old
    rest = strobe_events(s.read())
    assert rest == (list(enumerate(times))[60:] if mode == P.MODE_COUNT else [])


# ---------------------------------------------------------------- bounded queues and loss accounting


def test_event_queue_is_bounded_and_losses_are_counted_and_visible_as_gaps():
    s = started(max_events=100, max_output=600, watchdog_us=0)  # 10 s of strobes and no host traffic
    total = 1000
    t = s.now + 1
    for k in range(total):
        s.core.strobe(t)
        s.core.tick(t)
        t += PERIOD_US
        assert len(s.core.pending) <= 100
        assert len(s.core._out) < 600 + 300  # the budget plus at most one frame
    # the host was not reading: the output budget and then the queue filled up
    st_ = s.core.status_fields()
    pending = len(s.core.pending)
    assert st_["events_lost"] > 0 and pending == 100
    assert st_["events_sent"] + st_["events_lost"] + pending == total
    # now the host drains everything
    got = []
    for _ in range(100):
        got += strobe_events(s.read())
        s.core.tick(t)
    assert s.core.pending == []
    seqs = [q for q, _ in got]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert len(got) == st_["events_sent"] + pending == s.status().events_sent
    gaps = sum(b - a - 1 for a, b in zip(seqs, seqs[1:]))
    assert seqs[0] == 0 and gaps + (total - 1 - seqs[-1]) == st_["events_lost"]


def test_stop_ack_follows_every_strobe_even_under_back_pressure():
    s = started(max_output=100)
    times = s.strobes(200, t0=s.now + 1, period=100)
    s.core.tick(times[-1])
    s.core.receive(P.make("STOP", 8), times[-1] + 1)
    out = []
    for k in range(10):  # the host catches up; the board ticks on
        out += s.read()
        s.core.tick(times[-1] + 2 + k)
    assert len(strobe_events(out[:-1])) == 200
    assert_ack(out[-1], P.STOP, 8)


def test_start_does_not_lose_strobes_of_the_previous_run_silently():
    s = started(max_output=100)
    s.strobes(200, t0=s.now + 1, period=100)
    s.core.receive(P.make("STOP", 8), s.now + 1)
    s.core.receive(P.make("START", 9, at_us=0), s.now + 2)
    st_ = s.core.status_fields()
    assert st_["events_sent"] + st_["events_lost"] + len(s.core.pending) == 200


def test_reset_keeps_the_replies_to_earlier_requests():
    s = session_in("idle")
    out = s.send_raw(P.make("PING", 1, host_time=5) + P.make("GET_STATUS", 2) + P.make("RESET", 3))
    assert [(m.name, m.req) for m in out] == [("PONG", 1), ("STATUS", 2), ("ACK", 3)]


# ---------------------------------------------------------------- STATUS counters


def test_status_counters():
    s = Session(now=1000)
    s.send_raw(b"\x42\x42\x42\x00", now=1500)  # bad frame
    s.configure()
    s.start()
    s.strobes(7, t0=2000)
    s.core.overrun()
    s.core.tick(10 ** 6)
    assert len(strobe_events(s.read())) == 7
    m = s.one("GET_STATUS", 1, now=2 * 10 ** 6)
    # The overrun edge took a sequence number: 8 strobes fired, 7 timestamped.
    assert (m.state, m.configured, m.strobes, m.events_sent, m.events_lost, m.overruns, m.bad_frames,
            m.rx_frames) == (P.STATE_RUNNING, 1, 8, 7, 0, 1, 1, 3)
    assert m.uptime_us == 2 * 10 ** 6 - 1500  # since the first input


def test_counters_wrap_as_u32_in_status():
    s = Session()
    s.core.bad_frames = 2 ** 32 + 5
    s.core.events_lost = 2 ** 33 + 1
    m = s.status()
    assert (m.bad_frames, m.events_lost) == (5, 1)


# ---------------------------------------------------------------- WrapExtender


def test_wrap_extender_across_many_wraps():
    w = C.WrapExtender(30)
    mod = 1 << 30
    step = mod // 3 + 12345
    for k in range(40):  # 40 steps of a third of the period: 13 wraps
        true = 777 + k * step
        assert w.extend(true % mod) == true


def test_wrap_extender_late_sample_from_before_the_wrap():
    w = C.WrapExtender(30)
    mod = 1 << 30
    assert w.extend(mod - 100) == mod - 100
    assert w.extend(50) == mod + 50  # wrapped
    assert w.extend(mod - 10) == mod - 10  # late: taken before the wrap
    assert w.extend(60) == mod + 60  # and the state did not move back
    assert w.extend(mod + 70) == mod + 70  # raw values are reduced modulo 2**30


def test_wrap_extender_at_exactly_half_a_period():
    # 8 bits: modulus 256, half 128. A step of more than half back is a wrap, more than half ahead is late.
    w = C.WrapExtender(8)
    assert w.extend(200) == 200
    assert w.extend(72) == 72  # exactly half back: the same epoch, not a wrap
    w = C.WrapExtender(8)
    w.extend(200)
    assert w.extend(71) == 256 + 71  # 129 back: wrapped
    assert w.extend(199) == 256 + 199  # exactly half ahead: forward
    assert w.extend(72) == 256 + 72
    assert w.extend(201) == 201  # 129 ahead: a late sample from before the wrap
    assert w.extend(73) == 256 + 73


@settings(max_examples=200, deadline=None)
@given(st.integers(0, (1 << 12) - 1),
       st.lists(st.tuples(st.integers(0, (1 << 10) - 1), st.integers(0, (1 << 10) - 1)), max_size=300))
def test_wrap_extender_tracks_true_time_with_late_samples(start, steps):
    # The time advances by less than a quarter period between readings; a late sample is less than a
    # quarter period old (and not older than the first reading), so any two readings in a row are less
    # than half a period apart, as the extender requires.
    bits = 12
    mod = 1 << bits
    w = C.WrapExtender(bits)
    true = start
    assert w.extend(true) == true
    for step, lag in steps:
        true += step
        assert w.extend(true) == true
        late = true - lag
        if lag and late >= start:
            assert w.extend(late % mod) == late


def test_wrap_extender_never_returns_a_negative_time():
    w = C.WrapExtender(30)
    w.extend(10)
    assert w.extend((1 << 30) - 5) >= 0


def test_a_nack_for_a_bad_frame_keeps_stream_order():
    # PING then a sound-CRC frame with a bad payload: answers come back in request order.
    s = session_in("idle")
    bad = P.cobs_encode(bytes([P.PING]) + b"\x02\x00" + b"\x01" + P.struct.pack("<H", P.crc16(bytes([P.PING]) + b"\x02\x00\x01"))) + b"\x00"
    out = s.send_raw(P.make("PING", 1, host_time=5) + bad + P.make("GET_STATUS", 3))
    assert [(m.name, m.req) for m in out] == [("PONG", 1), ("NACK", 2), ("STATUS", 3)]


def test_hardware_validation_refuses_at_configure():
    # The firmware plugs its PIO limits in; what the hardware cannot run is NACKed at CONFIGURE.
    core = C.BoardCore(validate=lambda cfg: "pulse too close to the period" if cfg["pulse_ns"] > 900000 else None)
    d = P.Decoder()
    core.receive(P.make("CONFIGURE", 1, period_ns=1000000, pulse_ns=950000, channel_mask=1, mode=0, count=0,
                        timecode=0, delays_ns=[]), 10)
    core.receive(P.make("CONFIGURE", 2, period_ns=1000000, pulse_ns=100000, channel_mask=1, mode=0, count=0,
                        timecode=0, delays_ns=[]), 20)
    nack, ack = d.feed(core.take_output())
    assert (nack.name, nack.code, nack.reason) == ("NACK", P.ERR_BAD_VALUE, b"pulse too close to the period")
    assert (ack.name, ack.req) == ("ACK", 2) and core.config["pulse_ns"] == 100000


# ---------------------------------------------------------------- the watchdog


@pytest.mark.parametrize("state", ["armed", "running"])
def test_watchdog_stops_a_run_whose_host_fell_silent(state):
    s = session_in(state)
    last_rx = s.now  # START (and the strobe of "running") came at s.now
    s.core.tick(last_rx + C.WATCHDOG_US - 1)
    assert s.core.state == STATE_VALUE[state] and s.core.take_commands() == []
    s.core.tick(last_rx + C.WATCHDOG_US)
    assert s.core.state == P.STATE_IDLE and s.core.take_commands() == [("stop",)]
    assert s.core.watchdog_stops == 1
    # The run's events went out as at a STOP; a host that comes back finds the board idle.
    assert strobe_events(s.read()) == ([(0, s.now + 10)] if state == "running" else [])
    assert s.status().state == P.STATE_IDLE


@pytest.mark.parametrize("request_", [("PING", dict(host_time=5)), ("GET_STATUS", {}), ("HELLO", dict(major=1, minor=0))])
def test_any_request_keeps_the_run_alive(request_):
    name, fields = request_
    s = started()
    t0 = s.now
    for k in range(1, 10):  # 9 requests, each within the timeout of the last: 4.5 timeouts in all
        s.now = t0 + k * C.WATCHDOG_US // 2
        s.strobes(1)
        s.core.tick(s.now)
        s.send(name, 10 + k, **fields)
        assert s.core.state == P.STATE_RUNNING
    assert s.core.take_commands() == [] and s.core.watchdog_stops == 0


def test_garbage_and_bare_delimiters_do_not_feed_the_watchdog():
    s = started()
    t0 = s.now
    s.send_raw(b"\x00\x00" + bytes(range(1, 200)) + b"\x00", now=t0 + C.WATCHDOG_US // 2)
    s.core.tick(t0 + C.WATCHDOG_US)
    assert s.core.state == P.STATE_IDLE and s.core.take_commands() == [("stop",)]


def test_watchdog_leaves_an_idle_board_and_can_be_turned_off():
    s = session_in("idle")
    s.core.tick(s.now + 100 * C.WATCHDOG_US)
    assert s.core.take_commands() == [] and s.core.watchdog_stops == 0
    s = started(watchdog_us=0)
    s.core.tick(s.now + 100 * C.WATCHDOG_US)
    assert s.core.state == P.STATE_ARMED


@pytest.mark.parametrize("how", ["stop", "watchdog"])
def test_halt_reports_the_edges_made_before_the_lines_stopped(how):
    """The hardware's halt() runs before the run's last events go: an edge it reports then is
    sent (before STOP's ACK), not dropped as an edge after the stop."""
    calls = []

    def halt():
        calls.append(s.core.state)
        s.core.strobe(s.now)  # the edge the lines made while the STOP was on its way

    s = started(halt=halt)
    first = s.strobes(3, t0=s.now + 1)
    s.read()
    s.now += 5
    if how == "stop":
        out = s.send("STOP", 8)
        assert_ack(out[-1], P.STOP, 8)
        out = out[:-1]
    else:
        s.core.tick(first[-1] + C.WATCHDOG_US)  # the last message was START, before the strobes
        s.now = first[-1] + C.WATCHDOG_US
        out = s.read()
    assert calls == [P.STATE_RUNNING]
    assert [seq for seq, _ in strobe_events(out)] == [0, 1, 2, 3]
    assert s.core.take_commands() == [("stop",)] and s.core.state == P.STATE_IDLE
