"""Fault injection on the board->host stream, as a host's protocol.Decoder sees it."""

import random

import pytest

from firmware_proto import protocol as P
from hw_mocks.faults import Faults
from mock_host import config_fields


class _NoBoard:
    def _wake(self):
        pass


def _frames(n):
    return [P.make("PONG", i + 1, host_time=i, board_rx_us=10 * i, board_tx_us=10 * i + 1) for i in range(n)]


def _faults(seed=1):
    return Faults(_NoBoard(), random.Random(seed))


def test_clean_stream_passes_untouched():
    f = _faults()
    data = b"".join(_frames(20))
    assert f.filter(data) == data and f.frames_seen == 20


def test_drop_removes_whole_frames_only():
    f = _faults()
    f.drop_rate = 0.3
    dec = P.Decoder()
    msgs = dec.feed(f.filter(b"".join(_frames(200))))
    assert dec.bad_frames == 0
    assert len(msgs) == 200 - f.frames_dropped and 30 < f.frames_dropped < 90
    assert [m.req for m in msgs] == sorted(m.req for m in msgs)


def test_corrupt_spoils_exactly_the_frames_it_touches():
    f = _faults()
    f.corrupt_rate = 0.25
    dec = P.Decoder()
    msgs = dec.feed(f.filter(b"".join(_frames(400))))
    assert 50 < f.frames_corrupted < 150
    assert dec.bad_frames == f.frames_corrupted  # one flipped byte never splits a frame in two
    assert len(msgs) == 400 - f.frames_corrupted


def test_seeded_faults_repeat():
    outs = []
    for _ in range(2):
        f = _faults(seed=5)
        f.corrupt_rate = f.drop_rate = 0.2
        f.garbage(50)
        outs.append(f.filter(b"".join(_frames(50))))
    assert outs[0] == outs[1]


@pytest.mark.parametrize("mid", [None, False, True])
def test_garbage_costs_at_most_the_frames_it_touches(mid):
    f = _faults(seed=3)
    f.garbage(300, mid_frame=mid)
    dec = P.Decoder()
    msgs = dec.feed(f.filter(b"".join(_frames(10))) + b"".join(_frames(10)))
    assert f.garbage_bytes == 300
    assert dec.bad_frames >= 1
    assert len(msgs) >= 18  # garbage ruins what it lands in or precedes, nothing beyond


def test_mid_frame_garbage_waits_for_a_frame():
    f = _faults()
    f.garbage(10, mid_frame=True)
    assert f.filter(b"") == b""
    out = f.filter(_frames(1)[0])
    assert len(out) == len(_frames(1)[0]) + 10 and f.garbage_bytes == 10


def test_garbage_on_an_idle_stream_goes_out_now():
    f = _faults()
    f.garbage(64)
    assert len(f.filter(b"")) == 64


# ---------------------------------------------------------------- on the live board


def test_garbage_corrupt_drop_over_the_link(host, board):
    board.faults.garbage(200, mid_frame=False)
    # The garbage merges with the next frame (no delimiter of its own); a retry gets through.
    pong = next((r for r in (_ping(host) for _ in range(3)) if r is not None), None)
    assert pong is not None and host.decoder.bad_frames >= 1

    board.faults.corrupt_rate = 1.0
    bad = host.decoder.bad_frames
    assert _ping(host) is None and host.decoder.bad_frames == bad + 1
    board.faults.corrupt_rate = 0.0

    board.faults.drop_rate = 1.0
    bad = host.decoder.bad_frames
    assert _ping(host) is None and host.decoder.bad_frames == bad
    board.faults.drop_rate = 0.0
    assert _ping(host) is not None


def test_dropped_strobe_frames_show_as_gaps(host, board):
    assert host.request("CONFIGURE", **config_fields(period_ns=250_000, count=2000, pulse_ns=10_000)).opcode == P.ACK
    board.faults.drop_rate = 0.3
    host.send("START", at_us=0)
    host.collect(1.0)
    board.faults.drop_rate = 0.0
    status = host.request("GET_STATUS", timeout=5)
    seqs = [s for s, _ in host.strobes()]
    assert status.strobes == 2000 and seqs == sorted(set(seqs)) and 0 < len(seqs) < 2000
    assert host.decoder.bad_frames == 0


def _ping(host, timeout=0.3):
    req = host.send("PING", host_time=77)
    return host.wait_for(lambda m: m.req == req, timeout=timeout)
