"""The firmware from reset, on a simulated RP2040 (rp2_device): main.py, pio.py, leds.py and
transport.py run unchanged, with a host on the USB CDC port that behaves as
host_sdk.board.TriggerBoard.open does at plug-in."""

from firmware_proto import protocol as P

from rp2_device import COMPILE_US, Rp2Device

STROBE_GPIOS = list(range(2, 10))
SYNC_GPIO = 10


def hello(req):
    return P.make("HELLO", req, major=P.PROTOCOL_MAJOR, minor=P.PROTOCOL_MINOR)


def host_opens(dev, t0_us, timeout_us=1_000_000, attempts=3):
    """TriggerBoard.open: HELLO, and again after each timeout (timeout=1.0, retries=2)."""
    for k in range(attempts):
        dev.host_send(t0_us + k * timeout_us, hello(k + 1))


def replies(dev):
    return list(P.Decoder().feed(bytes(dev.host_rx)))


def answered(dev):
    """Host request ids the board answered with INFO."""
    return [m.req for m in replies(dev) if m.name == "INFO" and m.req]


def test_hello_frames_start_with_the_interrupt_character():
    # Why the firmware must disable Ctrl-C: COBS puts the distance to the first zero first.
    assert all(hello(req)[0] == 0x03 for req in range(1, 200))


def test_a_host_that_sends_hello_at_plug_in_gets_an_answer():
    dev = Rp2Device()
    host_opens(dev, COMPILE_US + 1_000)  # the port appears as main.py starts; the host opens it
    dev.bootsel = lambda d: bool(answered(d))  # then leave serve() (BOOTSEL, idle)
    dev.boot()
    assert dev.kbd_raised == 0
    assert answered(dev)[0] == 1  # the first HELLO (the host retried meanwhile: boot takes a second)
    assert replies(dev)[0].name == "INFO" and replies(dev)[0].req == 0  # the boot announcement
    assert dev.events("kbd_intr")[-1][2] == 3  # Ctrl-C is given back on the way out


def test_a_byte_03_before_main_py_s_first_line_costs_one_hello_not_the_board():
    # The CDC driver empties its ring and raises KeyboardInterrupt at the VM's next check.
    dev = Rp2Device()
    host_opens(dev, COMPILE_US + 1)  # just as pyexec turns Ctrl-C on
    dev.bootsel = lambda d: bool(answered(d))
    dev.boot()
    assert dev.kbd_raised == 1
    assert answered(dev)[0] == 2  # the retry


def test_interrupt_off_and_strobe_lines_low_before_anything_slow():
    dev = Rp2Device()
    dev.bootsel = lambda d: True
    dev.boot()
    kinds = [e[1] for e in dev.log]
    first_slow = min(kinds.index(k) for k in ("import", "sleep_ms") if k in kinds)
    assert dev.log[0][1:] == ("kbd_intr", -1)
    driven_low = {e[2] for e in dev.log[:first_slow] if e[1] == "pin" and e[3] == 1 and e[4] == 0}
    assert driven_low >= set(STROBE_GPIOS + [SYNC_GPIO])  # outputs, low: not left to the pads
    for gpio in STROBE_GPIOS + [SYNC_GPIO]:
        assert [v for _, v in dev.levels[gpio]] == [0], gpio  # and never high on the way
    assert dev.events("sleep_ms") == []  # no grace period: nothing waits before serving


def test_repl_pin_held_at_reset_leaves_ctrl_c_working_and_the_lines_low():
    dev = Rp2Device(repl_jumper=True)
    host_opens(dev, 1_000)
    dev.boot()
    assert dev.int_char == 3 and answered(dev) == []
    assert all(dev.level(g) == 0 for g in STROBE_GPIOS + [SYNC_GPIO])
    assert "transport" not in dev.modules or not dev.events("serve")


# ---------------------------------------------------------------- runs on the simulated board


def configure(req, mode=P.MODE_CONTINUOUS, count=0, mask=1, period_ns=1_000_000, pulse_ns=500_000,
              timecode=0):
    return P.make("CONFIGURE", req, period_ns=period_ns, pulse_ns=pulse_ns, channel_mask=mask, mode=mode,
                  count=count, timecode=timecode, delays_ns=[])


def session(dev, t0, *frames, gap_us=5_000):
    """The host sends HELLO, then each frame gap_us after the last; returns when it sends the last."""
    dev.host_send(t0, hello(1))
    t = t0 + 50_000
    for f in frames:
        dev.host_send(t, f)
        t += gap_us
    return t - gap_us


