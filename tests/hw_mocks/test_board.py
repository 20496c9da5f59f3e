"""The mock board over both links: requests, strobe runs, drift, reboot, close."""

import os
import threading
import time

import pytest

from firmware_proto import core as fw_core
from firmware_proto import protocol as P
from hw_mocks.board import MockTriggerBoard
from hw_mocks.clock import NEAR_WRAP32_START_US

from mock_host import PERIOD_NS, config_fields as _cfg, pty_host


def test_hello_answers_info(host, board):
    info = host.request("HELLO", major=P.PROTOCOL_MAJOR, minor=P.PROTOCOL_MINOR)
    assert info.opcode == P.INFO
    assert (info.major, info.minor) == (P.PROTOCOL_MAJOR, P.PROTOCOL_MINOR)
    assert (info.fw_major, info.fw_minor, info.fw_patch) == fw_core.FW_VERSION
    assert info.board_id == b"sim-0001" and info.channels == 8


def test_continuous_run_is_contiguous_on_the_period_and_stop_acks_last(host, board):
    edges = {}
    board.add_strobe_listener(lambda k, edge_ns: edges.__setitem__(k, edge_ns))
    assert host.request("CONFIGURE", **_cfg()).opcode == P.ACK
    assert host.request("START", at_us=0).opcode == P.ACK
    host.collect(2.0)
    req = host.send("STOP")
    ack = host.wait_for(lambda m: m.req == req)
    assert ack is not None and ack.opcode == P.ACK
    host.collect(0.1)
    i_ack = host.messages.index(ack)
    assert all(m.opcode != P.STROBES for m in host.messages[i_ack + 1:]), "a strobe came after STOP's ACK"
    strobes = host.strobes()
    assert len(strobes) > 1000  # ~2 s at 1 kHz; not a speed check, just "a real run"
    assert [s for s, _ in strobes] == list(range(len(strobes)))
    deltas = [b - a for (_, a), (_, b) in zip(strobes, strobes[1:])]
    assert all(abs(d - PERIOD_NS // 1000) <= 20 for d in deltas)
    # Each timestamp is its exact edge plus an interrupt latency in [0, jitter_us].
    latency = [t - edges[k] // 1000 for k, t in strobes]
    assert min(latency) >= 0 and max(latency) <= 20 and len(set(latency)) > 5
    assert all(edges[k] - edges[0] == k * PERIOD_NS for k, _ in strobes)
    status = host.request("GET_STATUS")
    assert status.strobes == len(strobes) and status.events_lost == 0 and status.state == P.STATE_IDLE


def test_count_mode_delivers_exactly_n(host, board):
    assert host.request("CONFIGURE", **_cfg(period_ns=500_000, count=250)).opcode == P.ACK
    assert host.request("START", at_us=0).opcode == P.ACK
    host.wait_for(lambda m: m.opcode == P.STROBES and P.strobe_list(m)[-1][0] == 249, timeout=5)
    host.collect(0.2)  # nothing more may follow
    strobes = host.strobes()
    assert [s for s, _ in strobes] == list(range(250))
    status = host.request("GET_STATUS")
    assert status.state == P.STATE_IDLE and status.strobes == 250
    assert not board._strobes.running


def test_start_at_a_future_board_time(host, board):
    host.request("CONFIGURE", **_cfg(count=5))
    at = board.clock.now_us() + 200_000
    assert host.request("START", at_us=at).opcode == P.ACK
    assert host.request("GET_STATUS").state == P.STATE_ARMED
    host.wait_for(lambda m: m.opcode == P.STROBES and P.strobe_list(m)[-1][0] == 4)
    first = host.strobes()[0]
    assert first[0] == 0 and at <= first[1] <= at + 20


def test_board_clock_runs_at_one_plus_ppm():
    ppm = 5000.0  # far beyond a crystal, so that link latency cannot hide it
    with MockTriggerBoard(ppm=ppm, seed=1) as b:
        host = pty_host(b.open_pty())
        samples = []
        for _ in range(2):
            best = None
            for _ in range(15):
                t0 = time.monotonic_ns()
                pong = host.request("PING", host_time=t0)
                t3 = time.monotonic_ns()
                if best is None or t3 - t0 < best[1] - best[0]:
                    best = (t0, t3, pong.board_rx_us)
            samples.append(best)
            host.collect(0.6)
        host.port.close()
    (a0, a3, ab), (b0, b3, bb) = samples
    rate = (bb - ab) / (((b0 + b3) - (a0 + a3)) / 2e3)
    assert rate == pytest.approx(1 + ppm * 1e-6, abs=5e-4)


def test_strobe_times_cross_the_32_bit_wrap():
    start = (1 << 32) - 150_000
    with MockTriggerBoard(seed=2, start_us=start) as b:
        assert NEAR_WRAP32_START_US < (1 << 32)
        host = pty_host(b.open_pty())
        host.request("CONFIGURE", **_cfg(count=300))
        host.request("START", at_us=0)
        host.wait_for(lambda m: m.opcode == P.STROBES and P.strobe_list(m)[-1][0] == 299)
        host.port.close()
    times = [t for _, t in host.strobes()]
    assert times[0] < (1 << 32) < times[-1]
    assert all(b - a == 1000 for a, b in zip(times, times[1:]))


def test_host_garbage_is_counted_and_survived(host, board):
    junk = bytes(range(256)) + os.urandom(2000) + b"\x03\x11\x13\r\n" * 20
    host.send_raw(junk + b"\x00")
    pong = host.request("PING", host_time=42)
    assert pong.opcode == P.PONG and pong.host_time == 42
    status = host.request("GET_STATUS")
    assert status.bad_frames >= 1 and board.core.bad_frames == status.bad_frames


def test_reboot_loses_config_and_run_and_announces(host, board):
    host.request("CONFIGURE", **_cfg())
    host.request("START", at_us=0)
    assert host.wait_for(lambda m: m.opcode == P.STROBES) is not None
    old_core = board.core
    board.faults.reboot()
    assert board.core is not old_core
    info = host.wait_for(lambda m: m.opcode == P.INFO and m.req == 0)
    assert info is not None, "a rebooted board announces itself"
    host.collect(0.1)
    i = host.messages.index(info)
    assert all(m.opcode != P.STROBES for m in host.messages[i + 1:]), "strobing must stop at a reboot"
    nack = host.request("START", at_us=0)
    assert nack.opcode == P.NACK and nack.code == P.ERR_NOT_CONFIGURED
    status = host.request("GET_STATUS")
    assert status.configured == 0 and status.strobes == 0 and status.state == P.STATE_IDLE


def test_reset_stops_the_hardware(host, board):
    host.request("CONFIGURE", **_cfg())
    host.request("START", at_us=0)
    host.wait_for(lambda m: m.opcode == P.STROBES)
    assert host.request("RESET").opcode == P.ACK
    host.collect(0.1)
    assert not board._strobes.running
    assert host.request("GET_STATUS").configured == 0


def test_close_is_idempotent_and_leaves_nothing_running():
    fds_before = len(os.listdir("/proc/self/fd"))
    b = MockTriggerBoard()
    path = b.open_pty()
    backend = b.usb_backend()
    thread = b._thread
    b.close()
    b.close()
    assert not thread.is_alive()
    assert not os.path.exists(path) or _cannot_talk(path)
    assert list(backend.enumerate_devices()) == []
    assert len(os.listdir("/proc/self/fd")) == fds_before, "close() must release every fd"
    with pytest.raises(RuntimeError, match="closed"):
        b.open_pty()
    with MockTriggerBoard() as b2:  # a board that never served has no thread to stop
        pass
    assert b2._thread is None
    assert not [t for t in threading.enumerate() if t.name.startswith("mock-board-")]


def test_bad_arguments_say_what_is_wrong():
    with pytest.raises(ValueError, match="jitter_us"):
        MockTriggerBoard(jitter_us=-1)
    with pytest.raises(ValueError, match="channels"):
        MockTriggerBoard(channels=9)


# ---------------------------------------------------------------- helpers

def _cannot_talk(path):
    try:
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except OSError:
        return True
    try:
        os.write(fd, b"\x00")
        return False
    except OSError:
        return True
    finally:
        os.close(fd)
