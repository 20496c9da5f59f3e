"""The board client against the mock board (pty and pyusb backend), or a real board.

With MOCAP_RIG_BOARD set (e.g. serial:///dev/ttyACM0) the tests that need no fault
injection run against that board; the rest need the mock and use sim://.
"""

import os
import time

import pytest

from firmware_proto import protocol as P
from host_sdk.board import (BadURL, BoardDisconnected, BoardNack, BoardTimeout, BoardVersionError,
                            StrobeOverflow, TriggerBoard, find_boards)
from host_sdk.board.discovery import find_usb_boards
from hw_mocks.plugin import SimTransport

REAL_BOARD = os.environ.get("MOCAP_RIG_BOARD")
SIM_JITTER_US = 20
# A real board's interrupt latency is not ours to set; this bound is what the firmware promises.
JITTER_US = float(os.environ.get("MOCAP_RIG_JITTER_US", 50)) if REAL_BOARD else SIM_JITTER_US


def sim(link="pty", **opts):
    opts.setdefault("jitter_us", SIM_JITTER_US)
    opts.setdefault("seed", 7)
    q = "&".join(f"{k}={v}" for k, v in opts.items())
    return f"sim://?link={link}&{q}"


def board_urls():
    return [REAL_BOARD] if REAL_BOARD else [sim("pty"), sim("usb")]


@pytest.fixture(params=board_urls(), ids=lambda u: u.split("?")[0] + ("/" + u.split("link=")[1].split("&")[0] if "link=" in u else ""))
def board(request):
    with TriggerBoard.open(request.param) as b:
        yield b


def mock_of(board):
    assert isinstance(board.transport, SimTransport), "fault injection needs the mock board"
    return board.transport.board


def check_run(strobes, count, period_us, jitter_us):
    seqs = [s.seq for s in strobes]
    assert seqs == list(range(count)), "sequence numbers must be contiguous from 0"
    deltas = [b.t_board_us - a.t_board_us for a, b in zip(strobes, strobes[1:])]
    # Each timestamp is the edge plus latency in [0, jitter]; whole µs rounding adds 1.
    worst = max(abs(d - period_us) for d in deltas)
    assert worst <= jitter_us + 1, f"a strobe interval is off the period by {worst} µs"


def test_hello_reports_versions(board):
    info = board.info
    assert info.protocol[0] == P.PROTOCOL_MAJOR
    assert info.channels >= 1
    assert info.clock_hz > 0


@pytest.mark.parametrize("url", board_urls())
def test_ten_thousand_strobes_at_1khz(url):
    with TriggerBoard.open(url) as board:
        board.configure(rate_hz=1000, count=10_000)
        board.start()
        strobes = list(board.strobes(timeout=2.0))
        st = board.status()
    assert len(strobes) == 10_000
    check_run(strobes, 10_000, 1000.0, JITTER_US)
    assert board.stats.strobes_missing == 0
    assert st.state == "IDLE" and st.strobes == 10_000 and st.events_lost == 0


def test_continuous_run_stops_cleanly(board):
    board.configure(rate_hz=500)
    board.start()
    first = board.read_strobes(timeout=1.0)
    assert first, "strobes must arrive after start"
    time.sleep(0.2)
    board.stop()
    rest = list(board.strobes(timeout=1.0))  # ends at the STOP: everything arrived before its ACK
    all_ = first + rest
    check_run(all_, len(all_), 2000.0, JITTER_US)
    assert board.status().strobes == len(all_)


def test_board_refuses_bad_timing_with_its_reason(board):
    with pytest.raises(BoardNack) as err:
        board.configure(rate_hz=1000, pulse_s=0.002)
    assert err.value.code == P.ERR_BAD_VALUE
    assert "pulse" in err.value.reason


def test_timecode_by_default_enables_the_lines_the_panel_leaves(board):
    """The firmware runs the LED timecode panel on two disabled lines' state machines and NACKs
    timecode with all 8 lines on; the default channel set leaves them (sync-test relies on it)."""
    cfg = board.configure(rate_hz=100, timecode=True)
    n = board.info.channels
    assert cfg["channel_mask"] == (1 << min(n, P.MAX_CHANNELS - 2)) - 1
    assert board.configure(rate_hz=100)["channel_mask"] == (1 << n) - 1


def test_start_without_configure_is_refused(board):
    board.reset()
    with pytest.raises(BoardNack) as err:
        board.start()
    assert err.value.code == P.ERR_NOT_CONFIGURED


