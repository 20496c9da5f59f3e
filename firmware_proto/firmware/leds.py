"""LED timecode panel driver for the RP2040 (MicroPython; runs only on the board).

What the LEDs show is firmware_proto.timecode; wiring and parts are in TIMECODE.md. Two PIO
state machines and two DMA channels drive the panel, with no CPU work per strobe:

- phase SM (5 instructions): waits for a rising edge of the reference strobe line, then
  steps through the 256 phase patterns, one DMA word per step (gray(i) on the 8 phase LEDs
  and a "more steps" flag on a spare pin that it reads back with jmp pin), D + 4 cycles a
  step. The last step holds until the next edge, so period and phase never drift apart.
- code SM (6 instructions): shifts the next 16-bit word (code, parity, reference LED) into
  two 74HCT595 while the current period runs and latches it (RCLK) at the next rising edge
  of the reference line. Its DMA ring holds the words of sequence numbers 0 .. 255, which
  repeat for ever, so word k is latched at edge k exactly, overruns included.

Each follows the reference line itself: no IRQ flag, no shared block, nothing from the
strobe program. 5 + 6 = 11 instructions fit in a PIO block beside the 21 of pio.strobe, so
the two state machines can be any two whose strobe channels a run leaves disabled. Both
panel changes come 3 to 4 system clock cycles (32 ns at 125 MHz) after the reference edge,
plus the 595's propagation delay for the code LEDs.

Pins, from first_pin (GP11 on the mocap-rig board): +0 .. +7 phase LEDs 0 .. 7 (through
MOSFETs), +8 the "more steps" flag (no connection; a test point), +9 SER, +10 SRCLK,
+11 RCLK of the 595 chain; oe_pin, if wired, is the chain's /OE (pulled up on the board).
"""

import time

import machine
import rp2
import uctypes

from firmware_proto import timecode as TC

TYPE_CHECKING = False  # MicroPython has no typing module; mypy-rp2.ini makes this true
if TYPE_CHECKING:
    from rp2.asm_pio import *  # noqa: F403  the PIO assembler's names, for the checker

_PIO_BASE = (0x50200000, 0x50300000)
_TXF0 = 0x010
_RING_BYTES = TC.PHASE_STEPS * 4  # 256 words; the code ring also has 256 (CODE_MOD) words
_RING_BITS = 10  # DMA ring wrap: 2**10 bytes
_COUNT = 0xFFFFFFFF  # DMA transfers: 99 days of phase steps at 500 Hz
_LOW = rp2.PIO.OUT_LOW
_N_PINS = TC.PHASE_BITS + 4


@rp2.asm_pio(out_init=[_LOW] * (TC.PHASE_BITS + 1), out_shiftdir=rp2.PIO.SHIFT_RIGHT,
             autopull=True, pull_thresh=TC.PHASE_BITS + 1, fifo_join=rp2.PIO.JOIN_TX)
def _phase_program():
    # in_base = reference strobe line, jmp_pin = the flag pin; ISR = D, loaded by start().
    # No "wait 0": the last step ends after the reference pulse (start() checks pulse_ns).
    wrap_target()
    wait(1, pin, 0)  # rising edge: step 0
    label("step")
    out(pins, 9)  # pattern and more-steps flag (autopull: one DMA word per step)
    mov(y, isr)
    label("delay")
    jmp(y_dec, "delay")
    jmp(pin, "step")  # D + 4 cycles a step; the last one holds until the next edge
    wrap()


@rp2.asm_pio(out_init=_LOW, sideset_init=[_LOW, _LOW], out_shiftdir=rp2.PIO.SHIFT_LEFT,
             pull_thresh=TC.SHIFT_BITS, fifo_join=rp2.PIO.JOIN_TX)
def _code_program():
    # out pin = SER; side-set bit 0 = SRCLK, bit 1 = RCLK; in_base = reference strobe line.
    wrap_target()
    pull(block).side(0)  # the next strobe's word, MSB first (DMA keeps the FIFO full)
    label("bit")
    out(pins, 1).side(0)[7]  # SER set up 64 ns before ...
    jmp(not_osre, "bit").side(1)[7]  # ... SRCLK rises; 16 bits (pull_thresh) then on
    wait(0, pin, 0).side(0)  # the reference pulse of the last edge is over
    wait(1, pin, 0).side(0)  # the edge of this word's strobe
    nop().side(2)[7]  # RCLK rises: the code LEDs change
    wrap()


# Instructions the CPU runs on the phase state machine (no side-set), assembled once here:
# StateMachine.exec(str) would run the assembler, an exec() of the text, at every call.
_MOV_OSR_NULL = rp2.asm_pio_encode("mov(osr, null)", 0)
_OUT_NULL_32 = rp2.asm_pio_encode("out(null, 32)", 0)
_OUT_ISR_32 = rp2.asm_pio_encode("out(isr, 32)", 0)


def _aligned_ring(words):
    """RAM holding words at a 1 KB-aligned address, for a DMA ring: (keep-alive, address)."""
    raw = bytearray(2 * _RING_BYTES)
    base = uctypes.addressof(raw)
    addr = base + (-base) % _RING_BYTES
    for i in range(len(words)):
        machine.mem32[addr + 4 * i] = words[i]
    return raw, addr


