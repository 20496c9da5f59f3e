"""PIO strobe generator: one RP2040 state machine per strobe line (board only).

The program and its cycle budget are documented in firmware_proto/pio_timing.py,
which turns a CONFIGURE into the four words each state machine is loaded with.

Line c is the c-th pin main.py hands over (GP2 + c; main.py drives them low
first thing at boot) and runs on state machine c (PIO0 for lines 0-3, PIO1 for 4-7). Each line gets its own state machine so that its delay is
its own and no state machine ever writes another line's pin; lines with equal
delays are simply phase-locked copies. Every state machine of a run waits on
the SYNC pin, so all leave on the same system clock cycle when the CPU raises
it, across both PIO blocks, and stay in phase because every period is the
same whole number of cycles.

Timestamps come from hardware, not from an interrupt handler: two cycles after
its rising edge each state machine pushes a word to its RX FIFO. The reference
line's (smallest delay) RX DREQ paces DMA channel `pop`, which takes the word
and chains to channel `stamp`, which copies the timer's raw µs count
(TIMERAWL) into a ring in RAM and chains back to `pop`. So each edge's time is
latched within a few system clock cycles of the edge (the chain's bus
transfers; no CPU involved), and the main loop drains the ring at its leisure:
it sees up to STAMP_RING edges however late it looks, and any it missed
beyond that as a gap of whole periods (pio_timing.missed_edges). This is the
chip's documented behaviour: a DREQ-paced channel, CHAIN_TO, a write ring
(RING_SEL), TREQ permanent for the chained copy; TIMERAWL reads without the
TIMELR/TIMEHR latch, so the CPU's own time reads are undisturbed.
"""

import array

import machine
import rp2
import uctypes

from firmware_proto import pio_timing
from firmware_proto import protocol as P

TYPE_CHECKING = False  # MicroPython has no typing module; mypy-rp2.ini makes this true
if TYPE_CHECKING:
    from rp2.asm_pio import *  # noqa: F403  the PIO assembler's names, for the checker

STAMP_RING = 1024  # edge timestamps the DMA keeps (a power of two: the DMA's ring wrap)
_RING_BITS = 12  # log2 of the ring's bytes
_TICKS_MASK = (1 << 30) - 1  # time.ticks_us()'s period, so stamps extend as its values do
_TIMERAWL = 0x40054028  # TIMER base + TIMERAWL: the µs counter's low word, no latch
_PIO_BASE = (0x50200000, 0x50300000)
_RXF0 = 0x020
_PIO_IRQ = 0x030  # PIO IRQ flags 0..7; a count run's state machine c sets flag c % 4 when done
_TREQ_PERMANENT = 0x3F
_DREQ_PIO_RX0 = (4, 12)  # DREQ_PIO0_RX0, DREQ_PIO1_RX0


@rp2.asm_pio(set_init=rp2.PIO.OUT_LOW)
def strobe():
    # Loaded by Strober.prepare() through exec, not by the program: X = D, ISR = L, Y = N,
    # OSR = H (pio_timing.fifo_words).
    wait(1, pin, 0)  # in_base = SYNC
    label("delay")
    jmp(x_dec, "delay")
    wrap_target()
    label("period")
    set(pins, 1)
    mov(x, isr)
    push(noblock)  # the edge's word: paces the timestamp DMA (ISR is cleared, even when full)
    mov(isr, x)  # ISR = L again
    mov(x, osr)
    label("high")
    jmp(x_dec, "high")
    set(pins, 0)
    mov(x, isr)
    label("low")
    jmp(x_dec, "low")
    jmp(pin, "again")  # jmp_pin = SYNC in continuous mode, the line itself in count mode
    jmp(y_dec, "period")
    irq(rel(0))  # count done: the CPU reads the flag (Strober.done)
    label("done")
    jmp("done")
    label("again")
    nop()
    wrap()


# Instructions the CPU runs on the strobe state machines (no side-set), assembled once here:
# StateMachine.exec(str) would run the assembler, an exec() of the text, at every call.
_IRQ_CLEAR = rp2.asm_pio_encode("irq(clear, rel(0))", 0)
_SET_PINS_LOW = rp2.asm_pio_encode("set(pins, 0)", 0)
# What each of the four words pulled goes to, in the order of pio_timing.fifo_words (the last
# stays in the OSR): the registers are loaded before the state machine runs, the pattern of
# pico-examples' pio_pwm_set_period, which leaves the program's memory to the loops.
_PULL = rp2.asm_pio_encode("pull()", 0)
_LOAD = (rp2.asm_pio_encode("mov(x, osr)", 0), rp2.asm_pio_encode("mov(isr, osr)", 0),
         rp2.asm_pio_encode("mov(y, osr)", 0))


def _aligned_ring():
    """RAM for STAMP_RING words at an address aligned to its size, as the DMA ring wrap
    needs: (keep-alive, address)."""
    size = 4 * STAMP_RING
    raw = bytearray(2 * size)
    base = uctypes.addressof(raw)
    return raw, base + (-base) % size


