"""The committed firmware image on an emulated RP2040: the host SDK against it, and its pins.

The image (firmware_proto/firmware/image/) is MicroPython with the firmware frozen in, run by
rp2040js (hw_mocks/emulator). The host opens the board's port the moment its USB enumerates,
as a host does at plug-in; strobe timing is then read off the emulated pins (cycle counts) and
held against the configured timing and the timestamps the firmware reported for those edges.

Needs Node and `npm ci` in hw_mocks/emulator: .ci/run installs both, so under CI a missing
harness fails these tests; elsewhere they are skipped, saying what to install.
"""

import os
import time

import numpy as np
import pytest

from firmware_proto import core as C
from firmware_proto import pio_timing
from firmware_proto import protocol as P
from firmware_proto import timecode as TC
from host_sdk.board import BadURL, BoardNack, BoardTimeout, TriggerBoard
from host_sdk.board.transports import SerialTransport
from hw_mocks.emulated_board import STROBE_BASE_PIN, SYS_HZ, SYNC_PIN, EmulatedBoard, harness_problem

PROBLEM = harness_problem()
if PROBLEM and not os.environ.get("CI"):
    pytestmark = pytest.mark.skip(reason=PROBLEM)

# What the firmware promises for its timestamps (firmware/README.md, "Timestamps"): the µs timer
# as a DMA channel copied it a few cycles after the edge, so the edge to within 1 µs.
STAMP_BOUND_US = 1
# A run's 8 lines with delays that are not whole cycles (8 ns at 125 MHz): rounded by the PIO.
DELAYS_S = [0.0, 1e-6, 2.5e-6, 0.1e-6, 0.0, 7e-6, 3.004e-6, 0.013e-6]
US_PER_CYCLE = 1e6 / SYS_HZ
HOST_TIMEOUT_S = 60.0  # wall-clock seconds for an answer or the next strobe


@pytest.fixture(scope="module")
def emu():
    if PROBLEM:
        pytest.fail(PROBLEM)
    board = EmulatedBoard(trace_usb=True)
    yield board
    board.close()


@pytest.fixture(scope="module")
def board(emu):
    """The host opens the port once USB is up and repeats HELLO until the firmware answers."""
    assert emu.enumerated.wait(120), "the emulated board's USB never enumerated"
    early = not emu.serving.is_set()
    try:
        b = TriggerBoard(SerialTransport(emu.open_pty()), timeout=1.0, retries=120)
    except BoardTimeout as exc:
        pytest.fail(f"{exc}; the board's last output: {emu.console_tail()[-600:]!r}")
    b.hello_sent_during_boot = early
    # The emulator runs the board at a few percent of real time on a loaded machine: every
    # request from here on gets long enough to be answered, and none is sent twice.
    b.timeout, b.retries = HOST_TIMEOUT_S, 0
    yield b
    b.close()


def run_edges(emu, first_cycle):
    """Cycles of each strobe line's rising and falling edges since first_cycle: two lists of 8."""
    edges = emu.edges()
    rising, falling = [], []
    for c in range(P.MAX_CHANNELS):
        r, f = edges.rising(STROBE_BASE_PIN + c), edges.falling(STROBE_BASE_PIN + c)
        rising.append(r[r >= first_cycle])
        falling.append(f[f >= first_cycle])
    return rising, falling


def sync_rise(emu):
    """Cycle of SYNC's last rising edge: the start of the latest run."""
    rises = emu.edges().rising(SYNC_PIN)
    assert len(rises), "SYNC never rose: no run started"
    return int(rises[-1])


def test_hello_at_boot_is_answered_and_the_board_serves(emu, board):
    assert board.hello_sent_during_boot, "the host's first HELLO went out only after the firmware was up"
    assert board.info.protocol == (P.PROTOCOL_MAJOR, P.PROTOCOL_MINOR)
    assert board.info.clock_hz == SYS_HZ and board.info.channels == P.MAX_CHANNELS
    assert board.info.board_id.startswith("mocap-rig-")
    # Still the firmware, not the REPL: nothing but protocol frames came back.
    st = board.status()
    assert st.state == "IDLE" and board.stats.bad_frames == 0