class TimecodePanel:
    """The LED timecode panel on GPIO first_pin .. first_pin + 11 (and oe_pin, if wired)."""

    def __init__(self, first_pin, oe_pin=None):
        self.first_pin = first_pin
        self._pins = [machine.Pin(first_pin + i, machine.Pin.OUT, value=0) for i in range(_N_PINS)]
        self._oe = None if oe_pin is None else machine.Pin(oe_pin, machine.Pin.OUT, value=1)
        self._sms = []  # type: list[rp2.StateMachine]
        self._dma = []  # type: list[rp2.DMA]
        self._rings = None  # (phase, code): each (keep-alive, address), made at the first start
        self._stop_at = None
        self.period_ns = 0
        self.faults = 0  # on_strobe found the panel behind the strobes
        self.running = False
        self._blank()
        if self._oe is not None:
            self._oe.value(0)

    # ------------------------------------------------------------ main-loop API

    def start(self, period_ns, ref_pin, state_machines, pulse_ns=0):
        """Arm the panel for a run; call before the strobe state machines can fire.

        period_ns, pulse_ns: the run's CONFIGURE values. ref_pin: GPIO of the reference
        strobe line (pio_timing.reference_line: the enabled line with the smallest delay);
        the panel's time zero is that line's edge. state_machines: two global SM numbers
        (0 .. 7) of channels this run leaves disabled, (phase, code). ValueError if the
        period is too short for the panel (12.4 µs at 125 MHz) or the pulse too long.
        """
        if self.running or self._stop_at is not None:
            self._halt()
        hz = machine.freq()
        delay = TC.phase_delay_count(period_ns, hz)
        if pulse_ns >= TC.phase_end_ns(period_ns, hz):
            raise ValueError("pulse %d ns leaves the panel no time to see the line fall before the next "
                             "edge; keep it under %d ns" % (pulse_ns, TC.phase_end_ns(period_ns, hz)))
        phase_id, code_id = state_machines
        ref = machine.Pin(ref_pin)  # a strobe output read back: no mode change
        first = self._pins[0]
        # Divider 1: whole-cycle steps. StateMachine() hands the pins to the PIO.
        ph = rp2.StateMachine(phase_id, _phase_program, freq=hz, out_base=first, in_base=ref,
                              jmp_pin=self._pins[TC.PHASE_BITS])
        co = rp2.StateMachine(code_id, _code_program, freq=hz, out_base=self._pins[TC.PHASE_BITS + 1],
                              sideset_base=self._pins[TC.PHASE_BITS + 2], in_base=ref)
        self._sms = [ph, co]
        # ISR = D. Empty the OSR first (mov sets its count to full, out empties it) so that
        # the word autopull takes is D whether or not it pre-fills; the ring follows.
        ph.exec(_MOV_OSR_NULL)
        ph.exec(_OUT_NULL_32)
        ph.put(delay)
        ph.exec(_OUT_ISR_32)
        rings = self._rings
        if rings is None:  # the same 256 patterns every run
            rings = self._rings = (_aligned_ring([TC.phase_word(i) for i in range(TC.PHASE_STEPS)]),
                                   _aligned_ring([TC.code_word(k) << 16 for k in range(TC.CODE_MOD)]))
        # One at a time: if the second DMA channel cannot be had, stop() still closes the first.
        self._dma = [self._feed(phase_id, rings[0][1])]
        self._dma.append(self._feed(code_id, rings[1][1]))
        co.active(1)
        ph.active(1)
        time.sleep_us(20)  # word 0 is in the 595s before the first edge
        self.period_ns = period_ns
        self.running = True

    def on_strobe(self, seq):
        """Strobe seq fired (optional, cheap): False if the panel has fallen behind it."""
        if not self.running:
            return True
        taken = _COUNT - self._dma[1].count  # type: ignore[attr-defined]  # rp2_dma.c has it; the stubs not
        if taken < (seq % (1 << 32)) + 1:  # words taken < edges seen
            self.faults += 1
            return False
        return True

    def stop(self, defer_us=0):
        """End the run: blank now, or defer_us from now (poll() does it) so that the exposure
        of the last strobe still sees the panel; about one period suits."""
        if defer_us <= 0:
            self._halt()
        elif self.running:
            self._stop_at = time.ticks_add(time.ticks_us(), defer_us)

    def poll(self):
        """Call from the main loop: carries out a deferred stop when it is due."""
        if self._stop_at is not None and time.ticks_diff(time.ticks_us(), self._stop_at) >= 0:
            self._halt()

    # ------------------------------------------------------------ internals

    def _feed(self, sm_id, ring_addr):
        """A DMA channel keeping state machine sm_id's TX FIFO full from a 1 KB ring."""
        block, sm = sm_id // 4, sm_id % 4
        dma = rp2.DMA()
        ctrl = dma.pack_ctrl(size=2, inc_read=True, inc_write=False, ring_size=_RING_BITS, ring_sel=False,
                             treq_sel=block * 8 + sm, irq_quiet=True)
        dma.config(read=ring_addr, write=_PIO_BASE[block] + _TXF0 + 4 * sm, count=_COUNT, ctrl=ctrl,
                   trigger=True)
        return dma

    def _halt(self):
        self._stop_at = None
        for sm in self._sms:
            sm.active(0)
        for dma in self._dma:
            dma.active(0)
            dma.close()
        self._sms = []
        self._dma = []
        self._blank()
        self.running = False

    def _blank(self):
        """Every panel pin back to a low GPIO output, and zeros shifted into and latched by
        the 595s, by hand (µs per edge: far inside the 595's timing)."""
        for i in range(_N_PINS):
            self._pins[i].init(machine.Pin.OUT, value=0)
        srclk, rclk = self._pins[TC.PHASE_BITS + 2:]  # SER is low: zeros
        for _ in range(TC.SHIFT_BITS):
            srclk.value(1)
            srclk.value(0)
        rclk.value(1)
        rclk.value(0)