def test_ping_offset_matches_the_simulated_clock():
    with TriggerBoard.open(sim("pty")) as board:
        clock = mock_of(board).clock
        pongs = [board.ping() for _ in range(20)]
        best = min(pongs, key=lambda p: p.rtt_us)
        # Truth: the board's clock read at the host's midpoint of that exchange.
        mid_ns = (best.host_send_ns + best.host_recv_ns) // 2
        true_offset = clock.board_us_at(mid_ns) - mid_ns / 1e3
    assert best.rtt_us > 0
    assert abs(best.offset_us - true_offset) <= best.rtt_us / 2 + 2


@pytest.mark.parametrize("link", ["pty", "usb"])
def test_disconnect_mid_stream_keeps_what_arrived(link):
    board = TriggerBoard.open(sim(link))
    try:
        board.configure(rate_hz=1000)
        board.start()
        got = []
        while len(got) < 300:
            got += board.read_strobes(timeout=1.0)
        mock_of(board).faults.disconnect()
        t0 = time.monotonic()
        with pytest.raises(BoardDisconnected):
            for s in board.strobes(timeout=5.0):
                got.append(s)
        elapsed = time.monotonic() - t0
        # Later requests fail at once with the same error rather than hanging.
        with pytest.raises(BoardDisconnected):
            board.status()
    finally:
        board.close()
    assert elapsed < 1.0, f"disconnect took {elapsed:.2f} s to surface"
    assert [s.seq for s in got] == list(range(len(got)))
    assert len(got) == board.stats.strobes_received


def test_host_buffer_overflow_is_reported_in_order():
    with TriggerBoard.open(sim("pty"), event_buffer=100) as board:
        board.configure(rate_hz=1000, count=400)
        board.start()
        deadline = time.monotonic() + 5
        while board.stats.strobes_received < 400 and time.monotonic() < deadline:
            time.sleep(0.05)
        kept = board.read_strobes()
        with pytest.raises(StrobeOverflow) as err:
            board.read_strobes()
    assert [s.seq for s in kept] == list(range(100))
    assert err.value.dropped == 300
    assert board.stats.strobes_dropped == 300


def test_garbage_on_the_link_is_counted_and_survived():
    with TriggerBoard.open(sim("pty")) as board:
        faults = mock_of(board).faults
        board.configure(rate_hz=1000, count=2000)
        board.start()
        got = board.read_strobes(timeout=1.0)
        for _ in range(5):
            faults.garbage(200)
            time.sleep(0.05)
        got += list(board.strobes(timeout=2.0))
        pong = board.ping()
    assert board.stats.bad_frames > 0
    assert pong.rtt_us > 0
    # Garbage inside a frame costs that frame's strobes; each loss shows as a gap, none silently.
    assert len(got) + board.stats.strobes_missing == 2000
    assert [s.seq for s in got] == sorted({s.seq for s in got})


def test_silent_board_times_out():
    transport = SimTransport("seed=1")
    transport.board.faults.drop_rate = 1.0
    t0 = time.monotonic()
    with pytest.raises(BoardTimeout, match="did not answer HELLO"):
        TriggerBoard(transport, timeout=0.2, retries=1)
    assert time.monotonic() - t0 < 2.0
    transport.close()


def test_other_major_version_is_refused_naming_both():
    transport = SimTransport("seed=1")
    core = transport.board.core
    core._info = lambda req: P.make("INFO", req, major=P.PROTOCOL_MAJOR + 1, minor=3, fw_major=9, fw_minor=0,
                                    fw_patch=0, channels=8, clock_hz=125_000_000, board_id=b"future")
    with pytest.raises(BoardVersionError) as err:
        TriggerBoard(transport)
    msg = str(err.value)
    assert f"{P.PROTOCOL_MAJOR + 1}.3" in msg and f"{P.PROTOCOL_MAJOR}.{P.PROTOCOL_MINOR}" in msg
    transport.close()


def test_bad_urls_say_what_to_use():
    # an unknown scheme's error lists the installed ones, the simulated board's plugin among them
    with pytest.raises(BadURL, match="installed board schemes: serial://, sim://, usb:// .*serial:///dev/ttyACM0"):
        TriggerBoard.open("bogus://x")
    with pytest.raises(BadURL, match="VID:PID"):
        TriggerBoard.open("usb://zz")
    with pytest.raises(BoardDisconnected, match="cannot open serial port"):
        TriggerBoard.open("serial:///dev/does-not-exist")


def test_usb_discovery_finds_the_mock_board():
    from hw_mocks.board import MockTriggerBoard

    with MockTriggerBoard(usb_serial="SIM0042") as mock:
        found = find_usb_boards(mock.usb_backend())
        assert [f.url for f in found] == [f"usb://{P.USB_VID:04x}:{P.USB_PID:04x}/SIM0042"]
        with TriggerBoard.open(found[0].url, backend=mock.usb_backend()) as board:
            assert board.info.board_id == mock.core.board_id.decode()
    assert isinstance(find_boards(), list)  # real discovery runs (and finds no board here)