def test_ping_is_answered_on_the_board_s_clock(board):
    pongs = [board.ping() for _ in range(5)]
    assert all(p.rtt_us > 0 and p.board_rx_us <= p.board_tx_us for p in pongs)
    rx = [p.board_rx_us for p in pongs]
    assert rx == sorted(rx) and len(set(rx)) == len(rx)


def test_configure_the_pio_cannot_run_is_refused_with_the_reason(board):
    with pytest.raises(BoardNack) as err:
        board.configure(rate_hz=1000, pulse_s=0.002)
    assert err.value.code == P.ERR_BAD_VALUE and "pulse" in err.value.reason


def test_timecode_with_the_default_channels_is_accepted(board):
    # sync-test configures timecode without naming channels: the firmware must take it.
    assert board.configure(rate_hz=500, timecode=True)["channel_mask"] == 0x3F


def test_continuous_run_stops_and_every_edge_was_reported_at_its_time(emu, board):
    # 480 Hz: 260 417 cycles, 2083.336 µs, so the edges fall at every phase of the µs timer.
    board.configure(rate_hz=480, channels=[0])
    board.start()
    got = []
    while len(got) < 20:
        got += board.read_strobes(timeout=HOST_TIMEOUT_S)
    board.stop()
    got += list(board.strobes(timeout=HOST_TIMEOUT_S))
    assert [s.seq for s in got] == list(range(len(got)))
    assert board.status().strobes == len(got)
    rising, _ = run_edges(emu, sync_rise(emu))
    assert all(len(r) == 0 for r in rising[1:]), "a disabled line moved"
    last_reported = got[-1].t_board_us / US_PER_CYCLE
    unreported = rising[0][rising[0] > last_reported + 0.5 * 260_417]
    assert len(rising[0]) == len(got), (
        f"{len(unreported)} edges on CH0 after the last reported strobe were never reported; "
        f"the lines stopped {(emu.edges().falling(SYNC_PIN)[-1] - last_reported) * US_PER_CYCLE / 1e3:.1f} "
        "ms after it")
    lag = np.array([s.t_board_us for s in got]) - rising[0] * US_PER_CYCLE
    assert np.ptp(np.mod(rising[0] * US_PER_CYCLE, 1)) > 0.5  # the µs phases were swept
    assert np.abs(lag).max() <= STAMP_BOUND_US, lag


def test_thousand_strobes_at_1khz_none_lost_and_the_pins_keep_time(emu, board):
    cfg = board.configure(rate_hz=1000, count=1000, delays_s=DELAYS_S)
    board.start()
    strobes = list(board.strobes(timeout=HOST_TIMEOUT_S))
    st = board.status()
    assert [s.seq for s in strobes] == list(range(1000))
    assert board.stats.strobes_missing == 0
    assert st.state == "IDLE" and st.strobes == 1000 and st.events_lost == 0 and st.overruns == 0

    plan = pio_timing.plan(SYS_HZ, cfg["period_ns"], cfg["pulse_ns"], cfg["delays_ns"])
    rising, falling = run_edges(emu, sync_rise(emu))
    for c in range(P.MAX_CHANNELS):
        assert len(rising[c]) == len(falling[c]) == 1000, f"CH{c} made {len(rising[c])} pulses, not 1000"
        # Period and pulse: whole cycles, exactly the plan's (its rounding is the only error).
        assert set(np.diff(rising[c]).tolist()) == {plan.period_cycles}, f"CH{c} period"
        assert set((falling[c] - rising[c]).tolist()) == {plan.high_cycles}, f"CH{c} pulse"
        # Skew: each line's edges come its rounded delay after the delay-0 instant.
        skew = rising[c] - rising[0]
        assert set(skew.tolist()) == {plan.delay_counts[c] - plan.delay_counts[0]}, f"CH{c} skew"
    assert abs(plan.period_error_ps) <= 4000  # half a cycle

    # Timestamps: each STROBES time is the delay-0 instant of that edge, to the µs.
    ref = plan.reference_line(cfg["channel_mask"])
    delay0_us = (rising[ref] - plan.delay_counts[ref]) * US_PER_CYCLE
    reported = np.array([s.t_board_us for s in strobes], dtype=float)
    lag = reported - delay0_us
    worst = np.abs(lag).argmax()
    assert abs(lag[worst]) <= STAMP_BOUND_US, (
        f"strobe {worst}'s timestamp is {lag[worst]:+.3f} µs off its edge (median {np.median(lag):+.3f} µs)")
    # Intervals between timestamps: the pins' exact period, off by the µs rounding alone.
    interval_error = np.diff(reported) - np.diff(rising[ref]) * US_PER_CYCLE
    assert np.abs(interval_error).max() < 1


