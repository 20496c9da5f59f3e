"""mocap-rig trigger board firmware: the main loop (MicroPython on an RP2040).

Copied to the board as /main.py beside /pio.py, /leds.py, /transport.py and the
package /firmware_proto (see README.md). Bytes from the host go to the core, the
core's commands go to the PIO (strobe lines, and the LED timecode panel when a
CONFIGURE asks for it), edge timestamps go back to the core, the core's output
goes to the host. Nothing here prints: stdout carries the protocol.

Boot order matters. USB is up before main.py runs, and a host that finds the
port sends HELLO at once; every HELLO frame starts with the COBS code 0x03,
which MicroPython's CDC receive path turns into KeyboardInterrupt while the
interrupt character is set (it is, from the first line of main.py on). So the
first statement disables it, and the strobe lines are driven low before the
slow part (importing and compiling the modules) rather than left to the pads'
pull-downs.

Leaving the firmware: hold GP28 (REPL_PIN) to GND while the board resets and
main.py returns at once to the REPL, Ctrl-C enabled; or press BOOTSEL while no
run is active. An unexpected exception is written to /crash.txt and the board
drops to the REPL.
"""

import micropython

try:
    micropython.kbd_intr(-1)
except KeyboardInterrupt:
    # A 0x03 that came in before the call above: the CDC driver dropped what it had
    # received (the host sends HELLO again) and raised this after the call returned.
    micropython.kbd_intr(-1)

import machine

STROBE_BASE_PIN = 2  # CH0 = GP2 ... CH7 = GP9
N_STATE_MACHINES = 8  # two PIO blocks of four; pio.py gives strobe channel c state machine c
SYNC_PIN = 10  # start line, driven by the CPU and read by the state machines; leave unconnected
REPL_PIN = 28  # held low at reset: the firmware does not start


def lines_low():
    """Drive every strobe line and SYNC low: a floating input would trigger cameras."""
    return ([machine.Pin(STROBE_BASE_PIN + c, machine.Pin.OUT, value=0) for c in range(N_STATE_MACHINES)],
            machine.Pin(SYNC_PIN, machine.Pin.OUT, value=0))


LINES = lines_low()

import binascii
import sys
import time

import rp2

from firmware_proto import core as C
from firmware_proto import pio_timing
from firmware_proto import protocol as P
from firmware_proto import timecode as TC

import leds
import pio
import transport

# MicroPython releases: the strobe timestamps (pio.py) and the timecode panel need rp2.DMA,
# which came with 1.22.0 (ports/rp2/rp2_dma.c); on an older board every CONFIGURE is NACKed
# with both versions named. BOOTSEL as the way out of serve() needs 1.20 (rp2.bootsel_button).
DMA_MIN_VERSION = (1, 22, 0)

SPIN_US = 2000  # busy-wait this close to a scheduled start, for a start within a few µs
OUT_BACKLOG = 1024  # take the core's output only while less than this waits for USB
IDLE_POLL_MS = 250  # BOOTSEL poll interval while idle (reading it stalls flash briefly)
# Strobes queued for the host while its link is backed up: past this many they are counted as
# lost (STATUS events_lost, a gap the host sees) instead of queued. The core's default of 2048
# grows its queue (a list of tuples) to a 12 KB block that the heap, fragmented by the link's
# buffers, cannot give after a few seconds of a 2 kHz run: a MemoryError ended the firmware.
EVENT_QUEUE = 512
# A STROBES frame goes out once its oldest strobe is this old (or it holds 60). Encoding a frame
# (CRC and COBS, byte by byte in Python) costs the loop about as much whether it holds 2 strobes
# or 20: at the core's default of 1 ms a 2 kHz run made a frame of 2 per pass, and the loop,
# busy encoding them, fell behind the edges (the board's CPU, not its USB link, was the limit).
BATCH_LATENCY_US = 5000


class Run:
    """A run in progress: its timing, when it starts, and edge bookkeeping."""

    def __init__(self, timing, at_us, count):
        self.timing = timing
        self.at_us = at_us  # board µs; 0 = now
        self.count = count  # 0 = continuous
        self.fired = False
        self.last_us = 0  # board time of the last edge accounted for
        self.finish_by = None  # a count run that made its count: stop the lines by this board µs

    def period_us(self):
        return (self.timing.period_ps + 500000) // 1000000


def panel_state_machines(mask):
    """The (phase, code) state machines for the timecode panel: two of channels the run
    leaves disabled, or None when fewer than two are."""
    free = [c for c in range(N_STATE_MACHINES) if not mask >> c & 1]
    return (free[-2], free[-1]) if len(free) >= 2 else None