class Strober:
    """The strobe lines: prepare() a run, fire() it, pop() edge times, stop()."""

    def __init__(self, base_pin, pins, sync):
        """base_pin: GPIO number of line 0; pins: the lines' machine.Pin outputs (GPIO
        base_pin + c), already driven low; sync: the SYNC pin, an output driven low."""
        self.channels = min(len(pins), P.MAX_CHANNELS)
        self.base_pin = base_pin
        self.pins = pins[:self.channels]
        self.sync = sync
        self._ring_keep, self._ring = _aligned_ring()  # the same RAM every run
        self._sink = array.array("I", [0])  # where `pop` puts the word it takes from the FIFO
        self._head = 0  # ring index the stamp channel writes next, as last read
        self._tail = 0  # ring index pop() reads next
        self._sms = []  # type: list[rp2.StateMachine]
        self._dma = []  # type: list[rp2.DMA]  # [pop, stamp] while a run is armed
        self._enabled = 0  # the run's channel mask
        self.timing = None
        self.ref_delay_us = 0

    def prepare(self, cfg, sys_hz):
        """Load the state machines for a CONFIGURE dict; they wait for fire().

        Returns the pio_timing.Timing. Raises ValueError (timing the PIO
        cannot do) or OSError/ValueError from rp2 (state machine, program
        memory or DMA channel taken, e.g. by the Pico W's radio driver).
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
                sm.exec(_IRQ_CLEAR)  # a flag left from an earlier run would read as done
                self._sms.append(sm)
                words = timing.fifo_words(c, count)
                for i in range(4):
                    sm.put(words[i])
                    sm.exec(_PULL)
                    if i < 3:
                        sm.exec(_LOAD[i])
            self._enabled = mask
            self._arm(ref)
            for sm in self._sms:
                sm.active(1)  # each waits for SYNC
        except Exception:
            self.stop()
            raise
        self.timing = timing
        self.ref_delay_us = timing.delay_us(ref)
        return timing

    def _arm(self, ref):
        """The DMA pair that stamps each word state machine ref pushes (module docstring)."""
        block, sm = ref // 4, ref % 4
        pop = rp2.DMA()
        self._dma.append(pop)  # stop() closes what was had, should the second one fail
        stamp = rp2.DMA()
        self._dma.append(stamp)
        pop_ch = pop.channel  # type: ignore[attr-defined]  # rp2_dma.c has it; the stubs not
        stamp_ch = stamp.channel  # type: ignore[attr-defined]
        stamp.config(read=_TIMERAWL, write=self._ring, count=1, trigger=False,
                     ctrl=stamp.pack_ctrl(inc_read=False, inc_write=True, ring_size=_RING_BITS, ring_sel=True,
                                          treq_sel=_TREQ_PERMANENT, chain_to=pop_ch))
        pop.config(read=_PIO_BASE[block] + _RXF0 + 4 * sm, write=self._sink, count=1, trigger=True,
                   ctrl=pop.pack_ctrl(inc_read=False, inc_write=False, treq_sel=_DREQ_PIO_RX0[block] + sm,
                                      chain_to=stamp_ch))
        self._head = self._tail = 0

    def _stamped(self):
        """Ring index the stamp channel writes next: its write address, which the DMA
        advances (and wraps) with every stamp."""
        return (self._dma[1].write - self._ring) >> 2 & (STAMP_RING - 1)  # type: ignore[attr-defined]  # rp2_dma.c has it; the stubs not

    def fire(self):
        """Start the prepared run: every state machine leaves its wait now."""
        self.sync.value(1)

    def done(self):
        """True once every line of a count run has made its last pulse, low phase included
        (each state machine sets its IRQ flag then, see strobe())."""
        if not self._sms:
            return False
        flags = (machine.mem32[_PIO_BASE[0] + _PIO_IRQ], machine.mem32[_PIO_BASE[1] + _PIO_IRQ])
        for c in range(self.channels):
            if self._enabled >> c & 1 and not flags[c // 4] >> (c % 4) & 1:
                return False
        return True

    def pop(self):
        """The oldest unread edge timestamp (raw µs, as time.ticks_us() counts), or -1."""
        t = self._tail
        if t == self._head:
            if len(self._dma) == 2:
                self._head = self._stamped()
            if t == self._head:
                return -1
        value = machine.mem32[self._ring + 4 * t] & _TICKS_MASK
        self._tail = (t + 1) & (STAMP_RING - 1)
        return value

    def stop(self):
        """Stop every line now and drive it low; safe to call at any time. Edges stamped
        before it are still there for pop()."""
        self.sync.value(0)
        for sm in self._sms:
            sm.active(0)
            sm.exec(_SET_PINS_LOW)  # a line stopped mid-pulse would stay high
        if len(self._dma) == 2:
            # The last edge's stamp lands a few cycles after it, long before this line runs.
            self._head = self._stamped()
        for dma in self._dma:
            dma.active(0)
            dma.close()
        self._dma = []
        self._sms = []
        self._enabled = 0
        self.timing = None