def test_host_requests_during_a_1khz_run_cost_it_no_strobe(emu, board):
    """PINGs all through a 1000-strobe run: with the edges stamped by an interrupt handler, each
    PING the loop handled cost about one edge (an overrun); the DMA stamps need no CPU."""
    before = board.status()
    board.configure(rate_hz=1000, count=1000, channels=[0])
    board.start()
    strobes, pings = [], 0
    deadline = time.monotonic() + 20 * HOST_TIMEOUT_S
    while board.status().state != "IDLE" and time.monotonic() < deadline:
        board.ping()
        pings += 1
        strobes += board.read_strobes(timeout=0)
    strobes += list(board.strobes(timeout=HOST_TIMEOUT_S))
    st = board.status()
    assert pings >= 10, "too few PINGs reached the board during the run to tell"
    assert st.overruns == before.overruns and st.events_lost == before.events_lost
    assert [s.seq for s in strobes] == list(range(1000))


PANEL_FIRST_PIN = 11  # main.py: leds.TimecodePanel(11): phase LEDs GP11..18, SER 20, SRCLK 21, RCLK 22


def panel_from_edges(edges, first_cycle):
    """What the timecode panel showed, replayed from its pins' edges since the run began.

    -> (latches, phases): latches [(cycle, 16-bit word)] at each RCLK rise, the word the
    74HCT595 chain took at its SRCLK rises (SER, MSB first); phases [(cycle, 8-bit pattern)]
    of the phase LEDs at each change.
    """
    ser, srclk, rclk = PANEL_FIRST_PIN + 9, PANEL_FIRST_PIN + 10, PANEL_FIRST_PIN + 11
    level, shift = {}, 0
    latches, phases = [], []
    for cyc, gpio, lev in zip(edges.cycle.tolist(), edges.gpio.tolist(), edges.level.tolist()):
        rose = lev == 1 and level.get(gpio) == 0
        level[gpio] = lev
        if gpio == srclk and rose:  # shifting starts before the run: word 0 is in place at edge 0
            shift = ((shift << 1) | (level.get(ser) == 1)) & 0xFFFF
        if cyc < first_cycle:
            continue
        if gpio == rclk and rose:
            latches.append((cyc, shift))
        elif PANEL_FIRST_PIN <= gpio < PANEL_FIRST_PIN + TC.PHASE_BITS:
            pattern = sum(1 << i for i in range(TC.PHASE_BITS) if level.get(PANEL_FIRST_PIN + i) == 1)
            if phases and phases[-1][0] == cyc:
                phases[-1] = (cyc, pattern)  # one step sets all eight pins in the same cycle
            else:
                phases.append((cyc, pattern))
    return latches, phases


def test_timecode_panel_shows_each_strobe_s_code_and_phase(emu, board):
    """The panel's two state machines, fed by DMA rings, against firmware_proto.timecode."""
    n = 12
    cfg = board.configure(rate_hz=500, count=n, channels=range(6), timecode=True)
    board.start()
    assert len(list(board.strobes(timeout=HOST_TIMEOUT_S))) == n
    board.ping()  # the panel blanks a period after the last strobe; the ping outlasts that
    start = sync_rise(emu)
    rising, _ = run_edges(emu, start)
    ref = rising[0]  # CH0: the reference line (all delays 0)
    latches, phases = panel_from_edges(emu.edges(), start)
    # Code: word k latched at edge k, within a few cycles of it; then the panel blanks.
    assert [w for _, w in latches[:n]] == [TC.code_word(k) for k in range(n)]
    assert all(0 <= c - r <= 8 for (c, _), r in zip(latches, ref))
    assert latches[n:] and latches[n][1] == 0, "the code LEDs were not blanked after the run"
    # Phase: in every period steps 1 .. 255 in order, phase_step_cycles apart.
    step = TC.phase_step_cycles(cfg["period_ns"], SYS_HZ)
    expected = [TC.phase_pattern(i) for i in range(1, TC.PHASE_STEPS)]
    for k in range(n - 1):
        inside = [(c, p) for c, p in phases if ref[k] + 8 < c < ref[k + 1]]
        assert [p for _, p in inside] == expected, f"period {k}: phase patterns out of order"
        assert set(np.diff([c for c, _ in inside]).tolist()) == {step}, f"period {k}: uneven steps"


