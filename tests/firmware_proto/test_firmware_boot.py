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
