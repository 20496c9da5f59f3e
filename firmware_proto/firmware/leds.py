"""LED timecode panel driver for the RP2040 (MicroPython; runs only on the board).

What the LEDs show is firmware_proto.timecode; wiring and parts are in TIMECODE.md. Two PIO
state machines and two DMA channels drive the panel, with no CPU work per strobe:

- phase SM: waits for each rising edge of the reference strobe line, then steps through
  the 256 phase patterns, one word per step from a DMA ring (gray(i), and a flag on the
  last step), PHASE_LOOP_CYCLES + D cycles a step. The last step holds until the next
  edge, so the period and the phase never drift apart.
- code SM: shifts the next 16-bit word (code, parity, reference LED) into two 74HCT595
  while the current period runs, and latches it (RCLK) on the next rising edge of the
  reference line. Its DMA ring holds the words for sequence numbers 0 .. 255, which repeat
  for ever, so word k is latched at edge k exactly, overruns included.

Each SM is 7 instructions and follows the reference line itself, so they need no IRQ flag,
no shared PIO block and nothing from the strobe program. Both panel changes come about 4
system clock cycles (32 ns at 125 MHz) after the reference line's edge, plus the 595's
propagation delay for the code.

Pins, from first_pin: +0 .. +7 phase LEDs 0 .. 7 (direct, through MOSFET drivers), +8 SER,
+9 SRCLK, +10 RCLK, +11 /OE of the 595 chain (pulled up on the board: dark at power-up).
"""

import time

import machine
import rp2
import uctypes

from firmware_proto import timecode as TC

_PIO_BASE = (0x50200000, 0x50300000)
_TXF0 = 0x010
_RING_BYTES = TC.PHASE_STEPS * 4  # 256 words; the code ring also has 256 (CODE_MOD) words
_RING_BITS = 10  # DMA ring wrap: 2**10 bytes
_COUNT = 0xFFFFFFFF  # DMA transfers: 99 days of phase steps at 500 Hz, then stop() / start()
_LOW = rp2.PIO.OUT_LOW


@rp2.asm_pio(out_init=(_LOW,) * TC.PHASE_BITS, out_shiftdir=rp2.PIO.SHIFT_RIGHT,
             autopull=True, pull_thresh=TC.PHASE_BITS + 1, fifo_join=rp2.PIO.JOIN_TX)
def _phase_program():
    # in_base = reference strobe line; ISR = D (delay loop count), loaded once by start().
    wrap_target()
    wait(0, pin, 0)  # the last pulse of the reference line is over
    wait(1, pin, 0)  # its rising edge: step 0
    label("step")
    out(pins, 8)  # this step's pattern (autopull: one DMA word per step)
    out(x, 1)  # 1 on the period's last step
    mov(y, isr)
    label("delay")
    jmp(y_dec, "delay")
    jmp(not_x, "step")  # D + 5 cycles a step; the last one holds until the next edge
    wrap()


@rp2.asm_pio(out_init=_LOW, sideset_init=(_LOW, _LOW), out_shiftdir=rp2.PIO.SHIFT_LEFT,
             fifo_join=rp2.PIO.JOIN_TX)
def _code_program():
    # out pin = SER; side-set bit 0 = SRCLK, bit 1 = RCLK; in_base = reference strobe line.
    wrap_target()
    pull(block).side(0)  # the next strobe's word, MSB first (DMA keeps the FIFO full)
    set(x, 15).side(0)
    label("bit")
    out(pins, 1).side(0)[7]  # SER set up 64 ns before ...
    jmp(x_dec, "bit").side(1)[7]  # ... SRCLK rises: 595 set-up and pulse width at 3.3 V
    wait(0, pin, 0).side(0)
    wait(1, pin, 0).side(0)  # the edge of this word's strobe
    nop().side(2)[7]  # RCLK rises: the code LEDs change
    wrap()


def _aligned_ring(words):
    """A RAM buffer with words at a 1 KB-aligned address (a DMA ring); (keep-alive, address)."""
    raw = bytearray(2 * _RING_BYTES)
    base = uctypes.addressof(raw)
    addr = base + (-base) % _RING_BYTES
    for i in range(len(words)):
        machine.mem32[addr + 4 * i] = words[i]
    return raw, addr


