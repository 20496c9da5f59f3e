"""mocap-rig trigger board firmware: the main loop (MicroPython on an RP2040).

Copied to the board as /main.py beside /pio.py, /transport.py and the package
/firmware_proto (see README.md). Bytes from the host go to the core, the core's
commands go to the PIO, edge timestamps go back to the core, the core's output
goes to the host. Nothing here prints: stdout carries the protocol.

Leaving the firmware: Ctrl-C works during the first BOOT_GRACE_MS after reset
(so mpremote can break in); later, press BOOTSEL while no run is active. An
unexpected exception is written to /crash.txt and the board drops to the REPL.
"""

import binascii
import sys
import time

import machine
import micropython
import rp2

from firmware_proto import core as C
from firmware_proto import pio_timing
from firmware_proto import protocol as P

import pio
import transport

BOOT_GRACE_MS = 1000
SPIN_US = 2000  # busy-wait this close to a scheduled start, for a start within a few µs
OUT_BACKLOG = 1024  # take the core's output only while less than this waits for USB
IDLE_POLL_MS = 250  # BOOTSEL poll interval while idle (reading it stalls flash briefly)


class Run:
    """A run in progress: its timing, when it starts, and edge bookkeeping."""

    def __init__(self, timing, at_us, count):
        self.timing = timing
        self.at_us = at_us  # board µs; 0 = now
        self.count = count  # 0 = continuous
        self.fired = False
        self.last_us = 0  # board time of the last edge accounted for

    def period_us(self):
        return (self.timing.period_ps + 500000) // 1000000


def execute(cmd, core, strober):
    """One core command on the hardware; returns the new Run or None."""
    if cmd[0] != "start":
        strober.stop()  # "stop" and "reset"
        return None
    cfg, at_us = cmd[1], cmd[2]
    try:
        timing = strober.prepare(cfg, machine.freq())
    except (ValueError, OSError):
        # START was ACKed for a config the PIO cannot run (pulse within a few
        # cycles of the period, or a state machine taken); the core has no way
        # to NACK it now, so it goes back to IDLE, which STATUS shows.
        core.state = P.STATE_IDLE
        return None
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


def collect_edges(run, core, strober, ext):
    """Edge timestamps -> core.strobe; edges without one -> core.overrun."""
    done = run.count and strober.done()  # before draining: the last IRQ precedes it
    while True:
        raw = strober.pop()
        if raw < 0:
            break
        t = ext.extend(raw) - strober.ref_delay_us  # the edge's delay-0 instant
        for _ in range(pio_timing.missed_edges(run.last_us, t, run.timing.period_ps)):
            core.overrun()
        core.strobe(t)
        run.last_us = t
    if done:
        # The hardware made all count edges; the ones never timestamped are overruns.
        for _ in range((run.count - core.seq) if core.state != P.STATE_IDLE else 0):
            core.overrun()


def serve(link, strober):
    ext = C.WrapExtender(30)  # time.ticks_us() wraps every 2**30 µs

    def now():
        return ext.extend(time.ticks_us())

    def check(cfg):
        # Refuse at CONFIGURE what the PIO cannot run, rather than failing after START's ACK.
        try:
            pio_timing.plan(machine.freq(), cfg["period_ns"], cfg["pulse_ns"], cfg["delays_ns"][:strober.channels])
        except ValueError as exc:
            return str(exc)
        return None

    core = C.BoardCore(board_id=b"mocap-rig-" + binascii.hexlify(machine.unique_id()),
                       channels=strober.channels, clock_hz=machine.freq(), clock=now, validate=check)
    core.announce()
    try:
        led = machine.Pin("LED", machine.Pin.OUT)
    except (TypeError, ValueError):
        led = None
    bootsel = getattr(rp2, "bootsel_button", None)  # absent from older MicroPython
    run = None
    next_poll = time.ticks_ms()
    while True:
        if run is not None and run.fired:
            collect_edges(run, core, strober, ext)  # edges first: they precede a STOP read now
        data = link.read()
        if data:
            core.receive(data, now())
        core.tick(now())
        for cmd in core.take_commands():
            run = execute(cmd, core, strober)
        if run is not None and not run.fired and now() >= run.at_us - SPIN_US:
            fire(run, strober, ext)
        if link.backlog() < OUT_BACKLOG:
            link.write(core.take_output())
        link.flush()
        if led is not None:
            led.value(run is not None)
        if run is None and time.ticks_diff(time.ticks_ms(), next_poll) >= 0:
            next_poll = time.ticks_add(time.ticks_ms(), IDLE_POLL_MS)
            if bootsel is not None and bootsel():
                return


def main():
    micropython.alloc_emergency_exception_buf(128)
    time.sleep_ms(BOOT_GRACE_MS)
    strober = pio.Strober()
    link = transport.CdcTransport()
    try:
        serve(link, strober)
    except Exception as exc:
        with open("/crash.txt", "w") as f:
            sys.print_exception(exc, f)
    finally:
        strober.stop()
        link.close()


main()