def check(cfg, channels):
    """CONFIGURE validator for BoardCore: None, or why this board cannot run cfg.

    Refusing here NACKs the CONFIGURE; a START already ACKed can no longer be refused.
    """
    if not hasattr(rp2, "DMA"):
        return ("strobe timestamps need MicroPython %d.%d.%d or later (rp2.DMA); this board runs %s: "
                "flash a newer MicroPython (firmware/README.md)"
                % (DMA_MIN_VERSION + (".".join(str(v) for v in sys.implementation.version[:3]),)))
    hz = machine.freq()
    try:
        pio_timing.plan(hz, cfg["period_ns"], cfg["pulse_ns"], cfg["delays_ns"][:channels])
    except ValueError as exc:
        return str(exc)
    if cfg["timecode"] not in (0, 1):
        return "timecode %d is neither off (0) nor on (1)" % cfg["timecode"]
    if not cfg["timecode"]:
        return None
    if panel_state_machines(cfg["channel_mask"]) is None:
        return ("timecode needs the state machines of two disabled channels: enable at most %d "
                "channels, not %d" % (N_STATE_MACHINES - 2, bin(cfg["channel_mask"]).count("1")))
    try:
        TC.phase_delay_count(cfg["period_ns"], hz)
    except ValueError as exc:
        return str(exc)
    end = TC.phase_end_ns(cfg["period_ns"], hz)
    if cfg["pulse_ns"] >= end:
        return ("timecode: pulse %d ns must end before the panel turns to wait for the next edge, "
                "%d ns after each edge" % (cfg["pulse_ns"], end))
    return None


def start_panel(panel, cfg, timing, strober):
    """Arm the timecode panel on the run's reference line, before the lines fire."""
    mask = cfg["channel_mask"]
    ref = timing.reference_line(mask)  # the panel's time zero is this line's edge
    try:
        panel.start(cfg["period_ns"], strober.base_pin + ref, panel_state_machines(mask), cfg["pulse_ns"])
    except (ValueError, OSError, MemoryError):
        # check() refused the timings the panel cannot follow, so this is a resource taken
        # (DMA channel, PIO memory, RAM for its rings). The strobes matter more than the
        # panel: run without it.
        panel.stop()