class TimecodePanel:
    """The LED timecode panel on pins first_pin .. first_pin + 11.

    state_machines: the two global SM numbers (0 .. 7) for the phase and code programs,
    which may sit in different PIO blocks; 7 instruction slots each.
    """

    def __init__(self, first_pin, state_machines=(6, 7)):
        self.first_pin = first_pin
        self.sm_ids = state_machines
        self._phase_pins = machine.Pin(first_pin)
        self._ser = machine.Pin(first_pin + 8)
        self._srclk = machine.Pin(first_pin + 9)
        self._oe = machine.Pin(first_pin + 11, machine.Pin.OUT, value=1)
        self._phase_sm = None
        self._code_sm = None
        self._dma = []
        self._rings = []
        self._phase_ring = None
        self._stop_at = None
        self.period_ns = 0
        self.faults = 0  # on_strobe saw the panel behind the strobes
        self.running = False
        self._init_sms(None)
        self._blank()
        self._oe.value(0)

    # ------------------------------------------------------------ main-loop API

    def start(self, period_ns, ref_pin, sys_hz=None):
        """Arm the panel for a run; call before the strobe state machines can fire.

        period_ns: the run's CONFIGURE period. ref_pin: GPIO of the reference strobe line
        (pio_timing.reference_line: the enabled line with the smallest delay); the panel's
        time zero is that line's edge. sys_hz: if given, must be the system clock.
        ValueError if the period is too short for the panel (under 10.4 µs at 125 MHz).
        """
        if self.running or self._stop_at is not None:
            self._halt()
        if sys_hz is not None and sys_hz != machine.freq():
            raise ValueError("the panel runs at the system clock %d Hz, not %d Hz" % (machine.freq(), sys_hz))
        delay = TC.phase_delay_count(period_ns, machine.freq())
        self._init_sms(ref_pin)
        if self._phase_ring is None:  # the same 256 patterns every run
            self._phase_ring = _aligned_ring([TC.phase_word(i) for i in range(TC.PHASE_STEPS)])
        code_ring = _aligned_ring([TC.code_word(k) << 16 for k in range(TC.CODE_MOD)])
        self._rings = [self._phase_ring, code_ring]
        ph, co = self._phase_sm, self._code_sm
        # ISR = D. Empty the OSR first (mov resets its count to full, out empties it) so that
        # the autopulled word is D whether or not autopull pre-fills; then the ring follows.
        ph.exec(rp2.asm_pio_encode("mov(osr, null)", 0))
        ph.exec(rp2.asm_pio_encode("out(null, 32)", 0))
        ph.put(delay)
        ph.exec(rp2.asm_pio_encode("out(isr, 32)", 0))
        self._dma = [self._feed(self.sm_ids[0], self._phase_ring[1]), self._feed(self.sm_ids[1], code_ring[1])]
        co.active(1)
        ph.active(1)
        time.sleep_us(20)  # word 0 is in the 595 before the first edge
        self._oe.value(0)
        self.period_ns = period_ns
        self.running = True

    def on_strobe(self, seq):
        """Strobe seq fired (optional, cheap): False if the panel has fallen behind it."""
        if not self.running or len(self._dma) < 2:
            return True
        latched_or_queued = _COUNT - self._dma[1].count
        if latched_or_queued < (seq % (1 << 32)) + 1:
            self.faults += 1
            return False
        return True

    def stop(self, defer_us=0):
        """End the run: blank now, or defer_us from now (poll() does it) so that the
        exposure of the last strobe still sees the panel; use about one period."""
        if defer_us <= 0:
            self._halt()
        else:
            self._stop_at = time.ticks_add(time.ticks_us(), defer_us)

    def poll(self):
        """Call from the main loop: carries out a deferred stop when it is due."""
        if self._stop_at is not None and time.ticks_diff(time.ticks_us(), self._stop_at) >= 0:
            self._halt()

    # ------------------------------------------------------------ internals

    def _init_sms(self, ref_pin):
        """(Re)load both programs at divider 1 (whole-cycle steps); ref_pin None: no input
        (only for blanking at boot)."""
        ref = {} if ref_pin is None else {"in_base": machine.Pin(ref_pin)}  # an output read back is fine
        hz = machine.freq()
        self._phase_sm = rp2.StateMachine(self.sm_ids[0], _phase_program, freq=hz,
                                          out_base=self._phase_pins, **ref)
        self._code_sm = rp2.StateMachine(self.sm_ids[1], _code_program, freq=hz,
                                         out_base=self._ser, sideset_base=self._srclk, **ref)

    def _feed(self, sm_id, ring_addr):
        """A DMA channel that keeps state machine sm_id's TX FIFO full from a 1 KB ring."""
        block, sm = sm_id // 4, sm_id % 4
        dma = rp2.DMA()
        ctrl = dma.pack_ctrl(size=2, inc_read=True, inc_write=False, ring_size=_RING_BITS, ring_sel=False,
                             treq_sel=block * 8 + sm, irq_quiet=True)
        dma.config(read=ring_addr, write=_PIO_BASE[block] + _TXF0 + 4 * sm, count=_COUNT, ctrl=ctrl,
                   trigger=True)
        return dma

    def _halt(self):
        self._stop_at = None
        for sm in (self._phase_sm, self._code_sm):
            if sm is not None:
                sm.active(0)
        for dma in self._dma:
            dma.active(0)
            dma.close()
        self._dma = []
        self._rings = []
        if self._phase_sm is not None:
            self._phase_sm.exec(rp2.asm_pio_encode("mov(pins, null)", 0))
        self._blank()
        self.running = False

    def _blank(self):
        """Shift 16 zeros into the 595s and latch them, by hand on the stopped code SM."""
        sm = self._code_sm
        sm.active(0)
        sm.exec(rp2.asm_pio_encode("mov(osr, null).side(0)", 2))
        shift = rp2.asm_pio_encode("out(pins, 1).side(0)", 2)
        clock = rp2.asm_pio_encode("nop().side(1)", 2)
        for _ in range(TC.SHIFT_BITS):
            sm.exec(shift)
            sm.exec(clock)
        sm.exec(rp2.asm_pio_encode("nop().side(2)", 2))
        sm.exec(rp2.asm_pio_encode("nop().side(0)", 2))
