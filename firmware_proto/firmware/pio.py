"""PIO strobe generator: one RP2040 state machine per strobe line (board only).

The program and its cycle budget are documented in firmware_proto/pio_timing.py,
which turns a CONFIGURE into the four words each state machine pulls.

Line c is the c-th pin main.py hands over (GP2 + c; main.py drives them low
first thing at boot) and runs on state machine c (PIO0 for lines 0-3, PIO1 for 4-7). Each line gets its own state machine so that its delay is
its own and no state machine ever writes another line's pin; lines with equal
delays are simply phase-locked copies. Every state machine of a run waits on
the SYNC pin, so all leave on the same system clock cycle when the CPU raises
it, across both PIO blocks, and stay in phase because every period is the
same whole number of cycles.

Timestamps: the reference line (smallest delay) raises a hard interrupt at
each rising edge; the handler stores time.ticks_us() in a ring that the main
loop drains. A lost interrupt (flag merged, ring full) shows up as a gap of
whole periods between timestamps, see pio_timing.missed_edges.
"""

import array
import time

import machine
import rp2

from firmware_proto import pio_timing
from firmware_proto import protocol as P

TYPE_CHECKING = False  # MicroPython has no typing module; mypy-rp2.ini makes this true
if TYPE_CHECKING:
    from rp2.asm_pio import *  # noqa: F403  the PIO assembler's names, for the checker

RING = 64  # edge timestamps held for the main loop (power of two not required)


@rp2.asm_pio(set_init=rp2.PIO.OUT_LOW)
def strobe():
    pull()
    mov(x, osr)  # X = D, the line's delay
    pull()
    mov(isr, osr)  # ISR = L, low count
    pull()
    mov(y, osr)  # Y = N, strobes - 1 (count mode)
    pull()  # OSR = H, high count
    wait(1, pin, 0)  # in_base = SYNC
    label("delay")
    jmp(x_dec, "delay")
    wrap_target()
    label("period")
    set(pins, 1)
    irq(rel(0))
    mov(x, osr)
    label("high")
    jmp(x_dec, "high")
    set(pins, 0)
    mov(x, isr)
    label("low")
    jmp(x_dec, "low")
    jmp(pin, "again")  # jmp_pin = SYNC in continuous mode, the line itself in count mode
    jmp(y_dec, "period")
    push(noblock)  # count done: the CPU sees a word in the RX FIFO
    label("done")
    jmp("done")
    label("again")
    nop()
    wrap()


# Instructions the CPU runs on the strobe state machines (no side-set), assembled once here:
# StateMachine.exec(str) would run the assembler, an exec() of the text, at every call.
_IRQ_CLEAR = rp2.asm_pio_encode("irq(clear, rel(0))", 0)
_SET_PINS_LOW = rp2.asm_pio_encode("set(pins, 0)", 0)


class Strober:
    """The strobe lines: prepare() a run, fire() it, pop() edge times, stop()."""

    def __init__(self, base_pin, pins, sync):
        """base_pin: GPIO number of line 0; pins: the lines' machine.Pin outputs (GPIO
        base_pin + c), already driven low; sync: the SYNC pin, an output driven low."""
        self.channels = min(len(pins), P.MAX_CHANNELS)
        self.base_pin = base_pin
        self.pins = pins[:self.channels]
        self.sync = sync
        self._ring = array.array("i", [0] * RING)
        self._head = 0
        self._tail = 0
        self._sms = []  # type: list[rp2.StateMachine]
        self._ref = None  # type: rp2.StateMachine | None
        self.timing = None
        self.ref_delay_us = 0

    def prepare(self, cfg, sys_hz):
        """Load the state machines for a CONFIGURE dict; they wait for fire().

        Returns the pio_timing.Timing. Raises ValueError (timing the PIO
        cannot do) or OSError/ValueError from rp2 (state machine or program
        memory taken, e.g. by the Pico W's radio driver).
        """
        self.stop()
        timing = pio_timing.plan(sys_hz, cfg["period_ns"], cfg["pulse_ns"], cfg["delays_ns"][:self.channels])
        mask = cfg["channel_mask"]
        ref = timing.reference_line(mask)
        count = cfg["count"] if cfg["mode"] == P.MODE_COUNT else 0
        try:
            for c in range(self.channels):
                if not mask >> c & 1:
                    continue
                pin = self.pins[c]
                sm = rp2.StateMachine(c)
                sm.init(strobe, set_base=pin, in_base=self.sync, jmp_pin=pin if count else self.sync)
                sm.exec(_IRQ_CLEAR)  # a flag left from an earlier run would fire at once
                self._sms.append(sm)
                for word in timing.fifo_words(c, count):
                    sm.put(word)
            self._head = self._tail = 0
            self._ref = rp2.StateMachine(ref)
            self._ref.irq(self._edge, hard=True)
            for sm in self._sms:
                sm.active(1)  # each pulls its words and waits for SYNC
        except Exception:
            self.stop()
            raise
        self.timing = timing
        self.ref_delay_us = timing.delay_us(ref)
        return timing

    def fire(self):
        """Start the prepared run: every state machine leaves its wait now."""
        self.sync.value(1)

    def done(self):
        """True once every line of a count run has made its last pulse, low phase included
        (each state machine pushes a word then, see strobe())."""
        if not self._sms:
            return False
        for sm in self._sms:
            if not sm.rx_fifo():
                return False
        return True

    def pop(self):
        """The oldest unread edge timestamp (raw ticks_us), or -1."""
        t = self._tail
        if t == self._head:
            return -1
        value = self._ring[t]
        self._tail = (t + 1) % RING
        return value

    def stop(self):
        """Stop every line now and drive it low; safe to call at any time."""
        self.sync.value(0)
        if self._ref is not None:
            self._ref.irq(None)
        for sm in self._sms:
            sm.active(0)
            sm.exec(_SET_PINS_LOW)  # a line stopped mid-pulse would stay high
        self._sms = []
        self._ref = None
        self.timing = None

    def _edge(self, sm):
        # Hard IRQ: no allocation. A full ring drops the edge; the main loop
        # sees the gap and counts it as an overrun.
        t = time.ticks_us()
        h = self._head
        n = (h + 1) % RING
        if n != self._tail:
            self._ring[h] = t  # type: ignore[call-overload]  # ticks_us() is a small int; the stubs type it apart
            self._head = n