def stop_run(strober, panel):
    strober.stop()
    # The last strobe's exposure may still be open: keep the panel lit a period more
    # (panel.poll() blanks it).
    panel.stop(defer_us=panel.period_ns // 1000 + 100)


def execute(cmd, core, strober, panel, run=None, now_us=0):
    """One core command on the hardware; returns the new Run or None (or run, still ending)."""
    if cmd[0] == "stop":
        if len(cmd) > 1 and cmd[1] == "count" and run is not None:
            # The last edge is stamped but its pulse is still high: the state machines end
            # it and report done (strober.done()); finish() stops them then.
            run.finish_by = now_us + 2 * run.period_us() + 1000
            return run
        stop_run(strober, panel)
        return None
    if cmd[0] != "start":  # "reset"
        strober.stop()
        panel.stop()
        return None
    cfg, at_us = cmd[1], cmd[2]
    if panel.running:
        # The last run's panel (its stop deferred) holds state machines this run's channels
        # may take: it lets go of them first.
        panel.stop()
    try:
        timing = strober.prepare(cfg, machine.freq())
    except (ValueError, OSError):
        # START was ACKed for a config the PIO cannot run (pulse within a few
        # cycles of the period, or a state machine taken); the core has no way
        # to NACK it now, so it goes back to IDLE, which STATUS shows.
        core.state = P.STATE_IDLE
        return None
    if cfg["timecode"] == 1:
        start_panel(panel, cfg, timing, strober)
    return Run(timing, at_us, cfg["count"] if cfg["mode"] == P.MODE_COUNT else 0)


def fire(run, strober, ext):
    """Wait out the last µs before the start time, then start the lines."""
    raw = time.ticks_us()
    if run.at_us:
        wait = run.at_us - ext.extend(raw)
        deadline = time.ticks_add(raw, wait if wait > 0 else 0)
        while time.ticks_diff(deadline, time.ticks_us()) > 0:
            pass
    t = ext.extend(time.ticks_us())
    strober.fire()
    run.fired = True
    run.last_us = t - run.period_us()  # a virtual edge one period before the first


def finish(run, strober, panel, now_us):
    """A count run whose count is made: None once its lines are stopped, else run."""
    if not strober.done() and now_us < run.finish_by:
        return run
    stop_run(strober, panel)
    return None


def collect_edges(run, core, strober, ext, panel):
    """Edge timestamps -> core.strobe; edges without one -> core.overrun."""
    done = run.count and strober.done()  # before draining: the last edge's stamp precedes it
    while True:
        raw = strober.pop()
        if raw < 0:
            break
        t = ext.extend(raw) - strober.ref_delay_us  # the edge's delay-0 instant
        for _ in range(pio_timing.missed_edges(run.last_us, t, run.timing.period_ps)):
            core.overrun()
        core.strobe(t)
        if panel.running:
            panel.on_strobe(core.seq - 1)  # counts panel.faults if its DMA fell behind the strobes
        run.last_us = t
    if done:
        # The hardware made all count edges; the ones never timestamped are overruns.
        for _ in range((run.count - core.seq) if core.state != P.STATE_IDLE else 0):
            core.overrun()


def serve(link, strober, panel):
    ext = C.WrapExtender(30)  # time.ticks_us() wraps every 2**30 µs

    def now():
        return ext.extend(time.ticks_us())

    run = None

    def halt():
        # The core ends the run (STOP, or its watchdog) and is about to send the run's last
        # events: the lines stop first, and every edge they made reaches it before that.
        if run is not None and run.fired:
            strober.stop()
            collect_edges(run, core, strober, ext, panel)

    core = C.BoardCore(board_id=b"mocap-rig-" + binascii.hexlify(machine.unique_id()),
                       channels=strober.channels, clock_hz=machine.freq(), clock=now, max_events=EVENT_QUEUE,
                       batch_latency_us=BATCH_LATENCY_US,
                       validate=lambda cfg: check(cfg, strober.channels), halt=halt)
    core.announce()
    try:
        led = machine.Pin("LED", machine.Pin.OUT)
    except (TypeError, ValueError):
        led = None
    bootsel = getattr(rp2, "bootsel_button", None)  # absent from older MicroPython
    lit = False
    next_poll = time.ticks_ms()
    while True:
        if run is not None and run.fired:
            collect_edges(run, core, strober, ext, panel)  # edges first: they precede a STOP read now
        data = link.read()
        if data:
            core.receive(data, now())
        core.tick(now())
        for cmd in core.take_commands():
            run = execute(cmd, core, strober, panel, run, now())
        if run is not None and run.finish_by is not None:
            run = finish(run, strober, panel, now())
        panel.poll()  # a deferred panel stop, when it is due
        if run is not None and not run.fired and now() >= run.at_us - SPIN_US:
            fire(run, strober, ext)
        if link.backlog() < OUT_BACKLOG:
            link.write(core.take_output())
        link.flush()
        if led is not None and lit != (run is not None):
            # Only on a change: the Pico W's LED is behind the radio chip's SPI bus.
            lit = run is not None
            led.value(lit)
        if run is None and time.ticks_diff(time.ticks_ms(), next_poll) >= 0:
            next_poll = time.ticks_add(time.ticks_ms(), IDLE_POLL_MS)
            if bootsel is not None and bootsel():
                return


def repl_requested():
    """True while REPL_PIN is held low (a jumper to GND): stay out of the firmware."""
    pin = machine.Pin(REPL_PIN, machine.Pin.IN, machine.Pin.PULL_UP)
    time.sleep_us(50)  # the pull-up charges the pin's capacitance
    held = pin.value() == 0
    machine.Pin(REPL_PIN, machine.Pin.IN)  # pull-up off again
    return held


def main():
    if repl_requested():
        micropython.kbd_intr(3)
        return
    micropython.alloc_emergency_exception_buf(128)
    pins, sync = LINES
    strober = pio.Strober(STROBE_BASE_PIN, pins, sync)
    # GP11 .. GP22 (TIMECODE.md); leds.TimecodePanel(11, oe_pin=26) if the 595s' /OE is wired
    # to GP26, which keeps the code LEDs dark until the 595s are cleared.
    panel = leds.TimecodePanel(11)
    link = transport.CdcTransport()
    try:
        serve(link, strober, panel)
    except Exception as exc:
        try:
            with open("/crash.txt", "w") as f:
                sys.print_exception(exc, f)
        except OSError:
            # No filesystem to keep it (none mounted, or flash full): the REPL the board drops
            # to is the one place left, so the host's terminal shows what went wrong.
            sys.print_exception(exc)
    finally:
        strober.stop()
        panel.stop()
        link.close()


main()