def rises(dev, gpio):
    levels = dev.levels.get(gpio, [])
    return [t for (t, v), (_, prev) in zip(levels[1:], levels) if v == 1 and prev == 0]


T0 = 2_000_000  # the board is serving by then


def test_a_count_run_s_last_pulse_is_as_long_as_the_others():
    dev = Rp2Device()
    dev.edge_period_us, dev.pulse_us = 1000, 500
    t_start = session(dev, T0, configure(2, P.MODE_COUNT, count=5, mask=0x03), P.make("START", 3, at_us=0))
    dev.bootsel = lambda d: d.us > t_start + 300_000
    dev.boot()
    assert [m.name for m in replies(dev) if m.req in (2, 3)] == ["ACK", "ACK"]
    for gpio in (2, 3):
        levels = dev.levels[gpio]
        highs = [(t1 - t0) for (t0, v), (t1, _) in zip(levels, levels[1:]) if v == 1]
        assert highs == [500] * 5, (gpio, highs)  # the fifth was cut to a few µs before
    assert dev.events("forced low") == []
    strobes = [s for m in replies(dev) if m.name == "STROBES" for s in P.strobe_list(m)]
    assert [seq for seq, _ in strobes] == [0, 1, 2, 3, 4]


def test_a_micropython_without_rp2_dma_refuses_every_configure_and_keeps_serving():
    # The strobe timestamps are DMA's (pio.py): without rp2.DMA (before 1.22) no run can start.
    dev = Rp2Device(has_dma=False, version=(1, 21, 0))
    t_end = session(dev, T0, configure(2, timecode=1), P.make("START", 3, at_us=0),
                    configure(4, timecode=0), P.make("START", 5, at_us=0), P.make("PING", 6, host_time=1))
    dev.bootsel = lambda d: d.us > t_end + 300_000
    dev.boot()
    assert dev.files == {}  # no /crash.txt
    by_req = {m.req: m for m in replies(dev) if m.req}
    for req in (2, 4):
        assert by_req[req].name == "NACK" and by_req[req].code == P.ERR_BAD_VALUE
        assert b"MicroPython 1.22.0 or later" in by_req[req].reason and b"runs 1.21.0" in by_req[req].reason
    for req in (3, 5):
        assert by_req[req].name == "NACK" and by_req[req].code == P.ERR_NOT_CONFIGURED
    assert by_req[6].name == "PONG" and rises(dev, 2) == []


def test_a_host_that_stops_reading_loses_no_edge_and_gets_every_strobe_at_its_edge_s_time():
    # The host keeps the port open (DTR) but reads nothing for 300 ms: the CDC FIFO fills, and
    # a write waits for room (transport.py) while the DMA ring keeps stamping the edges.
    dev = Rp2Device()
    dev.edge_period_us, dev.pulse_us = 1000, 200
    t_start = session(dev, T0, configure(2, pulse_ns=200_000), P.make("START", 3, at_us=0))
    dev.host_send(t_start + 100_000, b"")
    stall = (t_start + 100_000, t_start + 400_000)
    t_stop = t_start + 600_000
    dev.host_send(t_stop, P.make("STOP", 4) + P.make("GET_STATUS", 5))
    original = dev.advance

    def advance(us):
        dev.host_reading = not stall[0] <= dev.us < stall[1]
        original(us)

    dev.advance = advance
    dev.bootsel = lambda d: d.us > t_stop + 300_000
    dev.boot()
    assert dev.events("tx timeout") == []
    (status,) = [m for m in replies(dev) if m.name == "STATUS"]
    assert status.overruns == 0 and status.events_lost == 0
    strobes = [s for m in replies(dev) if m.name == "STROBES" for s in P.strobe_list(m)]
    assert len(strobes) == status.strobes == len(rises(dev, 2)) > 550
    assert [seq for seq, _ in strobes] == list(range(len(strobes)))
    assert [t for _, t in strobes] == rises(dev, 2)  # the stamps are the edges' µs


def test_the_led_is_written_on_a_change_only_and_no_pio_text_is_assembled_in_a_run():
    dev = Rp2Device(pico_w=True)
    t_end = session(dev, T0, configure(2, mask=0x0F), P.make("START", 3, at_us=0), P.make("STOP", 4),
                    configure(5, mask=0x03, timecode=1), P.make("START", 6, at_us=0), P.make("STOP", 7))
    dev.bootsel = lambda d: d.us > t_end + 300_000
    dev.boot()
    assert [m.name for m in replies(dev) if m.req in (3, 4, 6, 7)] == ["ACK"] * 4
    assert dev.led_writes == 4  # on, off, on, off
    assert dev.encodes and all(t < T0 for t, *_ in dev.events("encode"))  # at import only