def test_garbage_on_the_link_then_ping_is_answered(board):
    before = board.status().bad_frames
    rng = np.random.default_rng(5)
    for _ in range(3):
        board.transport.write(rng.integers(0, 256, 300, dtype=np.uint8).tobytes() + b"\x00")
    pong = board.ping()
    assert pong.rtt_us > 0
    assert board.status().bad_frames > before


@pytest.mark.long  # 2 s of board time: a minute or so of the emulator on a loaded machine
def test_the_firmware_stops_a_run_its_host_left_at_the_watchdog_timeout(emu, board):
    """The host starts a run with bare frames (no client keep-alive) and then sends nothing: the
    lines stop (SYNC falls) the watchdog's timeout after the last host bytes reached the board."""
    board.stop()  # the client's own run (a count run of an earlier test) is over: its keep-alive ends
    time.sleep(1.0)
    runs_before = len(emu.edges().rising(SYNC_PIN))
    board.transport.write(P.make("CONFIGURE", 0x7001, period_ns=5_000_000, pulse_ns=100_000, channel_mask=1,
                                 mode=P.MODE_CONTINUOUS, count=0, timecode=0, delays_ns=[]))
    board.transport.write(P.make("START", 0x7002, at_us=0))
    deadline = time.monotonic() + 20 * HOST_TIMEOUT_S
    while True:
        edges = emu.edges()
        rises, falls = edges.rising(SYNC_PIN), edges.falling(SYNC_PIN)
        if len(rises) > runs_before and len(falls) and falls[-1] > rises[-1]:
            break
        assert time.monotonic() < deadline, "the lines never stopped"
        time.sleep(1.0)
    last_host = max(e["cycle"] for e in emu.events if e.get("event") == "host-bytes")
    stopped_after_us = (falls[-1] - last_host) * US_PER_CYCLE
    # The timeout, plus at most one pass of the main loop (a few ms even while it strobes).
    assert C.WATCHDOG_US <= stopped_after_us <= C.WATCHDOG_US + 20_000, stopped_after_us
    assert board.status().state == "IDLE"
    list(board.read_strobes(timeout=0))  # this run's strobes: not the next test's


@pytest.mark.long  # 3 s of board time at 2 kHz
def test_a_2khz_run_keeps_the_firmware_serving_and_accounts_for_every_strobe(emu, board):
    """At 2 kHz the board cannot send every strobe (firmware/README.md, "Timestamps"), but it
    must not fail: its event queue once outgrew the heap here and MemoryError ended the firmware."""
    before = board.status()
    board.configure(rate_hz=2000, channels=[0])
    board.start()
    got = []
    while not got or got[-1].t_board_us - got[0].t_board_us < 3_000_000:
        got += board.read_strobes(timeout=HOST_TIMEOUT_S)
    board.stop()
    got += list(board.strobes(timeout=HOST_TIMEOUT_S))
    st = board.status()
    assert st.state == "IDLE" and "MemoryError" not in emu.console_tail()
    seqs = [s.seq for s in got]
    assert seqs == sorted(set(seqs)) and seqs[-1] < st.strobes
    # Every edge of the run is a strobe the host received, one the board's queue dropped, or
    # an overrun: sequence numbers all accounted for.
    sent = st.events_sent - before.events_sent
    lost, overruns = st.events_lost - before.events_lost, st.overruns - before.overruns
    assert len(got) == sent and st.strobes == sent + lost + overruns


def test_sim_url_opens_the_emulated_board():
    if PROBLEM:
        pytest.fail(PROBLEM)
    with TriggerBoard.open("sim://?board=emulated", timeout=HOST_TIMEOUT_S) as board:
        assert board.transport.description.startswith("sim://?board=emulated")
        assert board.info.clock_hz == SYS_HZ
        assert board.ping().rtt_us > 0


def test_emulated_sim_url_takes_no_mock_options():
    with pytest.raises(BadURL, match="no other options"):
        TriggerBoard.open("sim://?board=emulated&ppm=20")
    with pytest.raises(BadURL, match="mock or emulated"):
        TriggerBoard.open("sim://?board=fpga")
